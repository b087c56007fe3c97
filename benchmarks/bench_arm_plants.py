"""An arm's linear plant under gravity against the same arm's horizontal plant, per model, as
ratios measured in one process.

Under gravity the ``ancf`` and ``cms`` plants first find the static equilibrium (Newton's
method on the chain's static residual, each iteration a central-difference sweep of the
constraint forces and loads over every coordinate) and then differentiate once more at it
(:mod:`flm_exu.models.exudyn_adapter.linear`); the ``cms`` plant also runs its stiffening
estimate (two 4-mode ``amm`` arm plants). Measured as ``bench_arm.py`` does (absolute times
do not hold on a shared machine; the ratio of two costs in the same process, interleaved,
under the same load does): tests/test_arm_plants_gravity.py's two-link arm at E × 10 (sags
0.7 % of link 1) at (−1.2, 0.5) rad, ``linearize(model, arm)`` with and without gravity,
warm (numba compiled, the CMS bases cached): amm 8 modes, cms 4 modes on a 3.75 cm mesh
(ν = 0), ancf 8 elements. Printed per model: the median wall times, their ratio, the load
average.

    python benchmarks/bench_arm_plants.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

from _timing import median_walls_interleaved  # noqa: E402

from flm_exu import LinkParams, linearize  # noqa: E402
from flm_exu.arm import ArmParams  # noqa: E402

SETTINGS = {"amm": {"n_modes": 8}, "cms": {"mesh_size": 0.0375, "n_modes": 4,
                                           "poisson_ratio": 0.0},
            "ancf": {"n_elements": 8}}


def arm(gravity):
    link = LinkParams.from_preset("paper_table1")
    s1 = link.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4, damping_ratio=0.0)
    s2 = link.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4, damping_ratio=0.0)
    s1, s2 = (s.replace(youngs_modulus=10 * s.youngs_modulus) for s in (s1, s2))
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=(-1.2, 0.5))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    calls = {}
    for model in ("amm", "cms", "ancf"):
        for what, g in (("horizontal", None), ("gravity", 9.81)):
            a = arm(g)
            calls[(model, what)] = (lambda m=model, a=a: linearize(m, a, settings=SETTINGS[m]))
    for call in calls.values():          # warm: numba's kernels, the CMS bases
        call()
    times = median_walls_interleaved(calls, args.repeats)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2 cores shared)")
    for model in ("amm", "cms", "ancf"):
        h, g = times[(model, "horizontal")], times[(model, "gravity")]
        print(f"{model:5s} horizontal {h:7.3f} s  gravity {g:7.3f} s  ratio {g / h:6.2f}")


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLM_EXU_CACHE"] = cache
        main()
