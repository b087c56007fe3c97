"""Command line: ``flm-study list | run STUDY | simulate``.

Bad input gives one clear line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """A problem with what the user asked for (reported as one line, exit 2)."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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


def _writable(folder: Path) -> Path:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"output folder {str(folder)!r} is not writable ({exc.strerror})")
    return folder


def _cmd_run(args) -> int:
    from .registry import MODELS
    from .study import ResultCache, load_study, run_cases

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be >= 1")
    study = load_study(args.study)
    models = None
    if args.models:
        models = [m.strip() for m in args.models.split(",")]
        unknown = [m for m in models if m not in MODELS]
        if unknown:
            raise UsageError(f"unknown model(s) {', '.join(unknown)}; valid: {', '.join(MODELS)}")
    out = _writable(Path(args.out))
    cache = ResultCache(Path(args.cache) / "results") if args.cache else ResultCache()
    cases = study.cases(coarse=args.coarse, models=models)
    run = run_cases(cases, jobs=args.jobs, scheduler=args.scheduler, cache=cache,
                    fresh=args.fresh, progress=not args.quiet)
    print(run.summary())
    study.report(run, out, coarse=args.coarse)
    print(f"report written to {out / 'REPORT.md'}")
    return 1 if run.failures else 0


def _cmd_simulate(args) -> int:
    import dataclasses

    from .drives import BangBang
    from .params import LinkParams
    from .registry import simulate

    params = LinkParams.from_preset(args.preset)
    changes = {f.name: getattr(args, f.name) for f in dataclasses.fields(LinkParams)
               if getattr(args, f.name, None) is not None}
    params = params.replace(**changes)
    settings = {}
    for item in args.setting:
        if "=" not in item:
            raise UsageError(f"--setting {item!r}: expected NAME=VALUE")
        name, value = item.split("=", 1)
        settings[name.strip()] = _parse_value(value.strip())
    if args.plot:
        _writable(Path(args.plot).resolve().parent)
    result = simulate(args.model, params, BangBang(amplitude=args.amplitude), args.t_end,
                      settings or None)
    status = "ok" if result.success else "FAILED"
    print(f"{args.model}: {status}, {result.message}")
    print(f"  final hub angle {result.hub_angle[-1]:.6f} rad, max {result.hub_angle.max():.6f} "
          f"rad, max |tip deflection| {1e3 * abs(result.tip_deflection).max():.3f} mm")
    print(f"  energy residual {result.relative_energy_residual:.2e} of max input work, "
          f"wall time {result.wall_time:.3f} s (real-time factor {result.real_time_factor:.1f})")
    if args.plot:
        result.plot(args.plot)
        print(f"  figure written to {args.plot}")
    if args.save:
        print(f"  result written to {result.save(args.save)}")
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flm-study`` console script."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            return _cmd_list()
        if args.command == "run":
            return _cmd_run(args)
        return _cmd_simulate(args)
    except (UsageError, ValueError, TypeError, FileNotFoundError) as exc:
        print(f"flm-study: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flm-study: interrupted; finished cases are cached, run again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
