"""Where the time of the paper study goes, from empty caches, and what --jobs buys.

Two parts, each in fresh processes with empty result, CMS-basis and numba caches
(``$FLM_EXU_CACHE`` and ``$NUMBA_CACHE_DIR`` point into a temporary folder, so the package's
own numba cache in ``flm_exu/__pycache__`` is neither used nor touched):

``split``
    One process, ``--jobs 1``, instrumented: numba compile (numba's own ``numba:compile``
    events, outermost only), CMS basis builds (time inside ``cms.mode_basis`` that did not come
    from a cache), simulations per model (case time minus the compile and basis time inside
    it), and the report drawn in this process (``FLM_EXU_REPORT_FORK=0``): layout, PNG, PDF,
    per figure, natural frequencies, the rest; then the report again as a run draws it.
``wall``
    ``flm-study run paper`` as a user runs it, from empty caches with ``--jobs 1``,
    ``--jobs 2`` and the default, then the same with a warm numba cache (results and bases
    empty); prints each wall time and the ratio jobs 1 / jobs 2.
``cold``
    The headline: ``flm-study run paper`` (default ``--jobs``) from empty result,
    basis and numba caches, ``--repeats`` times; wall time, CPU time of the run and its
    workers, and the 1-minute load average before each run (the default starts its basis
    worker only with an idle core, load < 0.5 on 2 cores; a wall time is a claim only at
    load < 1: ``uptime``). The CMS basis builds' share of the work is ``split``'s.

``cores``
    What two processes at once get from this machine's two cores: the same work (a pure
    Python loop, and three CMS basis builds) in one process alone and in two started
    together; the throughput of two against one. The runner's second process (``--jobs``
    default) can save at most what this allows.

    python benchmarks/bench_study.py [--part split|wall|cold|cores|all] [--coarse] [--repeats N]

The machine is shared: compare numbers of the same round only; ``wall`` interleaves the
variants (round-robin) and prints the best of ``--repeats``.

Measured 2026-12-20 (the CMS bases cheaper and prepared in a worker), ``cold``-style
CLI runs from empty caches interleaved with the tree at 448a27c, load average 1.6-1.9 (one
other engineer's process): default 20.0 / 17.9 s wall against 28.3 / 25.3 s before. ``split``
(load 2.9): the 12 basis builds 17.0 s of CPU (mesh 7.6, import 3.9, reduction 6.0, reduced
body 0.6 s wall), against 25.2 s (7.2, 6.8, 9.1, 1.9) before, 47 % of the one-process wall
time. The 10 s target needs a quiet machine to be checked (``--part cold --repeats 3`` at
load < 0.5).

Measured 2026-12-20, session 5 (the brick grid, its banded eigensolve, the console script's
exit without module teardown, PNG level 1), same machine: interleaved with 448a27c from
empty caches, 3 rounds, 29.7 / 30.4 / 38.0 s against 12.5 / 13.2 / 15.7 s (2.3-2.4x).
``split`` (load 0.3): basis builds 6.1 s of CPU (import 1.4, reduction 3.7, reduced body
0.7; was 13.5), numba 2.6 s, simulations 4.2 s, the report 5.0 s in one process and 3.0 s as
run; ``cold`` 14.0-16.5 s wall at load 1.0-1.3, 21-23 s of CPU over both cores, 20 % of the
two cores idle (/proc/stat: the start before the worker, the report's serial part); the best
single run 9.6 s (``wall``, a quiet moment). Default against ``--jobs 1``: 9.6 / 15.0 against
14.0 / 19.0 s from empty caches, 9.7 / 11.9 against 12.1 / 17.5 s with a warm numba cache.

Measured 2026-12-20, session 6 (0.2.0: the ANCF mesh check, the AMM truncation check, the
CMS eigenpairs from the element-strain operator): ``cold`` 14.8 / 14.8 / 15.5 s at load
0.9 (16.0-16.7 s of CPU; 14.0-19.3 s before the session's changes, same machine, earlier in
the day); the README's main command from a clean clone in a new venv, empty caches: 46 s
with the install, the 48 cases 12.8 s. ``cores``: a pure Python loop 1.82-2.08x the
throughput of one process; three CMS basis builds 1.86x with one BLAS thread each, but
0.67-0.79x with OpenBLAS's default threads (two per process on two cores: the BLAS
threads of the two processes wait on each other).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _cold_env(tmp: Path, numba_dir: Path | None = None) -> dict:
    env = dict(os.environ)
    env["FLM_EXU_CACHE"] = str(tmp / "cache")
    env["NUMBA_CACHE_DIR"] = str(numba_dir or tmp / "numba")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


# --------------------------------------------------------------------------------- split
def _split_child(out: Path, coarse: bool) -> dict:
    """Runs inside the measuring process (environment already cold)."""
    t_start = time.perf_counter()
    times: dict = defaultdict(float)
    cpu: dict = defaultdict(float)      # process CPU time (all threads) of the same parts
    counts: dict = defaultdict(int)
    stack: list = []        # what is running now: case / basis, to attribute nested time

    from numba.core import event as nb_event

    class CompileTimer(nb_event.Listener):
        depth = 0
        t0 = 0.0

        def on_start(self, event):
            if self.depth == 0:
                self.t0, self.c0 = time.perf_counter(), time.process_time()
            self.depth += 1

        def on_end(self, event):
            self.depth -= 1
            if self.depth == 0:
                dt = time.perf_counter() - self.t0
                dc = time.process_time() - self.c0
                times["numba compile"] += dt
                cpu["numba compile"] += dc
                counts["numba compile"] += 1
                for frame in stack:
                    frame["inner"] += dt
                    frame["inner_cpu"] += dc

    nb_event.register("numba:compile", CompileTimer())

    import matplotlib.figure as mfig

    from flm_exu.models import cms

    from flm_exu import study as study_mod
    import flm_exu

    t_imports = time.perf_counter() - t_start

    real_mode_basis = cms.mode_basis

    def mode_basis(params, settings):
        frame = {"inner": 0.0, "inner_cpu": 0.0}
        stack.append(frame)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            basis = real_mode_basis(params, settings)
        finally:
            stack.pop()
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        built = getattr(basis, "source", "built") == "built"
        name = "CMS basis builds" if built else "CMS basis from cache"
        times[name] += dt - frame["inner"]
        cpu[name] += dc - frame["inner_cpu"]
        counts[name] += 1
        for step, value in (getattr(basis, "timings", None) or {}).items():
            if (name == "CMS basis builds" and isinstance(value, float)
                    and "computed" not in step):
                times[f"CMS basis step {step}"] += value
        for f in stack:
            f["inner"] += dt - frame["inner"]
            f["inner_cpu"] += dc - frame["inner_cpu"]
        return basis

    cms.mode_basis = mode_basis

    from flm_exu.study import runner as study_runner

    real_run_one = study_runner._run_one     # the runner's own loop calls it (jobs=1)

    def run_one(case):
        frame = {"inner": 0.0, "inner_cpu": 0.0}
        stack.append(frame)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return real_run_one(case)
        finally:
            stack.pop()
            times[f"simulate {case.model}"] += time.perf_counter() - t0 - frame["inner"]
            cpu[f"simulate {case.model}"] += time.process_time() - c0 - frame["inner_cpu"]
            counts[f"simulate {case.model}"] += 1

    study_runner._run_one = run_one

    # report: layout, each format, per figure, natural frequencies
    per_figure: dict = defaultdict(float)
    mark = [0.0]
    real_savefig, real_tight = mfig.Figure.savefig, mfig.Figure.tight_layout

    def savefig(self, fname, *a, **k):
        t0 = time.perf_counter()
        try:
            return real_savefig(self, fname, *a, **k)
        finally:
            dt = time.perf_counter() - t0
            fmt = Path(str(fname)).suffix.lstrip(".") or "png"
            times[f"report: savefig {fmt}"] += dt
            counts[f"report: savefig {fmt}"] += 1
            if fmt == "pdf":       # a figure's last file: its time since the previous one's
                now = time.perf_counter()
                per_figure[Path(str(fname)).stem] += now - mark[0]
                mark[0] = now

    def tight_layout(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return real_tight(self, *a, **k)
        finally:
            times["report: tight_layout"] += time.perf_counter() - t0
            counts["report: tight_layout"] += 1

    mfig.Figure.savefig, mfig.Figure.tight_layout = savefig, tight_layout

    real_nf = flm_exu.natural_frequencies

    def natural_frequencies(model, *a, **k):
        t0 = time.perf_counter()
        try:
            return real_nf(model, *a, **k)
        finally:
            dt = time.perf_counter() - t0
            times[f"report: natural_frequencies {model}"] += dt
            mark[0] += dt          # not a figure's time

    flm_exu.natural_frequencies = natural_frequencies

    study = study_mod.load_study("paper")
    cache = study_mod.ResultCache(Path(os.environ["FLM_EXU_CACHE"]) / "results")
    t0 = time.perf_counter()
    run = study_mod.run_cases(study.cases(coarse=coarse), jobs=1, cache=cache, progress=False)
    t_cases = time.perf_counter() - t0
    os.environ["FLM_EXU_REPORT_FORK"] = "0"        # all figures here, to time each one
    t0 = mark[0] = time.perf_counter()
    study.report(run, out, coarse=coarse)
    t_report = time.perf_counter() - t0
    os.environ["FLM_EXU_REPORT_FORK"] = "1"        # as a user's run draws them
    frozen = (dict(times), dict(cpu), dict(counts), dict(per_figure))
    t0 = time.perf_counter()
    study.report(run, out.with_name(out.name + "_forked"), coarse=coarse)
    t_report_forked = time.perf_counter() - t0
    times, cpu, counts, per_figure = frozen        # the parts of the first report only
    return {"times": dict(times), "cpu": dict(cpu), "counts": dict(counts), "per_figure": dict(per_figure),
            "imports": t_imports, "cases": t_cases, "report": t_report,
            "report_forked": t_report_forked, "load": os.getloadavg()[0],
            "total": time.perf_counter() - t_start, "summary": run.summary()}


def split(coarse: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, __file__, "--child-split", str(tmp / "out")]
            + (["--coarse"] if coarse else []),
            env=_cold_env(tmp), capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise SystemExit(proc.stderr)
        data = json.loads(proc.stdout.strip().splitlines()[-1])
    t, c = data["times"], data["cpu"]
    print(f"from empty caches, --jobs 1, one process: {wall:.2f} s wall (process start to end)")
    print(f"  {data['summary'].splitlines()[0]}")
    print(f"  imports (numpy, numba, exudyn, ...) {data['imports']:6.2f} s")
    print("  (wall time; CPU time of the process, all threads, in brackets)")
    print(f"  numba compile                       {t.get('numba compile', 0):6.2f} s "
          f"[{c.get('numba compile', 0):5.2f}] ({data['counts'].get('numba compile', 0)} "
          "functions)")
    print(f"  CMS basis builds                    {t.get('CMS basis builds', 0):6.2f} s "
          f"[{c.get('CMS basis builds', 0):5.2f}] "
          f"({data['counts'].get('CMS basis builds', 0)} bases; "
          f"{data['counts'].get('CMS basis from cache', 0)} more from the cache, "
          f"{t.get('CMS basis from cache', 0):.2f} s)")
    steps = {k[len("CMS basis step "):]: v for k, v in t.items()
             if k.startswith("CMS basis step ")}
    if steps:
        print("    steps: " + ", ".join(f"{k} {v:.2f} s" for k, v in steps.items()))
    for model in ("amm", "cms", "ancf"):
        key = f"simulate {model}"
        if key in t:
            print(f"  simulations {model:4s} ({data['counts'][key]:2d} cases)       "
                  f"{t[key]:6.2f} s [{c.get(key, 0):5.2f}]")
    print(f"  report, one process                 {data['report']:6.2f} s")
    print(f"  report, as run (a forked child draws half)     "
          f"{data['report_forked']:6.2f} s (load average {data['load']:.1f})")
    for key in sorted(k for k in t if k.startswith("report: ")):
        extra = f" ({data['counts'][key]}x)" if key in data["counts"] else ""
        print(f"    {key[8:]:34s}{t[key]:6.2f} s{extra}")
    print("    per figure (plot + layout + PNG + PDF):")
    for name, dt in data["per_figure"].items():
        if dt > 0:
            print(f"      {name:40s} {dt:5.2f} s")
    print(f"    rest (tables, CSV, REPORT.md)     {data['report'] - sum(data['per_figure'].values()) - sum(v for k, v in t.items() if 'natural' in k):6.2f} s")
    whole = data['total'] - data['report_forked']
    print(f"  whole from empty, --jobs 1          {whole:6.2f} s (in process, one report)")
    print(f"  CMS basis builds' share             {t.get('CMS basis builds', 0) / whole:6.0%} "
          f"of the wall time, {c.get('CMS basis builds', 0) / max(sum(c.values()), 1e-9):.0%}"
          " of the CPU time of the parts above")
    return data


# ---------------------------------------------------------------------------------- wall
def _cli_run(tmp: Path, jobs: int | None, coarse: bool, numba_dir: Path | None = None,
             with_cpu: bool = False):
    """Wall time of ``flm-study run paper`` [s] (and, ``with_cpu``, the CPU time [s] of it and
    its workers: user + system of the finished children)."""
    cli = shutil.which("flm-study") or "flm-study"
    cmd = [cli, "run", "paper", "--out", str(tmp / "out"), "--quiet"]
    cmd += ["--jobs", str(jobs)] if jobs else []
    cmd += ["--coarse"] if coarse else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=_cold_env(tmp, numba_dir), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    if not with_cpu:
        return wall
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def cold(coarse: bool, repeats: int) -> list:
    """The default ``flm-study run paper`` from empty caches, ``repeats`` times."""
    rows = []
    for r in range(repeats):
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as tmp:
            wall_s, cpu, out = _cli_run(Path(tmp), None, coarse, with_cpu=True)
        summary = next((line.strip() for line in out.splitlines() if " cases: " in line), "")
        rows.append((wall_s, cpu, load))
        print(f"  run {r + 1}: {wall_s:5.1f} s wall, {cpu:5.1f} s CPU (run and workers), "
              f"load average before {load:.2f}; {summary}")
    best = min(rows)
    print(f"flm-study run paper{' --coarse' if coarse else ''}, default --jobs, empty result, "
          f"basis and numba caches: best {best[0]:.1f} s wall ({best[1]:.1f} s CPU) at load "
          f"{best[2]:.2f}" + ("" if best[2] < 1.0 else
                             "  [machine busy: not a wall-time claim]"))
    return rows


def wall(coarse: bool, repeats: int) -> dict:
    variants = {"--jobs 1": 1, "--jobs 2": 2, "default": None}
    best: dict = {}
    with tempfile.TemporaryDirectory() as top:
        top = Path(top)
        warm_numba = top / "numba_warm"
        for r in range(repeats):
            for warm in (False, True):
                for name, jobs in variants.items():
                    tmp = top / f"r{r}_{'warm' if warm else 'cold'}_{jobs}"
                    tmp.mkdir()
                    if warm and not warm_numba.exists():   # fill it once, not timed
                        _cli_run(top / "fill", 1, True, warm_numba)
                    t = _cli_run(tmp, jobs, coarse, warm_numba if warm else None)
                    key = (warm, name)
                    best[key] = min(best.get(key, t), t)
                    shutil.rmtree(tmp, ignore_errors=True)
    for warm in (False, True):
        what = ("warm numba cache, empty result and basis caches" if warm
                else "empty result, basis and numba caches")
        print(f"flm-study run paper, {what} (best of {repeats}):")
        for name in variants:
            print(f"  {name:9s} {best[(warm, name)]:6.1f} s")
        print(f"  ratio --jobs 1 / --jobs 2: "
              f"{best[(warm, '--jobs 1')] / best[(warm, '--jobs 2')]:.2f}")
    return best


CORE_WORK = """
import os, sys, tempfile, time
os.environ["FLM_EXU_CACHE"] = tempfile.mkdtemp()
kind = sys.argv[1]
if kind == "python":      # interpreter-bound: what imports, the report and the runner do
    start = time.process_time()
    total = 0
    for i in range(6_000_000):
        total += i % 7
else:                     # numpy/scipy-bound: a CMS basis (FE assembly, banded eigensolve)
    from flm_exu import LinkParams
    from flm_exu.models import cms
    p = LinkParams.from_preset("paper_table1")
    start = time.process_time()
    for k in range(3):
        cms.mode_basis(p.replace(length=0.9 + 0.01 * k), cms.CMSSettings())
print(time.process_time() - start)
"""


def cores(repeats: int) -> None:
    """How much two processes at once get from the two cores: the same work (pure Python, and
    a CMS basis build) alone and as two processes started together, best of ``repeats``;
    throughput = 2 x (time alone) / (time of the pair)."""
    def run(kind: str, n: int, env: dict) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", CORE_WORK, kind], env=env,
                                  stdout=subprocess.DEVNULL) for _ in range(n)]
        for proc in procs:
            proc.wait()
        return time.perf_counter() - t0

    one_thread = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    default = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for kind, env, label in (("python", one_thread, ""),
                             ("basis", one_thread, ", 1 BLAS thread each"),
                             ("basis", default, ", OpenBLAS's default threads")):
        alone = min(run(kind, 1, env) for _ in range(repeats))
        pair = min(run(kind, 2, env) for _ in range(repeats))
        print(f"  {kind}{label}: one process {alone:5.2f} s, two at once {pair:5.2f} s: two "
              f"cores give {2 * alone / pair:.2f}x the throughput of one (load before "
              f"{os.getloadavg()[0]:.2f})")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("split", "wall", "cold", "cores", "all"), default="all")
    parser.add_argument("--coarse", action="store_true", help="the CI version of the study")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--child-split", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_split:
        print(json.dumps(_split_child(Path(args.child_split), args.coarse)))
        return
    if args.part in ("split", "all"):
        split(args.coarse)
    if args.part in ("wall", "all"):
        wall(args.coarse, args.repeats)
    if args.part in ("cold", "all"):
        cold(args.coarse, args.repeats)
    if args.part in ("cores", "all"):
        cores(max(args.repeats, 2))


if __name__ == "__main__":
    main()
