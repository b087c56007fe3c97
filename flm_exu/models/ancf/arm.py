r"""The ``ancf`` model of a serial arm (:class:`~flm_exu.arm.ArmParams`): the chain assembled
in Exudyn (:func:`build_arm`), its checks before any solve (:func:`check_arm_run`), and its
run collected into an :class:`~flm_exu.arm_results.ArmResult` (:func:`run_arm`).

The chain (planar, x–y; gravity g along −y when ``ArmParams.gravity`` is set)
------------------------------------------------------------------------------
For segment i = 1 … n, in its start configuration (``joint_angles``, undeformed, at rest:
link i along φᵢ = q₁ + … + qᵢ from joint i at Pᵢ):

- **hub i**: a ``NodeRigidBody2D`` + ``ObjectRigidBody2D`` of inertia I_h (hub 1: + G² I_r with
  a rigid joint, and mass 1 at the fixed pivot, exactly the single link's hub; hubs 2 … n:
  massless, their mass is the previous segment's tip body, ``payload_mass``, as in
  :func:`flm_exu.arm.rigid_dynamics`), pinned by a ``RevoluteJoint2D`` to the ground (i = 1)
  or to link i−1's end on its tip body (i ≥ 2): joint i+1's axis is at link i's end, Pᵢ₊₁ =
  Pᵢ + Lᵢ (cos φᵢ, sin φᵢ).
- **link i**: the single link's ANCF cable (:func:`~flm_exu.models.ancf.elements.add_link`),
  clamped to hub i, so that qᵢ is hub i's angle relative to link i−1's tip tangent.
- **tip body i**: as the single link's payload for the last segment (a ``MassPoint2D`` on the
  tip node, or a rigid body with its centre ``payload_offset`` e beyond the tip along the tip's
  tangent, clamped to the cable's end); for i < n always a rigid body clamped to the cable's
  end (the next motor's housing; massless when the segment has no payload), since joint i+1's
  pivot, torque reaction and rotor ride on it (the pivot at −e from its centre: the link's end).
- **joint drives**: joint 1 the single link's drive train against the ground
  (:func:`flm_exu.models.exudyn_adapter.add_drive`: rotor, joint spring, bearing, Coulomb
  friction, torque); joints 2 … n the relative torque between tip body i−1 and hub i with its
  reaction, the rotor on the housing turning at ω_{i−1} + G q̇ᵢ and the relative bearing damping
  (:func:`flm_exu.models.exudyn_adapter.add_joint_drive`), with a joint spring the rotor on
  its own coordinate coupled to hub i (the single link's joint 1 on a moving housing), and
  Coulomb friction with stiction at the rotor bearing (the single link's exact stick/slip on
  the rotor's turn relative to its housing; one PostNewton function for all joints).
- **prescribed joints**: a joint whose drive is a :class:`~flm_exu.drives.PrescribedMotion`
  θ(t) follows qᵢ(t) = qᵢ(0) + θ(t) (relative, as ``ArmResult.joint_angle``; θ(0) = θ̇(0) = 0)
  by a ``CoordinateConstraint`` with offset user functions: joint 1 the single link's
  prescribed hub (:func:`flm_exu.models.exudyn_adapter.add_drive`, hub 1 then of inertia I_h
  only), joints 2 … n between the parent and hub i
  (:func:`flm_exu.models.exudyn_adapter.add_joint_motion`). An ideal drive, as the single
  link's: that joint's rotor, bearing (and joint 1's spring and friction) are left out; the
  torque its constraint takes, τᵢ = −λᵢ (joint side), is ``applied_torque[:, i]`` and its
  work ∫ τᵢ dqᵢ is in the input work. Torques and motions may be mixed; with any prescribed
  joint the integrator's ρ∞ defaults to 0.8, as the single link's under a prescribed hub
  (:meth:`ANCFSettings.resolved_spectral_radius`).
- **gravity**: a ``LoadMassProportional`` on every cable and tip body (the hubs' masses do no
  work: hub 1 sits on the fixed pivot, hubs 2 … n are massless).

For n = 1 the items, their order and the solver settings are the single link's: a
one-segment arm gives the single link's numbers bit for bit (tests/test_arm_ancf.py).

Energies (the single link's bookkeeping, summed over the chain)
---------------------------------------------------------------
Kinetic: cables (the element's consistent mass), hubs, rotors (joint 1's in hub 1 or on its
spring; joints ≥ 2: ½ I_r (G φ̇ᵢ + (1 − G) φ̇_{i−1})²), tip bodies. Strain: the cables.
Gravity: g (Σ ρAᵢ ∫ y dx + Σ m y) (4 Gauss points per element: exact for the cubic y(x)).
Joint springs: ½ K_s (Φ − φᵢ)² (``energy.joint``). Dissipated: friction and bearings
(trapezoidal work of their torques on the rotors' turns in their housings) and
each cable's Kelvin–Voigt damping (the single link's discrete form). Input work: Σ trapezoidal
work of Gᵢ uᵢ on qᵢ (a prescribed joint's: of τᵢ on qᵢ, the power its constraint puts in).

Validity (:func:`arm_validity_limits`, :func:`flm_exu.checks.validity.finalize_arm`)
-------------------------------------------------------------------------------------
The divergence and energy-balance checks of the single link (the residual relative to the
peak input work plus the peak change of gravity's potential), and its mesh check per link: a
companion arm of half as many elements (twice for one), each link's tip deflection at every
step against the companion's on its step grid (as the single link's), the error bound d/3
(4d/3 against a finer one) relative to that link's tip peak; the worst link decides. A link
whose tip peak is below 1e-3 of its travel Lᵢ max|φᵢ − φᵢ(0)| (a stiff link) is not checked,
as the single link's rule.

Under one arm's :class:`~flm_exu.drives.Feedback` the joints' loads are set by one pre-step
(:func:`flm_exu.models.exudyn_adapter.chain_feedback`, reading :func:`arm_reader`); the mesh
companion closes the same loop (``Feedback.fresh()``) or replays every joint's load
(:func:`companion_drives`). The linear plant: :mod:`flm_exu.models.ancf.arm_plant`.

Not yet for arms: initial states.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from exudyn.itemInterface import (GenericJoint, LoadMassProportional, MarkerBodyMass,
                                  MarkerBodyPosition, MarkerBodyRigid, MassPoint2D,
                                  NodeRigidBody2D, ObjectRigidBody2D, RevoluteJoint2D,
                                  SensorNode, VGenericJoint)

from .. import exudyn_adapter as X
from ..beam_modes import kelvin_voigt_coefficient
from ...arm import ArmParams, check_drives, check_torque_drives, drive_records, is_feedback
from ...drives import BangBang
from ...outputs import parse_arm_output
from ...arm_results import ArmEnergy, ArmResult
from ...checks.companion import COARSEST_OUTPUT, CompanionRun, companion_estimate
from ...checks.validity import (_NEGLIGIBLE_TIP, CompanionCheck, CompanionEstimate,
                                ValidityLimits)
from .elements import _gauss, _hermite, add_link, link_fields, link_sensors, link_shape
from .settings import _MAX_ELEMENTS, ANCFSettings, _first_frequency, residual_roundoff_floor

__all__ = ["ArmSystem", "ArmPlan", "check_arm_run", "build_arm", "run_arm",
           "arm_newton_tolerance", "arm_validity_limits"]

_OWNER = "the ancf model of an arm"


@dataclass
class ArmSystem:
    """An assembled arm (from :func:`build_arm`) and its parts, root to tip.

    Attributes
    ----------
    hubs : list of int
        Hub nodes (``NodeRigidBody2D``; coordinate 2 the rotation).
    hub_inertia : list of float
        The hub bodies' inertias [kg m²] (hub 1's with G² I_r for a rigid joint).
    angles : list of float
        The hubs' reference (start) rotations φᵢ(0) [rad].
    links : list of LinkParts
    tips : list of tuple
        Per segment (node or None, mass, inertia): the tip body (None: a point mass on the
        tip node, or none).
    first : DriveParts
        Joint 1's drive train.
    joints : list of JointParts
        Joints 2 … n.
    chain : ChainDrive
        The installed pre-step for all joints (for the solver).
    betas : list of float
        Each link's Kelvin–Voigt coefficient [s].
    sensors : dict
        ``nodes`` / ``nodes_t`` (per link, lists of node sensors), ``tip`` / ``tip_t`` (per
        segment, the tip body's coordinates and rates, or None).
    """

    SC: object
    mbs: object
    ground: X.Ground
    hubs: list
    hub_inertia: list
    angles: list
    links: list
    tips: list
    first: X.DriveParts
    joints: list
    chain: X.ChainDrive
    betas: list
    sensors: dict = field(default_factory=dict)


@dataclass
class ArmPlan:
    """The run plan of the ``ancf`` model for an arm (:meth:`ANCF.build` of an ArmParams).

    Attributes
    ----------
    params : ArmParams
    drive : tuple of TorqueDrive or PrescribedMotion, or Feedback
        One per joint (or one Feedback for all).
    t_end : float
        [s].
    settings : ANCFSettings
    model : ArmSystem
    result : ArmResult or None
        Set by the run.
    full_tips : (ndarray, list of ndarray) or None
        Set by the run: (t [s], each link's tip deflection [m]) at every step, for the mesh
        check (compared on the companion's step grid, as the single link's).
    """

    params: ArmParams
    drive: tuple
    t_end: float
    settings: ANCFSettings
    model: ArmSystem
    result: ArmResult | None = None
    full_tips: tuple | None = None


def check_arm_run(arm: ArmParams, drives, t_end: float, settings: ANCFSettings) -> tuple:
    """Check an arm's run before anything is built; return the drives as a tuple.

    Raises
    ------
    TypeError, ValueError
        When ``drives`` is not one drive per joint, a drive is neither a motor torque nor a
        prescribed motion starting at rest (:func:`flm_exu.arm.check_torque_drives`; a
        Feedback drives all joints alone), or the step does not suit a segment (as the
        single link's checks, per segment).
    """
    drives = check_drives(arm, drives)
    check_torque_drives(drives, _OWNER, prescribed=True)
    dt = settings.dt
    if settings.output_step is not None and settings.output_step > t_end:
        raise ValueError(f"ANCFSettings.output_step = {settings.output_step:g} s exceeds "
                         f"t_end = {t_end:g} s")
    for i, s in enumerate(arm.segments):
        d = joint_drive(drives, i)
        # each segment as the single link would check it (its own first frequency with the
        # hub free: an estimate of the chain's, which the other segments lower or raise)
        f1 = _first_frequency(s) if settings.max_step_fraction is not None else None
        X.check_time_step("ANCFSettings.dt", dt, d, t_end, f_max=f1,
                          steps_per_period=(1.0 / settings.max_step_fraction
                                            if f1 is not None else 20.0),
                          phase=X.phase_check(s, d, dt, t_end, settings.output_step,
                                              settings.max_phase_error if f1 is not None
                                              else None, "ANCFSettings.max_phase_error"))
    return drives


def joint_drive(drives, i: int):
    """Joint i's drive for the per-segment checks and tolerances (0-based): its own, or
    under an arm's Feedback the Feedback with joint i's saturation."""
    if not is_feedback(drives):
        return drives[i]
    if isinstance(drives.saturation, tuple):
        return replace(drives, saturation=drives.saturation[i])
    return drives


def arm_newton_tolerance(arm: ArmParams, drives: tuple, t_end: float,
                         settings: ANCFSettings) -> float:
    """The absolute Newton tolerance of an arm's run [N]: the single link's rule
    (:meth:`ANCFSettings.newton_tolerance`) per segment, the largest; its round-off floor
    over all n N nodes of the stiffest link (the positions' round-off grows with the distance
    from the base); with Coulomb friction at joint 1, joint 1's (the switches need it), or
    else at other joints, the strictest of theirs."""
    if settings.absolute_tolerance is not None:
        return float(settings.absolute_tolerance)
    n_nodes = settings.n_elements * arm.n_joints
    floor = max(residual_roundoff_floor(s, n_nodes) for s in arm.segments)
    values = [X.newton_absolute_tolerance(s, joint_drive(drives, i), t_end, settings.dt,
                                          floor=10.0 * floor,
                                          fraction=X.ANCF_NEWTON_FORCE_FRACTION)
              for i, s in enumerate(arm.segments)]
    if arm.segments[0].friction_torque > 0:
        return values[0]
    frictions = [v for v, s in zip(values, arm.segments) if s.friction_torque > 0]
    return min(frictions) if frictions else max(values)


def build_arm(arm: ArmParams, settings: ANCFSettings, drives: tuple,
              plant: bool = False) -> ArmSystem:
    """Build and assemble the Exudyn system of an arm (the chain of the module).

    Parameters
    ----------
    arm : ArmParams
        The segments, gravity g [m/s²] along −y (or None) and the start configuration
        ``joint_angles`` [rad]; the links start undeformed and at rest there.
    settings : ANCFSettings
        ``n_elements`` per link, ``dt`` [s] (the torque samples), ``reduced_integration``.
    drives : tuple of TorqueDrive or PrescribedMotion, or Feedback
        One per joint, checked (:func:`check_arm_run`): a torque, or a prescribed motion
        of the joint angle (a constraint, see the module); or one arm's Feedback for all
        joints (zero torque loads built, the sampled controller installed:
        :func:`flm_exu.models.exudyn_adapter.chain_feedback`).
    plant : bool
        For a linear plant (:func:`flm_exu.models.ancf.arm_plant.linear_arm_plant`): joint 1
        without friction or input (:func:`flm_exu.models.exudyn_adapter.add_drive`'s
        ``plant``), joints 2 … n with zero loads; ``drives`` is ignored.

    Returns
    -------
    ArmSystem
        Assembled, with its sensors (the chain's pre-step installed).
    """
    SC, mbs, ground = X.new_system()
    segments, n = arm.segments, arm.n_joints
    feedback = drives if is_feedback(drives) and not plant else None
    if feedback is not None or plant:
        drives = (BangBang(0.0),) * n        # the loads, set by the controller's pre-step
    g = arm.gravity
    hubs, inertias, angles, links, tips, betas = [], [], [], [], [], []
    pivot, phi = np.zeros(2), 0.0
    parent_pivot = None          # MarkerBodyPosition of joint i on tip body i-1
    for i, p in enumerate(segments):
        phi = phi + arm.joint_angles[i]
        direction = np.array([math.cos(phi), math.sin(phi)])
        # hub 1 carries the rotor of a rigid joint 1 (the single link's), not of a prescribed
        # one (an ideal drive bypasses it, as the single link's)
        J_hub = (X.hub_body_inertia(p) if i == 0 and not X.kind_of(drives[0]).imposed
                 else p.hub_inertia)
        hub_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[float(pivot[0]),
                                                                     float(pivot[1]), phi]))
        hub = mbs.AddObject(ObjectRigidBody2D(nodeNumber=hub_node, mass=1.0 if i == 0 else 0.0,
                                              inertia=J_hub))
        mbs.AddObject(RevoluteJoint2D(markerNumbers=[
            ground.position_marker if i == 0 else parent_pivot,
            mbs.AddMarker(MarkerBodyPosition(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))]))
        hub_rigid = mbs.AddMarker(MarkerBodyRigid(bodyNumber=hub, localPosition=[0.0, 0.0,
                                                                                 0.0]))
        beta = kelvin_voigt_coefficient(p)
        link = add_link(mbs, hub_rigid, p.length, settings.n_elements,
                        mass_per_length=p.mass_per_length, bending_stiffness=p.bending_stiffness,
                        axial_stiffness=p.axial_stiffness, beta=beta,
                        reduced_integration=settings.reduced_integration,
                        start=(float(pivot[0]), float(pivot[1])), angle=phi)
        tip_node = None
        last = i == n - 1
        if p.payload_inertia > 0 or p.payload_offset > 0 or not last:
            # a rigid body, its node at its centre e beyond the tip along the tip's tangent,
            # clamped to the cable's end (position and slope): the single link's payload, and
            # for i < n the next joint's housing (massless without a payload)
            e = p.payload_offset
            centre = pivot + (p.length + e) * direction
            tip_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[
                float(centre[0]), float(centre[1]), phi]))
            body = mbs.AddObject(ObjectRigidBody2D(nodeNumber=tip_node, mass=p.payload_mass,
                                                   inertia=p.payload_inertia))
            m_tip = mbs.AddMarker(MarkerBodyRigid(bodyNumber=link.cables[-1],
                                                  localPosition=[link.element_length, 0.0, 0.0]))
            m_pay = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=[-e, 0.0, 0.0]))
            mbs.AddObject(GenericJoint(markerNumbers=[m_tip, m_pay],
                                       constrainedAxes=[1, 1, 0, 0, 0, 1],
                                       visualization=VGenericJoint(show=False)))
            if not last:
                parent_pivot = mbs.AddMarker(MarkerBodyPosition(bodyNumber=body,
                                                                localPosition=[-e, 0.0, 0.0]))
            if g is not None and p.payload_mass > 0:
                mbs.AddLoad(LoadMassProportional(
                    markerNumber=mbs.AddMarker(MarkerBodyMass(bodyNumber=body)),
                    loadVector=[0.0, -g, 0.0]))
        elif p.payload_mass > 0:
            point = mbs.AddObject(MassPoint2D(nodeNumber=link.nodes[-1], mass=p.payload_mass))
            if g is not None:
                mbs.AddLoad(LoadMassProportional(
                    markerNumber=mbs.AddMarker(MarkerBodyMass(bodyNumber=point)),
                    loadVector=[0.0, -g, 0.0]))
        if g is not None:
            for cable in link.cables:
                mbs.AddLoad(LoadMassProportional(
                    markerNumber=mbs.AddMarker(MarkerBodyMass(bodyNumber=cable)),
                    loadVector=[0.0, -g, 0.0]))
        hubs.append(hub_node)
        inertias.append(J_hub)
        angles.append(phi)
        links.append(link)
        tips.append((tip_node, p.payload_mass, p.payload_inertia))
        betas.append(beta)
        pivot = pivot + p.length * direction
    first = X.add_drive(mbs, ground, hubs[0], 2, segments[0], drives[0], settings.dt,
                        owner="ANCFSettings.dt", plant=plant)
    joints = [X.add_joint_motion(mbs, tips[i - 1][0], hubs[i], segments[i], drives[i])
              if X.kind_of(drives[i]).imposed else
              X.add_joint_drive(mbs, tips[i - 1][0], hubs[i], segments[i], drives[i],
                                settings.dt) for i in range(1, n)]
    chain = X.chain_pre_step(mbs, first, joints)
    system = ArmSystem(SC=SC, mbs=mbs, ground=ground, hubs=hubs, hub_inertia=inertias,
                       angles=angles, links=links, tips=tips, first=first, joints=joints,
                       chain=chain, betas=betas)
    if feedback is not None:
        X.chain_feedback(mbs, chain, feedback, arm_reader(system, arm, feedback.outputs),
                         settings.dt, owner="ANCFSettings.dt")
    _add_sensors(system)
    mbs.Assemble()
    return system


def arm_reader(model: ArmSystem, arm: ArmParams, names: tuple) -> Callable:
    """``read(mbs) -> {name: value}``: the arm outputs ``names`` (``joint_angle_i``,
    ``joint_rate_i``, ``tip_deflection_i``, ``root_strain_i``) on the system's current state,
    as :func:`_collect` computes their histories: qᵢ hub i's rotation less its parent's (the
    tip body of link i−1, turning with that tip's tangent; q₁ hub 1's), the tip node in the
    frame turning with hub i about its pivot, (tᵢ/2) κ(0) of the first element."""
    OV = X.OV
    d2 = [_hermite(np.array([0.0]), link.element_length, 2)[0] for link in model.links]
    refs = {}

    def ref(node):
        if node not in refs:
            refs[node] = np.asarray(model.mbs.GetNodeParameter(node, "referenceCoordinates"),
                                    dtype=float)
        return refs[node]

    parents = [None] + [model.tips[i][0] for i in range(arm.n_joints - 1)]
    wanted = [parse_arm_output(name) + (name,) for name in names]

    def rotation(mbs, node):
        return ref(node)[2] + mbs.GetNodeOutput(node, OV.Coordinates)[2]

    def read(mbs):
        out = {}
        for kind, j, name in wanted:
            i = j - 1
            hub = model.hubs[i]
            if kind == "joint_angle":
                value = rotation(mbs, hub) - (0.0 if i == 0 else rotation(mbs, parents[i]))
            elif kind == "joint_rate":
                value = mbs.GetNodeOutput(hub, OV.Coordinates_t)[2] - (
                    0.0 if i == 0 else mbs.GetNodeOutput(parents[i], OV.Coordinates_t)[2])
            elif kind == "tip_deflection":
                theta = rotation(mbs, hub)
                pivot = ref(hub)[:2] + np.asarray(mbs.GetNodeOutput(hub, OV.Coordinates))[:2]
                tip = model.links[i].nodes[-1]
                x, y = ref(tip)[:2] + np.asarray(mbs.GetNodeOutput(tip, OV.Coordinates))[:2] \
                    - pivot
                value = -math.sin(theta) * x + math.cos(theta) * y
            else:                                 # root_strain
                k0, k1 = model.links[i].nodes[:2]
                q0 = ref(k0) + np.asarray(mbs.GetNodeOutput(k0, OV.Coordinates))
                q1 = ref(k1) + np.asarray(mbs.GetNodeOutput(k1, OV.Coordinates))
                w = d2[i]
                r2 = w[0] * q0[:2] + w[1] * q0[2:] + w[2] * q1[:2] + w[3] * q1[2:]
                r1 = q0[2:]
                kappa = (r1[0] * r2[1] - r1[1] * r2[0]) / (r1[0] ** 2 + r1[1] ** 2)
                value = 0.5 * arm.segments[i].thickness * kappa
            out[name] = float(value)
        return out

    return read


def _add_sensors(model: ArmSystem) -> None:
    """Node sensors (C++): each link's nodal coordinates and rates, each tip body's."""
    mbs, OV, S = model.mbs, X.OV, model.sensors

    def node_sensor(node, output):
        return mbs.AddSensor(SensorNode(nodeNumber=node, storeInternal=True,
                                        outputVariableType=output))

    S["nodes"] = [[node_sensor(k, OV.Coordinates) for k in link.nodes] for link in model.links]
    S["nodes_t"] = [[node_sensor(k, OV.Coordinates_t) for k in link.nodes]
                    for link in model.links]
    S["tip"] = [None if node is None else node_sensor(node, OV.Coordinates)
                for node, _, _ in model.tips]
    S["tip_t"] = [None if node is None else node_sensor(node, OV.Coordinates_t)
                  for node, _, _ in model.tips]
    # hubs 2 ... n: their joints' sensors hold them (hub 1's: joint 1's drive train)


def run_arm(plan: ArmPlan) -> ArmResult:
    """Solve an arm's plan and collect its result.

    The solver set-up is the single link's (:func:`flm_exu.models.ancf.collect.run_outcome`)
    with the arm's Newton tolerance (:func:`arm_newton_tolerance`) and full Newton when any
    link's first mode is not resolved by the step (``ANCFSettings.modified_newton`` per
    segment). Sets ``plan.full_tips`` (every step's tips, for the mesh check).

    Parameters
    ----------
    plan : ArmPlan

    Returns
    -------
    ArmResult
        Not yet finalized (:func:`flm_exu.checks.validity.finalize_arm` follows in
        ``Model.simulate``); ``success`` False with the solver's message when it stopped
        early, the arrays then up to the last converged step; ``wall_time`` the solve [s].
    """
    arm, settings, drives, t_end, model = (plan.params, plan.settings, plan.drive,
                                           plan.t_end, plan.model)
    p0, dt = arm.segments[0], settings.dt
    whole, last = X.time_steps(dt, t_end)
    steps = whole + (1 if last else 0)
    atol = arm_newton_tolerance(arm, drives, t_end, settings)
    modified = all(settings.modified_newton(s) for s in arm.segments)
    # any prescribed joint: its constraint's rule (rho_inf 0.8 by default), else joint 1's
    radius_drive = joint_drive(drives, 0)
    if not is_feedback(drives):
        radius_drive = next((d for d in drives if d.prescribed), radius_drive)
    sim, solver = X.solver_settings(
        dt, t_end, integrator=settings.integrator,
        spectral_radius=settings.resolved_spectral_radius(p0, radius_drive),
        relative_tolerance=settings.relative_tolerance, absolute_tolerance=atol,
        modified_newton=modified,
        discontinuous_tolerance=1e-4 * max(max(s.gear_ratio * s.friction_torque
                                                for s in arm.segments), 1e-2))
    status = X.run_dynamic(model.mbs, sim, solver, owner="ANCFSettings",
                           drive_parts=model.chain, dt=dt)
    rows = steps + 1
    if not status.ok:
        rows = min(rows, X.stored_rows(model.mbs, _all_sensors(model)))
    result, plan.full_tips = _collect(plan, rows, status, atol, modified)
    result.wall_time = status.wall_time
    result.stats["solve_time"] = status.wall_time
    return result


def _all_sensors(model: ArmSystem) -> list:
    out = list(model.first.sensors.values())
    for j in model.joints:
        out += list(j.sensors.values())
    for value in model.sensors.values():
        for v in value:
            out += v if isinstance(v, list) else ([] if v is None else [v])
    return out


def _link_history(model: ArmSystem, i: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Link i's absolute nodal coordinates (x, y, x', y') and rates, (rows, N + 1, 4)."""
    mbs, S = model.mbs, model.sensors
    ref = np.array([mbs.GetNodeParameter(k, "referenceCoordinates")
                    for k in model.links[i].nodes], dtype=float)
    q = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes"][i]], axis=1) + ref
    qd = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes_t"][i]], axis=1)
    return q, qd


def _cable_height(q: np.ndarray, le: float) -> np.ndarray:
    """∫ y dx over the cable [m²] from nodal coordinates (rows, N + 1, 4): 4 Gauss points
    per element, exact for the Hermite cubic."""
    xm, wm = _gauss(4, le)
    w = wm @ _hermite(xm, le, 0)             # weights of (y0, y0', y1, y1')
    return (w[0] * q[:, :-1, 1] + w[1] * q[:, :-1, 3] + w[2] * q[:, 1:, 1]
            + w[3] * q[:, 1:, 3]).sum(axis=1)


def _empty(plan: ArmPlan, status, n: int) -> ArmResult:
    z = np.zeros(0)
    zn = np.zeros((0, n))
    energy = ArmEnergy(kinetic=z, strain=z, joint=z, dissipated=z, input_work=z, gravity=z)
    return ArmResult(model="ancf", t=z, joint_angle=zn, joint_rate=zn, applied_torque=zn,
                     tip_deflection=[z] * n, stations=[z] * n,
                     deflection=[np.zeros((0, 0))] * n, root_strain=[z] * n,
                     end_effector=np.zeros((0, 2)), energy=energy, success=False,
                     message=status.message, params=plan.params, settings=plan.settings,
                     drive=drive_records(plan.drive), stats=dict(status.stats))


def _collect(plan: ArmPlan, rows: int, status, atol: float, modified: bool
             ) -> tuple[ArmResult, tuple | None]:
    """The result from the first ``rows`` stored rows, and every step's tips (None for an
    empty run)."""
    arm, settings, model, t_end = plan.params, plan.settings, plan.model, plan.t_end
    mbs, dt, n = model.mbs, settings.dt, arm.n_joints
    if rows == 0:
        return _empty(plan, status, n), None
    t = X.step_times(dt, t_end, rows)
    h = X.drive_histories(mbs, model.first, rows)
    # joint 1: its coordinate is the displacement from the reference angle q1(0)
    hub_angle = [h["hub_angle"] + model.angles[0]]
    hub_rate = [h["hub_rate"]]
    angle, rate = [hub_angle[0]], [h["hub_rate"]]
    applied, bearing = [h["applied_torque"]], [h["bearing_torque"]]
    friction = [h["friction_torque"]]
    kinetic = 0.0
    dissipated = h["friction_dissipated"] + h["bearing_dissipated"]
    work = h["input_work"]
    rotors = [h["rotor_kinetic"]]
    joint_energy = h["joint_energy"]
    for i, joint in enumerate(model.joints, start=1):
        j = X.joint_histories(mbs, joint, rows, model.angles[i - 1], model.angles[i])
        hub_angle.append(j["hub_angle"])
        hub_rate.append(j["hub_rate"])
        angle.append(j["angle"])
        rate.append(j["rate"])
        applied.append(j["applied_torque"])
        bearing.append(j["bearing_torque"])
        friction.append(j["friction_torque"])
        rotors.append(j["rotor_kinetic"])
        dissipated = dissipated + j["bearing_dissipated"] + j["friction_dissipated"]
        joint_energy = joint_energy + j["joint_energy"]
        work = work + j["input_work"]
    strain = structural = gravity = 0.0
    tip_defl, pivots, q_links = [], [], []
    for i, (p, link) in enumerate(zip(arm.segments, model.links)):
        q, qd = _link_history(model, i, rows)
        q_links.append(q)
        theta = hub_angle[i]
        if i == 0:
            pivot = None              # the fixed pivot at the origin (the single link's)
            pos = q[:, -1, :2]
        else:
            hub = X.sensor_data(mbs, model.joints[i - 1].sensors["hub"], None, rows)
            ref = np.asarray(mbs.GetNodeParameter(model.hubs[i], "referenceCoordinates"),
                             dtype=float)
            pivot = hub[:, :2] + ref[:2]
            pos = q[:, -1, :2] - pivot
        pivots.append(pivot)
        tip_defl.append(-np.sin(theta) * pos[:, 0] + np.cos(theta) * pos[:, 1])
        fields = link_fields(q, qd, link.element_length, link.reduced_integration)
        EA, EI = p.axial_stiffness, p.bending_stiffness
        strain = strain + (0.5 * EA * (fields["eps"] ** 2 @ fields["eps_w"]).sum(axis=1)
                           + 0.5 * EI * (fields["kappa"] ** 2 @ fields["kappa_w"]).sum(axis=1))
        kin = (p.mass_per_length * fields["ke_density"]
               + 0.5 * model.hub_inertia[i] * hub_rate[i] ** 2 + rotors[i])
        tip_node, m_p, J_p = model.tips[i]
        if tip_node is not None:
            v = X.sensor_data(mbs, model.sensors["tip_t"][i], None, rows)
            kin = kin + 0.5 * m_p * (v[:, 0] ** 2 + v[:, 1] ** 2) + 0.5 * J_p * v[:, 2] ** 2
        elif m_p > 0:
            kin = kin + 0.5 * m_p * (qd[:, -1, 0] ** 2 + qd[:, -1, 1] ** 2)
        kinetic = kin if i == 0 else kinetic + kin
        if model.betas[i] > 0:
            d_eps = (np.diff(fields["eps"], axis=0) ** 2 @ fields["eps_w"]).sum(axis=1)
            d_kap = (np.diff(fields["kappa"], axis=0) ** 2 @ fields["kappa_w"]).sum(axis=1)
            structural = structural + np.concatenate([[0.0], np.cumsum(
                model.betas[i] * (EA * d_eps + EI * d_kap) / X.step_lengths(dt, t_end, rows))])
        if arm.gravity is not None:
            height = p.mass_per_length * _cable_height(q, link.element_length)
            if tip_node is not None:
                ref_y = float(mbs.GetNodeParameter(tip_node, "referenceCoordinates")[1])
                y = X.sensor_data(mbs, model.sensors["tip"][i], 1, rows) + ref_y
                height = height + m_p * y
            elif m_p > 0:
                height = height + m_p * q[:, -1, 1]
            gravity = gravity + arm.gravity * height
    zeros = np.zeros(rows)
    structural = structural + zeros
    dissipated = dissipated + structural
    gravity = gravity + zeros
    end = q_links[-1][:, -1, :2].copy()
    stack = np.column_stack
    series = dict(t=t, joint_angle=stack(angle), joint_rate=stack(rate),
                  applied_torque=stack(applied), end_effector=end)
    energy = dict(kinetic=kinetic, strain=strain, joint=joint_energy,
                  dissipated=dissipated, input_work=work, gravity=gravity)
    extra = dict(hub_angle=stack(hub_angle), bearing_torque=stack(bearing),
                 friction_torque=stack(friction), dissipated_structural=structural)
    pick = np.arange(rows)
    if settings.output_step is not None:
        k = max(1, int(round(settings.output_step / dt)))
        pick = np.arange(0, rows, k)
        if status.ok and pick[-1] != rows - 1:
            pick = np.append(pick, rows - 1)
    series = {key: v[pick] for key, v in series.items()}
    energy = {key: v[pick] for key, v in energy.items()}
    extra = {key: v[pick] for key, v in extra.items()}
    stations, shapes, strains, tips = [], [], [], []
    for i, (p, link) in enumerate(zip(arm.segments, model.links)):
        q = q_links[i][pick]
        if pivots[i] is not None:
            q = q.copy()
            q[:, :, :2] -= pivots[i][pick][:, None, :]
        x, shape = link_shape(q, hub_angle[i][pick], link, p.length, settings.n_stations)
        tip = tip_defl[i][pick]
        shape[:, -1] = tip                           # the same tip, bit for bit
        stations.append(x)
        shapes.append(shape)
        tips.append(tip)
        strains.append(link_sensors(q, np.zeros((len(q), 4)), link,
                                    p.thickness)["root_strain"])
    stats = dict(status.stats, n_elements=settings.n_elements, dt=dt,
                 integrator=settings.integrator, absolute_tolerance=atol,
                 modified_newton=modified, n_joints=n)
    result = ArmResult(model="ancf", tip_deflection=tips, stations=stations,
                       deflection=shapes, root_strain=strains, energy=ArmEnergy(**energy),
                       success=status.ok, message=status.message, params=arm,
                       settings=settings, drive=drive_records(plan.drive),
                       stats=stats, extra=extra, **series)
    return result, (t, tip_defl)


def arm_validity_limits(plan: ArmPlan, simulate: Callable) -> ValidityLimits:
    """The validity range of an arm's run: the settings' limits and, with
    ``ANCFSettings.max_mesh_error``, the mesh check per link (see the module).

    Parameters
    ----------
    plan : ArmPlan
        After the run (``plan.result`` set).
    simulate : callable
        ``simulate(arm, drives, t_end, settings)``: how the companion runs (the model's own,
        passed in so that this module does not import the model).
    """
    settings = plan.settings
    limits = settings.validity_limits()
    if settings.max_mesh_error is None or plan.result is None or plan.full_tips is None:
        return limits
    n = settings.n_elements
    other = n // 2 if n >= 2 else 2
    mesh = CompanionCheck(
        "mesh", settings.max_mesh_error, _mesh_estimate(plan, simulate, other),
        f"in the worst link from the mesh (estimate: each link's tip against a companion arm "
        f"of {other} element{'s' if other != 1 else ''} per link)",
        "ANCFSettings.max_mesh_error",
        "the mesh does not resolve this run; raise ANCFSettings.n_elements (e.g. to "
        f"{min(2 * n, _MAX_ELEMENTS)}), or set max_mesh_error=None to accept this mesh")
    return replace(limits, companions=(mesh,))


#: a link's mesh estimate above this fraction of the bound is confirmed against a companion
#: arm of twice the elements (as the single link's, checks._CONFIRM)
_CONFIRM = 0.5



def companion_drives(plan: ArmPlan):
    """The drives a companion arm runs: the run's own; under an arm's Feedback the same
    loop with a controller that starts anew (:meth:`~flm_exu.drives.Feedback.fresh`), or
    where the controller cannot run again the torques the run's loads held at every step,
    one :class:`~flm_exu.drives.TabulatedTorque` per joint (their piecewise-linear
    interpolant is what the trapezoidal rule integrated, impulse corrections included)."""
    drive = plan.drive
    if not is_feedback(drive):
        return drive
    fresh = drive.fresh()
    if fresh is not None:
        return fresh
    from ...drives import TabulatedTorque

    mbs, model = plan.model.mbs, plan.model
    times = np.asarray(plan.full_tips[0], dtype=float)
    rows = len(times)
    tables = [X.applied_torque_table(mbs, model.first, times)[1]]
    tables += [X.sensor_data(mbs, j.sensors["load"], 0, rows) / j.params.gear_ratio
               for j in model.joints]
    return tuple(TabulatedTorque(times=tuple(times), torques=tuple(u)) for u in tables)


def _mesh_estimate(plan: ArmPlan, simulate: Callable, other: int) -> Callable:
    """The mesh check's estimate, for ``finalize_arm``: (t, tip, threshold) ->
    CompanionEstimate, the worst link's (its ``tip`` argument unused: every link's tip is
    the run's own). Per-link errors go to ``stats["mesh_errors"]``."""
    result, settings = plan.result, plan.settings
    n = settings.n_elements
    # the single link's factor and its confirmation near the bound (checks._mesh_estimate:
    # d/2 against half the elements; beyond half the bound, against twice the elements at
    # the observed rate, between 4/3 and 2 times that change)
    factor = 1.0 / 2.0 if other < n else 4.0 / 3.0
    finer = 2 * n if other < n and 2 * n <= _MAX_ELEMENTS else None
    # as the single link's (checks._mesh_estimate): sampled as the run, at least every 1 ms
    step = settings.output_step
    companion = replace(settings, n_elements=other, max_mesh_error=None,
                        output_step=None if step is None else min(step, COARSEST_OUTPUT),
                        max_energy_residual=None, max_phase_error=None,
                        max_momentum_error=None, max_step_error=None)
    times, full = plan.full_tips
    cache: dict = {}

    def companion_run(elements: int):
        if elements not in cache:
            cache[elements] = simulate(plan.params, companion_drives(plan), plan.t_end,
                                       replace(companion, n_elements=elements))
        return cache[elements]

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        rows, end = len(t), float(t[-1]) + 1e-12
        angles = np.asarray(result.extra["hub_angle"])[:rows]
        found, errors = [], []

        def against(i: int, tip, elements: int, factor: float):
            def run() -> CompanionRun:
                c = companion_run(elements)
                grid = np.asarray(c.t, dtype=float)
                m = int(np.searchsorted(grid, end, side="right"))
                checked = int(np.searchsorted(times, end, side="right"))
                # both on the companion's step grid: the run's every-step tip at its samples
                return CompanionRun(tip=np.asarray(c.tip_deflection[i])[:m], times=grid[:m],
                                    failed="" if c.success else c.message[:160],
                                    reference=np.interp(grid[:m], times, full[i]),
                                    peak=float(np.max(np.abs(full[i][:checked]), initial=0.0)))

            return companion_estimate(t, tip, threshold, run,
                                      f"the {elements}-element companion arm", factor=factor,
                                      start=start)

        for i, s in enumerate(plan.params.segments):
            tip = np.asarray(result.tip_deflection[i])[:rows]
            travel = s.length * float(np.max(np.abs(angles[:, i] - angles[0, i]), initial=0.0))
            if float(np.max(np.abs(tip), initial=0.0)) <= _NEGLIGIBLE_TIP * travel:
                errors.append(None)             # a stiff link: nothing to decide
                continue
            one = against(i, tip, other, factor)
            if finer is not None and one.available and one.relative_error > _CONFIRM * threshold:
                coarse_change = one.relative_error / factor
                fine_change = against(i, tip, finer, 1.0).relative_error
                rate = (1.0 / (1.0 - fine_change / coarse_change)
                        if 0.0 < fine_change < coarse_change else 2.0)
                one = against(i, tip, finer, min(2.0, max(4.0 / 3.0, rate)))
            found.append(one)
            errors.append(one.relative_error)
        result.stats["mesh_errors"] = errors
        if not found:
            return CompanionEstimate(0.0, None, time.perf_counter() - start)
        firsts = [f.first_time for f in found if f.first_time is not None]
        untils = [f.valid_until for f in found if f.valid_until is not None]
        notes = [f.note for f in found if f.note]
        values = [f.relative_error for f in found]
        worst = math.nan if any(math.isnan(v) for v in values) else max(values)
        return CompanionEstimate(worst, min(firsts) if firsts else None,
                                 time.perf_counter() - start, notes[0] if notes else "",
                                 min(untils) if untils else None)

    return estimate
