"""A study's case: one run (model, parameters, drive, end time, settings) and its key.

:meth:`Case.key` hashes everything that determines the result (including the package and
Exudyn versions); :meth:`Case.payload` is that data, stored with a cached result so that a
file is used only for its own case.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from dataclasses import dataclass, field
from typing import Any

from .. import _checks
from ..checks.validity import CHECK_NAMES
from ..drives import BangBang, Drive, drive_from_dict
from ..models.registry import get_model, simulate
from ..params import LinkParams
from ..results import SimulationResult, ValidityWarning, package_versions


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
    expected_failure : str
        The check the study expects to fail this run (``stats["failed_check"]``, see
        :func:`flm_exu.checks.validity.finalize`: "stiffening", "divergence", ...), empty if it
        should succeed. Not part of the key: it is what the study expects, not what
        determines the result. See :class:`RunReport` for how it is judged.
    """

    model: str
    params: LinkParams
    drive: Drive = field(default_factory=BangBang)
    t_end: float = 1.0
    settings: tuple = ()
    group: str = ""
    tags: tuple = ()
    expected_failure: str = ""

    def __post_init__(self) -> None:
        get_model(self.model)
        _check_drive(self.drive)
        _checks.real("Case", "t_end", self.t_end, low=0.0, low_open=True, unit="s")
        if isinstance(self.settings, dict):
            object.__setattr__(self, "settings", tuple(sorted(self.settings.items())))
        if isinstance(self.tags, dict):
            object.__setattr__(self, "tags", tuple(self.tags.items()))
        if self.expected_failure and self.expected_failure not in CHECK_NAMES:
            raise ValueError(f"Case.expected_failure {self.expected_failure!r} is not a "
                             f"check; valid: {', '.join(CHECK_NAMES)}")

    @property
    def settings_dict(self) -> dict:
        return dict(self.settings)

    def payload(self) -> dict:
        """Everything that determines the result, as JSON data: model, params, drive, t_end,
        full settings (defaults included) and the flm_exu and Exudyn versions. The cache key
        hashes it and a cached file stores it, so that a file is used only for its own case."""
        full_settings = dataclasses.asdict(get_model(self.model).make_settings(self.settings_dict))
        versions = package_versions()
        payload = {"model": self.model, "params": self.params.to_dict(),
                   "drive": self.drive.to_dict(), "t_end": self.t_end,
                   "settings": full_settings,
                   "versions": {k: versions[k] for k in ("flm_exu", "exudyn")}}
        # through JSON once, so that it compares equal to what a file gives back
        return json.loads(json.dumps(payload, sort_keys=True, default=str))

    def key(self) -> str:
        """Hash of everything that determines the result (see :meth:`payload`)."""
        text = json.dumps(self.payload(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def label(self) -> str:
        tags = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in self.tags)
        return f"{self.group}:{self.model}" + (f"[{tags}]" if tags else "")

    def run(self) -> SimulationResult:
        # the runner reports failed cases itself (and a study may expect them)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ValidityWarning)
            return simulate(self.model, self.params, self.drive, self.t_end,
                            self.settings_dict)


def _check_drive(drive: Any) -> None:
    """A case's drive must be plain data that :func:`drive_from_dict` rebuilds exactly: the
    cache key and the stored metadata are made from ``to_dict()``, and a drive that holds
    code (``CallableMotion``, a feedback law) would share one key among different inputs."""
    if not isinstance(drive, Drive):
        raise TypeError(f"Case.drive must be a Drive, got {type(drive).__name__}")
    try:
        rebuilt = drive_from_dict(drive.to_dict())
    except Exception:           # whatever stops the rebuild, the drive is not data
        rebuilt = None
    if type(rebuilt) is not type(drive) or rebuilt != drive:
        raise TypeError(
            f"Case.drive: a {type(drive).__name__} cannot be rebuilt from its to_dict() "
            f"({drive.to_dict()!r}), so its cached result could be mistaken for another "
            "input's. In a study use a drive made of data: BangBang, TabulatedTorque "
            "(sample a torque history into it) or SpinUp; for any other drive call "
            "flm_exu.simulate directly (no cache).")


def _run_one(case: Case) -> tuple[SimulationResult | None, str]:
    """Run one case; never raises (the message of an exception is returned instead)."""
    try:
        return case.run(), ""
    except Exception as exc:  # a case's failure must not stop the others
        return None, f"{type(exc).__name__}: {exc}"
