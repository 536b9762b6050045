"""One formatter for every result: the CLI prints, report.md and docs/results.md are the same
markdown lines, made here from the summary dicts the studies return (and summary.json holds)."""
from __future__ import annotations

import json
from pathlib import Path

from .metrics import ANGLES
from .variants import PAPER_FIGURES

__all__ = ["format_summary", "format_bench", "write_summary", "write_results"]


def _abg(d: dict, fmt: str = ".3f") -> str:
    return " / ".join(f"{d[a]:{fmt}}" for a in ANGLES)


def _variants(s: dict) -> list[str]:
    lines = [f"Scenario `{s['scenario']}`, {s['duration_s']:g} s, Ts = {s['Ts_s'] * 1e3:g} ms, "
             f"controller `{s['controller']}`.", "",
             "| variant | max abs error alpha / beta / gamma [deg] | RMS [deg] | max abs tau [N m] "
             "| paper |", "|---|---|---|---|---|"]
    for n, v in s["variants"].items():
        lines.append(f"| {n} | {_abg(v['max_abs_error_deg'])} | {_abg(v['rms_error_deg'])} | "
                     + " / ".join(f"{x:.2f}" for x in v["max_abs_tau_Nm"])
                     + f" | {PAPER_FIGURES.get(n.split('_rotff')[0], '')} |")
    if "integration_check" in s:
        ic = s["integration_check"]
        lines += ["", f"Integration error: RK4 with {ic['rk4_substep_s'][0] * 1e3:g} ms against "
                      f"{ic['rk4_substep_s'][1] * 1e3:g} ms sub-steps differs by at most "
                      f"{ic['max_abs_diff_error_deg']:.2e} deg in the angle errors."]
    for n, v in s.get("sil", {}).items():
        lines += ["", f"{n}: the generated C ({s['controller']}) in the loop against the Python "
                      "reference, max |difference| alpha / beta / gamma "
                      f"{_abg(v['max_abs_diff_vs_reference_deg'], '.1e')} deg "
                      f"(status flags seen: {v['status_flags_seen']:#x})."]
    return lines


def _estimators(s: dict) -> list[str]:
    lines = ["", "| estimator (r_I^0) | horizontal RMS [deg] | horizontal max [deg] | "
                 "vertical drift [deg/min] |", "|---|---|---|---|"]
    for n, v in s["estimators"].items():
        lines.append(f"| {n} | {v['horizontal_rms_deg']:.3f} | {v['horizontal_max_deg']:.3f} | "
                     f"{v['vertical_drift_deg_per_min']:+.2f} |")
    for n, v in s["variants"].items():
        if n.startswith("proposed_mekf"):
            lines += ["", f"{n} jitter above 1 Hz alpha / beta / gamma "
                          f"{_abg(v['jitter_rms_deg'])} deg; gamma drift "
                          f"{v['gamma_drift_deg_per_min']:+.2f} deg/min."]
    return lines


def _monte_carlo(mc: dict) -> list[str]:
    lines = ["", f"Over sensor seeds {mc['seeds'][0]}..{mc['seeds'][-1]} (each a power-up with "
                 "its own turn-on biases and noise), mean / max:", "",
             "| estimator (r_I^0) | horizontal RMS [deg] | horizontal max [deg] | "
             "abs vertical drift [deg/min] |", "|---|---|---|---|"]
    for n, v in mc["estimators"].items():
        lines.append(f"| {n} | " + " | ".join(
            f"{v[k]['mean']:.3f} / {v[k]['max']:.3f}" for k in
            ("horizontal_rms_deg", "horizontal_max_deg", "vertical_drift_deg_per_min")) + " |")
    c = mc["proposed_mekf"]
    lines += ["", "| proposed_mekf | alpha | beta | gamma |", "|---|---|---|---|"]
    for k in ("max_abs_error_deg", "jitter_rms_deg"):
        lines.append(f"| {k} | " + " | ".join(f"{c[k][a]['mean']:.3f} / {c[k][a]['max']:.3f}"
                                              for a in ANGLES) + " |")
    lines += ["", f"MEKF horizontal RMS below the IMU0-only filter's in "
                  f"{mc['mekf_beats_imu0_only_horizontal_rms']} seeds."]
    return lines


def _offline(om: dict) -> list[str]:
    lines = ["", f"Both IMUs against IMU0 only on {om['n_seeds']} power-ups of the same motion "
                 "(offline, double), mean and paired difference (IMU0 only minus both, with its "
                 "standard error):", "",
             "| metric | both IMUs | IMU0 only | difference | both better in |",
             "|---|---|---|---|---|"]
    for k, v in om["metrics"].items():
        lines.append(f"| {k} | {v['mekf_mean']:.3f} | {v['imu0_only_mean']:.3f} | "
                     f"{v['paired_diff_mean']:+.4f} ± {v['paired_diff_se']:.4f} | "
                     f"{v['mekf_better']}/{om['n_seeds']} |")
    return lines


def format_summary(s: dict) -> list[str]:
    """Markdown lines of a simulation summary (studies.paper.simulate)."""
    lines = _variants(s)
    if "estimators" in s:
        lines += _estimators(s)
    if "monte_carlo" in s:
        lines += _monte_carlo(s["monte_carlo"])
    if "offline_monte_carlo" in s:
        lines += _offline(s["offline_monte_carlo"])
    return lines


def format_bench(res: dict) -> list[str]:
    """Markdown lines of a benchmark result (studies.bench.run_bench)."""
    lines = []
    if "simulation" in res:
        s = res["simulation"]
        lines.append(f"- simulation: paper scenario, {s['steps']} controller steps, full plant: "
                     f"best {s['best_s']:.3f} s, median {s['median_s']:.3f} s (first run "
                     f"{s['first_run_s']:.2f} s incl. build/cache load)")
    if "generate" in res:
        lines.append(f"- generate: both precisions in {res['generate']['both_variants_s']:.2f} s")
    if "host" in res:
        h = res["host"]
        lines.append(f"- host: gimbal_ctrl_step (float C) {h['c_float_ns_per_step']:.0f} ns/step; "
                     f"CasADi Function call {h['casadi_function_ns_per_call']:.0f} ns; ratio "
                     f"{h['ratio']:.0f}x")
    if "cortex_m4f" in res:
        lines += _bench_m4(res["cortex_m4f"])
    return lines


def _names(flags) -> str:
    return ", ".join(f.removeprefix("GIMBAL_") for f in flags)


def _bench_m4(m: dict) -> list[str]:
    lines = []
    for fn in ("gimbal_mekf_step", "gimbal_step"):
        c, i = m[fn], m[fn]["instructions"]
        lines.append(f"- cortex-m4f: {fn} {i['mean']:.0f} instructions per tick mean, worst tick "
                     f"{i['max']} (min {i['min']}, {c['n_ticks']} ticks of the running "
                     f"estimator, flags {_names(c.get('flags', [])) or 'none'}); stack "
                     f"{c['stack_bytes_max']} B measured")
    c = m["gimbal_ctrl_step"]
    i, i0 = c["instructions"], m["gimbal_ctrl_step_rot_ff_0"]["instructions"]
    lines.append(f"- cortex-m4f: gimbal_ctrl_step {i['mean']:.0f} instructions mean (min "
                 f"{i['min']}, max {i['max']}, {c['n_states']} paper-scenario states); stack "
                 f"{c['stack_bytes_max']} B measured (-fstack-usage: gimbal_ctrl_step "
                 f"{m['fstack_usage_bytes'].get('gimbal_ctrl_step', '?')} B, libm not included)")
    lines.append(f"- cortex-m4f: gimbal_ctrl_step with rot_ff = 0 (eq. 21 as published) "
                 f"{i0['mean']:.0f} instructions mean (min {i0['min']}, max {i0['max']})")
    if "gimbal_ident_step record" in m:
        rec, st = m["gimbal_ident_step record"], m["gimbal_ident_step settle"]
        lines.append(
            f"- cortex-m4f: gimbal_ident_step (the camera identification, in place of "
            f"gimbal_step) {rec['instructions']['mean']:.0f} instructions per record tick mean, "
            f"worst {rec['instructions']['max']} ({rec['n_ticks']} ticks); settle ticks "
            f"{st['instructions']['mean']:.0f} mean, worst {st['instructions']['max']}; stack "
            f"{max(rec['stack_bytes_max'], st['stack_bytes_max'])} B measured; "
            f"gimbal_ident_finish once {m['gimbal_ident_finish']['instructions']} instructions, "
            f"stack {m['gimbal_ident_finish']['stack_bytes_max']} B")
    if "gimbal_follow_step" in m:
        fo = m["gimbal_follow_step"]
        modes = ", ".join(f"{k.split()[-1]} {v['instructions']['mean']:.0f}"
                          for k, v in m.items() if k.startswith("gimbal_follow_step "))
        lines.append(
            f"- cortex-m4f: gimbal_follow_step (the set-point generator) "
            f"{fo['instructions']['mean']:.0f} instructions per tick mean, worst "
            f"{fo['instructions']['max']} ({fo['n_ticks']} ticks of the paper's handle motion; "
            f"by part: {modes}); stack {fo['stack_bytes_max']} B measured")
    lk, img = m["linked_bytes"], m["image_bytes"]
    if "mavlink per tick" in m:
        mv = m["mavlink per tick"]
        lines.append(
            f"- cortex-m4f: the MAVLink gimbal device {mv['instructions']['mean']:.0f} "
            f"instructions per tick mean, worst {mv['instructions']['max']} (a "
            f"{mv['set_attitude_hz']} Hz SET_ATTITUDE stream in; HEARTBEAT and 10 Hz "
            f"ATTITUDE_STATUS out, {mv['bytes_sent_per_s']:.0f} B/s; gimbal_follow_report "
            f"included); stack {mv['stack_bytes_max']} B measured; flash "
            f"{lk.get('mavlink', {}).get('flash', 0)} B (gimbal_mav.o), state "
            f"{m['mavlink_state_bytes']} B RAM (gimbal_mav, inside gimbal_app)")
    ctl, lm = lk.get("controller", {}), lk.get("libm", {})
    idn, fol = lk.get("identification", {}), lk.get("follow", {})
    lines.append(f"- cortex-m4f: generated C (controller + MEKF) flash {ctl.get('flash', 0)} B, "
                 f"static RAM {ctl.get('ram', 0)} B; camera identification and balance advisor "
                 f"{idn.get('flash', 0)} B flash; set-point generator {fol.get('flash', 0)} B "
                 f"flash; newlib libm {lm.get('flash', 0)} B flash; "
                 f"whole image text {img['text']} B, data {img['data']} B, bss {img['bss']} B")
    return lines


def write_summary(out: Path, summary: dict, files: list[str]) -> Path:
    """summary.json and report.md (the formatted summary and the figures) into ``out``."""
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = ["# gimbalgen: simulation report", "",
             f"Parameters: `{summary.get('parameters', '?')}`.", ""] + format_summary(summary)
    lines += [""] + [f"![{f}]({f})" for f in files]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_results(path: Path, runs: list[tuple[str, Path]], bench: Path | None,
                  texts: list[tuple[str, Path]] = ()) -> Path:
    """docs/results.md from the summary.json of each run directory (title, directory), a
    bench.json, and markdown reports of other commands (title, file): the measured tables in one
    place."""
    lines = ["# Measured results", "",
             "Written by `make run` (`gimbalgen results`) from the runs below; every figure comes "
             "from the command named with it. The README quotes the headline figures.", ""]
    for title, d in runs:
        s = json.loads((Path(d) / "summary.json").read_text())
        lines += [f"## {title}", ""] + format_summary(s) + [""]
    if bench is not None:
        lines += ["## Cost (`gimbalgen bench`)", ""] + format_bench(
            json.loads(Path(bench).read_text())) + [""]
    for title, f in texts:
        lines += [f"## {title}", "", Path(f).read_text().rstrip(), ""]
    path.write_text("\n".join(lines))
    return path
