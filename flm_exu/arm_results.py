"""The result of an arm's run (:class:`ArmResult`) and its energy record (:class:`ArmEnergy`).

What :func:`flm_exu.simulate` returns for an :class:`~flm_exu.arm.ArmParams`: per joint the
angles, rates and applied torques as (n_t, n) arrays, per link lists of the link's own
histories, the end effector's path and the energy balance with gravity's potential. Not yet
saved to or loaded from files (a single link's :class:`~flm_exu.results.SimulationResult`
is).
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .results import (Coverage, EnergyRecord, OutputNotVouched, SimulationError,
                      package_versions)

__all__ = ["ArmEnergy", "ArmResult"]


@dataclass
class ArmEnergy(EnergyRecord):
    """Energy histories of an arm [J], sampled at the result's times.

    Attributes
    ----------
    kinetic : ndarray
        Kinetic energy of all bodies (rotors, hubs, links, tip bodies).
    strain : ndarray
        Elastic strain energy of all links.
    joint : ndarray
        Energy in joint springs (joint 1's, the only one an arm may have yet; 0 when rigid).
    dissipated : ndarray
        Dissipated so far by friction, bearing and structural damping, all joints and links.
    input_work : ndarray
        Work done so far by all the joint drives, Σᵢ ∫ Gᵢ uᵢ q̇ᵢ dt.
    gravity : ndarray
        Gravity's potential Σ m g y (y = 0 at the base, g along −y); 0 without gravity.
    """

    gravity: np.ndarray = field(default_factory=lambda: np.zeros(0))

    FIELDS = ("kinetic", "strain", "joint", "dissipated", "input_work", "gravity")

    @property
    def mechanical(self) -> np.ndarray:
        """Kinetic + strain + joint + gravity's potential [J]."""
        return self.kinetic + self.strain + self.joint + self.gravity

    def scale(self, cut: int | None = None) -> float:
        """The energy the residual is measured against [J]: the peak |input work| plus the
        peak |change of gravity's potential| (over the first ``cut`` samples; all by
        default): the potential's datum is arbitrary, its change is not."""
        work = np.abs(np.asarray(self.input_work)[:cut])
        pot = np.asarray(self.gravity)[:cut]
        change = np.abs(pot - pot[0]) if len(pot) else pot
        return float(np.max(work, initial=0.0)) + float(np.max(change, initial=0.0))


@dataclass
class ArmResult:
    """Time histories of one run of an arm, SI units.

    Attributes
    ----------
    model : str
        Registry name of the model (``"ancf"``, ``"amm"``, ``"cms"``).
    t : ndarray
        (n_t,) output times [s].
    joint_angle, joint_rate : ndarray
        (n_t, n) joint angles qᵢ [rad] (relative, as ``ArmParams.joint_angles``: q₁ hub 1's
        angle from +x, qᵢ hub i's angle from the tangent of link i−1's tip) and their rates
        [rad/s].
    applied_torque : ndarray
        (n_t, n) the drives' torques uᵢ [N m] (motor side, as the drives give them: joint i
        gets Gᵢ uᵢ; the grid samples the integrator used).
    tip_deflection : list of ndarray
        Per link, (n_t,) transverse displacement of its tip in the frame turning with its hub
        [m] (relative to its joint).
    stations : list of ndarray
        Per link, (n_x,) positions along the undeformed link [m] (clamp 0 to tip Lᵢ).
    deflection : list of ndarray
        Per link, (n_t, n_x) transverse displacement at ``stations`` in the hub's frame [m]
        (last column: ``tip_deflection``).
    root_strain : list of ndarray
        Per link, (n_t,) bending strain at the clamp's surface, (thickness/2) κ(0) [-].
    end_effector : ndarray
        (n_t, 2) the last link's tip (the end of its cable), inertial frame [m].
    energy : ArmEnergy
        Energy histories [J]; ``energy.residual`` the balance's residual.
    success, message, wall_time, setup_time, params, settings, drive, stats, extra, versions
        As :class:`~flm_exu.results.SimulationResult` (``params`` the ArmParams, ``drive``
        the list of the drives' ``to_dict()``). ``extra``: per joint (n_t, n) arrays
        ``hub_angle`` (absolute φᵢ [rad]), ``bearing_torque``, ``friction_torque`` [N m];
        ``dissipated_structural`` [J] (n_t,).
    """

    model: str
    t: np.ndarray
    joint_angle: np.ndarray
    joint_rate: np.ndarray
    applied_torque: np.ndarray
    tip_deflection: list
    stations: list
    deflection: list
    root_strain: list
    end_effector: np.ndarray
    energy: ArmEnergy
    success: bool = True
    message: str = ""
    wall_time: float = 0.0
    setup_time: float = 0.0
    params: Any = None
    settings: Any = None
    drive: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    versions: dict = field(default_factory=package_versions)

    #: the (n_t, ...) arrays and per-link lists of (n_t, ...) arrays, cut together
    SERIES = ("t", "joint_angle", "joint_rate", "applied_torque", "end_effector")
    PER_LINK = ("tip_deflection", "deflection", "root_strain")
    #: Outputs the run's checks look at (divergence, each link's mesh on its tip, the
    #: energy balance): vouched for with the run over its returned part
    VOUCHED_WITH_RUN = ("joint_angle", "joint_rate", "applied_torque", "tip_deflection",
                        "deflection", "end_effector")
    #: Outputs no check of an arm's run estimates yet
    NOT_VOUCHED = {"root_strain": "not estimated for arms yet: the arm's companion checks "
                                  "(the mesh's, the truncation's, the stiffening's) compare "
                                  "each link's tip only; run the link alone (a LinkParams) "
                                  "for a vouched root strain"}

    @property
    def n_joints(self) -> int:
        return int(np.shape(self.joint_angle)[1]) if np.ndim(self.joint_angle) == 2 else 0

    @property
    def energy_residual(self) -> np.ndarray:
        """input_work − (mechanical − mechanical(0) + dissipated) [J]."""
        return self.energy.residual

    @property
    def relative_energy_residual(self) -> float:
        """max |energy_residual| / (peak |input work| + peak |change of the potential|) [-]."""
        scale = self.energy.scale()
        peak = float(np.max(np.abs(self.energy_residual), initial=0.0))
        return peak / scale if scale > 0 else peak

    @property
    def valid_until(self) -> float:
        """The last time the model vouches for [s] (NaN for an empty result)."""
        return float(self.t[-1]) if len(self.t) else float("nan")

    @property
    def coverage(self) -> dict[str, Coverage]:
        """Which outputs the run's checks vouch for: output name ->
        :class:`~flm_exu.results.Coverage` (written by
        :func:`flm_exu.checks.validity.finalize_arm`; see :data:`VOUCHED_WITH_RUN` and
        :data:`NOT_VOUCHED`)."""
        recorded = self.stats.get("coverage")
        if not isinstance(recorded, dict):
            return {name: Coverage(False, "", None, None, "not recorded")
                    for name in self.VOUCHED_WITH_RUN + tuple(self.NOT_VOUCHED)}
        return {str(k): Coverage(bool(v.get("vouched")), str(v.get("by", "")), v.get("estimate"),
                                 v.get("bound"), str(v.get("note", "")))
                for k, v in recorded.items()}

    @property
    def vouched(self) -> tuple[str, ...]:
        """The outputs the run's checks vouch for (see :attr:`coverage`)."""
        return tuple(name for name, entry in self.coverage.items() if entry.vouched)

    def check(self, *outputs: str) -> "ArmResult":
        """Return self, or raise if the run failed (:class:`~flm_exu.SimulationError`) or an
        output named is not vouched for (:class:`~flm_exu.results.OutputNotVouched`); a name
        that is not an arm's output is a ValueError listing those it has."""
        if not self.success:
            raise SimulationError(f"{self.model}: {self.message}")
        coverage = self.coverage
        for output in outputs:
            entry = coverage.get(output)
            if entry is None:
                raise ValueError(f"{self.model}: {output!r} is not an output of an arm's "
                                 f"result; it has {', '.join(coverage)}")
            if not entry.vouched:
                raise OutputNotVouched(f"{self.model}: {output} is not vouched for: "
                                       f"{entry.note}")
        return self

    @staticmethod
    def recorded_coverage() -> dict:
        """The coverage :func:`~flm_exu.checks.validity.finalize_arm` records
        (``stats["coverage"]``)."""
        out = {name: {"vouched": True, "by": "the run's checks", "estimate": None,
                      "bound": None, "note": ""} for name in ArmResult.VOUCHED_WITH_RUN}
        out.update({name: {"vouched": False, "by": "", "estimate": None, "bound": None,
                           "note": note} for name, note in ArmResult.NOT_VOUCHED.items()})
        return out

    def arrays(self) -> list:
        """Every time history (for the finite check): the series, the per-link ones, the
        energies and the extras."""
        out = [np.asarray(getattr(self, n)) for n in self.SERIES]
        for name in self.PER_LINK:
            out += [np.asarray(a) for a in getattr(self, name)]
        out += [np.asarray(getattr(self.energy, n)) for n in self.energy.FIELDS]
        out += [np.asarray(v) for v in self.extra.values()]
        return out

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` samples of every history, in place."""
        n_all = len(self.t)
        for name in self.SERIES:
            setattr(self, name, np.asarray(getattr(self, name))[:n])
        for name in self.PER_LINK:
            setattr(self, name, [np.asarray(a)[:n] for a in getattr(self, name)])
        for name in self.energy.FIELDS:
            setattr(self.energy, name, np.asarray(getattr(self.energy, name))[:n])
        self.extra = {k: (np.asarray(v)[:n] if np.ndim(v) and np.shape(v)[0] == n_all
                          else v) for k, v in self.extra.items()}

    #: a single link's result's members an arm's has not (yet), and what to use instead
    _NOT_FOR_ARMS = {
        "plot": "plot r.t against r.joint_angle[:, i] or r.tip_deflection[i] (matplotlib), "
                "or r.animate()",
        "save": "keep the arrays (numpy.savez of r.t, r.joint_angle, ...); an ArmResult is "
                "not saved to a file yet",
        "to_dataframe": "build one from r.t and the per-joint arrays (pandas.DataFrame)",
        "hub_angle": "r.joint_angle[:, 0] (joint 1's angle; joint i: column i - 1)",
        "hub_rate": "r.joint_rate[:, 0]",
        "hub_torque": "r.applied_torque[:, 0]",
    }

    def __getattr__(self, name):
        # only for names a SimulationResult has: a newcomer's r.plot() said nothing useful
        if name in ArmResult._NOT_FOR_ARMS:
            raise AttributeError(f"an ArmResult has no {name!r}: "
                                 f"{ArmResult._NOT_FOR_ARMS[name]}")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def animate(self, path=None, **kwargs):
        """Animate the arm moving in the plane, every link deflected (see
        :func:`flm_exu.figures.animate_arm`): a GIF, MP4 or HTML file at ``path``, else a
        :class:`~flm_exu.figures.LinkAnimation`."""
        from .figures import animate_arm

        return animate_arm(self, path, **kwargs)

    def __repr__(self) -> str:
        span = f"{self.t[0]:g}..{self.t[-1]:g} s" if len(self.t) else "empty"
        status = "ok" if self.success else (
            f"FAILED, valid until {self.valid_until:g} s: "
            f"{textwrap.shorten(self.message.split(';')[0], 120)}")
        unvouched = [name for name, entry in self.coverage.items() if not entry.vouched]
        status += f", not vouched: {', '.join(unvouched)}" if unvouched else ""
        return (f"ArmResult(model={self.model!r}, {self.n_joints} joints, {status}, t={span}, "
                f"{len(self.t)} samples, wall_time={self.wall_time:.3g} s)")
