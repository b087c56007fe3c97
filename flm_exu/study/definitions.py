"""Study definitions: ``studies/NAME.toml`` (groups of cases, expected failures) and the
report script ``studies/NAME.py`` beside it, and the markdown tables the reports write."""

from __future__ import annotations

import importlib.util
import itertools
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from ..checks.validity import CHECK_NAMES
from ..drives import drive_from_dict
from ..models.registry import MODELS
from ..params import LinkParams, package_data_dir
from .cases import Case
from .errors import StudyError
from .summary import RunReport


def _studies_dir() -> Path:
    return package_data_dir("studies")


def available_studies() -> dict[str, str]:
    """Study names and their one-line descriptions."""
    out = {}
    for path in sorted(_studies_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out[path.stem] = tomllib.load(fh).get("description", "")
    return out


def available_reports() -> dict[str, str]:
    """Study names and the report file each writes (its definition's ``report``, default
    REPORT.md)."""
    out = {}
    for path in sorted(_studies_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out[path.stem] = str(tomllib.load(fh).get("report", "REPORT.md"))
    return out


@dataclass
class Study:
    """A study: its definition (TOML data) and its report script."""

    name: str
    definition: dict
    script_path: Path
    _script: Any = field(default=None, init=False, repr=False, compare=False)

    def script(self):
        """The report script as a module (loaded once)."""
        if self._script is None:
            spec = importlib.util.spec_from_file_location(f"flm_exu_study_{self.name}",
                                                          self.script_path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            self._script = module
        return self._script

    def models(self) -> list[str]:
        """The models the study runs where a group says "all" (its default): the
        definition's top-level ``models`` list, or, without one, every registered model.

        The shipped studies name theirs, so that a model added to the registry does not
        join them (and change their reports) unasked.
        """
        models = self.definition.get("models")
        if models is None:
            return list(MODELS)
        if (not isinstance(models, list) or not models
                or any(not isinstance(m, str) or m not in MODELS for m in models)):
            raise StudyError(f"study {self.name!r}: models must be a non-empty list of "
                             f"{', '.join(MODELS)}, got {models!r}")
        return list(dict.fromkeys(models))

    def report_models(self) -> tuple[str, ...]:
        """The models the report cannot do without (the script's ``REPORT_MODELS``, empty if
        it draws whatever models were run): a run restricted to other models is refused
        before any case runs."""
        return tuple(getattr(self.script(), "REPORT_MODELS", ()))

    def check_models(self, models: Iterable[str] | None) -> None:
        """Raise :class:`StudyError` if ``models`` (None: all) lacks a model the report
        needs; the message names them."""
        if models is None:
            return
        models = list(models)
        missing = [m for m in self.report_models() if m not in models]
        if missing:
            needed = self.report_models()
            raise StudyError(
                f"the {self.name} study's report needs the model{'s' if len(needed) > 1 else ''}"
                f" {', '.join(needed)}, and the models asked for ({', '.join(models) or 'none'})"
                f" lack {', '.join(missing)}: add {'them' if len(missing) > 1 else 'it'}, or "
                "run all models")

    def cases(self, coarse: bool = False, models: Iterable[str] | None = None) -> list[Case]:
        """Expand the definition's groups into cases.

        ``coarse`` applies the definition's ``[coarse]`` table (cheaper settings and shorter
        sweeps) for CI. A ``[checks]`` table (per model, like ``[settings]``) holds validity
        settings merged into every case of that model, apart from the numerical settings
        a report may reuse (e.g. for natural frequencies). ``models`` restricts the cases to
        these registry names (each once; see :meth:`report_models` for those the report
        needs).
        """
        d = self.definition
        # each model once, in the order given ("amm,amm" is amm)
        all_models = list(dict.fromkeys(models)) if models is not None else self.models()
        coarse_table = d.get("coarse", {}) if coarse else {}
        expected = self.expected_failures()        # checked, before any case is made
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
                settings = {**d.get("checks", {}).get(model, {}),
                            **d.get("settings", {}).get(model, {}),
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
                                    settings=case_settings, group=name, tags=tags,
                                    expected_failure=self._expected_failure(
                                        expected, name, model, dict(tags))))
        return out

    def expected_failures(self) -> list[dict]:
        """The definition's ``[[expected_failures]]``, checked: each a table of ``groups``
        (names or shell patterns, e.g. "kane_models_*"), optional ``models`` (default all),
        optional ``tags`` (values a case's tags must have, e.g. ``{ geometric_stiffening =
        false }``), the ``check`` expected to fail the run (a name of
        :data:`flm_exu.checks.validity.CHECK_NAMES`) and ``why`` (for the reader). Raises
        :class:`StudyError` naming the entry and the field for anything else."""
        entries = self.definition.get("expected_failures", [])
        where = f"studies/{self.name}.toml [[expected_failures]]"
        if not isinstance(entries, list):
            raise StudyError(f"{where}: must be an array of tables")
        known = {"groups", "models", "tags", "check", "why"}
        for i, entry in enumerate(entries, 1):
            at = f"{where} entry {i}"
            if not isinstance(entry, dict):
                raise StudyError(f"{at}: must be a table")
            unknown = sorted(set(entry) - known)
            if unknown:
                raise StudyError(f"{at}: unknown field(s) {', '.join(unknown)}; valid: "
                                 f"{', '.join(sorted(known))}")
            groups = entry.get("groups")
            if (not isinstance(groups, list) or not groups
                    or not all(isinstance(g, str) and g for g in groups)):
                raise StudyError(f"{at}: groups must be a non-empty list of group names or "
                                 "patterns")
            models = entry.get("models", self.models())
            if not isinstance(models, list) or any(m not in MODELS for m in models):
                raise StudyError(f"{at}: models must be a list of {', '.join(MODELS)}, got "
                                 f"{models!r}")
            if not isinstance(entry.get("tags", {}), dict):
                raise StudyError(f"{at}: tags must be a table of tag values")
            if entry.get("check") not in CHECK_NAMES:
                raise StudyError(f"{at}: check {entry.get('check')!r} is not a check's "
                                 f"name; valid: {', '.join(CHECK_NAMES)}")
        return entries

    def _expected_failure(self, entries: list, group: str, model: str, tags: dict) -> str:
        """The check ``entries`` (:meth:`expected_failures`) expect to fail the case of
        ``group``, ``model`` and ``tags`` ("" if none)."""
        import fnmatch

        for entry in entries:
            if (any(fnmatch.fnmatchcase(group, g) for g in entry["groups"])
                    and model in entry.get("models", self.models())
                    and all(k in tags and tags[k] == v
                            for k, v in entry.get("tags", {}).items())):
                return entry["check"]
        return ""

    def report(self, run: RunReport, out_dir: Path, coarse: bool = False) -> list[Path]:
        """Run the study's script: figures, CSV and REPORT.md into ``out_dir``.

        Raises :class:`StudyError` (before drawing anything) if the run lacks a model the
        report needs (:meth:`report_models`)."""
        self.check_models(dict.fromkeys(case.model for case in run.cases))
        return self.script().report(self, run, Path(out_dir), coarse=coarse)


_STUDY_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]*")


def load_study(name: str) -> Study:
    """The shipped study ``NAME``: its definition ``NAME.toml`` and script ``NAME.py`` in the
    package's studies folder.

    A name is a name: one with a path in it (``../x/s``) is refused, since loading a study
    runs its script. A study of your own is loaded with :func:`load_study_file`, which says
    so explicitly.
    """
    if not isinstance(name, str) or not _STUDY_NAME.fullmatch(name) \
            or name not in available_studies():
        raise ValueError(f"unknown study {name!r}; available studies: "
                         f"{', '.join(available_studies()) or 'none'} (a study of your own: "
                         f"flm_exu.study.load_study_file(path))")
    return load_study_file(_studies_dir() / f"{name}.toml")


def load_study_file(path: str | os.PathLike) -> Study:
    """A study from a definition file of your own, ``path`` (``.toml``), and the script of the
    same name beside it (``.py``), which is executed when the study runs: load only studies
    you trust."""
    path = Path(path)
    if path.suffix != ".toml" or not path.is_file():
        raise ValueError(f"study definition {str(path)!r}: not an existing .toml file")
    try:
        with open(path, "rb") as fh:
            definition = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, RecursionError, UnicodeDecodeError) as exc:
        raise ValueError(f"study definition {str(path)!r}: not a valid TOML file "
                         f"({type(exc).__name__})") from None
    script = path.with_suffix(".py")
    if not script.is_file():
        raise ValueError(f"study {path.stem!r} has no script {script.name} beside its "
                         f"definition")
    return Study(name=path.stem, definition=definition, script_path=script)


def markdown_table(frame, floatfmt: str = ".4g", index: bool = False) -> str:
    """A pandas DataFrame as a markdown table for the studies' reports (pandas' own
    ``to_markdown`` needs the optional tabulate); pipes in cells are escaped."""
    import numpy as np

    frame = frame.reset_index() if index else frame
    cell = lambda v: (format(v, floatfmt) if isinstance(v, (float, np.floating))  # noqa: E731
                      else str(v).replace("|", "\\|"))
    head = "| " + " | ".join(cell(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    rows = ["| " + " | ".join(cell(v) for v in row) + " |"
            for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *rows])
