"""Command line: ``flm-study list | run STUDY | simulate``.

Exit status: 0 done; 1 a simulation or study case failed (the result says why); 2 bad input
or an unusable environment (a path that cannot be written, a scheduler that cannot be reached,
a run that would not fit in memory), always as one line on stderr and checked before any
simulation starts; 3 an internal error (a bug: one line, and ``FLM_EXU_DEBUG=1`` shows the
traceback); 130 interrupted; 141 stdout closed early (``flm-study list | head``), as for any
Unix tool killed by SIGPIPE.
"""

from __future__ import annotations

import argparse
import atexit
import math
import os
import sys
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """A problem with what the user asked for (reported as one line, exit 2)."""


#: exceptions that mean "the input (or the environment it names) is unusable": exit 2
_INPUT_ERRORS = (UsageError, ValueError, TypeError, OverflowError, OSError)
#: environment variable: show the traceback of an internal error instead of one line
DEBUG_ENV = "FLM_EXU_DEBUG"


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (the usage is one ``--help`` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="flm-study", description="Flexible-link manipulator studies with three models "
        "(amm, cms, ancf). `flm-study run paper` writes the paper study to reports/.")
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("list", help="list the studies, models and presets",
                   description="List the studies, models and parameter presets.")

    run = sub.add_parser("run", help="run a study and write its report",
                         description="Run a study (cached, in parallel) and write its figures, "
                         "CSV files and REPORT.md.")
    run.add_argument("study", help="study name (see `flm-study list`)")
    run.add_argument("--jobs", type=int, default=None,
                     help="local worker processes (default: number of cores)")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run the cases on a Dask distributed scheduler, e.g. tcp://host:8786")
    run.add_argument("--fresh", action="store_true", help="ignore the result cache")
    run.add_argument("--out", default="reports", help="output folder (default: reports)")
    run.add_argument("--cache", default=None,
                     help="result cache folder (default: $FLM_EXU_CACHE or ~/.cache/flm_exu)")
    run.add_argument("--coarse", action="store_true",
                     help="cheap settings and short sweeps (what CI runs)")
    run.add_argument("--models", default=None,
                     help="comma-separated subset of the models (default: all registered)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")

    sim = sub.add_parser("simulate", help="simulate one model",
                         description="Simulate one model from a preset under the bang-bang "
                         "torque; print a summary, optionally plot or save it.")
    sim.add_argument("--model", required=True, help="amm, cms or ancf")
    sim.add_argument("--preset", default="paper_table1", help="preset name or TOML path")
    sim.add_argument("--t-end", type=float, default=1.0, help="end time [s] (default 1.0)")
    sim.add_argument("--amplitude", type=float, default=0.3, help="bang-bang torque [N m]")
    from .params import LinkParams
    import dataclasses
    for f in dataclasses.fields(LinkParams):
        sim.add_argument("--" + f.name.replace("_", "-"), type=float, default=None,
                         help=f"override LinkParams.{f.name} (SI units)")
    sim.add_argument("--setting", action="append", default=[], metavar="NAME=VALUE",
                     help="a model setting, e.g. --setting n_modes=4 (repeatable)")
    sim.add_argument("--plot", default=None, help="write a figure (PNG or PDF)")
    sim.add_argument("--save", default=None, help="write the result (.npz)")
    return parser


def _parse_value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False, "none": None}.get(text.lower(), text)


def _cmd_list() -> int:
    from .params import available_presets
    from .registry import MODELS
    from .study import available_studies

    print("studies:")
    for name, text in available_studies().items():
        print(f"  {name:<12} {text}")
    print("models:")
    for name, entry in MODELS.items():
        print(f"  {name:<12} {entry.description}")
    print("presets:")
    for name in available_presets():
        print(f"  {name}")
    return 0


def _writable(folder: Path, what: str = "output folder", prefix: str = "") -> Path:
    """``folder``, created if missing, after a probe file was written to it (else UsageError)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not folder.is_dir():
            raise NotADirectoryError(20, "not a directory", str(folder))
        probe = folder / f".write_test.{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        if isinstance(exc, FileExistsError):
            reason = "a file is in the way"     # mkdir on an existing file (or on a file's child)
        raise UsageError(f"{prefix}{what} {str(folder)!r} is not writable ({reason})") from None
    return folder


def _writable_file(path: str, what: str) -> Path:
    """Check up front that ``path`` can be written: its folder is writable, it is no folder."""
    target = Path(path).expanduser()
    if target.is_dir():
        raise UsageError(f"{what} {path!r} is a folder; give a file name")
    _writable(target.resolve().parent, "folder", prefix=f"{what} {path!r}: ")
    return target


def _cores() -> int:
    """Cores the study runner may use (its own count, so that the note matches its cap)."""
    from . import study

    if callable(getattr(study, "usable_cores", None)):
        return study.usable_cores()
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _study_errors() -> tuple:
    """The study runner's own error types (an unusable cache, a scheduler that is unreachable
    or has no workers): reported as one line, exit 2."""
    from . import study

    return tuple(getattr(study, name) for name in ("StudyError", "SchedulerError")
                 if isinstance(getattr(study, name, None), type))


def _cmd_run(args) -> int:
    from .registry import MODELS
    from .study import ResultCache, load_study, run_cases

    # every input check comes before the first case runs
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be >= 1")
    jobs = args.jobs
    if jobs is not None and jobs > _cores() and not args.scheduler:
        print(f"note: --jobs {jobs} capped at {_cores()} (cores)", file=sys.stderr)
        jobs = _cores()
    study = load_study(args.study)
    models = None
    if args.models:
        models = [m.strip() for m in args.models.split(",")]
        unknown = [m for m in models if m not in MODELS]
        if unknown:
            raise UsageError(f"unknown model(s) {', '.join(unknown)}; valid: {', '.join(MODELS)}")
    out = _writable(Path(args.out))
    if args.cache:
        cache_dir = _writable(Path(args.cache).expanduser(), "cache folder --cache")
        _writable(cache_dir / "results", "cache folder --cache")
        # the whole cache moves, the CMS mode bases included (cms.default_cache_dir reads
        # $FLM_EXU_CACHE; spawned workers inherit the environment)
        os.environ["FLM_EXU_CACHE"] = str(cache_dir)
        cache = ResultCache(cache_dir / "results")
    else:
        cache = ResultCache()
        _writable(cache.folder, "result cache folder (set --cache or $FLM_EXU_CACHE)")
    cases = study.cases(coarse=args.coarse, models=models)
    try:
        run = run_cases(cases, jobs=jobs, scheduler=args.scheduler, cache=cache,
                        fresh=args.fresh, progress=not args.quiet)
    except (OSError, *_study_errors()) as exc:
        if args.scheduler and args.scheduler not in str(exc):
            raise UsageError(f"scheduler {args.scheduler}: {_one_line(exc)}") from None
        raise UsageError(_one_line(exc)) from None
    print(run.summary())
    written = study.report(run, out, coarse=args.coarse) or []
    # each study names its own report (REPORT.md, CONTROL.md, ...)
    reports = [Path(name).name for name in written if str(name).endswith(".md")] or ["REPORT.md"]
    print(f"report written to {', '.join(str(out / name) for name in reports)}")
    return 1 if run.failures else 0


def _settings_from_args(items: list[str]) -> dict:
    settings = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"--setting {item!r}: expected NAME=VALUE")
        name, value = item.split("=", 1)
        if not name.strip():
            raise UsageError(f"--setting {item!r}: expected NAME=VALUE")
        parsed = _parse_value(value.strip())
        if isinstance(parsed, float) and not math.isfinite(parsed):
            # no setting takes inf or nan (each range is finite); refused here, whatever the
            # settings class checks, so that no run starts with one
            raise UsageError(f"--setting {item!r}: {name.strip()} must be a finite number")
        settings[name.strip()] = parsed
    return settings


def _summary(model: str, result) -> list[str]:
    """The printed summary; any length of result, zero samples included (a failed run)."""
    status = "ok" if result.success else "FAILED"
    lines = [f"{model}: {status}, {result.message}"]
    n = len(result.t)
    if n == 0:
        lines.append("  no valid samples")
        return lines
    t_last = float(result.t[-1])
    lines.append(f"  {'final' if result.success else f'last valid (t = {t_last:.6g} s)'} hub "
                 f"angle {result.hub_angle[-1]:.6f} rad, max {result.hub_angle.max():.6f} rad, "
                 f"max |tip deflection| {1e3 * abs(result.tip_deflection).max():.3f} mm")
    lines.append(f"  energy residual {result.relative_energy_residual:.2e} of max input work, "
                 f"wall time {result.wall_time:.3f} s (real-time factor "
                 f"{result.real_time_factor:.1f})")
    return lines


def _cmd_simulate(args) -> int:
    import dataclasses

    from .drives import BangBang
    from .params import LinkParams
    from .registry import get_model, simulate

    # every input check comes before the simulation: model, parameters, drive, settings, the
    # output paths (and, in simulate before it runs, the memory estimate)
    entry = get_model(args.model)
    params = LinkParams.from_preset(args.preset)
    changes = {f.name: getattr(args, f.name) for f in dataclasses.fields(LinkParams)
               if getattr(args, f.name, None) is not None}
    params = params.replace(**changes)
    drive = BangBang(amplitude=args.amplitude)
    settings = _settings_from_args(args.setting)
    entry.make_settings(settings or None)
    if args.plot:
        _writable_file(args.plot, "--plot")
    if args.save:
        _writable_file(args.save, "--save")
    result = simulate(args.model, params, drive, args.t_end, settings or None)
    for line in _summary(args.model, result):
        print(line)
    if args.plot and len(result.t):
        result.plot(args.plot)
        print(f"  figure written to {args.plot}")
    elif args.plot:
        print(f"  no figure written to {args.plot}: the run has no valid samples")
    if args.save:
        print(f"  result written to {result.save(args.save)}")
    return 0 if result.success else 1


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OverflowError):    # its own text is only "(34, 'Numerical result ...')"
        return (f"numeric overflow ({exc.args[-1] if exc.args else exc}): an input value is "
                f"too large to compute with")
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text += f": {exc.filename}"
    return text


def _stdout_closed() -> int:
    """The reader of stdout went away (``| head``): stop quietly, as SIGPIPE would."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())    # the exit-time flush must not fail again
    except (OSError, ValueError, AttributeError):
        pass
    return 128 + 13        # 141: what a shell reports for a tool ended by SIGPIPE


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings on the command line: one line each, without the source line."""
    text = " ".join(str(message).split())
    print(f"flm-study: warning: {text}", file=file or sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flm-study`` console script; returns the exit status."""
    import warnings

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    try:
        args = _parser().parse_args(argv)
        if args.command == "list":
            code = _cmd_list()
        elif args.command == "run":
            code = _cmd_run(args)
        else:
            code = _cmd_simulate(args)
        sys.stdout.flush()              # a closed pipe shows here, inside the handler below
        return code
    except BrokenPipeError:
        return _stdout_closed()
    except _INPUT_ERRORS as exc:
        print(f"flm-study: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        command = sys.argv[1:2] if argv is None else argv[:1]
        tail = "; finished cases are cached, run again to resume" if command == ["run"] else ""
        print(f"flm-study: interrupted{tail}", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not the input: say so in one line, traceback on request
        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        print(f"flm-study: internal error: {type(exc).__name__}: {_one_line(exc)} (run with "
              f"{DEBUG_ENV}=1 for the traceback, and please report it)", file=sys.stderr)
        return 3


def entry() -> None:
    """The ``flm-study`` console script: :func:`main`, then the process ends without the
    interpreter's module teardown.

    That teardown is only the finalisers of imported modules (numba's LLVM, Exudyn, scipy):
    0.3-0.8 s after a study (measured: 0.38 s after one AMM run, 0.76 s after the paper
    study), a twentieth of a cold run. The streams are flushed and the ``atexit`` handlers
    (logging, multiprocessing) run first, as on a normal exit; every file the commands write
    is closed by then."""
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:
        code = _stdout_closed()
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:       # pragma: no cover - not CPython: a normal exit
        sys.exit(code)
    run_exit_handlers()
    os._exit(code)


if __name__ == "__main__":
    entry()
