"""Speed of the study runner on the paper study.

Prints the wall time of the whole paper study (cases + report) from empty caches, from an
empty result cache with --jobs 1 and --jobs 2 (and their ratio, the parallel speed-up), and
from a full cache (a re-run: nothing is simulated, unchanged figures are not redrawn).
Targets: under 2 minutes from empty on a 2-core machine, under 5 s from a full cache.

    python benchmarks/bench_study.py [--coarse]
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from flm_exu.study import ResultCache, load_study, run_cases  # noqa: E402


def timed_study(study, cache_dir: Path, out: Path, jobs: int, coarse: bool):
    start = time.perf_counter()
    run = run_cases(study.cases(coarse=coarse), jobs=jobs, cache=ResultCache(cache_dir),
                    progress=False)
    study.report(run, out, coarse=coarse)
    return time.perf_counter() - start, run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--coarse", action="store_true", help="the CI version of the study")
    args = parser.parse_args()
    study = load_study("paper")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # truly from nothing: empty result cache and empty CMS mode-basis cache
        os.environ["FLM_EXU_CACHE"] = str(tmp / "bases")
        wall, run = timed_study(study, tmp / "cold", tmp / "out_cold", 2, args.coarse)
        print(f"empty caches (results and CMS bases), --jobs 2: {wall:6.1f} s  ({run.summary()})")
        # then with the bases cached, so that --jobs 1 and 2 do the same work
        times = {}
        for jobs in (1, 2):
            wall, run = timed_study(study, tmp / f"empty{jobs}", tmp / f"out{jobs}", jobs,
                                    args.coarse)
            times[jobs] = wall
            print(f"empty result cache, --jobs {jobs}: {wall:6.1f} s  ({run.summary()})")
        wall, run = timed_study(study, tmp / "empty2", tmp / "out2", 2, args.coarse)
        print(f"full result cache,  --jobs 2: {wall:6.1f} s  ({run.summary()})")
        print(f"speed-up of --jobs 2 over --jobs 1: {times[1] / times[2]:.2f}x")


if __name__ == "__main__":
    main()
