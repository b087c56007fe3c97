"""Speed of the assumed-modes model: real-time factors on the paper case.

Real-time factor = simulated seconds per wall-clock second, best of several repeats after a
warm-up run (which compiles the numba kernels). The baseline is scipy's adaptive integrator on
the same model in the same process, so the ratio does not depend on the machine.

    python benchmarks/bench_amm.py
"""

import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from flm_exu import BangBang, LinkParams, simulate  # noqa: E402


def best_wall_time(params, settings, t_end=1.0, repeats=7):
    simulate("amm", params, BangBang(), t_end, settings).check()   # warm-up / compile
    walls = []
    for _ in range(repeats):
        result = simulate("amm", params, BangBang(), t_end, settings).check()
        walls.append(result.wall_time)
    return min(walls), result


def main():
    start = time.perf_counter()
    simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 0.01)
    print(f"first call incl. numba compile/cache load: {time.perf_counter() - start:.2f} s\n")
    print(f"{'preset':<18} {'modes':>5} {'integrator':>10} {'wall [ms]':>10} {'RTF':>8} "
          f"{'vs adaptive':>11} {'energy res.':>11}  stats")
    for preset in ("paper_table1", "paper_table1_full"):
        params = LinkParams.from_preset(preset)
        for n_modes in (2, 8):
            base, _ = best_wall_time(params, {"n_modes": n_modes, "integrator": "adaptive"},
                                     repeats=3)
            for integrator in ("rk4", "adaptive"):
                wall, r = best_wall_time(params, {"n_modes": n_modes, "integrator": integrator},
                                         repeats=7 if integrator == "rk4" else 3)
                print(f"{preset:<18} {n_modes:>5} {integrator:>10} {1e3 * wall:>10.2f} "
                      f"{1.0 / wall:>8.0f} {base / wall:>10.1f}x {r.relative_energy_residual:>11.1e}"
                      f"  {r.stats}")


if __name__ == "__main__":
    main()
