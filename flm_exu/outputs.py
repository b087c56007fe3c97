"""The measured outputs: the one list of what a controller can read and a plant can have.

Every model gives each output with the definition below (SI, planar motion, gravity off; "+"
is the sense of positive hub rotation). :class:`~flm_exu.drives.Feedback` and
:func:`flm_exu.linearize` take outputs by these names; a result's histories of the same
quantities carry the same names (``SimulationResult.hub_angle``, ``.root_strain``, ...).

- ``hub_angle`` θ [rad] and ``hub_rate`` θ̇ [rad/s] of the hub (not the rotor: with a joint
  spring they differ);
- ``tip_deflection`` v(L) [m]: the tip's displacement transverse to the undeformed link, in
  the frame turning with the hub (as ``SimulationResult.tip_deflection``);
- ``endpoint`` L θ + v(L) [m]: the tip's arc position, linearised (computed by this formula
  in the nonlinear models too);
- ``tip_acceleration`` [m/s²]: the tip's acceleration along the normal of the deformed link
  at the tip, + in the positive sense: what a one-axis accelerometer on the tip's
  cross-section reads (:func:`tip_normal_acceleration`); about rest,
  L θ̈ + v̈(L);
- ``root_strain`` [-]: the bending strain (thickness/2) · κ(0) at the clamp, κ the curvature
  of the link (v'' about rest); it is the axial strain of the link surface on the − side,
  the trailing surface under positive rotation (+ in tension), what a strain gauge there
  reads.

To add an output: its entry in :data:`OUTPUT_INFO` here, its reading in each model's sensor
code, and its row in each model's linear plant (see :mod:`flm_exu.models.base`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["Output", "OUTPUT_INFO", "OUTPUTS", "check_outputs", "tip_normal_acceleration"]


class Output(NamedTuple):
    """An output's name, SI unit and one-line meaning."""

    name: str
    unit: str
    meaning: str


#: the outputs, in their canonical order
OUTPUT_INFO: dict[str, Output] = {o.name: o for o in (
    Output("hub_angle", "rad", "hub angle θ"),
    Output("hub_rate", "rad/s", "hub rate θ̇"),
    Output("tip_deflection", "m", "tip deflection v(L) in the frame turning with the hub"),
    Output("endpoint", "m", "tip arc position L θ + v(L)"),
    Output("tip_acceleration", "m/s^2", "tip acceleration normal to the deformed link"),
    Output("root_strain", "-", "bending strain at the clamp, trailing surface"),
)}

#: Names of the measured outputs a :class:`~flm_exu.drives.Feedback` controller may read and
#: a linear plant (:func:`flm_exu.linearize`) may have (see the module's docstring).
OUTPUTS = tuple(OUTPUT_INFO)


def check_outputs(owner: str, outputs: Any, *, error=ValueError) -> tuple:
    """``outputs`` (a name or a non-empty sequence of distinct names of :data:`OUTPUTS`) as
    a tuple, or raise naming ``owner`` (``"Feedback.outputs"``) and the valid names.

    A value that is not a sequence raises TypeError; an empty one raises ``error`` (the
    Feedback drive raises TypeError, ``linearize`` ValueError).
    """
    if isinstance(outputs, str):
        outputs = (outputs,)
    try:
        outputs = tuple(outputs)
    except TypeError:
        raise TypeError(f"{owner} must be a sequence of output names "
                        f"({', '.join(OUTPUTS)}), got {outputs!r}") from None
    if not outputs:
        raise error(f"{owner} must be a non-empty sequence: name at least one of "
                    f"{', '.join(OUTPUTS)}")
    for i, name in enumerate(outputs):
        if not isinstance(name, str) or name not in OUTPUTS:
            raise ValueError(f"{owner}[{i}] = {name!r} is not an output; valid: "
                             f"{', '.join(OUTPUTS)}")
    if len(set(outputs)) != len(outputs):
        raise ValueError(f"{owner} has repeated names: {outputs!r}")
    return outputs


def tip_normal_acceleration(length, hub_rate, hub_acceleration, deflection, deflection_rate,
                            deflection_acceleration, tip_slope):
    """What a one-axis accelerometer on the tip reads (the ``tip_acceleration`` output).

    The tip at (L, v) in the hub frame (no foreshortening, as in the AMM) has the acceleration
    a = (−θ̈ v − 2θ̇ v̇ − θ̇² L, v̈ + θ̈ L − θ̇² v) in that frame; the sensor's axis is the normal
    (−sin ψ, cos ψ) of the deformed link at the tip, ψ = v'(L), so

        a_n = (v̈ + θ̈ L − θ̇² v) cos ψ + (θ̈ v + 2θ̇ v̇ + θ̇² L) sin ψ     [m/s²],

    L θ̈ + v̈ about rest. All arguments SI (m, rad/s, rad/s², m, m/s, m/s², rad), scalars or
    arrays of one shape.
    """
    L = length
    td, tdd = np.asarray(hub_rate, float), np.asarray(hub_acceleration, float)
    v, vd, vdd = (np.asarray(a, float) for a in (deflection, deflection_rate,
                                                 deflection_acceleration))
    psi = np.asarray(tip_slope, float)
    return ((vdd + tdd * L - td**2 * v) * np.cos(psi)
            + (tdd * v + 2 * td * vd + td**2 * L) * np.sin(psi))
