"""The assembled Exudyn system of the ANCF model (:func:`build_model`): hub, link, payload,
drive train, the Feedback readers and the sensors, and reading the link's histories back."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from exudyn.itemInterface import (GenericJoint, MarkerBodyPosition, MarkerBodyRigid, MassPoint2D,
                                  NodeRigidBody2D, ObjectRigidBody2D, RevoluteJoint2D,
                                  SensorNode, VGenericJoint)

from .. import exudyn_adapter as X
from ..beam_modes import kelvin_voigt_coefficient
from ...drives import Drive
from ...params import LinkParams
from .elements import LinkParts, _hermite, add_link
from .settings import ANCFSettings

__all__ = ["ANCFModel", "build_model", "link_history", "exudyn_link_energies"]

@dataclass
class ANCFModel:
    """An assembled ANCF system and its parts (from :func:`build_model`)."""

    SC: object
    mbs: object
    ground: X.Ground
    hub_node: int
    hub_inertia: float
    link: LinkParts
    drive: X.DriveParts
    payload: tuple          # (node or None, mass, inertia)
    beta: float
    sensors: dict


def build_model(params: LinkParams, settings: ANCFSettings, drive: Drive | None, *,
                linear: bool = False, torque_sampling: str = "grid",
                plant: bool = False, initial=None) -> ANCFModel:
    """Build and assemble the Exudyn system of the ANCF model (what :func:`simulate` solves).

    ``linear=True`` leaves out damping, friction, the input and the sensors (for the
    linearised eigenfrequencies); ``plant=True`` keeps structural and bearing damping and
    leaves out friction, the input and the sensors (for :func:`linear_plant`).
    ``torque_sampling`` as in :func:`flm_exu.models.exudyn_adapter.add_drive` ("exact" only
    for runs with adaptive steps, such as benchmark baselines). ``initial``: an
    :class:`~flm_exu.initial.InitialState` to start from (:func:`_place_initial`).
    """
    if plant:
        drive, linear = None, False
    p = params
    SC, mbs, ground = X.new_system()
    kind = X.kind_of(drive, linear)
    # an ideal prescribed drive bypasses the rotor (as the amm model does)
    J_hub = p.hub_inertia if kind.imposed else X.hub_body_inertia(p)
    hub_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[0.0, 0.0, 0.0]))
    hub = mbs.AddObject(ObjectRigidBody2D(nodeNumber=hub_node, mass=1.0, inertia=J_hub))
    mbs.AddObject(RevoluteJoint2D(markerNumbers=[
        ground.position_marker,
        mbs.AddMarker(MarkerBodyPosition(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))]))
    hub_rigid = mbs.AddMarker(MarkerBodyRigid(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))
    beta = 0.0 if linear else kelvin_voigt_coefficient(p)
    link = add_link(mbs, hub_rigid, p.length, settings.n_elements,
                    mass_per_length=p.mass_per_length, bending_stiffness=p.bending_stiffness,
                    axial_stiffness=p.axial_stiffness, beta=beta,
                    reduced_integration=settings.reduced_integration)
    tip = link.nodes[-1]
    payload_node = None
    if p.payload_inertia > 0 or p.payload_offset > 0:
        # a rigid body, its node at its centre of mass e beyond the tip, joined rigidly to the
        # tip cable's end (position and slope)
        e = p.payload_offset
        payload_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[p.length + e, 0.0,
                                                                         0.0]))
        body = mbs.AddObject(ObjectRigidBody2D(nodeNumber=payload_node, mass=p.payload_mass,
                                               inertia=p.payload_inertia))
        m_tip = mbs.AddMarker(MarkerBodyRigid(bodyNumber=link.cables[-1],
                                              localPosition=[link.element_length, 0.0, 0.0]))
        m_pay = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=[-e, 0.0, 0.0]))
        mbs.AddObject(GenericJoint(markerNumbers=[m_tip, m_pay], constrainedAxes=[1, 1, 0, 0, 0, 1],
                                   visualization=VGenericJoint(show=False)))
    elif p.payload_mass > 0:
        mbs.AddObject(MassPoint2D(nodeNumber=tip, mass=p.payload_mass))
    readers = _feedback_readers(mbs, link, hub_node, p) if kind.reads_outputs else None
    parts = X.add_drive(mbs, ground, hub_node, 2, p, drive,
                        settings.dt, linear=linear,
                        torque_sampling=torque_sampling, readers=readers,
                        owner="ANCFSettings.dt", plant=plant)
    model = ANCFModel(SC=SC, mbs=mbs, ground=ground, hub_node=hub_node, hub_inertia=J_hub,
                   link=link, drive=parts, payload=(payload_node, p.payload_mass,
                                                    p.payload_inertia),
                   beta=beta, sensors={})
    if not (linear or plant):
        _add_sensors(model)
    if initial is not None:
        _place_initial(model, p, initial)
    mbs.Assemble()
    return model


def _place_initial(model: ANCFModel, p: LinkParams, initial) -> None:
    """Every node on the state ``initial``: the link on a·w(x) (w the first clamped mode,
    unit tip deflection) in the hub frame turned by θ, inextensible: a point at x sits at
    R(θ)(x + u, a w) with u(x) = −½ a² ∫₀ˣ w'² ds the foreshortening (without it the
    deflected cable would start stretched by ½ a² w'², an axial strain energy larger than
    the bending energy), with slope R(θ)(1 − ½ a² w'², a w'); the velocities are the time
    derivatives, θ̇ J r + R(θ)(u̇, ȧ w), J the quarter turn; the payload's node at its centre,
    e beyond the tip along the tip's tangent, turned with it; hub and rotor at θ, θ̇."""
    from scipy.integrate import cumulative_trapezoid

    from ...initial import first_clamped_mode

    mbs, th, om = model.mbs, initial.hub_angle, initial.hub_rate
    a, a_t = initial.tip_deflection, initial.tip_rate
    rotation = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    quarter = np.array([[0.0, -1.0], [1.0, 0.0]])
    L, e = p.length, p.payload_offset
    x_nodes = np.linspace(0.0, L, len(model.link.nodes))
    if initial.link_at_rest:
        w = w1 = short = np.zeros_like(x_nodes)
        s_tip = 0.0
    else:
        shape = first_clamped_mode(p)
        fine = np.linspace(0.0, L, 4001)
        squared = cumulative_trapezoid(shape(fine, 1) ** 2, fine, initial=0.0)
        w, w1 = shape(x_nodes), shape(x_nodes, 1)
        short = np.interp(x_nodes, fine, squared)       # ∫₀ˣ w'² ds per unit a²
        s_tip = shape.tip_slope

    def place(local, local_rate):
        """Absolute displacement from the reference and velocity of a hub-frame point."""
        r = rotation @ local
        return r, om * (quarter @ r) + rotation @ local_rate

    for node, x, wi, si, ci in zip(model.link.nodes, x_nodes, w, w1, short):
        r, v = place(np.array([x - 0.5 * a * a * ci, a * wi]),
                     np.array([-a * a_t * ci, a_t * wi]))
        g, g_t = place(np.array([1.0 - 0.5 * a * a * si * si, a * si]),
                       np.array([-a * a_t * si * si, a_t * si]))
        mbs.SetNodeParameter(node, "initialCoordinates",
                             [*(r - [x, 0.0]), *(g - [1.0, 0.0])])
        mbs.SetNodeParameter(node, "initialVelocities", [*v, *g_t])
    mbs.SetNodeParameter(model.hub_node, "initialCoordinates", [0.0, 0.0, th])
    mbs.SetNodeParameter(model.hub_node, "initialVelocities", [0.0, 0.0, om])
    pay_node = model.payload[0]
    if pay_node is not None:
        c_tip = short[-1]
        psi = math.atan2(a * s_tip, 1.0 - 0.5 * a * a * s_tip * s_tip)
        psi_t = a_t * s_tip / (1.0 + (a * s_tip) ** 2)       # to second order in a
        local = np.array([L - 0.5 * a * a * c_tip + e * math.cos(psi), a + e * math.sin(psi)])
        local_t = np.array([-a * a_t * c_tip - e * math.sin(psi) * psi_t,
                            a_t + e * math.cos(psi) * psi_t])
        r, v = place(local, local_t)
        mbs.SetNodeParameter(pay_node, "initialCoordinates", [*(r - [L + e, 0.0]), th + psi])
        mbs.SetNodeParameter(pay_node, "initialVelocities", [*v, om + psi_t])
    X.place_drive_initial(mbs, model.drive, th, om)


def _feedback_readers(mbs, link: LinkParts, hub_node: int, p: LinkParams) -> dict:
    """The link's outputs for a Feedback drive, read from the current state
    (:data:`flm_exu.outputs.OUTPUTS`; hub angle and rate, and the derived outputs such as
    the endpoint, come from :func:`flm_exu.models.exudyn_adapter.feedback_readers`).

    - ``tip_deflection``: the tip node's position in the frame turning with the hub;
    - ``tip_acceleration``: the tip node's acceleration along the deformed normal
      (−y', x')/|r'| at the tip;
    - ``root_strain``: (thickness/2) κ(0), κ = (r' × r'')/|r'|² of the first element at the
      clamp (r'' from its Hermite shape functions).
    """
    OV, tip, root, nxt = X.OV, link.nodes[-1], link.nodes[0], link.nodes[1]
    ref = {n: np.asarray(mbs.GetNodeParameter(n, "referenceCoordinates"), dtype=float)
           for n in (tip, root, nxt)}
    le, half = link.element_length, 0.5 * p.thickness
    d2 = _hermite(np.array([0.0]), le, 2)[0]           # r''(0) weights of r0, r0', r1, r1'

    def coordinates(n):
        return ref[n] + np.asarray(mbs.GetNodeOutput(n, OV.Coordinates), dtype=float)

    def tip_deflection(mbs):
        theta = mbs.GetNodeOutput(hub_node, OV.Coordinates)[2]
        x, y = coordinates(tip)[:2]
        return -math.sin(theta) * x + math.cos(theta) * y

    def tip_acceleration(mbs):
        q = coordinates(tip)
        a = mbs.GetNodeOutput(tip, OV.Coordinates_tt)
        return (-q[3] * a[0] + q[2] * a[1]) / math.hypot(q[2], q[3])

    def root_strain(mbs):
        q0, q1 = coordinates(root), coordinates(nxt)
        r2 = d2[0] * q0[:2] + d2[1] * q0[2:] + d2[2] * q1[:2] + d2[3] * q1[2:]
        r1 = q0[2:]
        return half * (r1[0] * r2[1] - r1[1] * r2[0]) / (r1[0] ** 2 + r1[1] ** 2)

    return {"tip_deflection": tip_deflection, "tip_acceleration": tip_acceleration,
            "root_strain": root_strain}


def _add_sensors(model: ANCFModel) -> None:
    """Node sensors (C++, no Python per step): the energies follow in numpy afterwards.

    The tip position is the last node's (x, y) (``NodePoint2DSlope1``: position = reference +
    coordinates), so it needs no sensor of its own. (One ``SensorBody`` on an empty
    ``ObjectGenericODE2`` spanning all link nodes stores the same data in two sensors, but
    that object made every Jacobian ~2.5x as expensive: measured slower overall.)
    """
    mbs, link, OV = model.mbs, model.link, X.OV
    S = model.sensors
    S["nodes"] = [mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                             outputVariableType=OV.Coordinates))
                  for n in link.nodes]
    S["nodes_t"] = [mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                               outputVariableType=OV.Coordinates_t))
                    for n in link.nodes]
    # the tip's acceleration as the integrator solved it (for the accelerometer output)
    S["tip_tt"] = mbs.AddSensor(SensorNode(nodeNumber=link.nodes[-1], storeInternal=True,
                                             outputVariableType=OV.Coordinates_tt))
    if model.payload[0] is not None:
        S["payload_t"] = mbs.AddSensor(SensorNode(nodeNumber=model.payload[0],
                                                    storeInternal=True,
                                                    outputVariableType=OV.Coordinates_t))
        # its position (for the angular momentum about the pivot)
        S["payload"] = mbs.AddSensor(SensorNode(nodeNumber=model.payload[0],
                                                  storeInternal=True,
                                                  outputVariableType=OV.Coordinates))


def link_history(model: ANCFModel, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stored absolute nodal coordinates (x, y, x', y') and their rates of the link.

    Returns
    -------
    q, qd : ndarray
        (rows, n + 1, 4), root to tip; ``q[:, -1, :2]`` is the tip position [m].
    """
    mbs, nodes = model.mbs, model.link.nodes
    ref = np.array([mbs.GetNodeParameter(n, "referenceCoordinates") for n in nodes],
                   dtype=float)
    S = model.sensors
    q = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes"]], axis=1) + ref
    qd = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes_t"]], axis=1)
    return q, qd


def exudyn_link_energies(model: ANCFModel) -> tuple[float, float]:
    """Kinetic and strain energy of the cables at the system's current state, from Exudyn's
    own element outputs [J] (to check :func:`link_fields`)."""
    OV, kin, pot = X.OV, 0.0, 0.0
    for c in model.link.cables:
        kin += model.mbs.GetObjectOutputBody(c, OV.KineticEnergy, localPosition=[0.0, 0.0, 0.0])
        pot += model.mbs.GetObjectOutputBody(c, OV.PotentialEnergy,
                                             localPosition=[0.0, 0.0, 0.0])
    return kin, pot


def _all_sensors(model: ANCFModel) -> list:
    """Every sensor of the model (drive train and link)."""
    out = list(model.drive.sensors.values())
    for value in model.sensors.values():
        out += value if isinstance(value, list) else [value]
    return out
