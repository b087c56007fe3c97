"""Timings of the CMS model: mesh + reduction (cold cache), load (warm), real-time factor, and
the paper study's bases built cold with and without the shared solid, on the brick
grid (the default) and on Netgen's tetrahedra.

Run ``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_cms.py [mesh_size ...]``; prints only
(``python benchmarks/bench_cms.py bases``: the study's bases alone; ``... linearize``: the
linear plant).

Measured 2026-12-15 (this shared 2-core machine):

- one recording path (C++ sensors every step, tip and energies in numpy afterwards), best of 7
  real-time factors before -> after: default (dt 5e-4) 22.9 -> 25.6, dt 1e-4 5.1 -> 5.4,
  dt 1e-3 40.9 -> 47.8, identical histories (1.4e-14); CPU time, friction 77.5 -> 58 ms,
  prescribed spin-up 112 -> 92 ms (their Python energy sensor is gone);
- the paper study's 12 bases cold: 37.2 s each meshing its own solid, 29.3 s with the 6 bases
  that differ only in n_modes or the payload sharing one mesh and FE import (the machine was
  loaded: a quieter one measured 12.2 -> 2.7 s for 7 such bases).

Measured 2026-12-20 (shared, load 2.8-5.3), the 12 bases cold in a fresh process, old
(448a27c) against new cms.py, 3 interleaved rounds: CPU 26.0-29.1 s -> 19.1-19.4 s; wall per
step in the least loaded round: mesh 10.5 -> 10.3 s (Netgen, unchanged), FE import 7.4 -> 3.4 s
(one NGsolve thread, no boundary node sets), reduction 9.2 -> 5.1 s (one factorisation in
SuperLU's symmetric mode, 9 eigensolves instead of 12), reduced body 1.9 -> 0.5 s (vectorised
skew matrices). Frequencies within 1.3e-6 of the old code's (its own spread between two
builds: 1.4e-6 in the Rayleigh quotient of mode 1); the CMS cases' histories within 3.4e-5 of
their peaks (the 1.5 m link, Newton tolerance), 8e-6 or less for the others.
Uses a temporary cache folder, so the cold numbers are really cold. The real-time factors are
the best of 7 runs, interleaved (the machine's load makes single runs vary by ±30 %), with the
ratio to the default run; ``tip err`` is the tip-deflection error against dt = 2.5e-5 s and
12 modes in % of its peak (paper case, ζ₁ = 0.01).
"""

from __future__ import annotations

import sys
import tempfile
import time

import numpy as np

from flm_exu import BangBang, LinkParams, simulate
from flm_exu.models import cms
from flm_exu.models.cms import CMSSettings
from flm_exu.models.cms import (basis as cms_basis, run as cms_run, shapes as cms_shapes,
                                solid as cms_solid)

from _timing import best_interleaved  # benchmarks/, the script's folder


def main(mesh_sizes=(0.01, 0.005), repeats=7) -> None:
    p = LinkParams.from_preset("paper_table1")
    with tempfile.TemporaryDirectory() as folder:
        print(f"mode basis (paper_table1, {CMSSettings().n_modes} modes, nu = 0.33)")
        print(f"{'mesh':>5} {'h [m]':>7} {'nodes':>7} {'cold [s]':>9} {'mesh':>6} {'import':>7} "
              f"{'HCB':>6} {'body':>6} {'warm [s]':>9} {'file [MB]':>10}")
        for kind, h in [(kind, h) for kind in ("hex", "tet") for h in mesh_sizes]:
            s = CMSSettings(mesh=kind, mesh_size=h, cache_dir=folder)
            start = time.perf_counter()
            cold = cms.mode_basis(p, s)
            t_cold = time.perf_counter() - start
            assert cold.source == "built"
            cms_basis._LOADED.clear()                 # the file, not the in-process copy
            start = time.perf_counter()
            warm = cms.mode_basis(p, s)
            t_warm = time.perf_counter() - start
            assert warm.source == "cache"
            tm = cold.timings
            print(f"{kind:>5} {h:7.4g} {cold.n_nodes:7d} {t_cold:9.2f} {tm['mesh']:6.2f} "
                  f"{tm['import']:7.2f} {tm['reduction']:6.2f} {tm['reduced_body']:6.2f} "
                  f"{t_warm:9.3f} {cold.path.stat().st_size / 1e6:10.2f}")

        print(f"\npaper case, BangBang, t_end = 1 s, basis cached (maxh 0.01, "
              f"{CMSSettings().n_modes} modes unless said), best of {repeats}, all settings "
              f"interleaved so that they see the same load")
        ref = simulate("cms", p, BangBang(), 1.0,
                       CMSSettings(dt=2.5e-5, n_modes=12, cache_dir=folder)).check()
        peak = np.max(np.abs(ref.tip_deflection))
        variants = {"dt 1e-4": dict(dt=1e-4), "dt 2.5e-4": dict(dt=2.5e-4),
                    "default (dt 5e-4)": {}, "dt 1e-3": dict(dt=1e-3),
                    "default, atol 1e-6": dict(absolute_tolerance=1e-6),
                    "8 modes, atol 1e-6 (earlier default)": dict(n_modes=8,
                                                                 absolute_tolerance=1e-6)}
        settings = {k: CMSSettings(cache_dir=folder, **v) for k, v in variants.items()}
        for s in settings.values():
            simulate("cms", p, BangBang(), 1.0, s)          # warm-up (imports, bases)
        best = best_interleaved(
            {k: (lambda s=s: simulate("cms", p, BangBang(), 1.0, s).check())
             for k, s in settings.items()}, repeats)
        base = best["default (dt 5e-4)"]
        print(f"{'settings':>38} {'wall [s]':>9} {'solve [s]':>10} {'RTF':>6} {'x default':>10} "
              f"{'Newton/step':>12} {'|residual|/W':>13} {'tip err %':>10}")
        for k, r in best.items():
            err = 100 * np.max(np.abs(r.tip_deflection - ref.tip_deflection)) / peak
            print(f"{k:>38} {r.wall_time:9.3f} {r.stats['solve_time']:10.3f} "
                  f"{r.real_time_factor:6.1f} {r.real_time_factor / base.real_time_factor:10.2f} "
                  f"{r.stats['newton_iterations'] / r.stats['steps']:12.2f} "
                  f"{r.relative_energy_residual:13.2e} {err:10.3f}")


def study_bases(mesh: str = "hex") -> None:
    """The paper study's distinct CMS bases, each built from an empty cache, in the study's
    order, on the mesh kind ``mesh``: every basis meshed and imported on its own (the solid
    store off), then with the bases that differ only in n_modes or the payload sharing one
    mesh and FE import."""
    import dataclasses
    from flm_exu.study import load_study

    cases = [c for c in load_study("paper").cases() if c.model == "cms"]
    for label, keep in (("each basis meshes its own solid", 0),
                        ("one solid per geometry and mesh", cms_solid._SOLIDS_MAX)):
        saved, cms_solid._SOLIDS_MAX = cms_solid._SOLIDS_MAX, keep
        cms_solid._SOLIDS.clear()
        cms_basis._LOADED.clear()
        try:
            with tempfile.TemporaryDirectory() as folder:
                seen, reused, start = set(), 0, time.perf_counter()
                cpu_start, steps = time.process_time(), {}
                for c in cases:
                    s = c.settings if isinstance(c.settings, CMSSettings) else \
                        CMSSettings(**dict(c.settings or ()))
                    s = dataclasses.replace(s, cache_dir=folder, mesh=mesh)
                    path = cms.cache_path(c.params, s)
                    if path in seen:
                        continue
                    seen.add(path)
                    timings = cms.mode_basis(c.params, s).timings
                    reused += timings.get("solid") == "reused"
                    for step in ("mesh", "import", "reduction", "reduced_body"):
                        steps[step] = steps.get(step, 0.0) + timings.get(step, 0.0)
                total = time.perf_counter() - start
                cpu = time.process_time() - cpu_start
        finally:
            cms_solid._SOLIDS_MAX = saved
        print(f"paper study, {len(seen)} bases cold on mesh={mesh!r}, {label}: {total:.1f} s wall, "
              f"{cpu:.1f} s CPU ({reused} from a shared solid); wall per step: "
              + ", ".join(f"{k} {v:.2f} s" for k, v in steps.items()))


def linearize_timing(repeats: int = 7) -> None:
    """``linearize("cms", ...)`` with a cached basis (target: under 1 s): the first call of
    the process (the basis from the cache file, the python-control import) and the median of
    later calls (the basis from memory, the station operator remembered), paper case and
    paper_table1_full, 6 and 8 modes. Also the cost of the shape and sensors in a run.

    Measured 2026-12-15 (2-core shared machine, OPENBLAS_NUM_THREADS=1): first call 12-26 ms
    with the basis read from its file (79 ms in a fresh process, where Exudyn's first system is
    made), later calls 1.8-6 ms (6 or 8 modes, with or without the joint spring);
    python-control's own import 1.3-1.8 s cold, once per process. Shape and sensors of a 1 s run:
    0.1 ms of 60-86 ms, the station operator 2 ms once per basis.
    """
    import statistics

    from flm_exu import linearize
    from _timing import median_wall

    outputs = ("hub_angle", "endpoint", "tip_acceleration", "root_strain")
    start = time.perf_counter()
    import control  # noqa: F401 - python-control's import is linearize's, not the model's
    print(f"\nimport control (once per process; 0 if already imported): "
          f"{time.perf_counter() - start:.2f} s")
    print(f"linearize('cms', ..., outputs={outputs}), basis cached")
    print(f"{'case':>28} {'first [s]':>10} {'median [ms]':>12}")
    with tempfile.TemporaryDirectory() as folder:
        for preset, n in (("paper_table1", 6), ("paper_table1", 8), ("paper_table1_full", 6)):
            p = LinkParams.from_preset(preset)
            s = CMSSettings(n_modes=n, cache_dir=folder)
            cms.mode_basis(p, s)                     # build and write the file
            cms_basis._LOADED.clear()                      # the first call reads the file
            cms_shapes._OPERATORS.clear()
            start = time.perf_counter()
            linearize("cms", p, outputs, s)
            first = time.perf_counter() - start
            wall, _ = median_wall(lambda: linearize("cms", p, outputs, s), repeats)
            print(f"{preset + f', {n} modes':>28} {first:10.3f} {1e3 * wall:12.2f}")
        # the shape and sensors' share of a run: station operator + products + differences
        p = LinkParams.from_preset("paper_table1")
        s = CMSSettings(cache_dir=folder)
        r = simulate("cms", p, BangBang(), 1.0, s).check()
        basis = cms.mode_basis(p, s)
        op = cms.station_operator(basis, p, s)
        q = r.extra["modal_coordinates"]
        n_steps = int(round(1.0 / s.dt)) + 1
        qt_all = np.zeros((n_steps, s.n_modes))
        rate_all = np.zeros(n_steps)

        def post():
            qtt = cms_run._time_derivative(qt_all, s.dt)[::2]
            acc = cms_run._time_derivative(rate_all, s.dt)[::2]
            cms_shapes._sensors(op, p, q, q, qtt, r.hub_rate, acc)
            return q @ op.deflection.T + op.offset

        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            post()
            times.append(time.perf_counter() - start)
        print(f"shape and sensors of a 1 s paper-case run: {1e3 * statistics.median(times):.2f} "
              f"ms (median of {repeats}; run wall {r.wall_time:.3f} s)")


if __name__ == "__main__":
    if sys.argv[1:] == ["bases"]:
        study_bases("hex")
        study_bases("tet")
    elif sys.argv[1:] == ["linearize"]:
        linearize_timing()
    else:
        sizes = tuple(float(a) for a in sys.argv[1:]) or (0.01, 0.005)
        main(sizes)
        study_bases("hex")
        study_bases("tet")
        linearize_timing()
