"""The ANCF link: its cable elements in Exudyn (:func:`add_link`) and the element's own
formulas in numpy (Hermite shape functions, strains, energies, shape and sensors from the
nodal coordinates), and the static tip displacement for validation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from exudyn.beams import GenerateBeamElementsAlongLine
from exudyn.itemInterface import (Cable2D, CoordinateConstraint, Force, GenericJoint,
                                  MarkerBodyRigid, MarkerNodeCoordinate, MarkerNodePosition,
                                  NodeRigidBody2D, ObjectRigidBody2D, VCable2D, VGenericJoint)

from .. import exudyn_adapter as X

__all__ = ["LinkParts", "add_link", "gauss_points", "static_tip_displacement", "link_fields",
           "link_shape", "link_sensors", "curvature_residuals"]

@dataclass
class LinkParts:
    """Items of the ANCF link created by :func:`add_link`.

    Attributes
    ----------
    cables : list of int
        ``ObjectANCFCable2D`` object numbers, root to tip.
    nodes : list of int
        ``NodePoint2DSlope1`` node numbers, root to tip (n_elements + 1).
    clamp : int
        The root ``GenericJoint``.
    element_length : float
        [m].
    """

    cables: list
    nodes: list
    clamp: int
    element_length: float
    reduced_integration: bool = False


def add_link(mbs, hub_rigid_marker: int, length: float, n_elements: int, *,
             mass_per_length: float, bending_stiffness: float, axial_stiffness: float,
             beta: float = 0.0, reduced_integration: bool = False,
             start: tuple[float, float] = (0.0, 0.0), angle: float = 0.0) -> LinkParts:
    """Add the ANCF link along the x axis from the origin (or from ``start`` at ``angle``),
    clamped to a rigid-body marker.

    Parameters
    ----------
    mbs : exudyn.MainSystem
    hub_rigid_marker : int
        ``MarkerBodyRigid`` at the origin on the hub (the clamp's first marker).
    length : float
        Link length L [m].
    n_elements : int
        Number of ``ObjectANCFCable2D`` elements.
    mass_per_length, bending_stiffness, axial_stiffness : float
        ρA [kg/m], EI [N m²], EA [N].
    beta : float
        Kelvin–Voigt coefficient β [s]: bendingDamping = β EI, axialDamping = β EA.
    reduced_integration : bool
        The cable's ``useReducedOrderIntegration``: axial work on 4 Gauss points and bending
        on 2 instead of 5 and 3 (:func:`gauss_points`).
    start : (float, float)
        The clamped end's position [m] (an arm's link i starts at joint i).
    angle : float
        The undeformed link's direction from +x [rad]; the marker's body must have this
        rotation there (the clamp holds the relative rotation at 0).

    Returns
    -------
    LinkParts
    """
    template = Cable2D(massPerLength=mass_per_length, bendingStiffness=bending_stiffness,
                       axialStiffness=axial_stiffness, bendingDamping=beta * bending_stiffness,
                       axialDamping=beta * axial_stiffness,
                       useReducedOrderIntegration=int(bool(reduced_integration)),
                       visualization=VCable2D(show=False))
    x0, y0 = float(start[0]), float(start[1])
    if x0 == 0.0 and y0 == 0.0 and angle == 0.0:
        end = [length, 0.0, 0.0]             # the single link's, exactly
    else:
        end = [x0 + length * np.cos(angle), y0 + length * np.sin(angle), 0.0]
    beam = GenerateBeamElementsAlongLine(mbs, positionStart=[x0, y0, 0.0],
                                         positionEnd=end,
                                         numberOfElements=int(n_elements), beamTemplate=template)
    cables, nodes = list(beam["elements"]), list(beam["nodes"])
    root = mbs.AddMarker(MarkerBodyRigid(bodyNumber=cables[0], localPosition=[0.0, 0.0, 0.0]))
    clamp = mbs.AddObject(GenericJoint(markerNumbers=[hub_rigid_marker, root],
                                       constrainedAxes=[1, 1, 0, 0, 0, 1],
                                       visualization=VGenericJoint(show=False)))
    return LinkParts(cables=cables, nodes=nodes, clamp=clamp,
                     element_length=length / n_elements,
                     reduced_integration=bool(reduced_integration))


def gauss_points(reduced_integration: bool) -> tuple[int, int]:
    """Gauss points of the cable's axial and bending work: (5, 3), or (4, 2) reduced
    (Exudyn's Gauss orders 9/5 and 7/3; checked against its ``PotentialEnergy`` to 1e-14)."""
    return (4, 2) if reduced_integration else (5, 3)


def static_tip_displacement(length: float, n_elements: int, *, bending_stiffness: float,
                            axial_stiffness: float, mass_per_length: float,
                            force: tuple[float, float], load_steps: int = 1,
                            absolute_tolerance: float = 1e-3) -> np.ndarray:
    """Static tip displacement of the link clamped to a fixed hub under a tip force [m].

    The same link and clamp as :func:`simulate` (:func:`add_link` on a hub body whose three
    coordinates are held), solved with Exudyn's static Newton solver; for validation against
    large-deflection references such as Exudyn's ``ANCFcantileverTest``.

    Parameters
    ----------
    length : float
        [m].
    n_elements : int
    bending_stiffness, axial_stiffness, mass_per_length : float
        EI [N m²], EA [N], ρA [kg/m].
    force : (float, float)
        Tip force (x, y) [N], inertial frame.
    load_steps : int
        Load increments of the static solver.
    absolute_tolerance : float
        Newton absolute tolerance [N].

    Returns
    -------
    ndarray
        (2,) tip displacement (x, y) relative to the undeformed tip [m].
    """
    SC, mbs, ground = X.new_system()
    hub_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[0.0, 0.0, 0.0]))
    hub = mbs.AddObject(ObjectRigidBody2D(nodeNumber=hub_node, mass=1.0, inertia=1.0))
    for c in range(3):
        mbs.AddObject(CoordinateConstraint(markerNumbers=[
            ground.coordinate_marker,
            mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=hub_node, coordinate=c))]))
    hub_rigid = mbs.AddMarker(MarkerBodyRigid(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))
    link = add_link(mbs, hub_rigid, length, n_elements, mass_per_length=mass_per_length,
                    bending_stiffness=bending_stiffness, axial_stiffness=axial_stiffness)
    tip = mbs.AddMarker(MarkerNodePosition(nodeNumber=link.nodes[-1]))
    mbs.AddLoad(Force(markerNumber=tip, loadVector=[float(force[0]), float(force[1]), 0.0]))
    mbs.Assemble()
    s = X.exu.SimulationSettings()
    s.staticSolver.verboseMode = 0
    s.solution.file.write = False
    s.staticSolver.newton.relativeTolerance = 1e-8
    s.staticSolver.newton.absoluteTolerance = float(absolute_tolerance)
    s.staticSolver.numberOfLoadSteps = int(load_steps)
    s.linearSolver.solverType = X.exu.LinearSolverType.EigenSparse
    try:
        with X.quiet():
            mbs.SolveStatic(s)
    except X.exu.SolverError as exc:
        raise RuntimeError(f"static solution did not converge ({exc}); raise load_steps or "
                           f"absolute_tolerance") from None
    u = mbs.GetNodeOutput(link.nodes[-1], X.OV.Displacement)
    return np.array([u[0], u[1]])


def _hermite(x: np.ndarray, le: float, derivative: int) -> np.ndarray:
    """Cubic Hermite shape functions of ObjectANCFCable2D (and derivatives) at x, (len(x), 4).

    Order [position node 0, slope node 0, position node 1, slope node 1].
    """
    xi = np.asarray(x, dtype=float) / le
    if derivative == 0:
        s = [1 - 3 * xi**2 + 2 * xi**3, le * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3,
             le * (-xi**2 + xi**3)]
    elif derivative == 1:
        s = [(-6 * xi + 6 * xi**2) / le, 1 - 4 * xi + 3 * xi**2, (6 * xi - 6 * xi**2) / le,
             -2 * xi + 3 * xi**2]
    else:
        s = [(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le, (6 - 12 * xi) / le**2,
             (-2 + 6 * xi) / le]
    return np.stack(s, axis=-1)


def _gauss(n_points: int, le: float) -> tuple[np.ndarray, np.ndarray]:
    g, w = np.polynomial.legendre.leggauss(n_points)
    return (g + 1.0) * 0.5 * le, w * 0.5 * le


def link_fields(q_nodes: np.ndarray, qd_nodes: np.ndarray, le: float,
                reduced_integration: bool = False) -> dict:
    """Kinetic energy, axial strain and curvature of the cable elements from nodal coordinates.

    The formulas of Exudyn's ``ObjectANCFCable2D`` (checked against its ``StrainLocal``,
    ``CurvatureLocal``, ``KineticEnergy`` and ``PotentialEnergy`` outputs to round-off):
    ε = |r'| − 1, κ = (r' × r'') / |r'|², axial terms on 5 Gauss points, bending terms on 3,
    consistent mass (exact with 4 points).

    Parameters
    ----------
    q_nodes, qd_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates (x, y, x', y') and their rates.
    le : float
        Element length [m].
    reduced_integration : bool
        The elements' ``useReducedOrderIntegration`` (:func:`gauss_points`: 4 axial and 2
        bending points instead of 5 and 3).

    Returns
    -------
    dict
        ``ke_density`` (rows,) ∫ ½|ṙ|² dx [m³/s²] (times ρA: kinetic energy),
        ``am_density`` (rows,) ∫ (r × ṙ)·e_z dx [m³/s] (times ρA: the link's angular
        momentum about the origin, the pivot), ``eps``
        (rows, n, n_a) and ``eps_w`` (n_a,), ``kappa`` (rows, n, n_b) and ``kappa_w`` (n_b,):
        strains at the Gauss points and the Gauss weights [m].
    """
    q_nodes, qd_nodes = np.asarray(q_nodes, dtype=float), np.asarray(qd_nodes, dtype=float)
    rows, n = q_nodes.shape[0], q_nodes.shape[1] - 1
    # element coordinates [x0, y0, x0', y0', x1, y1, x1', y1'] as one contiguous (rows n, 8)
    # block, so that every field is a single matrix product with the shape functions
    qe = np.concatenate([q_nodes[:, :-1], q_nodes[:, 1:]], axis=2).reshape(rows * n, 8)
    qde = np.concatenate([qd_nodes[:, :-1], qd_nodes[:, 1:]], axis=2).reshape(rows * n, 8)

    def fields(q, shapes):
        # W (2 k, 8) @ q.T -> x and y components at the k points of each shape set, as
        # contiguous rows of length rows·n (fast element-wise arithmetic afterwards)
        k_all = sum(len(S) for S in shapes)
        W = np.zeros((2 * k_all, 8))
        col, out = 0, []
        for S in shapes:
            k = len(S)
            W[col:col + k, 0::2] = S
            W[col + k:col + 2 * k, 1::2] = S
            col += 2 * k
        r = W @ q.T
        col = 0
        for S in shapes:
            k = len(S)
            out.append((r[col:col + k], r[col + k:col + 2 * k]))
            col += 2 * k
        return out

    xm, wm = _gauss(4, le)
    ((vx, vy),) = fields(qde, [_hermite(xm, le, 0)])
    ke = 0.5 * (wm @ (vx * vx + vy * vy)).reshape(rows, n).sum(axis=1)
    # r × ṙ of cubic r and ṙ is of degree 6: the 4-point rule is exact for it too
    ((px, py),) = fields(qe, [_hermite(xm, le, 0)])
    am = (wm @ (px * vy - py * vx)).reshape(rows, n).sum(axis=1)
    n_axial, n_bending = gauss_points(reduced_integration)
    xa, wa = _gauss(n_axial, le)
    xb, wb = _gauss(n_bending, le)
    (ax, ay), (rx1, ry1), (rx2, ry2) = fields(qe, [_hermite(xa, le, 1), _hermite(xb, le, 1),
                                                   _hermite(xb, le, 2)])
    eps = np.sqrt(ax * ax + ay * ay) - 1.0
    kappa = (rx1 * ry2 - ry1 * rx2) / (rx1 * rx1 + ry1 * ry1)
    eps = np.ascontiguousarray(eps.T).reshape(rows, n, len(xa))
    kappa = np.ascontiguousarray(kappa.T).reshape(rows, n, len(xb))
    return {"ke_density": ke, "am_density": am, "eps": eps, "eps_w": wa, "kappa": kappa,
            "kappa_w": wb}


def _station_weights(stations: np.ndarray, n: int, le: float) -> np.ndarray:
    """Hermite weights of r(x) at ``stations`` on the flattened nodal coordinates.

    Returns W (2, n_x, (n + 1) 4): r_x = W[0] q, r_y = W[1] q for q the (n + 1) nodes'
    (x, y, x', y') in a row (NodePoint2DSlope1 order); the element of x = L is the last.
    """
    stations = np.asarray(stations, dtype=float)
    element = np.minimum((stations / le).astype(int), n - 1)
    local = stations - element * le
    S = _hermite(local, le, 0)                                  # (n_x, 4)
    W = np.zeros((2, len(stations), (n + 1) * 4))
    rows = np.arange(len(stations))
    for comp in (0, 1):
        for j, (node_shift, slot) in enumerate(((0, 0), (0, 2), (1, 0), (1, 2))):
            W[comp, rows, (element + node_shift) * 4 + slot + comp] = S[:, j]
    return W


def link_shape(q_nodes: np.ndarray, theta: np.ndarray, link: LinkParts, length: float,
               n_stations: int) -> tuple[np.ndarray, np.ndarray]:
    """The link's transverse deflection at equally spaced stations.

    The cable's cubic Hermite interpolation of the nodal coordinates gives r(x) at each
    station x; the deflection is its component along the hub frame's y axis,
    −sin θ r_x + cos θ r_y (the station's undeformed position (x, 0) has none), + in the
    sense of positive rotation. At the clamp it is the pivot's own displacement (0 to the
    constraint's tolerance: set to 0), at the tip the tip deflection.

    Parameters
    ----------
    q_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates (:func:`link_history`).
    theta : ndarray
        (rows,) hub angle [rad].
    link : LinkParts
    length : float
        L [m].
    n_stations : int

    Returns
    -------
    stations : ndarray (n_stations,)
        [m], 0 … L.
    deflection : ndarray (rows, n_stations)
        [m].
    """
    from ...results import default_stations

    stations = default_stations(length, n_stations)
    W = _station_weights(stations, q_nodes.shape[1] - 1, link.element_length)
    flat = q_nodes.reshape(len(q_nodes), -1)
    rx, ry = flat @ W[0].T, flat @ W[1].T
    deflection = -np.sin(theta)[:, None] * rx + np.cos(theta)[:, None] * ry
    deflection[:, 0] = 0.0               # the clamp is at the pivot
    return stations, deflection


def link_sensors(q_nodes: np.ndarray, tip_acceleration: np.ndarray, link: LinkParts,
                 thickness: float) -> dict[str, np.ndarray]:
    """The link's sensor histories (:data:`flm_exu.outputs.OUTPUTS`) from nodal coordinates.

    ``root_strain``: (thickness/2) κ(0), κ = (r' × r'')/|r'|² of the first element at the
    clamp (r'' from its Hermite shape functions), + in tension on the trailing surface;
    ``tip_acceleration``: the tip node's inertial acceleration (as the integrator solved
    it) along the deformed normal (−y', x')/|r'| at the tip [m/s²].

    Parameters
    ----------
    q_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates.
    tip_acceleration : ndarray
        (rows, 4) the tip node's coordinate accelerations (ẍ, ÿ, ẍ', ÿ').
    link : LinkParts
    thickness : float
        Distance between the link's surfaces in the plane of motion [m].
    """
    d2 = _hermite(np.array([0.0]), link.element_length, 2)[0]
    q0, q1 = q_nodes[:, 0], q_nodes[:, 1]
    r2 = d2[0] * q0[:, :2] + d2[1] * q0[:, 2:] + d2[2] * q1[:, :2] + d2[3] * q1[:, 2:]
    r1 = q0[:, 2:]
    kappa = (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]) / (r1[:, 0] ** 2 + r1[:, 1] ** 2)
    slope = q_nodes[:, -1, 2:]
    a = np.asarray(tip_acceleration, dtype=float)
    normal = (-slope[:, 1] * a[:, 0] + slope[:, 0] * a[:, 1]) / np.hypot(slope[:, 0],
                                                                       slope[:, 1])
    return {"root_strain": 0.5 * thickness * kappa, "tip_acceleration": normal}


def curvature_residuals(q_nodes: np.ndarray, le: float, free_tip: bool,
                        times: np.ndarray) -> dict:
    """The cable's curvature against its recovered (nodally averaged) curvature, per step:
    the a-posteriori mesh indicator's fields (:func:`flm_exu.models.ancf.checks.
    mesh_indicator`).

    A cubic Hermite cable is C¹: its curvature κ = (r' × r'')/|r'|² is (nearly) linear in each
    element and jumps at the nodes. The recovered curvature κ* takes at each interior node the
    mean of its two elements' end values, at a free tip the natural boundary value 0 (no
    moment: no rigid body there), at the clamp the first element's own; e = κ* − κ_h, linear
    per element, measures the curvature's error (the energy norm's), at no cost beyond the
    nodal coordinates every step stores.

    Parameters
    ----------
    q_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates (x, y, x', y') of every step [m, -].
    le : float
        Element length [m].
    free_tip : bool
        The tip carries no moment (no rigid payload body).
    times : ndarray
        (rows,) the steps' times [s].

    Returns
    -------
    dict
        ``times`` [s]; ``error2`` ∫ e² dx [1/m] and ``kappa2`` ∫ κ_h² dx [1/m] per step; ``nodal2``
        Σ e² over the elements' end values [1/m²] and ``rate2`` Σ (Δe/Δt)² [1/(m² s²)] (0 at
        the first step), whose ratio gives the error field's own frequency.
    """
    q = np.asarray(q_nodes, dtype=float)
    q0, q1 = q[:, :-1], q[:, 1:]
    ends = []
    for xi, slope in ((0.0, q0[..., 2:]), (1.0, q1[..., 2:])):
        d = _hermite(np.array([xi * le]), le, 2)[0]
        r2 = d[0] * q0[..., :2] + d[1] * q0[..., 2:] + d[2] * q1[..., :2] + d[3] * q1[..., 2:]
        ends.append((slope[..., 0] * r2[..., 1] - slope[..., 1] * r2[..., 0])
                    / (slope[..., 0] ** 2 + slope[..., 1] ** 2))
    left, right = ends                               # (rows, n) each element's end values
    star = np.empty((len(q), left.shape[1] + 1))
    star[:, 0] = left[:, 0]
    star[:, 1:-1] = 0.5 * (right[:, :-1] + left[:, 1:])
    star[:, -1] = 0.0 if free_tip else right[:, -1]
    e0, e1 = star[:, :-1] - left, star[:, 1:] - right
    error2 = le / 3.0 * (e0 * e0 + e0 * e1 + e1 * e1).sum(axis=1)
    kappa2 = le / 3.0 * (left * left + left * right + right * right).sum(axis=1)
    field = np.concatenate([e0, e1], axis=1)
    times = np.asarray(times, dtype=float)
    rate2 = np.zeros(len(q))
    if len(q) > 1:
        steps = np.diff(times)
        rate2[1:] = ((np.diff(field, axis=0) / steps[:, None]) ** 2).sum(axis=1)
    return {"times": times, "error2": error2, "kappa2": kappa2,
            "nodal2": (field * field).sum(axis=1), "rate2": rate2}
