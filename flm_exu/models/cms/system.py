"""The Exudyn system of the ``cms`` model: the reduced body on its frame node, and the drive.

:func:`_add_body` puts the reduced body on the hub; :func:`add_drive` is the one way any
drive reaches the system (a run's torque, :class:`~flm_exu.drives.Feedback` or prescribed
motion, the rest state of the eigenvalues or the linear plant, dispatched by
:func:`drive_plan`); :func:`build_model` assembles a run's system (:class:`CMSModel`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..beam_modes import kelvin_voigt_coefficient
from ...drives import Drive
from ...params import LinkParams
from .basis import ModeBasis, mode_basis
from .settings import CMSSettings
from .stations import station_operator


@dataclass
class _Body:
    """Item numbers of the CMS body on its frame node."""

    body: int
    frame_node: int
    modal_node: int
    hub: int | None
    tip_marker: int
    constraints: list
    n_modes: int
    hub_inertia: float = 0.0


#: index of the hub rotation (rot_z) among the Rxyz frame node's 6 coordinates
HUB_COORDINATE = 5
#: mass of the hub's rigid body [kg] (only its inertia acts: the translations are fixed)
_HUB_MASS = 1e-3


def _add_body(mbs, ground, basis: ModeBasis, params: LinkParams, beta: float,
              prescribed: bool = False) -> _Body:
    """The reduced body with its frame clamped to the hub: planar, turning about z. Under a
    ``prescribed`` hub motion (an ideal drive) the hub has its own inertia I_h only, the
    rotor bypassed as in the ``ancf`` model (the reported hub torque is the constraint's)."""
    from exudyn.itemInterface import (CoordinateConstraint, MarkerNodeCoordinate,
                                      MarkerSuperElementPosition, ObjectRigidBody)
    from .. import exudyn_adapter as ex

    items = basis.interface.AddObjectFFRFreducedOrder(
        mbs, positionRef=[0.0, 0.0, 0.0], initialVelocity=[0.0, 0.0, 0.0],
        initialAngularVelocity=[0.0, 0.0, 0.0], massProportionalDamping=0.0,
        stiffnessProportionalDamping=float(beta), gravity=[0.0, 0.0, 0.0])
    body, frame, modal = (items["oFFRFreducedOrder"], items["nRigidBody"],
                          items["nGenericODE2"])
    # planar motion: x, y, z, rot_x, rot_y of the frame node fixed; rot_z is the hub angle
    constraints = []
    for i in range(HUB_COORDINATE):
        marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=frame, coordinate=i))
        constraints.append(mbs.AddObject(CoordinateConstraint(
            markerNumbers=[ground.coordinate_marker, marker])))
    inertia = params.hub_inertia if prescribed else ex.hub_body_inertia(params)
    hub = None
    if inertia > 0:
        # the hub is a rigid body on the same node: its inertia adds to the frame's
        # (the mass only acts on constrained translations)
        hub = mbs.AddObject(ObjectRigidBody(nodeNumber=frame, mass=_HUB_MASS,
                                            inertia=[inertia, inertia, inertia, 0.0, 0.0, 0.0]))
    tip = mbs.AddMarker(MarkerSuperElementPosition(
        bodyNumber=body, meshNodeNumbers=[int(i) for i in basis.tip_nodes],
        weightingFactors=[float(w) for w in basis.tip_weights]))
    return _Body(body=body, frame_node=frame, modal_node=modal, hub=hub, tip_marker=tip,
                 constraints=constraints, n_modes=int(basis.interface.nModes),
                 hub_inertia=float(inertia))


def _first_in_plane(basis: ModeBasis) -> float:
    f = basis.clamped_frequencies[basis.in_plane]
    return float(f[0]) if f.size else float(basis.clamped_frequencies[0])


@dataclass
class CMSModel:
    """An assembled CMS system and its parts (from :func:`build_model`)."""

    SC: Any
    mbs: Any
    basis: ModeBasis
    body: _Body
    drive: Any              # flm_exu.models.exudyn_adapter.DriveParts
    beta: float
    sensors: dict


def build_model(params: LinkParams, settings: CMSSettings, drive: Drive,
                basis: ModeBasis | None = None, initial=None) -> CMSModel:
    """Build and assemble the Exudyn system of a run (what :func:`simulate` solves).

    Recording: C++ sensors only, written every step (the modal coordinates and rates, and the
    drive train's sensors from :func:`add_drive`); the tip position and the energies follow
    in numpy (:func:`.shapes._tip_positions`, :func:`.run._energies`). A sensor on the
    tip-face marker would cost 3-4 µs a step (a weighted sum over the face's nodes), 15-20 %
    of a step at dt = 1e-4 s; the same sum on the modal coordinates afterwards costs
    nothing.
    The work integrals (input, bearing, friction, structural damping) need every step: the
    trapezoidal rule balances the discrete work Σ ½(F_k + F_{k+1})(q_{k+1} − q_k) exactly.
    """
    from exudyn.itemInterface import SensorNode
    from .. import exudyn_adapter as ex

    basis = basis if basis is not None else mode_basis(params, settings)
    beta = kelvin_voigt_coefficient(params)
    SC, mbs, ground = ex.new_system()
    b = _add_body(mbs, ground, basis, params, beta, prescribed=drive.prescribed)
    parts = add_drive(mbs, ground, b, basis, params, settings, drive)
    sensors = {}
    for name, kind in (("q", ex.OV.Coordinates), ("q_t", ex.OV.Coordinates_t)):
        sensors[name] = mbs.AddSensor(SensorNode(nodeNumber=b.modal_node, storeInternal=True,
                                                 outputVariableType=kind))
    if initial is not None:
        _place_initial(mbs, b, basis, parts, initial)
    mbs.Assemble()
    return CMSModel(SC=SC, mbs=mbs, basis=basis, body=b, drive=parts, beta=beta,
                    sensors=sensors)


def _place_initial(mbs, b: _Body, basis: ModeBasis, parts, initial) -> None:
    """The state ``initial`` on the system (before Assemble): the frame turned by θ at θ̇,
    the link in the body's first (in-plane, fixed-interface) mode, the 3D counterpart of
    the first clamped beam mode with its payload, scaled so that the tip face's centre
    deflects by a (rate ȧ); the drive train with the hub."""
    from .. import exudyn_adapter as ex

    coordinates = np.zeros(6)
    velocities = np.zeros(6)
    coordinates[HUB_COORDINATE], velocities[HUB_COORDINATE] = (initial.hub_angle,
                                                               initial.hub_rate)
    mbs.SetNodeParameter(b.frame_node, "initialCoordinates", coordinates.tolist())
    mbs.SetNodeParameter(b.frame_node, "initialVelocities", velocities.tolist())
    if not initial.link_at_rest:
        interface, nodes, w = basis.interface, basis.tip_nodes, basis.tip_weights
        rows = 3 * np.asarray(nodes) + 1                  # the face nodes' y-displacements
        per_q = float(w @ np.asarray(interface.modeBasis)[rows, 0])
        q, q_t = np.zeros(b.n_modes), np.zeros(b.n_modes)
        q[0], q_t[0] = initial.tip_deflection / per_q, initial.tip_rate / per_q
        mbs.SetNodeParameter(b.modal_node, "initialCoordinates", q.tolist())
        mbs.SetNodeParameter(b.modal_node, "initialCoordinates_t", q_t.tolist())
    ex.place_drive_initial(mbs, parts, initial.hub_angle, initial.hub_rate)


# ------------------------------------------------------------------------------------------
# The drive: the one dispatch of every drive onto the system
# ------------------------------------------------------------------------------------------
#: what a system's drive train is for (:func:`add_drive`): ``"run"`` a simulation under its
#: drive; ``"rest"`` the eigenvalues about rest (no input, no friction, no bearing damping);
#: ``"plant"`` the linear plant (no input, no friction; rotor, joint spring, bearing damping)
DRIVE_PURPOSES = ("run", "rest", "plant")


def check_drive(params: LinkParams, drive: Drive, t_end: float, settings: CMSSettings) -> None:
    """What a drive asks of the time step, checked before anything is built: a prescribed
    motion's breakpoints and a Feedback's sample time on the step grid, and the first mode's
    phase error (:func:`flm_exu.models.exudyn_adapter.check_time_step`); ValueError naming
    ``CMSSettings.dt`` or ``CMSSettings.max_phase_error`` and the valid values."""
    from .. import exudyn_adapter as ex

    ex.check_time_step("CMSSettings.dt", settings.dt, drive, t_end,
                       phase=ex.phase_check(params, drive, settings.dt, t_end,
                                            settings.output_step, settings.max_phase_error,
                                            "CMSSettings.max_phase_error"))


@dataclass(frozen=True)
class DrivePlan:
    """What the shared drive train (:func:`flm_exu.models.exudyn_adapter.add_drive`) gets for
    one CMS system: the drive (None: no input), whether it is the rest state of the
    eigenvalues (``linear``: no friction, no bearing damping) or the linear plant
    (``plant``), the link's output readers of a Feedback, and the name of the time-step
    setting for messages (None: the adapter's own)."""

    drive: Drive | None
    linear: bool = False
    plant: bool = False
    readers: dict | None = None
    owner: str | None = None

    def options(self) -> dict:
        """The keyword arguments of :func:`flm_exu.models.exudyn_adapter.add_drive`."""
        options = {"linear": self.linear, "plant": self.plant, "readers": self.readers}
        if self.owner is not None:
            options["owner"] = self.owner
        return options


def drive_plan(drive: Drive | None, body: _Body, basis: ModeBasis, params: LinkParams,
               settings: CMSSettings, purpose: str = "run") -> DrivePlan:
    """The one dispatch of a drive onto the CMS system: what each kind of drive needs.

    The drive train (hub inertia on the body, rotor, joint spring, bearing, friction) and the
    drive are the shared Exudyn parts of :func:`flm_exu.models.exudyn_adapter.add_drive`; what
    is the model's own is what a drive needs of the link:

    - a torque drive (:class:`~flm_exu.drives.TorqueDrive`): the torque sampled on the step
      grid, nothing of the link;
    - a :class:`~flm_exu.drives.Feedback`: the link's measured outputs, read from the state
      with the maps of the basis (:func:`_feedback_readers`);
    - a prescribed motion (:class:`~flm_exu.drives.PrescribedMotion`): the hub coordinate
      follows θ(t), nothing of the link;
    - no drive, for ``purpose`` ``"rest"`` or ``"plant"`` (:data:`DRIVE_PURPOSES`).
    """
    if purpose == "rest":
        return DrivePlan(drive=None, linear=True)
    if purpose == "plant":
        return DrivePlan(drive=None, plant=True)
    if purpose != "run":                                            # pragma: no cover
        raise ValueError(f"purpose must be one of {DRIVE_PURPOSES}, got {purpose!r}")
    readers = (_feedback_readers(body, basis, params, settings)
               if drive is not None and drive.feedback else None)
    return DrivePlan(drive=drive, readers=readers, owner="CMSSettings.dt")


def add_drive(mbs, ground, body: _Body, basis: ModeBasis, params: LinkParams,
              settings: CMSSettings, drive: Drive | None, purpose: str = "run"):
    """Put the drive train and the drive (:func:`drive_plan`) on the hub coordinate of
    ``body``: the one way any drive reaches the CMS system. Returns the
    :class:`flm_exu.models.exudyn_adapter.DriveParts`."""
    from .. import exudyn_adapter as ex

    plan = drive_plan(drive, body, basis, params, settings, purpose)
    return ex.add_drive(mbs, ground, body.frame_node, HUB_COORDINATE, params, plan.drive,
                        settings.dt, **plan.options())


def companion_drive(model: CMSModel, drive: Drive, settings: CMSSettings, t_end: float,
                    rows: int) -> Drive:
    """The drive the stiffening companions run (:func:`flm_exu.checks.stiffening.estimate`):
    the run's own, or under a Feedback the same loop with a controller that starts anew,
    or where the controller cannot run again the torque this run applied, replayed from its
    first ``rows`` step rows (:func:`flm_exu.checks.stiffening.companion_drive`)."""
    from .. import exudyn_adapter as ex
    from ...checks import stiffening

    if drive.feedback and drive.fresh() is not None:
        return stiffening.companion_drive(drive, None, None)
    replay = (ex.applied_torque_table(model.mbs, model.drive,
                                      ex.step_times(settings.dt, t_end, rows))
              if drive.feedback else None)
    return stiffening.replayed_drive(drive, *(replay or (None, None)))


def recorded_drive_kind(drive: Drive) -> str:
    """Which drive-train sensors a run of ``drive`` records (for the memory estimate,
    :func:`flm_exu.models.exudyn_adapter.sensor_row_bytes`): ``"prescribed"`` or ``"torque"``."""
    return "prescribed" if drive.prescribed else "torque"


def _feedback_readers(b: _Body, basis: ModeBasis, params: LinkParams,
                      settings: CMSSettings) -> dict:
    """The link's outputs for a :class:`~flm_exu.drives.Feedback` drive, read from the current
    state with the maps of :func:`station_operator` (hub angle and rate, and the derived
    outputs such as the endpoint, come from
    :func:`flm_exu.models.exudyn_adapter.feedback_readers`):

    - ``tip_deflection``: the tip row on q (+ the face's reference offset), as the result's;
    - ``root_strain``: (thickness/2) κ(0) · q, as the result's;
    - ``tip_acceleration``: :func:`flm_exu.control.tip_normal_acceleration` with the solver's
      accelerations θ̈, q̈ at the sample instant (those solved with the torque held before;
      the result's own history uses differences of the rates instead, see :func:`.shapes._sensors`).
    """
    from .. import exudyn_adapter as ex
    from ...outputs import tip_normal_acceleration

    shape = station_operator(basis, params, settings)
    OV, node, frame, c = ex.OV, b.modal_node, b.frame_node, HUB_COORDINATE
    tip, slope, offset = shape.tip, shape.tip_slope, float(shape.offset[-1])
    strain = 0.5 * params.thickness * shape.curvature
    L = params.length

    def modal(mbs, kind):
        return np.asarray(mbs.GetNodeOutput(node, kind), dtype=float)

    def tip_deflection(mbs):
        return float(modal(mbs, OV.Coordinates) @ tip) + offset

    def root_strain(mbs):
        return float(modal(mbs, OV.Coordinates) @ strain)

    def tip_acceleration(mbs):
        q = modal(mbs, OV.Coordinates)
        rate = mbs.GetNodeOutput(frame, OV.Coordinates_t)[c]
        acc = mbs.GetNodeOutput(frame, OV.Coordinates_tt)[c]
        return float(tip_normal_acceleration(L, rate, acc, q @ tip + offset,
                                             modal(mbs, OV.Coordinates_t) @ tip,
                                             modal(mbs, OV.Coordinates_tt) @ tip, q @ slope))

    return {"tip_deflection": tip_deflection, "tip_acceleration": tip_acceleration,
            "root_strain": root_strain}
