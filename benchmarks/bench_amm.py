"""Speed of the assumed-modes model: real-time factors and the first call's compile time.

Real-time factor (RTF) = simulated seconds per wall-clock second of ``flm_exu.simulate``
(timed from outside: the validity checks, the result's assembly and the registry count),
median over repeats after a warm-up run, on one core (the process is pinned to one CPU).
Every physics path is timed on its own, since each runs its own compiled kernel:

- ``paper``: paper_table1, BangBang, 1 s, default settings (rigid joint, no friction);
- ``paper new params``: the same with parameters never seen before (``build_system`` and
  the step rule's eigenvalues are computed again: what a parameter sweep pays per case);
- ``friction``: stick/slip at the rotor bearing (paper_table1_full without its spring);
- ``joint spring``: the rotor on the Table I joint spring, no friction;
- ``full``: paper_table1_full (spring, friction, bearing damping), 1.5 s;
- ``prescribed``: a SpinUp hub motion (clamped basis);
- ``payload 100 kg``: the case whose step is refined by the energy residual (3 runs);
- ``adaptive``: scipy's DOP853 on the paper case (the baseline of earlier versions);
- ``paper no stiffening check``: the paper case with ``max_stiffening_error=None`` (the
  default runs one stiffened companion: the kernel alone, no result assembled);
- ``feedback PD``: the paper link under a PD on the hub angle as a
  ``flm_exu.control.LinearController`` (``Feedback``, 1 ms samples: the AMM runs its law in
  the compiled sample loop), and ``feedback / plain torque``: its wall time over the paper
  case's (the target is at most 1.5); the same with friction against the friction case,
  and both without the stiffening check (whose companion run depends on the torque history:
  this ratio is the sample loop's own cost);
- ``feedback Python PD``: the same PD as a Python function (one call a sample: the call and
  ``Feedback.evaluate`` cost ~4 µs per sample, several times the RK4 work between samples).

The cold start runs in a fresh interpreter with ``NUMBA_CACHE_DIR`` set to an empty folder:
the first paper-case call (which also imports scipy and numba) compiles what the default run
needs; the first friction and the first prescribed run compile their own kernels only then.
Each is given as wall clock and as the process's CPU time (the wall clock of a machine shared
with other jobs is up to 2x longer).

    python benchmarks/bench_amm.py [--quick]
"""

import os
import statistics
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, os.path.dirname(__file__))

from _timing import cold_start_seconds, median_wall  # noqa: E402

from flm_exu import BangBang, Feedback, LinkParams, SpinUp, simulate  # noqa: E402
from flm_exu.models.amm import AMMSettings  # noqa: E402

COLD = """
import json, os, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
start, cpu = time.perf_counter(), time.process_time()
from flm_exu import BangBang, LinkParams, SpinUp, simulate
out = {"import": (time.perf_counter() - start, time.process_time() - cpu)}
p = LinkParams.from_preset("paper_table1")
full = LinkParams.from_preset("paper_table1_full")
for name, call in [
        ("paper", lambda: simulate("amm", p, BangBang(), 1.0)),
        ("friction", lambda: simulate("amm", full, BangBang(), 1.5)),
        ("prescribed", lambda: simulate("amm", p, SpinUp(omega=2.0, t_ramp=0.5), 1.0))]:
    start, cpu = time.perf_counter(), time.process_time()
    call().check()
    out[name] = (time.perf_counter() - start, time.process_time() - cpu)
print(json.dumps(out))
"""


#: both companion checks off (the stiffening's and the mode truncation's)
NO_CHECKS = {"max_stiffening_error": None, "max_truncation_error": None}


def cases():
    table1 = LinkParams.from_preset("paper_table1")
    full = LinkParams.from_preset("paper_table1_full")
    friction = full.replace(joint_stiffness=None)
    counter = iter(range(1, 10**9))
    return [
        ("paper", lambda: simulate("amm", table1, BangBang(), 1.0), 1.0, 101),
        # a new payload each call: a cache miss of build_system every time
        ("paper new params", lambda: simulate(
            "amm", table1.replace(payload_mass=1e-9 * next(counter)), BangBang(), 1.0),
         1.0, 31),
        ("paper 8 modes", lambda: simulate("amm", table1, BangBang(), 1.0,
                                           AMMSettings(n_modes=8)), 1.0, 31),
        ("friction", lambda: simulate("amm", friction, BangBang(), 1.5), 1.5, 31),
        ("joint spring", lambda: simulate("amm", full.replace(friction_torque=0.0),
                                          BangBang(), 1.0), 1.0, 31),
        ("full", lambda: simulate("amm", full, BangBang(), 1.5), 1.5, 31),
        ("prescribed", lambda: simulate("amm", table1, SpinUp(omega=2.0, t_ramp=0.5), 1.0),
         1.0, 51),
        # (the integrator's refinement only: the model is wrong there, both checks fail it)
        ("payload 100 kg", lambda: simulate("amm", table1.replace(payload_mass=100.0),
                                            BangBang(), 1.0, AMMSettings(**NO_CHECKS)), 1.0, 11),
        ("adaptive", lambda: simulate("amm", table1, BangBang(), 1.0,
                                      AMMSettings(integrator="adaptive")), 1.0, 3),
        ("paper no stiffening check", lambda: simulate(
            "amm", table1, BangBang(), 1.0, AMMSettings(max_stiffening_error=None)), 1.0, 101),
        ("paper no truncation check", lambda: simulate(
            "amm", table1, BangBang(), 1.0, AMMSettings(max_truncation_error=None)), 1.0, 101),
        ("paper no companion checks", lambda: simulate(
            "amm", table1, BangBang(), 1.0, AMMSettings(**NO_CHECKS)), 1.0, 101),
        ("feedback PD", lambda: simulate("amm", table1, PD, 1.0), 1.0, 31),
        ("feedback PD no companion checks", lambda: simulate(
            "amm", table1, PD, 1.0, AMMSettings(**NO_CHECKS)), 1.0, 101),
        ("feedback PD friction", lambda: simulate("amm", friction, PD, 1.5), 1.5, 31),
        ("feedback Python PD", lambda: simulate("amm", table1, PYTHON_PD, 1.0), 1.0, 11),
    ]


def _pd_drives():
    import control as ct

    from flm_exu.control import LinearController

    law = LinearController(ct.ss([], [], [], [[-1.6, -0.35]], inputs=["hub_angle", "hub_rate"]),
                           1e-3, setpoint={"hub_angle": 0.5})
    python = Feedback(lambda t, y: 1.6 * (0.5 - y["hub_angle"]) - 0.35 * y["hub_rate"],
                      outputs=("hub_angle", "hub_rate"), sample_time=1e-3)
    return law.feedback(), python


PD, PYTHON_PD = _pd_drives()


def main(quick: bool = False):
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})   # one core
    cold = [cold_start_seconds(COLD) for _ in range(1 if quick else 3)]
    print(f"cold start, empty numba cache, median of {len(cold)} fresh processes [s] (wall "
          f"clock, and the process's CPU time: on a loaded machine the wall clock is longer)")
    for key in cold[0]:
        wall = statistics.median(c[key][0] for c in cold)
        cpu = statistics.median(c[key][1] for c in cold)
        print(f"  {key:<11} {wall:6.2f} wall {cpu:6.2f} CPU")
    print()
    print(f"{'case':<26} {'wall [ms]':>10} {'RTF':>8}  steps  refinements  validity")
    walls = {}
    for name, call, t_end, repeats in cases():
        call().check()                                   # warm-up (cache load)
        wall, r = median_wall(call, max(3, repeats // (4 if quick else 1)))
        r.check()
        walls[name] = wall
        print(f"{name:<26} {1e3 * wall:>10.3f} {t_end / wall:>8.0f}  "
              f"{r.stats.get('steps', r.stats.get('rhs_evaluations')):>5}  "
              f"{r.stats.get('refinements', '-'):>11}  {r.stats['validity']}")
    bare = walls["paper no companion checks"]
    print(f"\npaper case against no companion checks: both {walls['paper'] / bare:.2f}, "
          f"stiffening only {walls['paper no truncation check'] / bare:.2f}, "
          f"truncation only {walls['paper no stiffening check'] / bare:.2f}")
    print(f"feedback / plain torque (paper link, 1 s): "
          f"{walls['feedback PD'] / walls['paper']:.2f} (LinearController), "
          f"{walls['feedback Python PD'] / walls['paper']:.1f} (Python function)")
    print(f"feedback / plain torque, both without the companion checks: "
          f"{walls['feedback PD no companion checks'] / walls['paper no companion checks']:.2f}")
    print(f"feedback / plain torque with friction: "
          f"{walls['feedback PD friction'] / walls['friction']:.2f} (LinearController)")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
