"""Timings of the CMS model: mesh + reduction (cold cache), load (warm), real-time factor.

Run ``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_cms.py [mesh_size ...]``; prints only.
Uses a temporary cache folder, so the cold numbers are really cold.
"""

from __future__ import annotations

import sys
import tempfile
import time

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
            start = time.perf_counter()
            warm = cms.mode_basis(p, s)
            t_warm = time.perf_counter() - start
            assert warm.source == "cache"
            tm = cold.timings
            print(f"{h:9.4g} {cold.n_nodes:7d} {t_cold:9.2f} {tm['mesh']:6.2f} "
                  f"{tm['import']:7.2f} {tm['reduction']:6.2f} {tm['reduced_body']:6.2f} "
                  f"{t_warm:9.3f} {cold.path.stat().st_size / 1e6:10.2f}")

        print("\npaper case, BangBang, t_end = 1 s, basis cached (maxh 0.01, 8 modes)")
        print(f"{'dt [s]':>9} {'wall [s]':>9} {'solve [s]':>10} {'RTF':>6} {'Newton/step':>12} "
              f"{'|residual|/W':>13}")
        for dt in (1e-4, 2.5e-4, 1e-3):
            s = CMSSettings(dt=dt, cache_dir=folder)
            simulate("cms", p, BangBang(), 1.0, s)          # warm-up (imports, JIT of numpy)
            r = simulate("cms", p, BangBang(), 1.0, s).check()
            print(f"{dt:9.2g} {r.wall_time:9.3f} {r.stats['solve_time']:10.3f} "
                  f"{r.real_time_factor:6.2f} "
                  f"{r.stats['newton_iterations'] / r.stats['steps']:12.2f} "
                  f"{r.relative_energy_residual:13.2e}")


if __name__ == "__main__":
    sizes = tuple(float(a) for a in sys.argv[1:]) or (0.01, 0.005)
    main(sizes)
