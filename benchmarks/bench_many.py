"""A sweep in one call against one call per case: ``simulate_many`` ÷ N ``simulate``.

The sweep: the paper link (``paper_table1``), ``BangBang()``, 1 s, the default settings
(every check on), over the paper study's ranges: length 0.5 … 1.5 m × payload 0 … 0.2 kg
(N = 1000: 40 × 25; ``--quick``: 10 × 10). Both sides compute every case from nothing (the
mode-shape and system caches are emptied before each timed call, as for a sweep's new
parameters). Interleaved in one process: the sweep is cut into blocks, and for each block
``simulate_many(block)`` and the loop of ``simulate`` take turns (their order alternating),
so that both see the same load; the ratio is of the sums, of the wall time and of the
process's CPU time (on a shared machine the wall time follows the load; the CPU time much
less). The load average is printed.

Then what bounds the ratio: the sweep once more through ``simulate_many`` with wall-clock
timers around the compiled kernels (the batched call and the companions' own), the mode
solves (``beam_modes.solve_modes``: the frequency equation's roots, the FE cross-check's
eigenvalues, the grid scan and Brent's polish, the normalisation), the modal integrals, the
``ancf`` companions of the model-form check, and the rest (plans, result assembly, the
checks' bookkeeping).

    python benchmarks/bench_many.py [--quick]
"""

import os
import sys
import time
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from flm_exu import BangBang, LinkParams, ValidityWarning, simulate, simulate_many  # noqa: E402
from flm_exu.models.amm.system import build_system  # noqa: E402
from flm_exu.models.beam_modes import solve_modes  # noqa: E402

T_END = 1.0


def _fresh():
    build_system.cache_clear()
    solve_modes.cache_clear()


def sweep(n_length: int, n_payload: int) -> list:
    p = LinkParams.from_preset("paper_table1")
    return [p.replace(length=float(L), payload_mass=float(m))
            for L in np.linspace(0.5, 1.5, n_length) for m in np.linspace(0.0, 0.2, n_payload)]


def timed_many(block):
    _fresh()
    start, cpu = time.perf_counter(), time.process_time()
    results = simulate_many("amm", block, BangBang(), T_END)
    return (time.perf_counter() - start, time.process_time() - cpu), results


def timed_loop(block):
    _fresh()
    start, cpu = time.perf_counter(), time.process_time()
    results = [simulate("amm", q, BangBang(), T_END) for q in block]
    return (time.perf_counter() - start, time.process_time() - cpu), results


def shares(block) -> dict:
    """Where simulate_many spends its wall time on ``block``: wall-clock timers wrapped
    around the compiled kernels, the mode solves and the ``ancf`` companions (by name, in
    the modules that call them; cProfile's per-call cost would inflate the many small
    calls of the mode solve), as fractions of the call's wall time."""
    from flm_exu.models.amm import checks, integrators, many, system
    from flm_exu.models.ancf.model import ANCF

    spent = {"kernels": 0.0, "presolve": 0.0, "modes": 0.0, "integrals": 0.0, "ancf": 0.0}
    saved = []

    def timed(owner, name, key):
        original = getattr(owner, name)

        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - start
        saved.append((owner, name, original))
        setattr(owner, name, wrapper)

    timed(many, "_integrate_smooth_many", "kernels")
    timed(many, "presolve_roots", "presolve")
    for owner in (checks, integrators):
        timed(owner, "_integrate_smooth", "kernels")
    timed(integrators, "_integrate_friction", "kernels")
    timed(system, "solve_modes", "modes")
    timed(system, "modal_integrals", "integrals")
    timed(ANCF, "run", "ancf")
    _fresh()
    try:
        start = time.perf_counter()
        simulate_many("amm", block, BangBang(), T_END)
        total = time.perf_counter() - start
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)
    parts = {"compiled kernels (batched, companions')": spent["kernels"],
             "roots presolved together (presolve_roots)": spent["presolve"],
             "mode solves (beam_modes.solve_modes)": spent["modes"],
             "modal integrals (beam_modes.modal_integrals)": spent["integrals"],
             "ancf companions of the form check": spent["ancf"]}
    parts["the rest (build, assembly, checks' bookkeeping)"] = total - sum(parts.values())
    return {k: v / total for k, v in parts.items()} | {"total [s]": total}


def main(quick: bool) -> None:
    warnings.simplefilter("ignore", ValidityWarning)
    cases = sweep(10, 10) if quick else sweep(40, 25)
    blocks = [cases[i::10] for i in range(10)]        # each block spans the whole sweep
    # warm-up: imports, numba's kernels (compiled or loaded), the ancf's first run
    simulate_many("amm", blocks[0][:3], BangBang(), T_END)
    timed_loop(blocks[0][:3])
    load_before = os.getloadavg()
    many, loop = np.zeros(2), np.zeros(2)     # (wall, CPU) [s]
    agree = True
    for i, block in enumerate(blocks):
        order = (timed_many, timed_loop) if i % 2 == 0 else (timed_loop, timed_many)
        walls = {}
        for fn in order:
            times, results = fn(block)
            walls[fn.__name__] = np.array(times)
            if fn is timed_many:
                batch = results
            else:
                single = results
        many += walls["timed_many"]
        loop += walls["timed_loop"]
        agree &= all(np.array_equal(a.tip_deflection, b.tip_deflection)
                     and a.success == b.success and a.message == b.message
                     for a, b in zip(batch, single))
    load_after = os.getloadavg()
    failed = sum(not r.success for r in batch)
    print(f"N = {len(cases)} AMM cases (paper_table1, length 0.5-1.5 m x payload 0-0.2 kg, "
          f"BangBang, {T_END:g} s, default settings); {len(blocks)} interleaved blocks")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (2 cores)")
    for name, (wall, cpu) in (("simulate_many", many), ("N x simulate ", loop)):
        print(f"{name}: {wall:.2f} s wall, {cpu:.2f} s CPU ({1e3 * wall / len(cases):.1f} / "
              f"{1e3 * cpu / len(cases):.1f} ms a case)")
    print(f"ratio simulate_many / N x simulate: {many[0] / loop[0]:.3f} wall, "
          f"{many[1] / loop[1]:.3f} CPU (the process's, both threads of the batched kernel "
          f"counted; target <= 0.1); results bit for bit equal: {agree}; {failed} of the "
          f"last block's {len(batch)} failed their checks")
    print("\nwhere simulate_many's time goes (the whole sweep again, wall-clock timers):")
    for name, value in shares(cases).items():
        print(f"  {name:48s} {value:.3f}" if not name.startswith("total")
              else f"  {name:48s} {value:.2f}")


if __name__ == "__main__":
    main("--quick" in sys.argv)
