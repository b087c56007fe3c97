"""The three models' costs on the paper case, as ratios measured in one process.

Absolute times do not hold on a shared machine whose CPU changes (the same AMM kernel took
0.09 ms on one of this project's machines and 0.29 ms on the next): what holds is the ratio of
two costs measured in the same process, interleaved, under the same load. This script prints,
for the paper case (Table I, ±0.3 N m bang-bang, 1 s, each model at its defaults, warm: numba
compiled and the CMS basis cached), each model's wall time over the AMM's, each model's cost
with its validity checks over the same run without them, and the one-off costs (the AMM's
compilation in a fresh interpreter, the CMS basis build) over the AMM's checked run; the
AMM's checked run with its truncation companion always run (``truncation_bound=False``) over
its unchecked run; and the ANCF's checked cost with its mesh check decided by the run's own
indicator (``ANCFSettings.mesh_indicator``), and with its step check's too
(``step_indicator``), together with the load average it was measured at.

    python benchmarks/bench_models.py [--repeats 5]

Measured (2026-12-24, this 2-core machine shared, load average 4.0-4.4, 7 rounds, four
runs): ANCF checked ÷ unchecked 2.28-2.48 with the default companions, 1.66-1.87 with
``mesh_indicator=True`` (the step companion is what is left), 1.02-1.09 with both
indicators (the paper case then runs no companion).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

from _timing import cold_start_seconds, median_walls_interleaved, wall  # noqa: E402

from flm_exu import BangBang, LinkParams, simulate  # noqa: E402

UNCHECKED = {"amm": {"max_stiffening_error": None, "max_truncation_error": None},
             "cms": {"max_stiffening_error": None, "max_step_error": None},
             "ancf": {"max_mesh_error": None, "max_step_error": None}}
#: the ANCF checked with the mesh indicator deciding its mesh check where it can (the
#: paper case: no mesh companion; the step companion still runs)
INDICATOR = {"mesh_indicator": True}

COLD_AMM = """
import json, time
start = time.perf_counter()
from flm_exu import BangBang, LinkParams, simulate
simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 1.0)
print(json.dumps({"first call": time.perf_counter() - start}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    p = LinkParams.from_preset("paper_table1")
    runs = {}
    for model in ("amm", "cms", "ancf"):
        runs[f"{model} checked"] = (model, None)
        runs[f"{model} unchecked"] = (model, UNCHECKED[model])
    runs["ancf indicator"] = ("ancf", INDICATOR)
    runs["ancf indicators"] = ("ancf", dict(INDICATOR, step_indicator=True))
    # the AMM's checks with the truncation companion always run (before its a-posteriori
    # bound decided the paper case)
    runs["amm companion"] = ("amm", {"truncation_bound": False})
    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLM_EXU_CACHE"] = cache
        basis = wall(lambda: simulate("cms", p, BangBang(), 1.0))     # builds and caches
        for model, settings in runs.values():                          # warm-up
            simulate(model, p, BangBang(), 1.0, settings)
        load_before = os.getloadavg()[0]
        median = median_walls_interleaved(
            {name: (lambda m=model, s=settings: simulate(m, p, BangBang(), 1.0, s))
             for name, (model, settings) in runs.items()}, args.repeats)
        load_after = os.getloadavg()[0]
    cold = cold_start_seconds(COLD_AMM)["first call"]
    base = median["amm checked"]
    print(f"paper case, 1 s simulated; medians of {args.repeats} interleaved rounds; "
          f"load average {load_before:.1f} before, {load_after:.1f} after; "
          f"{os.cpu_count()} cores")
    print(f"{'run':26s} {'÷ amm checked':>14s} {'checked ÷ unchecked':>20s}")
    for model in ("amm", "cms", "ancf"):
        checked, unchecked = median[f"{model} checked"], median[f"{model} unchecked"]
        print(f"{model:26s} {checked / base:14.3g} {checked / unchecked:20.3g}")
    print(f"{'ancf, mesh_indicator=True':26s} {median['ancf indicator'] / base:14.3g} "
          f"{median['ancf indicator'] / median['ancf unchecked']:20.3g}")
    print(f"{'ancf, both indicators':26s} {median['ancf indicators'] / base:14.3g} "
          f"{median['ancf indicators'] / median['ancf unchecked']:20.3g}")
    print(f"amm checked with the truncation companion (truncation_bound=False) ÷ unchecked: "
          f"{median['amm companion'] / median['amm unchecked']:.3g}")
    print(f"one-off costs ÷ amm checked run: AMM compilation (first call in a fresh "
          f"interpreter) {cold / base:.3g}, CMS basis build {basis / base:.3g}")
    print(f"(for scale only, this machine now: amm checked {1e3 * base:.3g} ms)")


if __name__ == "__main__":
    main()
