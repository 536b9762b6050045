"""Build the generated C as a Python extension with cffi (API mode), for tests and SIL runs.

The cdef is written from the same spec the templates render, so it cannot drift from the header;
cffi's API mode then checks every struct layout against the real header with the C compiler.
"""
from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

from .spec import RUNTIME_FIELDS, GenSpec

__all__ = ["cdef_text", "build_extension"]


def _struct(name, fields):
    body = "\n".join(f"  gimbal_real {n}{f'[{k}]' if k > 1 else ''};" for n, k, *_ in fields)
    return f"typedef struct {{\n{body}\n}} {name};"


def cdef_text(spec: GenSpec, real: str) -> str:
    from ..mekf import OUTPUT_FIELDS, STATE_FIELDS
    proto = [(k, f"void {k.name}({k.c_signature()});") for k in spec.kernels if k.public]
    kern = [t for k, t in proto if "gimbal_state" not in t]
    kern_est = [t for k, t in proto if "gimbal_state" in t]      # after the estimator types
    text = f"""
typedef {real} gimbal_real;
{_struct("gimbal_params", RUNTIME_FIELDS)}
void gimbal_params_default(gimbal_params *p);
typedef struct {{
  gimbal_real q[3], dq[3]; gimbal_real r0[4]; gimbal_real acc0[3]; gimbal_real omega3[3];
  gimbal_real r3d[4], omega3d[3]; gimbal_real omega0[3]; gimbal_real domega0[3];
}} gimbal_ctrl_input;
typedef struct {{
  gimbal_real tau[3], tau_ff[3], tau_fb[3]; uint32_t status;
}} gimbal_ctrl_output;
#define GIMBALGEN_ABI_VERSION ...
#define GIMBAL_STATUS_SATURATED ...
#define GIMBAL_STATUS_SINGULAR ...
#define GIMBAL_STATUS_NONFINITE ...
#define GIMBAL_STATUS_NONUNIT ...
int gimbal_ctrl_step(const gimbal_params *p, const gimbal_ctrl_input *in, gimbal_ctrl_output *out);
{chr(10).join(kern)}
"""
    if spec.has_estimator:
        outs = "\n".join(f"  gimbal_real {n}[{k}];" for n, k in OUTPUT_FIELDS)
        flags = "\n".join(f"#define {n} ..." for n in (
            "GIMBAL_VALID_OMEGA0", "GIMBAL_VALID_ACC0", "GIMBAL_VALID_OMEGA3", "GIMBAL_VALID_ACC3",
            "GIMBAL_VALID_Q", "GIMBAL_VALID_ALL", "GIMBAL_MEKF_REJECT_OMEGA0",
            "GIMBAL_MEKF_REJECT_ACC0", "GIMBAL_MEKF_REJECT_OMEGA3", "GIMBAL_MEKF_REJECT_ACC3",
            "GIMBAL_MEKF_REJECT_Q", "GIMBAL_MEKF_COASTING", "GIMBAL_MEKF_REINIT",
            "GIMBAL_STATUS_BAD_SETPOINT"))
        text += f"""
typedef struct {{
  gimbal_real omega0[3], acc0[3], omega3[3], acc3[3], q[3]; uint32_t valid;
}} gimbal_sensors;
typedef struct {{ gimbal_real r3d[4], omega3d[3]; }} gimbal_setpoint;
typedef struct {{
{outs}
  uint32_t status;
}} gimbal_mekf_output;
{_struct("gimbal_state", STATE_FIELDS)}
{flags}
void gimbal_state_init(gimbal_state *s, const gimbal_params *p, const gimbal_sensors *first);
int gimbal_mekf_step(gimbal_state *s, const gimbal_params *p, const gimbal_sensors *in,
                     gimbal_mekf_output *out);
int gimbal_step(gimbal_state *s, const gimbal_params *p, const gimbal_sensors *in,
                const gimbal_setpoint *sp, gimbal_ctrl_output *out);
{chr(10).join(kern_est)}
"""
    return text


def build_extension(spec: GenSpec, gen_dir: Path, real: str, build_dir: Path,
                    opt: str = "-O2"):
    """Compile ``gen_dir/real/gimbal.c`` into a cffi module and import it (cached by content)."""
    import cffi
    src_dir = (gen_dir / real).resolve()
    cdef = cdef_text(spec, real)
    key = hashlib.sha256((cdef + (src_dir / "gimbal.c").read_text()
                          + (src_dir / "gimbal.h").read_text() + opt).encode()).hexdigest()[:12]
    name = f"_gimbal_{real}_{key}"
    build_dir.mkdir(parents=True, exist_ok=True)
    if name in sys.modules:
        return sys.modules[name]
    found = sorted(build_dir.glob(f"{name}*.so"))
    if not found:
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(name, '#include "gimbal.h"', sources=[str(src_dir / "gimbal.c")],
                       include_dirs=[str(src_dir)],
                       extra_compile_args=["-std=c99", opt, "-Wall", "-Wextra", "-Werror",
                                           "-Wno-unused-parameter"],
                       libraries=["m"])
        found = [Path(ffi.compile(tmpdir=str(build_dir)))]
    spec_ = importlib.util.spec_from_file_location(name, found[0])
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    sys.modules[name] = mod
    return mod


def load_generated(params, real: str):
    """Render the C for ``params`` (``real`` precision), compile it with cffi and import it.

    Rendering costs ~0.1 s; the library is cached by content under the gimbalgen cache."""
    from ..jit import cache_dir
    from .render import render_variant
    from .spec import build_spec
    spec = build_spec(params)
    files = render_variant(spec, real)
    key = hashlib.sha256("".join(files[k] for k in sorted(files)).encode()).hexdigest()[:12]
    root = cache_dir() / "generated" / key
    d = root / real
    d.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        if not (d / name).exists():
            (d / name).write_text(text)
    return build_extension(spec, root, real, cache_dir() / "cffi")
