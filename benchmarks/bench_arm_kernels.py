"""The AMM arm's compiled kernels alone against the single link's: what bounds bench_arm.py's
``amm`` ratio.

The cases of ``bench_arm.py`` (its two-link arm and its link 1 alone, 0.5 s): the RK4 loop
alone on the run's own grid and step, no result assembled and no checks, for the arm's
general kernel (``arm_kernels._arm_rk4``: M(z) from the Jacobians in the ground frame), its
fast path (``arm_fast.fast_rk4``: the same equations in each link's frame) and the single
link's ``kernels._integrate_smooth`` (a constant M⁻¹ and one scalar Schur complement a
stage), each with the run's 4 modes, the arm's stiffened companion (4 modes with the
foreshortening's 16 basis functions per link) and the truncation companions (8 modes, at the
companion's own stability step, as the checks run them). Printed: the median wall time of
``--repeats`` interleaved rounds, the steps, µs per step, and the load average (ratios in one
process only; absolute times do not hold on a shared machine).

    python benchmarks/bench_arm_kernels.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402
from _timing import median_walls_interleaved  # noqa: E402
from bench_arm import T_END, cases  # noqa: E402

from flm_exu.models.amm import arm as amm_arm  # noqa: E402
from flm_exu.models.amm.arm_fast import fast_rk4  # noqa: E402
from flm_exu.models.amm.arm_kernels import _arm_rk4  # noqa: E402
from flm_exu.models.amm.kernels import _integrate_smooth  # noqa: E402
from flm_exu.models.amm.settings import AMMSettings  # noqa: E402
from flm_exu.models.amm.system import initial_vector  # noqa: E402
from flm_exu.models.registry import get_model  # noqa: E402


def arm_call(kernel, settings: AMMSettings, run_step: float):
    arm, drives = cases()["two-link arm"]
    plan = amm_arm.build_arm_plan(arm, drives, T_END, settings)
    system = plan.system
    lam = float(np.max(np.abs(system.eigenvalues())))
    h = min(run_step, settings.step_safety / lam)        # as _companion_tips
    knots, index, u_a, slope = plan.grid[:4]
    n = system.n
    tables = amm_arm._motion_tables(knots, h, (None,) * n, n)

    def call():                      # as amm.arm._integrate
        N = system.N
        y = np.zeros(2 * N + 2)
        y[:N] = system.start()
        Y = np.zeros((len(index), 2 * N + 2))
        U = np.zeros((len(index), n))
        FR = np.zeros((len(index), n))
        return kernel(y, knots, index, u_a, slope, h, *system.kernel_args(),
                      system.rotations, system.stiffness, system.damping,
                      *system.joint_args(), *tables, amm_arm._rest_friction(n),
                      system.settings.max_events, Y, U, FR)[2]

    return call


def link_call(n_modes: int, run_step: float | None):
    link, drive = cases()["one link"]
    plan = get_model("amm").load().build(link, drive, T_END, AMMSettings(n_modes=n_modes))
    system = plan.system
    knots, out_index, u_a, slope = plan.drive_plan.grid
    h = plan.step
    if run_step is not None:           # a companion: the run's step or its own stability
        lam = float(np.max(np.abs(system.eigenvalues())))
        h = min(run_step, system.settings.step_safety / lam)

    def call():
        nq, n = system.n_coordinates, system.mass.shape[0]
        m = 2 * nq + 2
        Y = np.zeros((len(out_index), m))
        u = np.zeros(len(out_index))
        return _integrate_smooth(initial_vector(system, None)[0], knots, out_index, u_a,
                                 slope, h, *system.kernel_arrays, Y, u, np.zeros((4, m)),
                                 np.zeros(m), np.zeros(nq), np.zeros(n))[2]

    return call, plan.step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    arm, drives = cases()["two-link arm"]
    base = AMMSettings(n_modes=4)
    h_arm = amm_arm.build_arm_plan(arm, drives, T_END, base).step
    link4, h_link = link_call(4, None)
    link8, _ = link_call(8, h_link)
    calls = {"link, 4 modes": link4, "link, 8 modes (companion)": link8}
    for label, settings in (("4 modes", base),
                            ("4 modes stiffened (companion)",
                             AMMSettings(n_modes=4, geometric_stiffening=True)),
                            ("8 modes (companion)", AMMSettings(n_modes=8))):
        for name, kernel in (("general", _arm_rk4), ("fast", fast_rk4)):
            calls[f"arm {name}, {label}"] = arm_call(kernel, settings, h_arm)
    steps = {key: call() for key, call in calls.items()}          # warm-up (compiled)
    load_before = os.getloadavg()[0]
    median = median_walls_interleaved(calls, args.repeats)
    load_after = os.getloadavg()[0]
    print(f"RK4 kernels alone, {T_END:g} s simulated; medians of {args.repeats} interleaved "
          f"rounds; load average {load_before:.1f} before, {load_after:.1f} after; "
          f"{os.cpu_count()} cores")
    print(f"{'kernel':42s} {'[ms]':>8s} {'steps':>7s} {'µs/step':>8s} {'÷ link 4':>9s}")
    for key in calls:
        print(f"{key:42s} {1e3 * median[key]:8.3g} {steps[key]:7d} "
              f"{1e6 * median[key] / steps[key]:8.3g} "
              f"{median[key] / median['link, 4 modes']:9.3g}")


if __name__ == "__main__":
    main()
