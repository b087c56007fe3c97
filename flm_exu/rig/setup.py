"""What a rig adds to the link: its current-driven motor, the controller's clip, its encoder.

A :class:`RigSetup` is read from a preset's ``[rig]`` table (``quanser_2dsfl_stage1.toml``)
or made by hand for another rig; :func:`flm_exu.rig.simulate_runs` uses it to turn a rig
controller's current command into the models' motor torque and to quantise the hub angle the
controller reads as the rig's encoder does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

from .. import _checks

__all__ = ["RigSetup"]

_OWNER = "RigSetup"


@dataclass(frozen=True)
class RigSetup:
    """The rig's actuator and sensor chain (SI units). The defaults are the Quanser stage 1's
    (its preset's ``[rig]`` table); a preset of your own rig must state every field.

    Parameters
    ----------
    torque_per_ampere : float
        Joint torque per ampere of current command at the drive output [N m/A], > 0 (the
        Quanser stage 1: 0.75 · Kt 0.119 N m/A · gear 100 = 8.925). The models' motor
        torque at the rotor is this divided by the gear ratio.
    current_limit : float
        The command's clip [A], > 0 (the stage-1 LQG block: 0.6 A).
    encoder_counts : int or None
        Encoder counts per motor revolution (4096): the controller reads the hub angle
        rounded to 2π/(counts · gear ratio); None: unquantised.
    deflection_filter : tuple (frequency [Hz], damping ratio [-]) or None
        The second-order low-pass the strain signal passes before it is logged and read by
        the controller (the Quanser's: 2 Hz, 0.9; see :mod:`flm_exu.rig.simulate` for how the
        data show it); None: the raw deflection angle.
    controller_reads : {"logged", "raw"}
        Which deflection signal the controller reads: the logged (filtered) one, or the
        raw one before the filter.
    """

    torque_per_ampere: float = 8.925
    current_limit: float = 0.6
    encoder_counts: int | None = 4096
    deflection_filter: tuple | None = (2.0, 0.9)
    controller_reads: str = "logged"

    def __post_init__(self) -> None:
        for name in ("torque_per_ampere", "current_limit"):
            unit = "N m/A" if name == "torque_per_ampere" else "A"
            object.__setattr__(self, name, _checks.real(_OWNER, name, getattr(self, name),
                                                        low=0.0, low_open=True, high=1e6,
                                                        unit=unit))
        if self.encoder_counts is not None:
            object.__setattr__(self, "encoder_counts", _checks.integer(
                _OWNER, "encoder_counts", self.encoder_counts, low=1, high=1 << 40))
        if self.controller_reads not in ("logged", "raw"):
            raise ValueError(f"{_OWNER}.controller_reads = {self.controller_reads!r}: valid "
                             f"'logged' or 'raw'")
        if isinstance(self.deflection_filter, str) and \
                self.deflection_filter.strip().lower() == "none":
            object.__setattr__(self, "deflection_filter", None)
        if self.deflection_filter is not None:
            try:
                frequency, damping = self.deflection_filter
            except (TypeError, ValueError):
                raise TypeError(f"{_OWNER}.deflection_filter must be (frequency [Hz], damping "
                                f"ratio), or None (\"none\" in a TOML file) for an unfiltered "
                                f"signal, got {self.deflection_filter!r}") from None
            object.__setattr__(self, "deflection_filter", (
                _checks.real(_OWNER, "deflection_filter[0]", frequency, low=1e-3,
                             high=1e6, unit="Hz"),
                _checks.real(_OWNER, "deflection_filter[1]", damping, low=0.0,
                             low_open=True, high=10.0)))

    def encoder_step(self, gear_ratio: float) -> float | None:
        """The hub angle's resolution at the joint [rad] (None: unquantised)."""
        if self.encoder_counts is None:
            return None
        return 2.0 * math.pi / (self.encoder_counts * gear_ratio)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_preset(cls, name: str | Path) -> "RigSetup":
        """The ``[rig]`` table of a preset (name or TOML path; read as untrusted input like
        :meth:`flm_exu.LinkParams.from_preset`); ValueError naming the file if it has none
        or a field is unknown or out of range."""
        from ..params import read_preset

        path, data = read_preset(name)
        table = data.get("rig")
        required = ("torque_per_ampere", "current_limit", "encoder_counts",
                    "deflection_filter")
        if not isinstance(table, dict):
            raise ValueError(f"preset {path}: no [rig] table: give {', '.join(required)} "
                             f"(and optionally controller_reads), or pass setup=RigSetup(...)")
        known = set(required) | {"controller_reads"}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ValueError(f"preset {path}: [rig] has unknown field(s) {unknown}; valid: "
                             f"{', '.join(sorted(known))}")
        missing = [k for k in required if k not in table]
        if missing:
            # a rig's own file states its chain: no Quanser value is filled in unasked
            raise ValueError(f"preset {path}: [rig] lacks {', '.join(missing)} (write "
                             f"encoder_counts = \"none\" or deflection_filter = \"none\" for "
                             f"none)")
        table = dict(table)
        if isinstance(table.get("encoder_counts"), str) and \
                table["encoder_counts"].strip().lower() == "none":
            table["encoder_counts"] = None
        if isinstance(table.get("deflection_filter"), list):
            table["deflection_filter"] = tuple(table["deflection_filter"])
        try:
            return cls(**table)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"preset {path}: {exc}") from None
