"""Command line: ``flm-study list | run STUDY | simulate``.

Exit status: 0 done (a study: every run as it expects, its declared expected failures
included); 1 a simulation failed, or a study's run failed that it does not expect, or one it
expects to fail passed (the result says why); 2 bad input
or an unusable environment (a path that cannot be written, a scheduler that cannot be reached,
a run that would not fit in memory), always as one line on stderr and checked before any
simulation starts; 3 an internal error (a bug: one line, and ``FLM_EXU_DEBUG=1`` shows the
traceback), which is what any unexpected exception after the input checks is, whatever its
type; 4 the Dask scheduler was lost during a run (said once; finished cases cached, no report
drawn from the part); 128 + the signal's number when stopped by a signal, finished cases kept (130
Ctrl-C, 143 SIGTERM, in a study's run phase and in its report alike); 141 stdout closed early
(``flm-study list | head``), as for any Unix tool killed by SIGPIPE.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import math
import os
import signal
import sys
import tempfile
import warnings
from pathlib import Path

from ._files import write_text

__all__ = ["main"]


class UsageError(Exception):
    """A problem with what the user asked for (reported as one line, exit 2)."""


#: exceptions that mean "the input (or the environment it names) is unusable" (exit 2) when
#: raised by the input checks, before the work starts; after it they are bugs (exit 3)
_INPUT_ERRORS = (UsageError, ValueError, TypeError, OverflowError, OSError)
#: environment variable: show the traceback of an internal error instead of one line
DEBUG_ENV = "FLM_EXU_DEBUG"
#: exit status when the Dask scheduler is lost during a run (finished results are cached)
EXIT_SCHEDULER_LOST = 4
#: ``run``'s log of the full failure messages, in the output folder (not tracked by git)
FAILURE_LOG = "failures_{study}.log"


class _Phase:
    """Where a command is: checking its input, or working (see :data:`_INPUT_ERRORS`)."""

    working = False


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (the usage is one ``--help`` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _given(what: str):
    """argparse type: the text as given, refused if empty (``--out ""`` would be the current
    folder, ``--cache ""`` the default one, ``--plot ""`` nothing at all)."""
    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"empty value; give {what}")
        return text
    return parse


_NONE = object()   # "none" given for an optional parameter (None itself means: not given)


def _float_or_none(text: str):
    """argparse type of an optional LinkParams field: a number, or ``none`` (unset it: the
    preset's value replaced by the field's None, e.g. a rigid joint)."""
    if text.strip().lower() == "none":
        return _NONE
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or 'none'") from None


class _HelpFormatter(argparse.HelpFormatter):
    """Help with each option's default, unless it says its own or has none (None, off)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or not action.option_strings
                or action.default in (None, False, [], argparse.SUPPRESS)):
            return text
        return text + " (default: %(default)s)"


def _drives() -> dict:
    """``--drive`` names: (drive class or None, unit of each of its fields)."""
    from .drives import BangBang, SpinUp

    return {"bang-bang": (BangBang, {"amplitude": "N m", "t_on": "s", "t_switch": "s",
                                     "t_off": "s"}),
            "spin-up": (SpinUp, {"omega": "rad/s", "t_ramp": "s"}),
            "table": (None, {})}


_DRIVES: dict = {}


def _parser() -> argparse.ArgumentParser:
    import dataclasses

    _DRIVES.update(_drives())
    parser = _Parser(
        prog="flm-study", description="Flexible-link manipulator studies with three models "
        "(amm, cms, ancf). `flm-study run paper` writes the paper study to reports/.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"flm-study {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("list", help="list the studies, models and presets",
                   formatter_class=_HelpFormatter,
                   description="List the studies, models and parameter presets.")

    from .study import available_reports

    written = "; ".join(f"{name}: {report}" for name, report in available_reports().items())
    run = sub.add_parser("run", help="run a study and write its report",
                         formatter_class=_HelpFormatter,
                         description="Run a study (cached, in parallel) and write its figures "
                         "(PNG, PDF), their data (CSV) and its report into --out; each study "
                         f"writes its own report ({written}). The run times go to "
                         "timings_STUDY.csv there (not tracked by git: they change from run to "
                         "run), the full text of any failure to failures_STUDY.log. Exit 0 when "
                         "every run is as the study expects (its declared expected failures "
                         "occur, nothing else fails), 1 otherwise.")
    run.add_argument("study", help="study name (see `flm-study list`)")
    run.add_argument("--jobs", type=int, default=None,
                     help="local worker processes, at most the cores; 1 runs every case in "
                     "this process (default: this process runs the cheap cases and starts "
                     "workers on idle cores only for dear ones)")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     type=_given("a scheduler address, e.g. tcp://host:8786"),
                     help="run the cases on a Dask distributed scheduler, e.g. tcp://host:8786")
    run.add_argument("--fresh", action="store_true", help="ignore the result cache")
    run.add_argument("--out", default="reports", type=_given("a folder, e.g. reports"),
                     help="output folder")
    run.add_argument("--cache", default=None, type=_given("a folder"),
                     help="result cache folder (default: $FLM_EXU_CACHE or ~/.cache/flm_exu); "
                     "may be read-only when every result is in it")
    run.add_argument("--coarse", action="store_true",
                     help="cheap settings and short sweeps (what CI runs)")
    run.add_argument("--models", default=None, type=_given("models, e.g. amm,ancf"),
                     help="comma-separated subset of the models (default: all registered); "
                     "a study's report may need some of them")
    run.add_argument("--quiet", action="store_true",
                     help="no progress (the run's bar and the report's steps, on stderr)")

    sim = sub.add_parser("simulate", help="simulate one model",
                         formatter_class=_HelpFormatter,
                         description="Simulate one model from a preset under a drive (the "
                         "paper's bang-bang torque, a spin-up of the hub, or a torque table "
                         "from a CSV file); print a summary, optionally plot or save it. "
                         "CMS mode bases come from the cache the studies use ($FLM_EXU_CACHE "
                         "or ~/.cache/flm_exu; --cache moves it).")
    sim.add_argument("--model", required=True, type=_given("a model: amm, cms or ancf"),
                     help="amm, cms or ancf")
    sim.add_argument("--preset", default="paper_table1",
                     type=_given("a preset name or TOML path"), help="preset name or TOML path")
    sim.add_argument("--t-end", type=float, default=1.0, help="end time [s]")
    drive = sim.add_argument_group(
        "drive", "--drive chooses it; each option below applies to one drive only")
    drive.add_argument("--drive", choices=tuple(_DRIVES), default="bang-bang",
                       help="bang-bang: the motor torque +A on [t_on, t_switch), -A on "
                       "[t_switch, t_off); spin-up: the hub's rate prescribed, a smooth "
                       "ramp to omega over t_ramp; table: a motor torque interpolated "
                       "linearly in --torque-file")
    for drive_name, (cls, unit_of) in _DRIVES.items():
        if cls is None:
            continue
        for f in dataclasses.fields(cls):
            drive.add_argument("--" + f.name.replace("_", "-"), type=float, default=None,
                               help=f"{drive_name}: {cls.__name__}.{f.name} [{unit_of[f.name]}] "
                               f"(default: {f.default:g})")
    drive.add_argument("--torque-file", default=None, metavar="CSV",
                       type=_given("a CSV file of time [s], torque [N m] rows"),
                       help="table: a CSV file of rows 'time [s], torque [N m]' (strictly "
                       "increasing times, at least two rows; a header row and lines starting "
                       "with # are skipped); the end values hold outside it")
    from .params import _UNITS, LinkParams

    paper = LinkParams.from_preset("paper_table1")
    units = {**_UNITS, "damping_ratio": "-", "joint_stiffness": "N m/rad"}
    for f in dataclasses.fields(LinkParams):
        value = getattr(paper, f.name)
        shown = "rigid" if value is None else f"{value:g}"
        optional = "None" in str(f.type)
        meaning = {"joint_stiffness": "a rigid joint",
                   "width": "none with --thickness none: the section from area and "
                            "second_moment",
                   "thickness": "none with --width none: the section from area and "
                                "second_moment",
                   "area": "derived from width and thickness",
                   "second_moment": "derived from width and thickness"}.get(
                       f.name, "the field's default")
        sim.add_argument("--" + f.name.replace("_", "-"),
                         type=_float_or_none if optional else float, default=None,
                         metavar=f.name.upper(),
                         help=f"override LinkParams.{f.name} [{units.get(f.name, '-')}] "
                         f"(default: the preset's; paper_table1: {shown})"
                         + (f"; 'none': {meaning}" if optional else ""))
    sim.add_argument("--setting", action="append", default=[], metavar="NAME=VALUE",
                     help="a model setting, e.g. --setting n_modes=4 (repeatable; default: "
                     "the model's settings)")
    sim.add_argument("--cache", default=None, type=_given("a folder"),
                     help="cache folder for the CMS mode bases (default: $FLM_EXU_CACHE or "
                     "~/.cache/flm_exu, as for the studies)")
    sim.add_argument("--plot", default=None, type=_given("a file name, e.g. run.png"),
                     help="write a figure, its format by the suffix (PNG, PDF, SVG, ...; "
                     "none: .png is appended; default: no figure)")
    sim.add_argument("--save", default=None, type=_given("a file name, e.g. run.npz"),
                     help="write the result (.npz, appended unless the name ends in it; "
                     "default: not saved)")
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
    from .models.registry import MODELS
    from .study import available_reports, available_studies

    reports = available_reports()
    print("studies:")
    for name, text in available_studies().items():
        print(f"  {name:<12} writes {reports.get(name, 'REPORT.md')}: {text}")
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
        # a name no one can predict, created exclusively (O_EXCL): a link planted in the
        # folder is never followed (a predictable probe written with write_text truncated
        # the file a planted symlink pointed to)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write_test.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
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


def _models_option(text: str) -> list[str]:
    """``--models``: the names, each once, in the order given; UsageError naming the option
    and the valid names for anything else."""
    from .models.registry import MODELS

    valid = ", ".join(MODELS)
    names = list(dict.fromkeys(m.strip() for m in text.split(",") if m.strip()))
    if not names:
        raise UsageError(f"--models {text!r}: no model named; give a comma-separated list "
                         f"of {valid}")
    unknown = [m for m in names if m not in MODELS]
    if unknown:
        raise UsageError(f"--models {text!r}: unknown model(s) {', '.join(unknown)}; "
                         f"valid: {valid}")
    return names


def _all_cached(cases, cache) -> bool:
    """Whether every case has a file in the cache (whether it is valid, the runner decides:
    if not, it needs a writable cache and says so before running anything)."""
    return all(cache.path(case.key()).is_file() for case in cases)


def _cmd_run(args, phase: _Phase) -> int:
    from . import study as study_mod
    from .study import ResultCache, load_study, run_cases

    # every input check comes before the first case runs
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be >= 1")
    jobs = args.jobs
    if jobs is not None and jobs > _cores() and not args.scheduler:
        print(f"note: --jobs {jobs} capped at {_cores()} (cores)", file=sys.stderr)
        jobs = _cores()
    study = load_study(args.study)
    models = _models_option(args.models) if args.models is not None else None
    try:
        study.check_models(models)        # what the report needs, before any case runs
    except study_mod.StudyError as exc:
        raise UsageError(f"--models {args.models}: {_one_line(exc)}") from None
    out = _writable(Path(args.out))
    from .study import TIMINGS_FILE, available_reports

    for name in (available_reports().get(args.study, "REPORT.md"),
                 TIMINGS_FILE.format(study=args.study), FAILURE_LOG.format(study=args.study)):
        if (out / name).is_dir():
            # found now, not after every case has run (a folder planted at a report's name)
            raise UsageError(f"--out {args.out}: {name} there is a folder, where the study "
                             f"writes a file; remove it or choose another --out")
    if args.cache is not None:
        cache_dir = Path(args.cache).expanduser()
        cache = ResultCache(cache_dir / "results")
        what = "cache folder --cache"
    else:
        cache_dir, cache = None, ResultCache()
        what = "result cache folder (set --cache or $FLM_EXU_CACHE)"
    cases = study.cases(coarse=args.coarse, models=models)
    # a read-only cache serves a run whose results are all in it (nothing is written there);
    # anything to compute needs it writable, checked now rather than after the first case
    if args.fresh or not _all_cached(cases, cache):
        if cache_dir is not None:
            _writable(cache_dir, what)
        _writable(cache.folder, what)
    if cache_dir is not None:
        # the whole cache moves, the CMS mode bases included (cms.default_cache_dir reads
        # $FLM_EXU_CACHE; spawned workers inherit the environment)
        os.environ["FLM_EXU_CACHE"] = str(cache_dir)
    phase.working = True
    try:
        run = run_cases(cases, jobs=jobs, scheduler=args.scheduler, cache=cache,
                        fresh=args.fresh, progress=not args.quiet)
    except study_mod.SchedulerLost as exc:
        # mid-run: the finished results are cached, the report is not drawn from a part
        print(f"flm-study: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SCHEDULER_LOST
    except (OSError, *_study_errors()) as exc:
        # raised before any case ran: the cache cannot be written, the scheduler is not there
        if args.scheduler and args.scheduler not in str(exc):
            raise UsageError(f"scheduler {args.scheduler}: {_one_line(exc)}") from None
        raise UsageError(_one_line(exc)) from None
    # the full text of every failure goes to a log beside the report (not tracked: it is
    # the console's, the report lists the failures itself); the console gets a line each
    log = out / FAILURE_LOG.format(study=args.study)
    if run.failures:
        write_text(log, run.failure_text())
    else:
        log.unlink(missing_ok=True)
    print(run.summary(failure_log=log if run.unexpected_failures else None))
    with study_mod.report_progress(args.study, enabled=not args.quiet):
        written = study.report(run, out, coarse=args.coarse) or []
    timings = study_mod.write_timings(run, out, args.study)
    # each study names its own report (REPORT.md, CONTROL.md, ...)
    reports = [Path(name).name for name in written if str(name).endswith(".md")] or ["REPORT.md"]
    print(f"report written to {', '.join(str(out / name) for name in reports)}; run times "
          f"in {timings}")
    # a study succeeds when every run is as it expects: its expected failures occurred (by
    # the checks it names), nothing else failed
    return 0 if run.ok else 1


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
    # an ok message starts with "ok" itself
    if result.success:
        lines = [f"{model}: {result.message}"]
    elif len(result.t):
        lines = [f"{model}: FAILED, valid until t = {result.valid_until:g} s: {result.message}"]
    else:
        lines = [f"{model}: FAILED, {result.message}"]
    n = len(result.t)
    if n == 0:
        lines.append("  no valid samples")
        return lines
    t_last = float(result.t[-1])
    lines.append(f"  {'final' if result.success else f'last valid (t = {t_last:.6g} s)'} hub "
                 f"angle {result.hub_angle[-1]:.6f} rad, max {result.hub_angle.max():.6f} rad, "
                 f"max |tip deflection| {1e3 * abs(result.tip_deflection).max():.3f} mm")
    setup = result.setup_time
    lines.append(f"  energy residual {result.relative_energy_residual:.2e} of max input work, "
                 f"wall time {result.wall_time:.3f} s (real-time factor "
                 f"{result.real_time_factor:.1f})"
                 + (f" + one-off setup {setup:.3f} s (first imports, numba compilation or "
                    f"its cache, a CMS basis built or loaded)" if setup > 0 else ""))
    source = result.stats.get("basis_source")
    if source is not None:
        lines.append(f"  CMS mode basis: {source}"
                     + (f" (cache folder {_basis_folder(result)})"
                        if source in ("built", "cache") else ""))
    return lines


def _basis_folder(result) -> Path:
    """Where the run's CMS basis cache is (its settings' folder)."""
    resolved = getattr(result.settings, "resolved_cache_dir", None)
    if callable(resolved):
        return resolved()
    from ._files import default_cache_dir

    return default_cache_dir() / "cms"


def _figure_formats() -> list[str]:
    """File formats the figure can be written in: matplotlib's savefig formats (Agg's PNG,
    JPEG, TIFF, WebP, raw; PDF; SVG; PS, EPS) but PGF, which needs a LaTeX installation."""
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted(f for f in FigureCanvasBase.get_supported_filetypes() if f != "pgf")


def _plot_path(text: str) -> Path:
    """The file ``--plot`` writes: ``text``, ``.png`` appended without a suffix (as
    :meth:`SimulationResult.plot` does); UsageError for a suffix no figure format has."""
    target = Path(text).expanduser()
    if not target.suffix:
        target = target.with_suffix(".png")
    fmt = target.suffix[1:].lower()
    formats = _figure_formats()
    if fmt not in formats:
        raise UsageError(f"--plot {text!r}: figure format {fmt!r} is not supported; end the "
                         f"name in one of {', '.join('.' + f for f in formats)} (or give no "
                         f"suffix for .png)")
    return target


#: largest --torque-file read [bytes] (a table of 10^5 rows is about 3 MB)
_TORQUE_FILE_MAX = 16 * 2**20


def _torque_table(text: str):
    """``--torque-file``: a TabulatedTorque from a CSV file of rows ``time, torque``; plain
    numbers only (nothing is evaluated or unpickled), a first row of column names and lines
    starting with # skipped. UsageError naming the option, the file and the line otherwise."""
    import csv

    from .drives import TabulatedTorque

    path = Path(text).expanduser()
    where = f"--torque-file {text!r}"
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise UsageError(f"{where}: not a file")
        if size > _TORQUE_FILE_MAX:
            raise UsageError(f"{where}: {size} bytes, more than the {_TORQUE_FILE_MAX} a "
                             "torque table may have")
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError:
        raise UsageError(f"{where}: not a text file") from None
    except csv.Error as exc:          # e.g. a cell over the csv module's field limit
        raise UsageError(f"{where}: not a CSV table of numbers ({exc})") from None
    except OSError as exc:
        raise UsageError(f"{where}: cannot be read ({exc.strerror or exc})") from None
    times, torques = [], []
    for number, row in enumerate(rows, 1):
        cells = [cell.strip() for cell in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        try:
            if len(cells) != 2:
                raise ValueError
            t, u = float(cells[0]), float(cells[1])
        except ValueError:
            if not times and not any(ch.isdigit() for ch in "".join(cells)):
                continue                       # the header row
            raise UsageError(f"{where}: line {number} is not 'time, torque' (two numbers): "
                             f"{','.join(row)[:80]!r}") from None
        times.append(t)
        torques.append(u)
    if len(times) < 2:
        raise UsageError(f"{where}: needs at least two rows 'time [s], torque [N m]', found "
                         f"{len(times)}")
    try:
        return TabulatedTorque(times=tuple(times), torques=tuple(torques))
    except ValueError as exc:
        raise UsageError(f"{where}: {_one_line(exc)}") from None


def _drive_from_args(args):
    """The drive ``--drive`` names, with its options; an option of another drive refused
    (it would be ignored), naming it."""
    chosen = args.drive
    for name, (cls, _) in _DRIVES.items():
        options = [f.name for f in dataclasses.fields(cls)] if cls is not None else []
        if name == "table":
            options = ["torque_file"]
        for option in options:
            if name != chosen and getattr(args, option, None) is not None:
                raise UsageError(f"--{option.replace('_', '-')} applies to --drive {name}, "
                                 f"not to --drive {chosen}")
    cls = _DRIVES[chosen][0]
    if cls is None:
        if args.torque_file is None:
            raise UsageError("--drive table needs --torque-file CSV (rows 'time [s], "
                             "torque [N m]')")
        return _torque_table(args.torque_file)
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
              if getattr(args, f.name, None) is not None}
    return cls(**values)


def _cmd_simulate(args, phase: _Phase) -> int:
    import dataclasses

    from .params import LinkParams
    from .models.registry import get_model, simulate
    from .results import result_file_path

    # every input check comes before the simulation: model, parameters, drive, settings, the
    # output paths (and, in simulate before it runs, the memory estimate and the model's own
    # checks of its settings against the run)
    entry = get_model(args.model)
    params = LinkParams.from_preset(args.preset)
    changes = {f.name: getattr(args, f.name) for f in dataclasses.fields(LinkParams)
               if getattr(args, f.name, None) is not None}
    changes = {k: None if v is _NONE else v for k, v in changes.items()}
    params = params.replace(**changes)
    drive = _drive_from_args(args)
    settings = _settings_from_args(args.setting)
    entry.make_settings(settings or None)
    plot = save = None
    if args.plot is not None:
        plot = _plot_path(args.plot)
        _writable_file(str(plot), "--plot")
    if args.save is not None:
        try:
            save = result_file_path(Path(args.save).expanduser())
        except IsADirectoryError:
            raise UsageError(f"--save {args.save!r} is a folder; give a file name") from None
        _writable_file(str(save), "--save")
    if args.cache is not None:
        # the folder the studies' --cache names: the CMS bases in its cms/ (as for `run`;
        # one that cannot be written only keeps a new basis in memory, with a warning)
        cache_dir = Path(args.cache).expanduser()
        if cache_dir.exists() and not cache_dir.is_dir():
            raise UsageError(f"--cache {args.cache!r} is a file, not a folder")
        os.environ["FLM_EXU_CACHE"] = str(cache_dir)
    # The models check their settings against the run (step, step count, hub inertia) as
    # simulate starts and report a failed solve in the result, never by an exception: so a
    # ValueError or TypeError out of it is the input's; after it, anything is a bug.
    from .results import ValidityWarning

    with warnings.catch_warnings():     # the summary below says FAILED and why
        warnings.simplefilter("ignore", ValidityWarning)
        result = simulate(args.model, params, drive, args.t_end, settings or None)
    phase.working = True
    for line in _summary(args.model, result):
        print(line)
    if plot is not None and len(result.t):
        result.plot(plot)
        print(f"  figure written to {plot}")
    elif plot is not None:
        print(f"  no figure written to {plot}: the run has no valid samples")
    if save is not None:
        print(f"  result written to {result.save(save)}")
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
    phase = _Phase()
    try:
        args = _parser().parse_args(argv)
        if args.command == "list":
            code = _cmd_list()
        elif args.command == "run":
            from .study import _sigterm_raises

            # SIGTERM raises StudyInterrupted in the run and in the report alike
            with _sigterm_raises():
                code = _cmd_run(args, phase)
        else:
            code = _cmd_simulate(args, phase)
        sys.stdout.flush()              # a closed pipe shows here, inside the handler below
        return code
    except BrokenPipeError:
        return _stdout_closed()
    except UsageError as exc:
        print(f"flm-study: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except _INPUT_ERRORS as exc:
        if phase.working:               # not the input: the work went wrong
            if _debug():
                raise
            return _internal_error(exc)
        print(f"flm-study: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:    # Ctrl-C, or StudyInterrupted (SIGTERM)
        signum = int(getattr(exc, "signum", signal.SIGINT))
        how = ("interrupted" if signum == signal.SIGINT
               else f"stopped by {signal.Signals(signum).name}")
        command = sys.argv[1:2] if argv is None else argv[:1]
        tail = "; finished cases are cached, run again to resume" if command == ["run"] else ""
        print(f"flm-study: {how}{tail}", file=sys.stderr)
        return 128 + signum
    except Exception as exc:  # a bug, not the input: say so in one line, traceback on request
        if _debug():
            raise
        return _internal_error(exc)


def _debug() -> bool:
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _internal_error(exc: BaseException) -> int:
    """One line for an exception after the input checks (exit 3). An OSError there (a full
    disk, a folder removed meanwhile) is the environment's, not a bug: said without asking
    for a report."""
    hint = f"run with {DEBUG_ENV}=1 for the traceback"
    if isinstance(exc, OSError):
        print(f"flm-study: error: {_one_line(exc)} ({hint})", file=sys.stderr)
    else:
        print(f"flm-study: internal error: {type(exc).__name__}: {_one_line(exc)} ({hint}, "
              f"and please report it)", file=sys.stderr)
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
