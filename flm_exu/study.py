"""Studies: lists of cases, a result cache, and parallel execution.

A :class:`Case` is one run: model name, parameters, drive, end time and settings. Its
:meth:`Case.key` hashes everything that determines the result (including the package and
Exudyn versions), and the :class:`ResultCache` stores each finished result under that key with
an atomic write, so a re-run computes only what is missing and an interrupted study resumes
where it stopped. :func:`run_cases` executes the missing cases on local processes or, given a
scheduler address, on a Dask distributed cluster, with a progress bar; failures are collected
and the other cases still finish.

A study definition is data, ``studies/NAME.toml`` (groups of cases), plus a small script
``studies/NAME.py`` with ``report(run, out_dir)`` that turns the results into figures and
tables. The runner looks models up by name in the registry and never branches on them.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import importlib.util
import itertools
import json
import multiprocessing
import os
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .drives import BangBang, Drive, drive_from_dict
from .params import LinkParams, package_data_dir
from .registry import MODELS, get_model, simulate
from .results import SimulationResult, package_versions

__all__ = ["Case", "ResultCache", "RunReport", "run_cases", "Study", "load_study",
           "available_studies", "default_cache_dir"]


def default_cache_dir() -> Path:
    """``$FLM_EXU_CACHE`` or ``~/.cache/flm_exu`` (outside git)."""
    return Path(os.environ.get("FLM_EXU_CACHE", Path.home() / ".cache" / "flm_exu"))


@dataclass(frozen=True)
class Case:
    """One simulation of a study.

    Parameters
    ----------
    model : str
        Registry name.
    params : LinkParams
    drive : Drive
        Must be rebuildable from its ``to_dict()`` (not a ``CallableMotion``).
    t_end : float
        End time [s].
    settings : tuple of (name, value)
        Changes to the model's default settings (a dict is accepted and frozen).
    group : str
        The figure or table the case belongs to.
    tags : tuple of (name, value)
        What varies within the group (e.g. ``(("payload_mass", 0.05),)``), for labels.
    """

    model: str
    params: LinkParams
    drive: Drive = field(default_factory=BangBang)
    t_end: float = 1.0
    settings: tuple = ()
    group: str = ""
    tags: tuple = ()

    def __post_init__(self) -> None:
        get_model(self.model)
        if isinstance(self.settings, dict):
            object.__setattr__(self, "settings", tuple(sorted(self.settings.items())))
        if isinstance(self.tags, dict):
            object.__setattr__(self, "tags", tuple(self.tags.items()))

    @property
    def settings_dict(self) -> dict:
        return dict(self.settings)

    def key(self) -> str:
        """Hash of everything that determines the result."""
        full_settings = dataclasses.asdict(get_model(self.model).make_settings(self.settings_dict))
        versions = package_versions()
        payload = {"model": self.model, "params": self.params.to_dict(),
                   "drive": self.drive.to_dict(), "t_end": self.t_end,
                   "settings": full_settings,
                   "versions": {k: versions[k] for k in ("flm_exu", "exudyn")}}
        text = json.dumps(payload, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def label(self) -> str:
        tags = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in self.tags)
        return f"{self.group}:{self.model}" + (f"[{tags}]" if tags else "")

    def run(self) -> SimulationResult:
        return simulate(self.model, self.params, self.drive, self.t_end, self.settings_dict)


class ResultCache:
    """Finished results on disk, one ``.npz`` per case key (atomic writes)."""

    def __init__(self, folder: str | os.PathLike | None = None):
        self.folder = Path(folder) if folder is not None else default_cache_dir() / "results"

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def load(self, key: str) -> SimulationResult | None:
        """The stored result, or None if missing; an unreadable file is removed."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            return SimulationResult.load(path)
        except Exception:  # a damaged file is not a result: drop it so that it is recomputed
            path.unlink(missing_ok=True)
            return None

    def save(self, key: str, result: SimulationResult) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        result.save(self.path(key))


@dataclass
class RunReport:
    """What :func:`run_cases` did."""

    cases: list
    results: dict                      # key -> SimulationResult (computed or cached)
    computed: list = field(default_factory=list)
    cached: list = field(default_factory=list)
    failures: list = field(default_factory=list)   # (case, message)
    wall_time: float = 0.0

    def result(self, case: Case) -> SimulationResult | None:
        return self.results.get(case.key())

    def select(self, group: str | None = None, model: str | None = None, **tags) -> list:
        """(case, result) pairs of a group/model/tag selection, in case order."""
        out = []
        for case in self.cases:
            if group is not None and case.group != group:
                continue
            if model is not None and case.model != model:
                continue
            if any(dict(case.tags).get(k) != v for k, v in tags.items()):
                continue
            result = self.results.get(case.key())
            if result is not None:
                out.append((case, result))
        return out

    def summary(self) -> str:
        lines = [f"{len(self.cases)} cases: {len(self.computed)} computed, "
                 f"{len(self.cached)} from cache, {len(self.failures)} failed "
                 f"({self.wall_time:.1f} s)"]
        lines += [f"  FAILED {case.label()}: {message}" for case, message in self.failures]
        return "\n".join(lines)


def _run_one(case: Case) -> tuple[SimulationResult | None, str]:
    """Run one case; never raises (the message of an exception is returned instead)."""
    try:
        return case.run(), ""
    except Exception as exc:  # a case's failure must not stop the others
        return None, f"{type(exc).__name__}: {exc}"


def run_cases(cases: Iterable[Case], *, jobs: int | None = None, scheduler: str | None = None,
              cache: ResultCache | None = None, fresh: bool = False,
              progress: bool = True) -> RunReport:
    """Run the cases that are not in the cache; return all results.

    Parameters
    ----------
    cases : iterable of Case
    jobs : int, optional
        Local worker processes (default: the number of cores); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run the cases on
        instead of local processes.
    cache : ResultCache, optional
        Where results are stored (default under :func:`default_cache_dir`).
    fresh : bool
        Recompute every case, ignoring (and replacing) cached results.
    progress : bool
        Show a progress bar (cases done, time left).
    """
    start = time.perf_counter()
    cases = list(cases)
    cache = cache or ResultCache()
    report = RunReport(cases=cases, results={})
    todo: dict[str, Case] = {}
    for case in cases:
        key = case.key()
        if key in report.results or key in todo:
            continue
        stored = None if fresh else cache.load(key)
        if stored is not None and stored.success:
            report.results[key] = stored
            report.cached.append(key)
        else:
            todo[key] = case

    def finish(key: str, result: SimulationResult | None, message: str) -> None:
        if result is None:
            report.failures.append((todo[key], message))
            return
        report.results[key] = result
        report.computed.append(key)
        if result.success:
            cache.save(key, result)    # a failed run is not cached: it is retried next time
        else:
            report.failures.append((todo[key], result.message))

    bar = _progress_bar(len(todo), progress)
    if scheduler:
        from dask.distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = {client.submit(_run_one, case, pure=False): key
                       for key, case in todo.items()}
            for future in as_completed(futures):
                finish(futures[future], *future.result())
                bar.update(1)
    elif (jobs or os.cpu_count() or 1) <= 1 or len(todo) <= 1:
        for key, case in todo.items():
            finish(key, *_run_one(case))
            bar.update(1)
    else:
        # spawn: fresh interpreters, no inherited Exudyn or BLAS state
        context = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=jobs or os.cpu_count(),
                                    mp_context=context) as pool:
            futures = {pool.submit(_run_one, case): key for key, case in todo.items()}
            for future in cf.as_completed(futures):
                finish(futures[future], *future.result())
                bar.update(1)
    bar.close()
    report.wall_time = time.perf_counter() - start
    return report


def _progress_bar(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled or total == 0, unit="case",
                desc="simulating", dynamic_ncols=True)


# --------------------------------------------------------------------------------- studies
def _studies_dir() -> Path:
    return package_data_dir("studies")


def available_studies() -> dict[str, str]:
    """Study names and their one-line descriptions."""
    out = {}
    for path in sorted(_studies_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out[path.stem] = tomllib.load(fh).get("description", "")
    return out


@dataclass
class Study:
    """A study: its definition (TOML data) and its report script."""

    name: str
    definition: dict
    script_path: Path

    def cases(self, coarse: bool = False, models: Iterable[str] | None = None) -> list[Case]:
        """Expand the definition's groups into cases.

        ``coarse`` applies the definition's ``[coarse]`` table (cheaper settings and shorter
        sweeps) for CI. ``models`` restricts ``models = "all"`` to these registry names.
        """
        d = self.definition
        all_models = list(models) if models is not None else list(MODELS)
        coarse_table = d.get("coarse", {}) if coarse else {}
        out = []
        for group in d.get("groups", []):
            name = group["name"]
            over = coarse_table.get("groups", {}).get(name, {})
            group = {**group, **over}
            chosen = group.get("models", "all")
            chosen = all_models if chosen == "all" else [m for m in chosen if m in all_models]
            presets = group.get("presets", [group.get("preset", d.get("preset", "paper_table1"))])
            drive = drive_from_dict(group.get("drive", d.get("drive", {"type": "BangBang"})))
            t_end = float(group.get("t_end", d.get("t_end", 1.0)))
            vary = group.get("vary", {})
            vary_settings = group.get("vary_settings", {})
            for preset, model in itertools.product(presets, chosen):
                base = LinkParams.from_preset(preset).replace(**group.get("params", {}))
                settings = {**d.get("settings", {}).get(model, {}),
                            **coarse_table.get("settings", {}).get(model, {}),
                            **group.get("settings", {}).get(model, {})}
                own_vary = vary_settings.get(model, {}) if vary_settings else {}
                names = list(vary) + list(own_vary)
                grids = [vary[k] for k in vary] + [own_vary[k] for k in own_vary]
                for values in itertools.product(*grids) if names else [()]:
                    changes = dict(zip(names, values))
                    params = base.replace(**{k: v for k, v in changes.items() if k in vary})
                    case_settings = {**settings,
                                     **{k: v for k, v in changes.items() if k in own_vary}}
                    tags = (("preset", preset),) if len(presets) > 1 else ()
                    tags += tuple(changes.items())
                    out.append(Case(model=model, params=params, drive=drive, t_end=t_end,
                                    settings=case_settings, group=name, tags=tags))
        return out

    def report(self, run: RunReport, out_dir: Path, coarse: bool = False) -> list[Path]:
        """Run the study's script: figures, CSV and REPORT.md into ``out_dir``."""
        spec = importlib.util.spec_from_file_location(f"flm_exu_study_{self.name}",
                                                      self.script_path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.report(self, run, Path(out_dir), coarse=coarse)


def load_study(name: str) -> Study:
    """The study ``studies/NAME.toml`` with its script ``studies/NAME.py``."""
    folder = _studies_dir()
    path = folder / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown study {name!r}; available studies: "
                         f"{', '.join(available_studies()) or 'none'}")
    with open(path, "rb") as fh:
        definition = tomllib.load(fh)
    script = folder / f"{name}.py"
    if not script.is_file():
        raise ValueError(f"study {name!r} has no script {script.name} beside its definition")
    return Study(name=name, definition=definition, script_path=script)
