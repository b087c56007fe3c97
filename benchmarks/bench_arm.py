"""A two-link arm's cost against one link's, in each model, as ratios measured in one process.

The issue's target: a two-link arm costs at most about twice one link. Measured here, as
``bench_models.py`` does (absolute times do not hold on a shared machine, the ratio of two
costs measured in the same process, interleaved, under the same load does): the two-link arm
of tests/test_arm_cms.py (link 1 0.6 m with the second motor's housing, 0.2 kg, 1e-4 kg m²;
link 2 0.5 m, a geared rotor G = 10 on the housing; Table I's section; the housing without
an offset, which the cms arm refuses on a moving frame) under two bang-bangs for 0.5 s, and
its link 1 alone (``simulate(model, link, drive)``: the single link's code path, which a
one-segment arm runs too) under the first, each model with the same modes / elements per link
(amm 4 modes, cms 4 modes on a 3.75 cm mesh, ancf 8 elements), warm (numba compiled, the CMS
bases cached). Printed per model: the arm's wall time over the link's, checked (the default
validity checks) and unchecked, the steps each took, and the load average.

Measured (2 cores; arm ÷ link, checked / unchecked):

- load 3.0–3.2 (before issue #24's cms work): ``ancf`` 1.29 / 1.91, ``cms`` 6.15 / 6.74,
  ``amm`` 81 / 28;
- load 6.6–7.1, after the cms arm's housings were clamped linearly (one
  ``CoordinateVectorConstraint`` on the face rotation, the pivot on the face's centre node):
  ``amm`` 47.2 / 12.6, ``cms`` 3.65 / 2.85, ``ancf`` 1.26 / 2.41 (this much load moves the
  ratios: the cms alone, the old code at load 6.3 in the same hour, 5.12 / 7.92, the new at
  6.4, 3.72 / 2.62). The cms arm's bound: Exudyn's solve 2.7× the link's (2.0× a Newton
  iteration: two reduced bodies; 1.33× the iterations: the first Jacobian goes stale as the
  chain turns), the checked run's ``amm`` stiffening pair and step companion besides
  (docs/design.md, "Arms");
- ``--models amm``, 15 rounds, load 4.8–5.1, with the amm arm's fast path
  (``amm/arm_fast.py``): ``amm`` 22.0 / 19.2, the general kernel in the same hour 62.8 / 42.6
  (at load 6, 26.9 / 21.5 against 75.4 / 45.6). What bounds it (``bench_arm_kernels.py``):
  the arm's RK4 kernel alone is 54× the single link's (32× a step: M(z) of 10 coordinates
  assembled and factored at every stage, against the link's constant M⁻¹; 2500 steps
  against 1500), and checked its 8-mode truncation companion (10000 steps, N = 18) is about
  2/3 of the run. Short runs are timed unfairly at a high load (a 1 ms call is rarely
  preempted): the unchecked ratio moves by ±40 % between rounds of the same code.

    python benchmarks/bench_arm.py [--repeats 5] [--models amm cms ancf]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

from _timing import median_walls_interleaved  # noqa: E402

from flm_exu import BangBang, LinkParams, simulate  # noqa: E402
from flm_exu.arm import ArmParams  # noqa: E402

SETTINGS = {"amm": {"n_modes": 4}, "cms": {"mesh_size": 0.0375, "n_modes": 4},
            "ancf": {"n_elements": 8}}
UNCHECKED = {"amm": {"max_stiffening_error": None, "max_truncation_error": None},
             "cms": {"max_stiffening_error": None, "max_step_error": None},
             "ancf": {"max_mesh_error": None, "max_step_error": None}}
T_END = 0.5


def cases():
    link = LinkParams.from_preset("paper_table1")
    s1 = link.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = link.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    arm = ArmParams(segments=(s1, s2), joint_angles=(0.3, -0.5))
    drives = (BangBang(0.03, 0.0, 0.15, 0.3), BangBang(-0.002, 0.05, 0.15, 0.25))
    return {"one link": (s1, drives[0]), "two-link arm": (arm, drives)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--models", nargs="+", default=["amm", "cms", "ancf"],
                        choices=["amm", "cms", "ancf"])
    args = parser.parse_args()
    runs, steps = {}, {}
    for model in args.models:
        for what, (params, drive) in cases().items():
            for checks in ("checked", "unchecked"):
                settings = dict(SETTINGS[model], **(UNCHECKED[model] if checks == "unchecked"
                                                    else {}))
                runs[(model, what, checks)] = (
                    lambda m=model, p=params, d=drive, s=settings: simulate(m, p, d, T_END, s))
    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLM_EXU_CACHE"] = cache
        for key, call in runs.items():                         # warm-up (and the bases)
            result = call()
            if not result.success:
                raise SystemExit(f"{key}: {result.message}")
            steps[key] = result.stats.get("steps")
        load_before = os.getloadavg()[0]
        median = median_walls_interleaved(runs, args.repeats)
        load_after = os.getloadavg()[0]
    print(f"two-link arm vs its link 1 alone, {T_END:g} s simulated; medians of "
          f"{args.repeats} interleaved rounds; load average {load_before:.1f} before, "
          f"{load_after:.1f} after; {os.cpu_count()} cores")
    print(f"{'model':6s} {'arm ÷ link checked':>19s} {'unchecked':>10s} "
          f"{'steps link / arm':>17s} {'link checked [ms]':>18s}")
    for model in args.models:
        ratio = {c: median[(model, "two-link arm", c)] / median[(model, "one link", c)]
                 for c in ("checked", "unchecked")}
        print(f"{model:6s} {ratio['checked']:19.3g} {ratio['unchecked']:10.3g} "
              f"{steps[(model, 'one link', 'checked')]!s:>8s} / "
              f"{steps[(model, 'two-link arm', 'checked')]!s:<7s} "
              f"{1e3 * median[(model, 'one link', 'checked')]:18.3g}")
    print("(the last column for scale only: this machine now)")


if __name__ == "__main__":
    main()
