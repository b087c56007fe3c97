r"""The ``cms`` model of a serial arm (:class:`~flm_exu.arm.ArmParams`): one floating-frame
Craig–Bampton body per link, chained by revolute joints in Exudyn (:func:`build_arm`), its
checks before any solve (:func:`check_arm_run`), its run collected into an
:class:`~flm_exu.arm_results.ArmResult` (:func:`run_arm`) and its validity range
(:func:`arm_validity_limits`).

The chain (planar, x–y; gravity g along −y when ``ArmParams.gravity`` is set)
------------------------------------------------------------------------------
For segment i = 1 … n, in its start configuration (``joint_angles``, undeformed, at rest:
link i along φᵢ = q₁ + … + qᵢ from joint i at Pᵢ):

- **link i**: the single link's reduced body (:func:`~flm_exu.models.cms.basis.mode_basis` of
  segment i: one cached basis per distinct segment, its payload, the tip body, in the FE mass
  matrix before the reduction as for the single link) on its Rxyz frame node at Pᵢ turned by
  φᵢ, Kelvin–Voigt damping β of the segment. The frame's z, rot_x and rot_y are held by
  coordinate constraints (planar motion); frame 1's x and y too (the fixed pivot, exactly the
  single link's five constraints); rot_z is φᵢ, the hub's absolute angle.
- **hub i**: hub 1 is the single link's (a rigid body of inertia I_h, + G² I_r with a rigid
  joint, on frame 1); hubs 2 … n are massless (their mass is the tip body before them, in
  link i−1's solid, as :func:`flm_exu.arm.rigid_dynamics`) with I_h on frame i's rot_z.
- **housing i** (i < n, the next motor's stator): a massless ``Node1D``, the housing's
  rotation, held to link i's tip face's by one linear ``CoordinateVectorConstraint``:
  θ_h = φᵢ + ρ · q, ρ the face's linearised least-squares rotation per mode
  (:func:`face_rotation`, what a ``MarkerSuperElementRigid`` reads of the face to first
  order). Joint i+1's pivot is the face's centre (a ``MarkerSuperElementPosition`` on its
  centre node, :func:`pivot_weights`; a ``RevoluteJoint2D`` to frame i+1's position): Pᵢ₊₁
  = Pᵢ + Lᵢ (cos φᵢ, sin φᵢ) at the start, so qᵢ₊₁ is hub i+1's angle from the tip face's
  rotation, the solid's counterpart of the tip tangent. The tip body's mass, inertia and
  offset stay in link i's solid (the modes include them); the housing only carries the
  joint's reaction, its bearing and its rotor. (It was a massless ``NodeRigidBody2D``
  clamped by a ``GenericJoint`` to a ``MarkerSuperElementRigid`` on the face: the same
  results to 3e-7 rad, but that marker's reaction forces took half of Exudyn's solve.)
- **joint drives**: joint 1 the single link's drive train against the ground
  (:func:`flm_exu.models.exudyn_adapter.add_drive`: rotor, joint spring, bearing, Coulomb
  friction, torque); joints 2 … n the relative torque between housing i−1 and frame i with its
  reaction, the rotor on the housing turning at ω_{i−1}' + G q̇ᵢ (ω_{i−1}' the tip face's
  rate) and the relative bearing damping
  (:func:`flm_exu.models.exudyn_adapter.add_joint_drive`), with a joint spring's rotor on its
  own coordinate and Coulomb friction with stiction at the rotor bearing (as the ``ancf``
  arm's).
- **prescribed joints** (as the ``ancf`` arm's): a joint whose drive is a
  :class:`~flm_exu.drives.PrescribedMotion` θ(t) follows qᵢ(t) = qᵢ(0) + θ(t) by a
  coordinate constraint: joint 1 the single link's prescribed hub
  (:func:`flm_exu.models.exudyn_adapter.add_drive`, hub 1 then of inertia I_h only), joints
  2 … n between housing i−1 and frame i
  (:func:`flm_exu.models.exudyn_adapter.add_joint_motion`). An ideal drive: that joint's
  rotor, bearing, spring and friction are left out; the torque its constraint takes is
  ``applied_torque[:, i]`` and its work ∫ τᵢ dqᵢ is in the input work. Torques and motions
  may be mixed; the settings' ρ∞ = 1 is then taken as 0.8 (:func:`arm_spectral_radius`).
- **gravity**: on each reduced body as the force m g at a point that moves with its first
  moment, m r_c = m p + A (m χ + S_Ψ q) (χ the centre of mass at rest, S_Ψ = Φₜᵀ M Ψ the
  modes' first moments: the body's mass integral in its frame, what its kinetic energy is
  built on): a ``MarkerSuperElementPosition`` on 3m + 4 mesh nodes whose weights reproduce
  1, χ and S_Ψ/m exactly (picked by a pivoted QR of those conditions). Exudyn's own
  ``LoadMassProportional`` on the body leaves out the rotation's derivative of A S_Ψ q: a
  hanging 0.5 m link then gained 6.8e-4 of its potential's swing in 0.5 s at any step; the
  point force conserves the energy to 5e-8 (measured). The hubs and housings are massless.

A one-segment arm without gravity runs the single link's code path
(:func:`flm_exu.models.cms.model.simulate`, its checks included: the stiffening pair, the step
and momentum checks) and is returned as an ArmResult: the single link's numbers bit for bit.
With gravity (the single link has none) it runs the chain above, which for one segment is
the single link's system plus the gravity point force (without gravity it equals the single
link's to round-off, tests/test_arm_cms.py).

Energies (the single link's bookkeeping, summed over the chain)
---------------------------------------------------------------
Kinetic: each reduced body with its frame's translation (the single link's
½ θ̇² J(q) − θ̇ c(q)·q̇ + ½ q̇ᵀ M q̇, plus ½ m |ṗ|² + ṗ · A [θ̇ e_z × (m χ + S_Ψ q) + S_Ψ q̇]),
hubs, rotors (joint 1's in hub 1 or on its spring; joints ≥ 2: ½ I_r (G φ̇ᵢ + (1 − G)
ω_{i−1}')², ω' the housing's rate). Strain: ½ qᵀ K q per link. Gravity: g (m p_y + [A (m χ +
S_Ψ q)]_y) per link. Dissipated: friction and bearings (trapezoidal work of their torques on
the joint angles) and each body's Kelvin–Voigt damping (the single link's discrete work).
Input work: Σ trapezoidal work of Gᵢ uᵢ on qᵢ.

Validity (:func:`arm_validity_limits`, :func:`flm_exu.checks.validity.finalize_arm`)
-------------------------------------------------------------------------------------
Divergence; each link's tip within ``max_deflection`` Lᵢ; the missing centrifugal stiffening
per link (``max_stiffening_error``: the ``amm`` arm of 4 modes per link with and without
``geometric_stiffening``, each link's tip, as the single link's pair; not skipped on a
first-order estimate: in a chain the axial loads also come from the joints' accelerations and
gravity); the time step per link (``max_step_error``: the same arm at twice the step, 0.6 of
each link's change, or at half the step, twice it, as :mod:`flm_exu.checks.step`); the energy
balance. The link that leaves a bound first decides and is named. A link whose tip peak is
below 1e-3 of its travel (a stiff link) is not companion-checked (the single link's rule).
With prescribed joints the ``amm`` pair (which has none) replays the torque each one's
constraint took on an ideal drive (:func:`amm_companion`); the step companion at 2 dt runs
only where the motions' breakpoints lie on its grid (else at dt/2).

Coverage: the root strain is never vouched for (as the single link's cms: the solid's strain
at the clamp has no estimate); where the stiffening pair cannot run this arm (the ``amm`` arm
refuses torques that are not piecewise linear) the tips,
shapes and end effector are declared not vouched for, with the reason.

Feedback (the ANCF arm's machinery)
-----------------------------------
Under one arm's :class:`~flm_exu.drives.Feedback` the joints' loads (built with zero torques)
are set by one pre-step (:func:`flm_exu.models.exudyn_adapter.chain_feedback`: zero-order
hold, each sample's impulse exact, saturation per joint), reading :func:`arm_reader`: qᵢ
frame i's rotation less housing i−1's (the tip face's), q̇ᵢ likewise, the tip face's centre
in link i's frame (the result's ``tip_deflection``), (tᵢ/2) κ(0) · q (the result's
``root_strain``). A one-segment arm under an arm's Feedback runs this chain (the single link's
Feedback reads the single link's outputs). The companions (the stiffening pair's ``amm`` arm,
the step companions) close the same loop with ``Feedback.fresh()``, or where the controller
cannot run again replay every joint's load as the run held it (:func:`companion_drives`).
The root strain stays not vouched for (above); a controller that reads it closes the loop on
a measurement no check vouches for, and then no output is vouched for.

The linear plant: :mod:`flm_exu.models.cms.arm_plant` (under gravity too).

Joint springs and Coulomb friction at joints 2 … n: the shared joint drive's
(:func:`flm_exu.models.exudyn_adapter.add_joint_drive`, as the ``ancf`` arm's).

Not yet for arms: initial states, the momentum balance (arms record no angular momentum)
and mode shapes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ..beam_modes import kelvin_voigt_coefficient
from ...arm import ArmParams, check_drives, check_torque_drives, drive_records, is_feedback
from ...arm_results import ArmEnergy, ArmResult
from ...checks.companion import CompanionRun, companion_estimate, worst_link_estimate
from ...checks.validity import _NEGLIGIBLE_TIP, CompanionCheck, ValidityLimits
from .basis import ModeBasis, mode_basis
from .settings import CMSSettings, check_mesh_size
from .stations import station_operator
from .system import HUB_COORDINATE, _HUB_MASS, _first_in_plane, check_drive

__all__ = ["CMSArmSystem", "CMSArmPlan", "check_arm_run", "build_arm", "run_arm",
           "arm_validity_limits", "arm_frequencies", "routes_single", "single_as_arm",
           "memory_estimate", "gravity_weights", "arm_reader", "companion_drives",
           "joint_drive"]

_OWNER = "the cms model of an arm"
#: the housing's rotation: its Node1D's one coordinate
_HOUSING_COORDINATE = 0
#: generalized-α's ρ∞ for an arm with a prescribed joint where the settings give 1 (see
#: arm_spectral_radius)
_PRESCRIBED_SPECTRAL_RADIUS = 0.8
#: the step companions' factors (flm_exu.checks.step: e <= 0.6 d against twice the step,
#: e <= 2 d against half of it)
_COARSER, _FINER = 0.6, 2.0


@dataclass
class _Link:
    """Item numbers and constants of one link of the chain."""

    basis: ModeBasis
    body: int
    frame: int
    modal: int
    hub: int | None
    hub_inertia: float
    beta: float
    angle: float            # φᵢ(0) [rad]
    pivot: np.ndarray       # Pᵢ(0) [m]
    housing: int | None = None
    housing_angle: float = 0.0
    sensors: dict = field(default_factory=dict)


@dataclass
class CMSArmSystem:
    """An assembled arm (from :func:`build_arm`).

    Attributes
    ----------
    SC, mbs : exudyn objects
    links : list of _Link
        Per segment: its basis, body, frame and modal nodes, hub, housing (None for the last),
        reference angle φᵢ(0) [rad] and pivot Pᵢ(0) [m], sensors.
    first : DriveParts
        Joint 1's drive train.
    joints : list of JointParts
        Joints 2 … n.
    chain : ChainDrive
        The installed pre-step of all joints (for the solver).
    """

    SC: object
    mbs: object
    links: list
    first: object
    joints: list
    chain: object


@dataclass
class CMSArmPlan:
    """The run plan of the ``cms`` model for an arm.

    Attributes
    ----------
    params : ArmParams
    drive : tuple of TorqueDrive or PrescribedMotion, or Feedback
        One per joint (or one Feedback for all).
    t_end : float
        [s].
    settings : CMSSettings
    model : CMSArmSystem or None
        None for a one-segment arm without gravity (the single link's path: ``single``).
    single : object
        A one-segment arm: the single link's finalized SimulationResult after the run.
    single_simulate : callable or None
        The single link's ``simulate(link, drive, t_end, settings)`` (the model's, passed
        in so that this module does not import the model).
    arm_simulate : callable or None
        ``arm_simulate(arm, drives, t_end, settings)``: the arm's own run, for the step
        companions.
    result : ArmResult or None
        Set by the run.
    """

    params: ArmParams
    drive: tuple
    t_end: float
    settings: CMSSettings
    model: CMSArmSystem | None
    single: object = None
    single_simulate: object = None
    arm_simulate: object = None
    result: ArmResult | None = None
    #: set by the run: the stored step rows (every step's, for a replay of a Feedback's loads)
    rows: int | None = None


def routes_single(arm: ArmParams) -> bool:
    """Whether the arm runs the single link's code path: one segment, no gravity (the single
    link has none). Under an arm's Feedback (whose outputs are the arm's) the caller runs
    the chain instead (:meth:`flm_exu.models.cms.model.CMS.build`)."""
    return arm.n_joints == 1 and arm.gravity is None


def joint_drive(drives, i: int):
    """Joint i's drive for the per-segment checks and tolerances (0-based): its own, or
    under an arm's Feedback the Feedback with joint i's saturation (as the ANCF arm's)."""
    if not is_feedback(drives):
        return drives[i]
    if isinstance(drives.saturation, tuple):
        return replace(drives, saturation=drives.saturation[i])
    return drives


def check_arm_run(arm: ArmParams, drives, t_end: float, settings: CMSSettings) -> tuple:
    """Check an arm's run before anything is meshed or solved; return the drives as a tuple.

    Raises
    ------
    TypeError, ValueError
        When ``drives`` is not one motor torque or prescribed motion (from rest: θ(0) =
        θ̇(0) = 0) per joint nor one arm's Feedback (:func:`flm_exu.arm.check_arm_feedback`:
        its outputs, its saturation per joint; a Feedback in a tuple), a motion's
        breakpoints are off the step grid,
        the output step exceeds ``t_end``, a segment's mesh size or
        slenderness does not fit (:func:`~flm_exu.models.cms.settings.check_mesh_size`, per
        segment), or the step does not suit a segment's drive (the single link's checks:
        ``CMSSettings.dt``, ``max_phase_error``).
    """
    drives = check_drives(arm, drives)
    check_torque_drives(drives, _OWNER, prescribed=True)
    for i, s in enumerate(arm.segments):
        if s.payload_offset > 0 and (i > 0 or arm.gravity is not None):
            where = (f"segment {i}'s frame rides on the joint before it" if i > 0 else
                     "gravity acts on its first moment")
            raise ValueError(
                f"ArmParams.segments[{i}].payload_offset = {s.payload_offset!r} m: {_OWNER} "
                f"holds an offset payload only on a frame that neither translates nor "
                f"carries gravity (segment 0 without gravity, the single link's); here "
                f"{where}, and the floating-frame reduction takes the offset's coupling "
                f"(m e, in the FE mass matrix between the face's displacements and its "
                f"rotation) as isotropic, which it is not: the frame's translation and "
                f"gravity would see the payload at the face, not e beyond it. Use "
                f"payload_offset=0 for segment {i}, or the 'ancf' or 'amm' model")
    if settings.output_step is not None and settings.output_step > t_end:
        raise ValueError(f"CMSSettings.output_step = {settings.output_step:g} s exceeds "
                         f"t_end = {t_end:g} s")
    for i, s in enumerate(arm.segments):
        try:
            check_mesh_size(s, settings)
        except ValueError as exc:
            raise ValueError(f"ArmParams.segments[{i}]: {exc}") from None
    for i, s in enumerate(arm.segments):
        d = joint_drive(drives, i)
        # each segment as the single link would check it (its own first frequency: an
        # estimate of the chain's, which the other segments lower or raise)
        check_drive(s, d, t_end, settings)
    return drives


def gravity_weights(basis: ModeBasis) -> tuple[np.ndarray, np.ndarray]:
    """Mesh nodes and weights w of a point that moves with the body's first moment: Σ w = 1,
    Σ wₖ x̄ₖ = χ and Σ wₖ Ψₖ = S_Ψ / m (each direction, each mode), exactly.

    3 m + 4 conditions on the nodes' values; the nodes are those a QR with column pivoting
    of the conditions picks first (a well-conditioned square system, solved exactly).
    """
    from scipy.linalg import qr

    interface = basis.interface
    m = float(interface.totalMass)
    chi = np.asarray(interface.chiU, dtype=float)
    first = np.asarray(interface.mPhitTPsi, dtype=float)          # (3, n_modes)
    modes = np.asarray(interface.modeBasis, dtype=float)
    x_ref = np.asarray(interface.xRef, dtype=float).reshape(-1, 3)
    n_modes = modes.shape[1]
    rows = [np.ones(len(x_ref))] + [x_ref[:, d] for d in range(3)] + \
        [modes[d::3, j] for d in range(3) for j in range(n_modes)]
    C = np.array(rows)
    b = np.concatenate([[1.0], chi, (first / m).ravel()])
    _, _, pivots = qr(C, pivoting=True, mode="economic")
    nodes = np.sort(pivots[:C.shape[0]])
    weights = np.linalg.solve(C[:, nodes], b)
    return nodes, weights


def _rotation(angle: float) -> list:
    c, s = math.cos(angle), math.sin(angle)
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


def face_rotation(basis: ModeBasis) -> np.ndarray:
    """The tip face's rotation about z per unit modal coordinate, (m,) [rad]: the linearised
    least-squares rotation of the face nodes' displacements about their weighted centre,
    θ = J⁻¹ Σ wₖ dₖ × uₖ with J = Σ wₖ (|dₖ|² I − dₖ dₖᵀ) (dₖ a node's offset from the
    centre), its z component. What ``MarkerSuperElementRigid`` reads of a face to first
    order (the linear solid's own rotation; they differ by O(θ³))."""
    interface, nodes, w = basis.interface, basis.tip_nodes, basis.tip_weights
    rows = (3 * np.asarray(nodes)[:, None] + np.arange(3)).ravel()
    x_ref = np.asarray(interface.xRef)[rows].reshape(-1, 3)
    modes = np.asarray(interface.modeBasis)[rows].reshape(len(nodes), 3, -1)
    d = x_ref - w @ x_ref
    J = np.einsum("k,ki,kj->ij", w, d, d)
    J = np.trace(J) * np.eye(3) - J
    moment = np.einsum("k,ki,kjm->ijm", w, d, modes)        # Σ w d_i u_j per mode
    torque = np.stack([moment[1, 2] - moment[2, 1], moment[2, 0] - moment[0, 2],
                       moment[0, 1] - moment[1, 0]])
    return np.linalg.solve(J, torque)[2]


def pivot_weights(basis: ModeBasis) -> tuple[np.ndarray, np.ndarray]:
    """Face nodes and weights of joint i+1's pivot on link i's tip face: the face's centre
    node where the mesh has one (27-node bricks always do: the link's axis at its end), else
    a point that is the face's weighted centre in the plane of motion exactly (Σ w = 1,
    Σ wₖ (x̄ₖ, ȳₖ) and Σ wₖ Ψₖ (x, y rows, each mode) those of the face's area weights) on as
    few of its nodes as a QR with column pivoting of the conditions (rows scaled to 1) needs
    for a residual below 1e-12 (the default mesh's 15-node face, 4 modes: 7).

    Exudyn's ``MarkerSuperElementPosition`` costs about 1 µs per node and Newton iteration,
    the arm's largest constraint cost once the clamp is linear (the 7-node centre: 25 % more
    solve time on the two-link arm of benchmarks/bench_arm.py than the centre node). The two
    pivots differ by the section's Poisson warping only: on that arm with ν = 0 by 1e-8 of
    the joints' travel and the tips' peaks, with ν = 0.33 by 5.8e-5 / 2.7e-5 of the joints'
    travel and 2.5e-4 / 2.3e-4 of the tips' peaks (measured), a hundredth of the arm's gap
    to the ``ancf`` arm."""
    from scipy.linalg import qr

    interface, nodes, w = basis.interface, np.asarray(basis.tip_nodes), basis.tip_weights
    rows = (3 * nodes[:, None] + np.arange(3)).ravel()
    x_ref = np.asarray(interface.xRef)[rows].reshape(-1, 3)
    modes = np.asarray(interface.modeBasis)[rows].reshape(len(nodes), 3, -1)
    centre = w @ x_ref
    size = float(np.max(np.ptp(x_ref, axis=0)))
    at_centre = np.flatnonzero(np.linalg.norm(x_ref - centre, axis=1) <= 1e-9 * size)
    if len(at_centre):
        return nodes[at_centre[:1]], np.ones(1)
    C = np.vstack([np.ones(len(nodes)), x_ref[:, 0], x_ref[:, 1]]
                  + [modes[:, d, j] for d in range(2) for j in range(modes.shape[2])])
    scale = np.max(np.abs(C), axis=1)
    keep = scale > 0
    C = C[keep] / scale[keep, None]
    b = C @ w
    _, _, order = qr(C, pivoting=True, mode="economic")
    for r in range(1, len(nodes)):
        chosen = np.sort(order[:r])
        found = np.linalg.lstsq(C[:, chosen], b, rcond=None)[0]
        if np.max(np.abs(C[:, chosen] @ found - b)) <= 1e-12:
            return nodes[chosen], found
    return nodes, np.asarray(w, dtype=float)


def _add_housing(mbs, basis: ModeBasis, body: int, phi: float) -> tuple[int, int]:
    """Housing i on link i's tip face (see the module): its rotation coordinate (a massless
    ``Node1D``) held to the face's, φᵢ + ρ · q (:func:`face_rotation`), by one linear
    ``CoordinateVectorConstraint``; joint i+1's pivot the face's centre
    (``MarkerSuperElementPosition``, :func:`pivot_weights`). Returns (housing node, pivot
    marker)."""
    from exudyn.itemInterface import (CoordinateVectorConstraint, MarkerNodeCoordinates,
                                      MarkerObjectODE2Coordinates, MarkerSuperElementPosition,
                                      Node1D, ObjectRotationalMass1D)

    housing = mbs.AddNode(Node1D(referenceCoordinates=[float(phi)],
                                 initialCoordinates=[0.0], initialVelocities=[0.0]))
    mbs.AddObject(ObjectRotationalMass1D(nodeNumber=housing, inertia=0.0))
    rho = face_rotation(basis)
    # the body's coordinates: its frame node's six (rot_z at HUB_COORDINATE), then the modes
    X0 = np.zeros((1, 6 + len(rho)))
    X0[0, HUB_COORDINATE] = 1.0
    X0[0, 6:] = rho
    mbs.AddObject(CoordinateVectorConstraint(
        markerNumbers=[mbs.AddMarker(MarkerObjectODE2Coordinates(objectNumber=body)),
                       mbs.AddMarker(MarkerNodeCoordinates(nodeNumber=housing))],
        scalingMarker0=X0, scalingMarker1=np.ones((1, 1)), offset=[0.0]))
    nodes, weights = pivot_weights(basis)
    pivot = mbs.AddMarker(MarkerSuperElementPosition(
        bodyNumber=body, meshNodeNumbers=[int(k) for k in nodes],
        weightingFactors=[float(v) for v in weights]))
    return housing, pivot


def _face(basis: ModeBasis) -> tuple[np.ndarray, np.ndarray]:
    """The tip face's weighted reference centre (3,) and mode rows (3, m), in the frame."""
    interface, nodes, w = basis.interface, basis.tip_nodes, basis.tip_weights
    rows = (3 * np.asarray(nodes)[:, None] + np.arange(3)).ravel()
    x_ref = np.asarray(interface.xRef)[rows].reshape(-1, 3)
    modes = np.asarray(interface.modeBasis)[rows].reshape(len(nodes), 3, -1)
    return w @ x_ref, np.einsum("i,ijk->jk", w, modes)


def build_arm(arm: ArmParams, settings: CMSSettings, drives: tuple,
              plant: bool = False) -> CMSArmSystem:
    """Build and assemble the Exudyn system of an arm (the chain of the module).

    Parameters
    ----------
    arm : ArmParams
        The segments, gravity g [m/s²] along −y (or None) and the start configuration
        ``joint_angles`` [rad]; the links start undeformed and at rest there.
    settings : CMSSettings
        The mesh, ``n_modes``, ``dt`` [s] (the torque samples).
    drives : tuple of TorqueDrive or PrescribedMotion, or Feedback
        One per joint, checked (:func:`check_arm_run`): a torque, or a prescribed motion of
        the joint angle (a constraint, see the module); or one arm's Feedback for all joints
        (zero torque loads built, the sampled controller installed:
        :func:`flm_exu.models.exudyn_adapter.chain_feedback` reading :func:`arm_reader`).
    plant : bool
        For a linear plant (:func:`flm_exu.models.cms.arm_plant.linear_arm_plant`): joint 1
        without friction or input (:func:`flm_exu.models.exudyn_adapter.add_drive`'s
        ``plant``), joints 2 … n with zero loads; ``drives`` is ignored.

    Returns
    -------
    CMSArmSystem
        Assembled, with its sensors (the chain's pre-step installed).
    """
    from exudyn.itemInterface import (CoordinateConstraint, LoadForceVector,
                                      MarkerNodeCoordinate, MarkerNodePosition,
                                      MarkerSuperElementPosition, ObjectGenericODE2,
                                      ObjectRigidBody, RevoluteJoint2D, SensorNode)
    from .. import exudyn_adapter as ex

    from ...drives import BangBang

    feedback = drives if is_feedback(drives) and not plant else None
    if feedback is not None or plant:
        drives = (BangBang(0.0),) * arm.n_joints    # the loads, set by the controller
    # a prescribed joint is an ideal drive: no rotor, bearing, spring or friction
    imposed = [ex.kind_of(d).imposed for d in drives]
    SC, mbs, ground = ex.new_system()
    bases: dict = {}
    links: list[_Link] = []
    pivot, phi = np.zeros(3), 0.0
    n, g = arm.n_joints, arm.gravity
    parent_pivot = None
    for i, p in enumerate(arm.segments):
        phi = phi + arm.joint_angles[i]
        if p not in bases:                  # one basis per distinct segment
            bases[p] = mode_basis(p, settings)
        basis = bases[p]
        beta = kelvin_voigt_coefficient(p)
        items = basis.interface.AddObjectFFRFreducedOrder(
            mbs, positionRef=[float(v) for v in pivot], initialVelocity=[0.0, 0.0, 0.0],
            rotationMatrixRef=_rotation(phi), initialAngularVelocity=[0.0, 0.0, 0.0],
            massProportionalDamping=0.0, stiffnessProportionalDamping=float(beta),
            gravity=[0.0, 0.0, 0.0])
        body, frame, modal = (items["oFFRFreducedOrder"], items["nRigidBody"],
                              items["nGenericODE2"])
        # planar: z, rot_x, rot_y held; link 1's x and y too (the fixed pivot)
        for c in (range(HUB_COORDINATE) if i == 0 else (2, 3, 4)):
            marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=frame, coordinate=c))
            mbs.AddObject(CoordinateConstraint(markerNumbers=[ground.coordinate_marker,
                                                              marker]))
        hub = None
        if i == 0:
            # hub 1 carries a rigid joint's rotor (the single link's), not a prescribed one's
            inertia = p.hub_inertia if imposed[0] else ex.hub_body_inertia(p)
            if inertia > 0:
                hub = mbs.AddObject(ObjectRigidBody(
                    nodeNumber=frame, mass=_HUB_MASS,
                    inertia=[inertia, inertia, inertia, 0.0, 0.0, 0.0]))
        else:
            inertia = p.hub_inertia
            if inertia > 0:
                mass = np.zeros((6, 6))
                mass[HUB_COORDINATE, HUB_COORDINATE] = inertia
                zero = ex.exu.MatrixContainer(np.zeros((6, 6)))
                hub = mbs.AddObject(ObjectGenericODE2(
                    nodeNumbers=[frame], massMatrix=ex.exu.MatrixContainer(mass),
                    stiffnessMatrix=zero, dampingMatrix=zero, forceVector=[0.0] * 6))
            # joint i's pivot: the frame's origin on housing i−1's centre
            mbs.AddObject(RevoluteJoint2D(markerNumbers=[
                parent_pivot, mbs.AddMarker(MarkerNodePosition(nodeNumber=frame))]))
        if g is not None:
            nodes, weights = gravity_weights(basis)
            centre = mbs.AddMarker(MarkerSuperElementPosition(
                bodyNumber=body, meshNodeNumbers=[int(k) for k in nodes],
                weightingFactors=[float(w) for w in weights]))
            mbs.AddLoad(LoadForceVector(markerNumber=centre, loadVector=[
                0.0, -g * float(basis.interface.totalMass), 0.0]))
        link = _Link(basis=basis, body=body, frame=frame, modal=modal, hub=hub,
                     hub_inertia=float(inertia), beta=float(beta), angle=float(phi),
                     pivot=pivot.copy())
        centre_local, _ = _face(basis)
        A = np.asarray(_rotation(phi))
        face = pivot + A @ centre_local
        if i < n - 1:
            housing, parent_pivot = _add_housing(mbs, basis, body, phi)
            link.housing, link.housing_angle = housing, float(phi)
        for name, kind in (("q", ex.OV.Coordinates), ("q_t", ex.OV.Coordinates_t)):
            link.sensors[name] = mbs.AddSensor(SensorNode(nodeNumber=modal, storeInternal=True,
                                                          outputVariableType=kind))
        links.append(link)
        pivot = np.array([face[0], face[1], 0.0])
    first = ex.add_drive(mbs, ground, links[0].frame, HUB_COORDINATE, arm.segments[0],
                         drives[0], settings.dt, owner="CMSSettings.dt",
                         **({"plant": True} if plant else {}))
    joints = [ex.add_joint_motion(mbs, links[i - 1].housing, links[i].frame, arm.segments[i],
                                  drives[i], parent_coordinate=_HOUSING_COORDINATE,
                                  hub_coordinate=HUB_COORDINATE)
              if imposed[i] else
              ex.add_joint_drive(mbs, links[i - 1].housing, links[i].frame, arm.segments[i],
                                 drives[i], settings.dt, parent_coordinate=_HOUSING_COORDINATE,
                                 hub_coordinate=HUB_COORDINATE) for i in range(1, n)]
    chain = ex.chain_pre_step(mbs, first, joints)
    system = CMSArmSystem(SC=SC, mbs=mbs, links=links, first=first, joints=joints,
                          chain=chain)
    if feedback is not None:
        ex.chain_feedback(mbs, chain, feedback,
                          arm_reader(system, arm, feedback.outputs, settings), settings.dt,
                          owner="CMSSettings.dt")
    mbs.Assemble()
    return system


def arm_reader(model: CMSArmSystem, arm: ArmParams, names: tuple,
               settings: CMSSettings) -> Callable:
    """``read(mbs) -> {name: value}``: the arm outputs ``names`` (``joint_angle_i``,
    ``joint_rate_i``, ``tip_deflection_i``, ``root_strain_i``) on the system's current state,
    as :func:`_collect` computes their histories: qᵢ frame i's rotation φᵢ less housing
    i−1's (the tip face's; q₁ = φ₁), the tip face's centre in link i's frame (its y), and
    (tᵢ/2) κ(0) · q (the root strain the cms never vouches for)."""
    from .. import exudyn_adapter as ex
    from ...outputs import parse_arm_output

    OV = ex.OV
    wanted = [parse_arm_output(name) + (name,) for name in names]
    faces, strains = {}, {}
    for kind, j, _ in wanted:
        i, link = j - 1, model.links[j - 1]
        if kind == "tip_deflection" and i not in faces:
            centre, rows = _face(link.basis)
            faces[i] = (float(centre[1]), np.asarray(rows[1], dtype=float))
        if kind == "root_strain" and i not in strains:
            shape = station_operator(link.basis, arm.segments[i], settings)
            strains[i] = 0.5 * arm.segments[i].thickness * np.asarray(shape.curvature)

    def rotation(mbs, i, kind):
        link = model.links[i]
        own = mbs.GetNodeOutput(link.frame, kind)[HUB_COORDINATE]
        if kind == OV.Coordinates:
            own = own + link.angle
        if i == 0:
            return own
        parent = model.links[i - 1]
        # a Node1D's output is a scalar
        other = float(np.atleast_1d(mbs.GetNodeOutput(parent.housing, kind))[
            _HOUSING_COORDINATE])
        if kind == OV.Coordinates:
            other = other + parent.housing_angle
        return own - other

    def read(mbs):
        out = {}
        for kind, j, name in wanted:
            i = j - 1
            if kind == "joint_angle":
                value = rotation(mbs, i, OV.Coordinates)
            elif kind == "joint_rate":
                value = rotation(mbs, i, OV.Coordinates_t)
            else:
                q = np.asarray(mbs.GetNodeOutput(model.links[i].modal, OV.Coordinates),
                               dtype=float)
                if kind == "tip_deflection":
                    value = faces[i][0] + q @ faces[i][1]
                else:                                 # root_strain
                    value = q @ strains[i]
            out[name] = float(value)
        return out

    return read


def arm_newton_tolerances(arm: ArmParams, drives: tuple, t_end: float,
                          settings: CMSSettings) -> tuple[float, float]:
    """(relative, absolute [N, N m]) Newton tolerances of an arm's run: the single link's
    rules (:meth:`CMSSettings.newton_relative_tolerance`, ``newton_absolute_tolerance``)
    per segment, the strictest of each."""
    rtol = min(settings.newton_relative_tolerance(s) for s in arm.segments)
    atol = min(settings.newton_absolute_tolerance(s, joint_drive(drives, i), t_end)
               for i, s in enumerate(arm.segments))
    return rtol, atol


def arm_spectral_radius(drives, settings: CMSSettings) -> float:
    """Generalized-α's ρ∞ of an arm's run: ``CMSSettings.spectral_radius``, but its default
    1 is taken as ``_PRESCRIBED_SPECTRAL_RADIUS`` (0.8, the ``ancf`` arm's default there)
    when a joint is prescribed: at ρ∞ = 1 the chain's constraint multipliers are not damped,
    and the torque a prescribed joint reports oscillated step to step (on
    tests/test_arm_prescribed.py's stiff arm joint 2's at 64 times the rigid chain's peak,
    its angle exact all along; at 0.95, 0.9 and 0.8 within 6e-4 of it: measured)."""
    radius = float(settings.spectral_radius)
    if radius == 1.0 and any(_prescribed(drives)):
        return _PRESCRIBED_SPECTRAL_RADIUS
    return radius


def run_arm(plan: CMSArmPlan) -> ArmResult:
    """Solve an arm's plan and collect its result (a one-segment arm without gravity: the
    single link's run, as an ArmResult).

    Returns
    -------
    ArmResult
        Not yet finalized (:func:`flm_exu.checks.validity.finalize_arm` follows in
        ``Model.simulate``); ``success`` False with the solver's message when it stopped
        early, the arrays then up to the last converged step; ``wall_time`` the solve [s].
    """
    from .. import exudyn_adapter as ex
    from .run import _DENSE_MAX_MODES

    if plan.model is None:
        link, drive = plan.params.segments[0], plan.drive[0]
        plan.single = plan.single_simulate(link, drive, plan.t_end, plan.settings)
        plan.result = single_as_arm(plan.single, plan.params, plan.drive)
        return plan.result
    arm, settings, drives, t_end, model = (plan.params, plan.settings, plan.drive,
                                           plan.t_end, plan.model)
    dt = settings.dt
    rtol, atol = arm_newton_tolerances(arm, drives, t_end, settings)
    radius = arm_spectral_radius(drives, settings)
    sim, solver_type = ex.solver_settings(
        dt, t_end, integrator=settings.integrator, spectral_radius=radius,
        relative_tolerance=rtol, absolute_tolerance=atol,
        modified_newton=settings.newton == "modified",
        sparse=settings.n_modes * arm.n_joints > _DENSE_MAX_MODES)
    status = ex.run_dynamic(model.mbs, sim, solver_type, owner="CMSSettings",
                            drive_parts=model.chain, dt=dt)
    status.stats = dict(status.stats, relative_tolerance=rtol, absolute_tolerance=atol,
                        spectral_radius=radius)
    whole, last = ex.time_steps(dt, t_end)
    rows = whole + (2 if last else 1)
    if not status.ok:
        rows = ex.stored_rows(model.mbs, _all_sensors(model))
    plan.rows = rows
    result = _collect(plan, rows, status)
    result.wall_time = status.wall_time
    result.stats["solve_time"] = status.wall_time
    plan.result = result
    return result


def _all_sensors(model: CMSArmSystem) -> list:
    out = list(model.first.sensors.values())
    for j in model.joints:
        out += list(j.sensors.values())
    for link in model.links:
        out += list(link.sensors.values())
    return out


def _empty(plan: CMSArmPlan, status, n: int) -> ArmResult:
    z, zn = np.zeros(0), np.zeros((0, n))
    energy = ArmEnergy(kinetic=z, strain=z, joint=z, dissipated=z, input_work=z, gravity=z)
    return ArmResult(model="cms", t=z, joint_angle=zn, joint_rate=zn, applied_torque=zn,
                     tip_deflection=[z] * n, stations=[z] * n,
                     deflection=[np.zeros((0, 0))] * n, root_strain=[z] * n,
                     end_effector=np.zeros((0, 2)), energy=energy, success=False,
                     message=status.message, params=plan.params, settings=plan.settings,
                     drive=drive_records(plan.drive), stats=dict(status.stats))


def _body_energies(link: _Link, q, qt, angle, rate, position, velocity, gravity):
    """(kinetic, strain, gravity's potential) of one reduced body [J] (see the module):
    ``angle``, ``rate`` its frame's rotation φ [rad] and rate; ``position``, ``velocity``
    (rows, 2) its frame's origin [m] and velocity [m/s]; ``gravity`` g [m/s²] or None."""
    from .run import _energies
    from .system import _Body

    interface = link.basis.interface
    frame_velocity = np.zeros((len(q), 6))
    frame_velocity[:, HUB_COORDINATE] = rate
    frame_velocity[:, :2] = velocity
    body = _Body(body=link.body, frame_node=link.frame, modal_node=link.modal, hub=None,
                 tip_marker=-1, constraints=[], n_modes=q.shape[1])
    # the single link's terms of the body turning about its frame's origin
    own = _energies(body, interface, q, qt, frame_velocity)
    m = float(interface.totalMass)
    S = np.asarray(interface.mPhitTPsi, dtype=float)[:2]            # (2, m)
    first = m * np.asarray(interface.chiU, dtype=float)[:2] + q @ S.T  # (rows, 2), in the frame
    c, s = np.cos(angle), np.sin(angle)
    # A [θ̇ e_z × first + S q̇]
    lx = -rate * first[:, 1] + qt @ S[0]
    ly = rate * first[:, 0] + qt @ S[1]
    moving = (0.5 * m * np.sum(velocity ** 2, axis=1)
              + velocity[:, 0] * (c * lx - s * ly) + velocity[:, 1] * (s * lx + c * ly))
    kinetic = own[:, 0] + moving
    potential = (np.zeros(len(q)) if gravity is None else
                 gravity * (m * position[:, 1] + s * first[:, 0] + c * first[:, 1]))
    return kinetic, own[:, 1], potential


def _collect(plan: CMSArmPlan, rows: int, status) -> ArmResult:
    """The result from the first ``rows`` stored step rows."""
    from .. import exudyn_adapter as ex
    from .run import _output_rows

    arm, settings, model, t_end = plan.params, plan.settings, plan.model, plan.t_end
    mbs, dt, n = model.mbs, settings.dt, arm.n_joints
    if rows <= 0:
        return _empty(plan, status, n)
    times = ex.step_times(dt, t_end, rows)
    h = ex.drive_histories(mbs, model.first, rows)
    first_link = model.links[0]
    angle = [h["hub_angle"] + first_link.angle]
    hub_angle, hub_rate = [angle[0]], [h["hub_rate"]]
    rate = [h["hub_rate"]]
    applied, bearing = [h["applied_torque"]], [h["bearing_torque"]]
    friction = [h["friction_torque"]]
    dissipated = h["friction_dissipated"] + h["bearing_dissipated"]
    work = h["input_work"]
    rotors = h["rotor_kinetic"]
    joint_energy = h["joint_energy"]
    positions = [np.zeros((rows, 2)) + first_link.pivot[:2]]
    velocities = [np.zeros((rows, 2))]
    for i, joint in enumerate(model.joints, start=1):
        link, parent = model.links[i], model.links[i - 1]
        j = ex.joint_histories(mbs, joint, rows, parent.housing_angle, link.angle)
        hub_angle.append(j["hub_angle"])
        hub_rate.append(j["hub_rate"])
        angle.append(j["angle"])
        rate.append(j["rate"])
        applied.append(j["applied_torque"])
        bearing.append(j["bearing_torque"])
        friction.append(j["friction_torque"])
        rotors = rotors + j["rotor_kinetic"]
        dissipated = dissipated + j["bearing_dissipated"] + j["friction_dissipated"]
        joint_energy = joint_energy + j["joint_energy"]
        work = work + j["input_work"]
        frame = ex.sensor_data(mbs, joint.sensors["hub"], None, rows)
        frame_t = ex.sensor_data(mbs, joint.sensors["hub_t"], None, rows)
        positions.append(frame[:, :2] + link.pivot[:2])
        velocities.append(frame_t[:, :2])
    kinetic = rotors
    strain = gravity = structural = 0.0
    qs, tips_local, tip_defl = [], [], []
    for i, link in enumerate(model.links):
        q = ex.sensor_data(mbs, link.sensors["q"], None, rows)
        qt = ex.sensor_data(mbs, link.sensors["q_t"], None, rows)
        qs.append(q)
        K = np.asarray(link.basis.interface.stiffnessMatrixReduced)
        # structural damping: work of the modal damping forces β K q̇, trapezoidal in q
        force = link.beta * qt @ K
        structural = structural + np.concatenate([[0.0], np.cumsum(
            0.5 * np.sum((force[1:] + force[:-1]) * np.diff(q, axis=0), axis=1))])
        kin, pot_strain, pot_gravity = _body_energies(
            link, q, qt, hub_angle[i], hub_rate[i], positions[i], velocities[i], arm.gravity)
        kinetic = kinetic + kin + 0.5 * link.hub_inertia * hub_rate[i] ** 2
        strain = strain + pot_strain
        gravity = gravity + pot_gravity
        centre, rows_face = _face(link.basis)
        local = centre[None, :2] + q @ rows_face[:2].T
        tips_local.append(local)
        tip_defl.append(local[:, 1])
    dissipated = dissipated + structural
    theta = hub_angle[-1]
    c, s = np.cos(theta), np.sin(theta)
    local = tips_local[-1]
    end = positions[-1] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                           s * local[:, 0] + c * local[:, 1]])
    pick = _output_rows(rows, settings, status.ok)
    stack = np.column_stack
    stations, shapes, strains, tips = [], [], [], []
    for i, (p, link) in enumerate(zip(arm.segments, model.links)):
        shape = station_operator(link.basis, p, settings)
        q = qs[i][pick]
        deflection = q @ shape.deflection.T + shape.offset
        tip = tip_defl[i][pick]
        deflection[:, -1] = tip                          # the same tip, bit for bit
        stations.append(shape.stations)
        shapes.append(deflection)
        tips.append(tip)
        strains.append(0.5 * p.thickness * (q @ shape.curvature))
    extra = dict(hub_angle=stack(hub_angle)[pick], hub_rate=stack(hub_rate)[pick],
                 bearing_torque=stack(bearing)[pick], friction_torque=stack(friction)[pick],
                 dissipated_structural=(structural + np.zeros(rows))[pick],
                 modal_coordinates=np.concatenate(qs, axis=1)[pick])
    energy = ArmEnergy(kinetic=kinetic[pick], strain=(strain + np.zeros(rows))[pick],
                       joint=joint_energy[pick], dissipated=dissipated[pick],
                       input_work=work[pick], gravity=(gravity + np.zeros(rows))[pick])
    message = status.message
    built = [link.basis for link in model.links if link.basis.source == "built"]
    if built:
        message += (f"; {len({b.key for b in built})} mode basis(es) built in "
                    f"{sum({b.key: b.build_time for b in built}.values()):.2f} s")
    stats = dict(status.stats, dt=dt, n_modes=settings.n_modes, n_joints=n,
                 basis_source=[link.basis.source for link in model.links],
                 mesh_nodes=[link.basis.n_nodes for link in model.links],
                 kelvin_voigt_beta=[link.beta for link in model.links])
    return ArmResult(model="cms", t=times[pick], joint_angle=stack(angle)[pick],
                     joint_rate=stack(rate)[pick], applied_torque=stack(applied)[pick],
                     tip_deflection=tips, stations=stations, deflection=shapes,
                     root_strain=strains, end_effector=end[pick], energy=energy,
                     success=status.ok, message=message, params=arm, settings=settings,
                     drive=drive_records(plan.drive), stats=stats, extra=extra)


def single_as_arm(single, arm: ArmParams, drives: tuple) -> ArmResult:
    """A single link's finalized :class:`~flm_exu.results.SimulationResult` as the
    one-segment arm's ArmResult (the same arrays, and the same coverage: the single link's
    checks ran)."""
    rows = len(single.t)
    e = single.energy
    energy = ArmEnergy(kinetic=e.kinetic, strain=e.strain, joint=e.joint,
                       dissipated=e.dissipated, input_work=e.input_work,
                       gravity=np.zeros(rows))
    p = arm.segments[0]
    rate = np.asarray(single.hub_rate)
    extra = {"hub_angle": np.asarray(single.hub_angle)[:, None], "hub_rate": rate[:, None],
             "bearing_torque": (-p.gear_ratio * p.bearing_damping * rate)[:, None],
             "friction_torque": np.asarray(single.extra["friction_torque"])[:, None]}
    for key, value in single.extra.items():
        if key not in extra:
            extra[key] = value
    stats = dict(single.stats, n_joints=1, single_link=True)
    return ArmResult(model="cms", t=np.asarray(single.t),
                     joint_angle=np.asarray(single.hub_angle)[:, None],
                     joint_rate=rate[:, None],
                     applied_torque=np.asarray(single.extra["applied_torque"])[:, None],
                     tip_deflection=[np.asarray(single.tip_deflection)],
                     stations=[np.asarray(single.stations)],
                     deflection=[np.asarray(single.deflection)],
                     root_strain=[np.asarray(single.root_strain)],
                     end_effector=np.asarray(single.tip_position), energy=energy,
                     success=single.success, message=single.message, params=arm,
                     settings=single.settings, drive=[d.to_dict() for d in drives],
                     stats=stats, extra=extra)


# ------------------------------------------------------------------------ the checks
def companion_drives(plan: CMSArmPlan):
    """The drives a companion arm runs (the stiffening pair's ``amm`` arm, the step
    companions): the run's own; under an arm's Feedback the same loop with a controller that
    starts anew (:meth:`~flm_exu.drives.Feedback.fresh`, a new copy at every call), or where
    the controller cannot run again the torques the run's loads held at every step, one
    :class:`~flm_exu.drives.TabulatedTorque` per joint (their piecewise-linear interpolant is
    what the trapezoidal rule integrated, impulse corrections included; as the ANCF arm's
    :func:`flm_exu.models.ancf.arm.companion_drives`)."""
    drive = plan.drive
    if not is_feedback(drive):
        return drive
    fresh = drive.fresh()
    if fresh is not None:
        return fresh
    from .. import exudyn_adapter as ex
    from ...drives import TabulatedTorque

    mbs, model = plan.model.mbs, plan.model
    times = ex.step_times(plan.settings.dt, plan.t_end, plan.rows)
    tables = [ex.applied_torque_table(mbs, model.first, times)[1]]
    tables += [ex.sensor_data(mbs, j.sensors["load"], 0, plan.rows) / j.params.gear_ratio
               for j in model.joints]
    return tuple(TabulatedTorque(times=tuple(times), torques=tuple(u)) for u in tables)


def _prescribed(drives) -> list[bool]:
    """Per joint: whether its drive is a prescribed motion (none under a Feedback)."""
    return [] if is_feedback(drives) else [bool(d.prescribed) for d in drives]


def amm_companion(plan: CMSArmPlan) -> tuple[ArmParams, object]:
    """The arm and drives the stiffening pair's ``amm`` arm runs: :func:`companion_drives`
    on the run's own arm; a prescribed joint (the ``amm`` arm has none: its joint angles are
    free) as the torque its constraint took at every step (τᵢ, joint side, a
    :class:`~flm_exu.drives.TabulatedTorque`, piecewise linear as the trapezoidal rule
    integrated it) on an ideal drive, the segment's rotor, bearing, joint spring and
    friction left out and G = 1, as the run bypassed them. Replayed open loop, the ``amm``
    arm's joints follow the motion to the two models' difference; the pair's estimate is
    the stiffening's effect on the tips under that loading, with and without, as for a
    torque drive."""
    flags = _prescribed(plan.drive)
    if not any(flags):
        return plan.params, companion_drives(plan)
    from .. import exudyn_adapter as ex
    from ...drives import TabulatedTorque

    mbs, model, rows = plan.model.mbs, plan.model, plan.rows
    times = ex.step_times(plan.settings.dt, plan.t_end, rows)
    segments, drives = list(plan.params.segments), list(plan.drive)
    for i, prescribed in enumerate(flags):
        if not prescribed:
            continue
        if i == 0:
            tau = ex.drive_histories(mbs, model.first, rows)["applied_torque"]
        else:
            tau = -ex.sensor_data(mbs, model.joints[i - 1].sensors["constraint"], 0, rows)
        segments[i] = segments[i].replace(gear_ratio=1.0, rotor_inertia=0.0,
                                          bearing_damping=0.0, friction_torque=0.0,
                                          joint_stiffness=None)
        drives[i] = TabulatedTorque(times=tuple(float(t) for t in times),
                                    torques=tuple(float(u) for u in tau))
    return plan.params.replace(segments=tuple(segments)), tuple(drives)


def _per_link_estimate(plan: CMSArmPlan, name: str, label: str, factor: float,
                       companion: Callable):
    """A companion check's estimate for ``finalize_arm``: (t, tip, threshold) ->
    CompanionEstimate, each link's tip against ``companion()`` (a list, per link, of
    :class:`~flm_exu.checks.companion.CompanionRun`, run once); the link that leaves the
    bound first decides (its error, and ``stats["<name>_worst_link"]``, 1-based), else the
    largest; per-link errors in ``stats["<name>_errors"]``."""
    result = plan.result
    cache: dict = {}

    def runs():
        if "runs" not in cache:
            cache["runs"] = companion()
        return cache["runs"]

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        rows = len(t)
        angles = np.asarray(result.extra["hub_angle"])[:rows]
        found, errors = [], []
        for i, s in enumerate(plan.params.segments):
            tip = np.asarray(result.tip_deflection[i])[:rows]
            travel = s.length * float(np.max(np.abs(angles[:, i] - angles[0, i]), initial=0.0))
            if float(np.max(np.abs(tip), initial=0.0)) <= _NEGLIGIBLE_TIP * travel:
                errors.append(None)             # a stiff link: nothing to decide
                continue
            one = companion_estimate(t, tip, threshold, lambda i=i: runs()[i], label,
                                     factor=factor, start=start)
            found.append((i, one))
            errors.append(one.relative_error)
        result.stats[f"{name}_errors"] = errors
        return worst_link_estimate(found, start, result.stats, name,
                                   "skipped: every link's tip is below 1e-3 of its travel")

    return estimate


def _amm_refusal(plan: CMSArmPlan) -> str:
    """Why the ``amm`` arm cannot run this arm (its checks, before any solve), or ""."""
    from ..amm.arm import check_arm_run as amm_check
    from ...checks.stiffening import companion_settings

    try:
        amm_check(*amm_companion(plan), plan.t_end,
                  companion_settings(geometric_stiffening=True))
    except (TypeError, ValueError) as exc:
        return str(exc)
    return ""


def _stiffening_estimate(plan: CMSArmPlan):
    """The stiffening pair per link: the 4-mode ``amm`` arm without and with
    ``geometric_stiffening`` on its own output grid (the checked run's, within 0.1 … 1 ms),
    each link's stiffened tip against its unstiffened one (the unstiffened companion stands
    for this run there, as in the single link's pair; factor 1)."""
    from ..amm import simulate as amm_simulate
    from ...checks.companion import _output_step
    from ...checks.stiffening import companion_settings

    step = _output_step(np.asarray(plan.result.t, dtype=float))

    def companion():
        found = {}
        arm, drives = amm_companion(plan)
        for stiffened in (True, False):
            settings = companion_settings(geometric_stiffening=stiffened, output_step=step)
            settings = replace(settings, max_truncation_error=None)
            found[stiffened] = amm_simulate(arm, drives, plan.t_end, settings)
        stiff, linear = found[True], found[False]
        n = min(len(stiff.t), len(linear.t))
        failed = "; ".join(r.message[:160] for r in (stiff, linear) if not r.success)
        grid = np.asarray(stiff.t, dtype=float)[:n]
        return [CompanionRun(np.asarray(a, dtype=float)[:n], grid, failed,
                             np.asarray(b, dtype=float)[:n])
                for a, b in zip(stiff.tip_deflection, linear.tip_deflection)]

    return _per_link_estimate(plan, "stiffening", "the AMM companion arm", 1.0, companion)


def _divides(step: float, period: float) -> bool:
    ratio = period / step
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def _step_estimate(plan: CMSArmPlan):
    """The step check per link (as :func:`flm_exu.checks.step.step_estimate`): the same arm
    at twice the step (where it divides the output step), 0.6 of each link's change; where
    that companion fails or leaves the bound, at half the step, twice its change."""
    settings, dt = plan.settings, plan.settings.dt
    companion_settings = replace(settings, max_step_error=None, max_phase_error=None,
                                 max_energy_residual=None, max_stiffening_error=None,
                                 max_momentum_error=None, max_deflection=None)
    coarse_ok = settings.output_step is None or _divides(2.0 * dt, settings.output_step)
    if is_feedback(plan.drive) and plan.drive.fresh() is not None:
        # the same loop at twice the step: its steps must keep the sample instants
        coarse_ok = coarse_ok and _divides(2.0 * dt, float(plan.drive.sample_time))
    if not is_feedback(plan.drive):
        from .. import exudyn_adapter as ex

        # a prescribed motion's breakpoints must lie on the companion's grid too
        coarse_ok = coarse_ok and all(
            ex.kind_of(d).off_grid(d, 2.0 * dt, plan.t_end, "CMSSettings.dt") is None
            for d in plan.drive if d.prescribed)
    result = plan.result

    def runs_at(step):
        def companion():
            other = plan.arm_simulate(plan.params, companion_drives(plan), plan.t_end,
                                      replace(companion_settings, dt=step))
            grid = np.asarray(other.t, dtype=float)
            failed = "" if other.success else other.message[:160]
            return [CompanionRun(np.asarray(tip, dtype=float), grid, failed)
                    for tip in other.tip_deflection]
        return companion

    coarse = (_per_link_estimate(plan, "step", f"the arm at {2 * dt:g} s", _COARSER,
                                 runs_at(2.0 * dt)) if coarse_ok else None)
    fine = _per_link_estimate(plan, "step", f"the arm at {0.5 * dt:g} s", _FINER,
                              runs_at(0.5 * dt))

    def estimate(t, tip, threshold):
        if coarse is not None:
            found = coarse(t, tip, threshold)
            if found.first_time is None and not found.note and math.isfinite(
                    found.relative_error):
                result.stats["step_companion"] = 2.0 * dt
                return found
        result.stats["step_companion"] = 0.5 * dt
        return fine(t, tip, threshold)

    return estimate


def arm_validity_limits(plan: CMSArmPlan) -> ValidityLimits:
    """The range of an arm's run (see the module): the deflection range per link, the
    stiffening pair and the step companion per link, the energy balance (a one-segment arm
    without gravity: none left, the single link's checks ran); ``unvouched`` the outputs no
    check of this run can vouch for (the root strain always; the tips where the stiffening
    pair cannot run)."""
    settings = plan.settings
    if plan.model is None:
        return ValidityLimits(max_deflection=None, max_energy_residual=None,
                              owner="CMSSettings", range_advice="", residual_advice="",
                              divergence_advice="", unvouched=_single_unvouched(plan))
    unvouched = {"root_strain": (
        "no check estimates the solid's mesh error at the clamp, where the strain is read "
        "(as the single link's cms, which never vouches for it); read it from the 'ancf' or "
        "'amm' model")}
    companions = ()
    if settings.max_stiffening_error is not None:
        refusal = _amm_refusal(plan)
        if refusal:
            why = (f"not checked for the centrifugal stiffening this linear model lacks: the "
                   f"'amm' companion arm cannot run this case ({refusal[:200]}); use the "
                   f"'ancf' model, or set CMSSettings.max_stiffening_error=None to accept "
                   f"the linear result")
            unvouched.update({name: why for name in ("tip_deflection", "deflection",
                                                     "end_effector")})
        else:
            companions += (CompanionCheck(
                "stiffening", settings.max_stiffening_error, _stiffening_estimate(plan),
                "from the missing centrifugal stiffening (estimate: each link's tip in the "
                "AMM arm with and without geometric stiffening)",
                "CMSSettings.max_stiffening_error",
                "the links turn fast enough for the centrifugal stiffening to matter and the "
                "floating-frame bodies have constant reduced matrices; use the 'ancf' model, "
                "or set CMSSettings.max_stiffening_error=None to accept the linear result"),)
    if settings.max_step_error is not None and plan.arm_simulate is not None:
        companions += (CompanionCheck(
            "step", settings.max_step_error, _step_estimate(plan),
            "from the time step (estimate: each link's tip against the same arm at twice "
            "the step, or half)", "CMSSettings.max_step_error",
            f"the step does not resolve this run; reduce CMSSettings.dt (e.g. to "
            f"{0.5 * settings.dt:g} s), or set max_step_error=None to accept this step"),)
    read = [name for name in (plan.drive.outputs if is_feedback(plan.drive) else ())
            if name.startswith("root_strain")]
    if read:
        why = (f"the Feedback reads {', '.join(read)}, which no check of the cms vouches for "
               f"(the solid's mesh error at the clamp has no estimate): the loop, and every "
               f"output, rest on it; close the loop on joint angles, rates or tips, or use "
               f"the 'ancf' or 'amm' model")
        unvouched.update({name: why for name in ArmResult.VOUCHED_WITH_RUN})
    omega = min(2 * np.pi * _first_in_plane(link.basis) for link in plan.model.links)
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual, owner="CMSSettings",
        range_advice=(f"the floating-frame bodies have constant reduced matrices (no "
                      f"geometric stiffening) and soften as a link's rate approaches its "
                      f"first clamped frequency (the lowest: {omega:.3g} rad/s); use the "
                      f"'ancf' model or a gentler drive (raise CMSSettings.max_deflection "
                      f"only to accept the linear result)"),
        residual_advice=("reduce CMSSettings.dt, use spectral_radius=1 or "
                         "integrator='trapezoidal', or raise n_modes"),
        divergence_advice=("reduce CMSSettings.dt or use full Newton (newton='full'); a "
                           "diverging floating-frame body has usually left its range first "
                           "(max_deflection)"),
        companions=companions, unvouched=unvouched)


def _single_unvouched(plan: CMSArmPlan) -> dict:
    """The single link's coverage of the outputs an arm's result has (its root strain never
    vouched for by the cms: the note carried over)."""
    single = plan.single
    if single is None:
        return {}
    coverage = single.coverage
    return {name: coverage[name].note for name in ("root_strain",)
            if name in coverage and not coverage[name].vouched}


def arm_frequencies(arm: ArmParams, n: int, settings: CMSSettings | None = None
                    ) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the CMS arm linearised about its
    ``joint_angles`` (undeformed, at rest), joints free, gravity, friction and damping left
    out (undamped, slip-free).

    The assembled chain's ``ComputeODE2Eigenvalues`` (its joints removed by the nullspace of
    their Jacobian), the n rigid motions dropped (one per joint: a rigid joint's angle, or a
    sprung joint's rotor). Without
    settings each link's basis has max(6, n) modes.
    """
    from ...drives import BangBang

    settings = (CMSSettings(n_modes=max(CMSSettings().n_modes, n)) if settings is None
                else settings)
    segments = tuple(s.replace(friction_torque=0.0, bearing_damping=0.0)
                     for s in arm.segments)
    arm = ArmParams(segments=segments, gravity=None, joint_angles=arm.joint_angles)
    drives = (BangBang(0.0),) * arm.n_joints
    for i, s in enumerate(arm.segments):
        try:
            check_mesh_size(s, settings)
        except ValueError as exc:
            raise ValueError(f"ArmParams.segments[{i}]: {exc}") from None
    # one rigid motion per joint: a rigid joint's angle, or a sprung joint's rotor turning
    # freely with the arm
    rigid = arm.n_joints
    available = settings.n_modes * arm.n_joints
    if n > available:
        raise ValueError(f"the cms arm with CMSSettings.n_modes = {settings.n_modes} per link "
                         f"has {available} flexible frequencies; ask for n <= {available} or "
                         f"raise n_modes")
    model = build_arm(arm, settings, drives)
    f, _ = model.mbs.ComputeODE2Eigenvalues(convert2Frequencies=True, useSparseSolver=False)
    f = np.sort(np.real(np.asarray(f, dtype=complex)))
    return f[rigid:rigid + n]


def memory_estimate(arm: ArmParams, drives, t_end: float, settings: CMSSettings) -> int:
    """Bytes of an arm run's stored sensor rows and their post-processing [bytes]: Exudyn
    keeps every step's rows (each link's modal coordinates and rates, the joints' node
    sensors of 6 + 3 columns and their loads), and the collection holds a few copies."""
    rows = float(t_end) / settings.dt + 2.0
    m, n = settings.n_modes, arm.n_joints
    per_row = 8 * (n * (2 * (m + 1) + 4 * 7 + 6) + 12) * 3
    return int(math.ceil(rows * per_row))
