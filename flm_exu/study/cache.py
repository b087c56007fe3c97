"""The on-disk result cache: one ``.npz`` per case key, written atomically, used only for
the case stored in it; nothing in it is ever unpickled."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

# results and CMS bases share one folder, by one rule
from .._files import default_cache_dir
from ..results import ResultFileError, SimulationResult, load_result_and_metadata
from .cases import Case
from .errors import StudyError


class ResultCache:
    """Finished results on disk, one ``.npz`` per case key (atomic writes).

    A file is used only if it reads back as a valid result whose stored case (model,
    parameters, drive, end time, settings, versions) is the case asked for; anything else is a
    miss, and the file is left alone until :meth:`save` replaces it atomically (a file that
    cannot be read now, e.g. another user's, is never deleted). Nothing is unpickled.
    """

    def __init__(self, folder: str | os.PathLike | None = None):
        self.folder = Path(folder) if folder is not None else default_cache_dir() / "results"

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def load(self, key: str, case: Case | None = None) -> SimulationResult | None:
        """The stored result, or None if missing, unreadable or (given ``case``) another
        case's; see :meth:`lookup` for the reason."""
        return self.lookup(key, case)[0]

    def lookup(self, key: str, case: Case | None = None) -> tuple[SimulationResult | None, str]:
        """``(result, "")``, or ``(None, reason)``: reason is empty for a plain miss (no file)
        and otherwise says why the file was not used."""
        path = self.path(key)
        try:
            if not path.is_file():
                return None, ""
            result, meta = load_result_and_metadata(path)
        except ResultFileError as exc:
            return None, str(exc)
        except OSError as exc:
            return None, f"{path}: cannot be read ({exc.strerror or exc})"
        if case is not None:
            stored = (meta.get("annotations") or {}).get("case")
            if not isinstance(stored, dict):
                return None, f"{path}: written without its case (not by this runner)"
            want = case.payload()
            differ = sorted(k for k in set(want) | set(stored) if stored.get(k) != want.get(k))
            if differ:
                return None, (f"{path}: holds another case's result ({', '.join(differ)} "
                              "differ): copied or renamed?")
            # and the result itself must be what its stored case says
            versions = {k: result.versions.get(k) for k in want["versions"]}
            own = {"model": result.model, "drive": result.drive, "settings": result.settings,
                   "params": result.params.to_dict() if result.params else None,
                   "versions": versions}
            own = json.loads(json.dumps(own, sort_keys=True, default=str))
            differ = sorted(k for k in own if own[k] != want[k])
            if differ:
                return None, (f"{path}: its result does not match its stored case "
                              f"({', '.join(differ)} differ)")
            end = float(result.t[-1]) if len(result.t) else -1.0
            if result.success and abs(end - case.t_end) > 1e-9 * max(1.0, case.t_end):
                # a run that succeeded reached its end time: this one says success but stops
                return None, (f"{path}: says success but ends at t = {end:g} s, not at its "
                              f"case's t_end = {case.t_end:g} s")
        return result, ""

    def save(self, key: str, result: SimulationResult, case: Case | None = None) -> Path:
        """Store ``result`` under ``key``, with ``case``'s payload (checked on load)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        annotations = {"case": case.payload()} if case is not None else None
        return result.save(self.path(key), annotations=annotations)

    def check_writable(self) -> None:
        """Raise :class:`StudyError` unless results can be stored here (the folder is made
        if missing). :func:`run_cases` calls it before simulating anything."""
        folder = self.folder
        try:
            if folder.exists() and not folder.is_dir():
                raise NotADirectoryError(0, "it is a file, not a folder")
            folder.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=folder, prefix=".write_test.", suffix=".tmp")
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise StudyError(
                f"result cache folder {str(folder)!r} cannot be written "
                f"({exc.strerror or exc}); give a writable folder with --cache or "
                "$FLM_EXU_CACHE") from None

