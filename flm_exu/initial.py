"""The state a run starts from: the hub turned and turning, the link deflected and swinging.

A run starts at rest unless :func:`flm_exu.simulate` is given an :class:`InitialState`. The
link's deflection is given in one shape that every model can represent: the first mode of the
link clamped at the hub, with its payload (:func:`first_clamped_mode`). A measured rig run,
which starts where the last one ended with the link still ringing, is started so
(:meth:`InitialState.from_outputs` takes what the rig measures: its hub angle and rate and
its strain gauge's deflection angle and rate).

Each model puts the state into its own coordinates:

- ``amm``: the modal coordinates that best represent the shape in the kinetic-energy norm
  (the exact shape with ``shapes="clamped"``: it is the basis' first mode);
- ``cms``: the first in-plane fixed-interface mode of the reduced solid (the 3D version of the
  same shape), scaled to the tip deflection;
- ``ancf``: every node placed on the shape, turned by the hub angle, with the velocities of
  the rigid rotation plus the shape's rate.

With a joint spring the rotor starts with the hub (the spring relaxed). A prescribed hub
motion sets the hub itself: only the rest state is accepted with it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from . import _checks

__all__ = ["InitialState", "first_clamped_mode"]

_OWNER = "InitialState"
_BOUND = 1e100


@dataclass(frozen=True)
class InitialState:
    """The state at t = 0 (SI units; all zero: at rest, the default of every run).

    Parameters
    ----------
    hub_angle : float
        θ(0) [rad], |θ| < 1e100: the hub's angle (the link's line through the pivot).
    hub_rate : float
        θ̇(0) [rad/s].
    tip_deflection : float
        a(0) [m]: the link's deflection at the tip in the hub frame, in the shape of the
        first clamped mode (:func:`first_clamped_mode`), |a| ≤ the model's
        ``max_deflection`` · L (the models check it).
    tip_rate : float
        ȧ(0) [m/s]: the rate of that deflection, same shape.
    """

    hub_angle: float = 0.0
    hub_rate: float = 0.0
    tip_deflection: float = 0.0
    tip_rate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("hub_angle", "hub_rate", "tip_deflection", "tip_rate"):
            unit = {"hub_angle": "rad", "hub_rate": "rad/s", "tip_deflection": "m",
                    "tip_rate": "m/s"}[name]
            object.__setattr__(self, name, _checks.real(_OWNER, name, getattr(self, name),
                                                        low=-_BOUND, high=_BOUND,
                                                        low_open=True, high_open=True,
                                                        unit=unit))

    @property
    def at_rest(self) -> bool:
        """Whether every field is zero (the state every run starts from by default)."""
        return not any(asdict(self).values())

    @property
    def link_at_rest(self) -> bool:
        """Whether the link is undeformed and still relative to the hub."""
        return self.tip_deflection == 0.0 and self.tip_rate == 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_outputs(cls, params: Any, hub_angle: float = 0.0, hub_rate: float = 0.0,
                     deflection_angle: float = 0.0, deflection_rate: float = 0.0
                     ) -> "InitialState":
        """The state a rig measures: hub angle and rate, and the strain gauge's deflection
        angle θ₁₂ = (L/3) v''(0) (:data:`flm_exu.outputs.OUTPUT_INFO`'s ``deflection_angle``)
        and its rate, read as the first clamped mode of ``params``' link [rad, rad/s]."""
        shape = first_clamped_mode(params)
        per_tip = params.length / 3.0 * shape.root_curvature   # θ₁₂ per unit tip deflection
        return cls(hub_angle=hub_angle, hub_rate=hub_rate,
                   tip_deflection=_checks.real(_OWNER, "deflection_angle", deflection_angle,
                                               unit="rad") / per_tip,
                   tip_rate=_checks.real(_OWNER, "deflection_rate", deflection_rate,
                                         unit="rad/s") / per_tip)


@dataclass(frozen=True)
class ClampedShape:
    """The first clamped mode of a link with its payload, scaled to a unit tip deflection.

    Attributes
    ----------
    frequency : float
        Its natural frequency [Hz] (the hub clamped).
    root_curvature : float
        w''(0) [1/m] per unit tip deflection.
    tip_slope : float
        w'(L) [-] per unit tip deflection.
    """

    modes: Any
    frequency: float
    root_curvature: float
    tip_slope: float

    def __call__(self, x, derivative: int = 0) -> np.ndarray:
        """w⁽ᵏ⁾(x) per unit tip deflection (x [m] in [0, L])."""
        values = self.modes.shape(np.asarray(x, float), derivative)[0]
        return values / self._tip

    @property
    def _tip(self) -> float:
        return float(self.modes.shape(self.modes.problem.length, 0)[0, 0])


def first_clamped_mode(params: Any) -> ClampedShape:
    """The link's first mode with the hub clamped and its payload (mass, inertia and
    offset), exact (:mod:`flm_exu.models.beam_modes`), as a :class:`ClampedShape`."""
    from .models.beam_modes import BeamProblem, solve_modes

    modes = solve_modes(BeamProblem.from_params(params, "clamped"), 1)
    tip = float(modes.shape(params.length, 0)[0, 0])
    return ClampedShape(modes=modes, frequency=float(modes.frequency_hz[0]),
                        root_curvature=float(modes.shape(0.0, 2)[0, 0]) / tip,
                        tip_slope=float(modes.shape(params.length, 1)[0, 0]) / tip)


def check_initial(initial: Any, params: Any, drive: Any, max_deflection: float | None
                  ) -> InitialState | None:
    """``initial`` checked against the run (None or at rest: None), or an error naming it."""
    if initial is None:
        return None
    if not isinstance(initial, InitialState):
        raise TypeError(f"simulate: initial must be an flm_exu.InitialState (or None: at "
                        f"rest), got {type(initial).__name__}")
    if initial.at_rest:
        return None
    from .drives import PrescribedMotion

    if isinstance(drive, PrescribedMotion):
        raise ValueError(f"simulate: initial = {initial!r} with a prescribed hub motion "
                         f"({type(drive).__name__}), which sets the hub itself from rest; "
                         f"start a torque or Feedback drive from a state instead")
    # the shape is the linear first mode: beyond small deflections (the AMM's and the CMS's
    # max_deflection, else 0.15 L) it is no state of the nonlinear link (the ANCF's cable
    # would start stretched: +17 % of the energy at 0.14 L, x 3.8 at 0.22 L)
    limit = 0.15 if max_deflection is None else max_deflection
    if abs(initial.tip_deflection) > limit * params.length:
        raise ValueError(f"InitialState.tip_deflection = {initial.tip_deflection!r} m is out of "
                         f"range: valid |a| <= {limit:g} x L = {limit * params.length:.4g} m "
                         f"(the first clamped mode is a small-deflection shape"
                         + (", the model's max_deflection)" if max_deflection is not None
                            else ")"))
    return initial
