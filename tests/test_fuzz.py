"""The generated C under AddressSanitizer and UndefinedBehaviorSanitizer, fed seeded random and
adversarial inputs with an oracle per call (tests/fuzz/fuzz_gimbal.c, tests/fuzz/README.md).

For both precisions, with gcc and with clang (CI installs it: .ci/run): 10^5 gimbal_ctrl_step
calls and 10^4 estimator ticks (gimbal_step, gimbal_mekf_step, gimbal_state_init), built with
-fsanitize=address,undefined -fno-sanitize-recover=all. Each run must exit 0 with no sanitizer
output, pass every check of its oracle, and have seen every GIMBAL_STATUS_*, GIMBAL_MEKF_* and
GIMBAL_PARAMS_* flag and every kind of input it generates. Broken copies of gimbal.c must fail
it. `make fuzz` runs 10^6 calls and 2 10^5 ticks on 8 seeds, valgrind memcheck and every mutant.
"""
import concurrent.futures
import shutil

import pytest

from gimbalgen import abi, load_params
from tests.conftest import require_tool
from tests.fuzz import run as fuzz

SEED = 20170612
COMPILERS = ("gcc", "clang")
REALS = ("float", "double")


@pytest.fixture(scope="module")
def jobs():
    """Every build and run of this module, started at once two at a time (the 13,000-line
    gimbal.c takes seconds per sanitizer build; builds are cached by content under the
    temporary folder). Maps a key to a future of its result."""
    pool = concurrent.futures.ThreadPoolExecutor(2)
    futures = {}

    def sanitized(cc, real):
        return fuzz.run(fuzz.build(cc, real), SEED, fuzz.TEST_CALLS, fuzz.TEST_TICKS)

    # clang's UBSan build is the slowest: first
    for cc in sorted((c for c in COMPILERS if shutil.which(c)), key=lambda c: c != "clang"):
        for real in REALS:
            futures[(cc, real)] = pool.submit(sanitized, cc, real)
    for m in fuzz.TEST_MUTANTS:
        futures[("mutant", m)] = pool.submit(fuzz.mutant_problems, m, "float")
    yield futures
    pool.shutdown(wait=False, cancel_futures=True)


@pytest.mark.parametrize("real", REALS)
@pytest.mark.parametrize("cc", COMPILERS)
def test_sanitized_fuzz(jobs, cc, real):
    require_tool(cc)
    res = jobs[(cc, real)].result()
    s = res["summary"]
    problems = fuzz.problems(res, fuzz.TEST_CALLS, fuzz.TEST_TICKS)
    assert not problems, "\n".join(problems)
    assert res["stderr"].strip() == "", res["stderr"][-4000:]
    assert s["real"] == real and s["failures"] == 0
    # the oracle ran: each check many times, none skipped entirely
    idle = [c for c, n in s["checks"].items() if n == 0]
    assert not idle, f"checks never evaluated: {idle}"
    assert s["checks_total"] > 5 * (fuzz.TEST_CALLS + fuzz.TEST_TICKS)


@pytest.mark.parametrize("mutant", fuzz.TEST_MUTANTS)
def test_broken_code_is_caught(jobs, mutant):
    problems = jobs[("mutant", mutant)].result()
    assert not problems, "\n".join(problems)


def test_harness_is_deterministic(jobs):
    exe = fuzz.build("gcc", "float")
    jobs[("gcc", "float")].result()     # built and run once already
    a = fuzz.run(exe, 7, 3000, 600)
    b = fuzz.run(exe, 7, 3000, 600)
    c = fuzz.run(exe, 8, 3000, 600)
    assert a["returncode"] == 0 and a["stdout"] == b["stdout"]
    assert c["stdout"] != a["stdout"]
    # a later call replays alone: call k draws from its own stream
    one = fuzz.run(exe, 7, 1, 0)
    assert one["summary"]["ctrl_calls"] == 1 and one["returncode"] == 0


def test_oracle_tables_follow_the_abi():
    """fuzz_abi.h lists every gimbal_params field with its rule, flag and group, every sensor
    with its full scale, and every flag: the oracle follows gimbalgen/abi.py."""
    h = fuzz.abi_header()
    for f in abi.PARAMS.real_fields():
        check = f"FZ_CHECK_{(f.check or 'finite').upper()}"
        Ts = load_params().controller.Ts
        bounds = ", ".join(repr(x) for x in (*abi.check_bounds(f.check, "float", Ts),
                                             *abi.check_bounds(f.check, "double", Ts)))
        assert (f'{{"{f.name}", offsetof(gimbal_params, {f.name}), {f.length}, {check}, '
                f'GIMBAL_PARAMS_{f.check_flag}, FZ_GROUP_{f.group.upper()}, '
                f'FZ_BOUNDS({bounds})}}') in h, f.name
    for n in abi.ALL_SENSORS:
        rng = abi.SENSOR_RANGE[n]
        assert (f"GIMBAL_MEKF_REJECT_{n.upper()}, " + (f"(long)offsetof(gimbal_params, {rng})"
                                                        if rng else "-1")) in h, n
    for name in fuzz.REQUIRED_FLAGS:
        assert f'{{"{name}", {name}, ' in h
    assert f"#define FZ_UNIT_TOL {abi.UNIT_TOL!r}" in h and f"#define FZ_Q_RANGE {abi.Q_RANGE!r}" in h
