"""Timings of the CMS model: mesh + reduction (cold cache), load (warm), real-time factor.

Run ``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_cms.py [mesh_size ...]``; prints only.
Uses a temporary cache folder, so the cold numbers are really cold. The real-time factors are
the best of 3 runs (the machine's load makes single runs vary by ±30 %); ``tip err`` is the
tip-deflection error against dt = 2.5e-5 s in % of its peak (paper case, ζ₁ = 0.01).
"""

from __future__ import annotations

import sys
import tempfile
import time

import numpy as np

from flm_exu import BangBang, LinkParams, simulate
from flm_exu import cms
from flm_exu.cms import CMSSettings


def main(mesh_sizes=(0.01, 0.005)) -> None:
    p = LinkParams.from_preset("paper_table1")
    with tempfile.TemporaryDirectory() as folder:
        print("mode basis (paper_table1, 8 modes, nu = 0.33)")
        print(f"{'maxh [m]':>9} {'nodes':>7} {'cold [s]':>9} {'mesh':>6} {'import':>7} "
              f"{'HCB':>6} {'body':>6} {'warm [s]':>9} {'file [MB]':>10}")
        for h in mesh_sizes:
            s = CMSSettings(mesh_size=h, cache_dir=folder)
            start = time.perf_counter()
            cold = cms.mode_basis(p, s)
            t_cold = time.perf_counter() - start
            assert cold.source == "built"
            cms._LOADED.clear()                 # the file, not the in-process copy
            start = time.perf_counter()
            warm = cms.mode_basis(p, s)
            t_warm = time.perf_counter() - start
            assert warm.source == "cache"
            tm = cold.timings
            print(f"{h:9.4g} {cold.n_nodes:7d} {t_cold:9.2f} {tm['mesh']:6.2f} "
                  f"{tm['import']:7.2f} {tm['reduction']:6.2f} {tm['reduced_body']:6.2f} "
                  f"{t_warm:9.3f} {cold.path.stat().st_size / 1e6:10.2f}")

        print("\npaper case, BangBang, t_end = 1 s, basis cached (maxh 0.01, 8 modes), "
              "best of 3")
        ref = simulate("cms", p, BangBang(), 1.0,
                       CMSSettings(dt=2.5e-5, cache_dir=folder)).check()
        peak = np.max(np.abs(ref.tip_deflection))
        print(f"{'dt [s]':>9} {'rtol':>7} {'wall [s]':>9} {'solve [s]':>10} {'RTF':>6} "
              f"{'Newton/step':>12} {'|residual|/W':>13} {'tip err %':>10}")
        for dt, rtol in ((1e-4, 1e-8), (1e-4, None), (2.5e-4, None), (5e-4, None),
                         (1e-3, None)):
            s = CMSSettings(dt=dt, relative_tolerance=rtol, cache_dir=folder)
            simulate("cms", p, BangBang(), 1.0, s)          # warm-up (imports, caches)
            runs = [simulate("cms", p, BangBang(), 1.0, s).check() for _ in range(3)]
            r = min(runs, key=lambda x: x.wall_time)
            err = 100 * np.max(np.abs(r.tip_deflection - ref.tip_deflection)) / peak
            print(f"{dt:9.2g} {s.newton_relative_tolerance(p):7.0e} {r.wall_time:9.3f} "
                  f"{r.stats['solve_time']:10.3f} {r.real_time_factor:6.1f} "
                  f"{r.stats['newton_iterations'] / r.stats['steps']:12.2f} "
                  f"{r.relative_energy_residual:13.2e} {err:10.3f}")


if __name__ == "__main__":
    sizes = tuple(float(a) for a in sys.argv[1:]) or (0.01, 0.005)
    main(sizes)
