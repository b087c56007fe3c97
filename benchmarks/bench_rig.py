"""The rig's costs, as ratios measured in one process, interleaved (see bench_models.py for why
ratios): one measured 4 s LQG run (lqg_step_10deg_run01) simulated by each model as the rig ran
it (flm_exu.rig.simulate_runs: the sensor chain called at every 2 ms logged sample), over the
AMM's run without its companion checks (the identification's inner evaluation); the AMM's
checked run over its unchecked one; and the same AMM plant under a plain compiled PD on the
hub angle at the same 2 ms (the floor the rig's Python sensor chain is measured against).
Prints the load average it was measured at.

    python benchmarks/bench_rig.py [--repeats 5] [--models amm,ancf,cms]
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

from _timing import median_walls_interleaved  # noqa: E402

from flm_exu import LinkParams, rig, simulate  # noqa: E402
from flm_exu.rig import RigSetup  # noqa: E402

UNCHECKED = {"amm": {"max_stiffening_error": None, "max_truncation_error": None},
             "cms": {"max_stiffening_error": None}, "ancf": {"max_mesh_error": None}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--models", default="amm,ancf")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    runs = rig.load_runs(rig.QUANSER_2DSFL / "stage1_lqg_steps")
    ctrl = rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat", "lqg_ss")
    one = [r for r in runs if r.name == "lqg_step_10deg_run01"]
    p = LinkParams.from_preset("quanser_2dsfl_stage1_identified")
    setup = RigSetup.from_preset("quanser_2dsfl_stage1_identified")

    import control as ct

    from flm_exu.controllers import LinearController

    pd_law = LinearController(ct.ss([], [], [], [[-2.0, -0.2]], inputs=["hub_angle", "hub_rate"]),
                              0.002)
    calls = {"amm unchecked (the fit's evaluation)": lambda: rig.simulate_runs(
                 "amm", one, ctrl, p, UNCHECKED["amm"], setup, recording=runs),
             "amm checked": lambda: rig.simulate_runs("amm", one, ctrl, p, None, setup,
                                                      recording=runs),
             "amm, compiled PD at 2 ms (floor)": lambda: simulate(
                 "amm", p, pd_law.feedback(), 4.0, {**UNCHECKED["amm"], "output_step": 0.002})}
    for model in args.models.split(","):
        if model != "amm":
            calls[f"{model} unchecked"] = (lambda m=model: rig.simulate_runs(
                m, one, ctrl, p, UNCHECKED[m], setup, recording=runs))
    for call in calls.values():          # warm: kernels compiled, bases built
        call()
    median = median_walls_interleaved(calls, args.repeats)
    base = median["amm unchecked (the fit's evaluation)"]
    print(f"load average {os.getloadavg()[0]:.2f}; median of {args.repeats}, over the AMM's "
          f"unchecked rig run")
    for name, value in median.items():
        print(f"  {name:42s} {value / base:8.2f}")


if __name__ == "__main__":
    main()
