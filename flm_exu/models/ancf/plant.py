"""The ANCF model linearised about rest: natural frequencies, mode shapes and the linear plant
(Exudyn's own linearisation of the assembled system)."""

from __future__ import annotations

import numpy as np

from .. import exudyn_adapter as X
from ...params import LinkParams
from .elements import _hermite, _station_weights
from .settings import ANCFSettings, _first_frequency
from .system import build_model

__all__ = ["natural_frequencies", "mode_shapes", "linear_plant"]

def natural_frequencies(params: LinkParams, n: int = 4,
                        settings: ANCFSettings | None = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the ANCF model linearised about rest.

    Undamped, friction-free (slip-free rest), free hub; the rigid-body rotation is dropped
    by frequency. Exudyn's ``ComputeODE2Eigenvalues`` with the constraints projected out.
    """
    settings = settings or ANCFSettings()
    model = build_model(params, settings, None, linear=True)
    f = X.eigenfrequencies(model.mbs, drop_below=1e-2 * _first_frequency(params))
    if len(f) < n:
        raise ValueError(f"the ancf model with ANCFSettings.n_elements = {settings.n_elements} "
                         f"has {len(f)} flexible frequencies; ask for n <= {len(f)} or raise "
                         f"n_elements")
    return f[:n]


def mode_shapes(params: LinkParams, n: int = 4, settings: ANCFSettings | dict | None = None,
                stations=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ANCF model's first ``n`` flexible modes about rest: frequencies, hub angles, shapes.

    The undamped, friction-free system of :func:`natural_frequencies` (``build_model(...,
    linear=True)``) linearised by Exudyn (:func:`flm_exu.models.exudyn_adapter.linear_system`); the
    constraints (pivot, clamp, payload joint) are eliminated on an orthonormal basis T of the
    null space of their Jacobian, the eigenproblem Tᵀ K T y = ω² Tᵀ M T y solved, the
    rigid-body mode dropped by frequency (as :func:`natural_frequencies`) and each q = T y
    mapped to the hub-frame deflection with the cable's Hermite interpolation, linearised
    about the straight link: v(x) = Δr_y(x) − x θ (:func:`link_shape` to first order). Used
    by :func:`flm_exu.shapes.mode_shapes`.

    Parameters
    ----------
    params : LinkParams
    n : int
        Number of flexible modes, ≥ 1.
    settings : ANCFSettings or dict, optional
        The mesh (``n_elements``, ``reduced_integration``); default :class:`ANCFSettings`.
    stations : array_like, optional
        Positions along the link [m], within [0, L]; default ``settings.n_stations``.

    Returns
    -------
    frequencies : ndarray (n,)
        [Hz], ascending (those of :func:`natural_frequencies`).
    hub_angles : ndarray (n,)
        Hub angle θ of each mode [rad per unit of its shape's scale].
    shapes : ndarray (n, n_x)
        Hub-frame deflection v(x) of each mode at ``stations`` [m, same scale], v(0) = 0.
    """
    from scipy.linalg import eigh, null_space

    from ..._checks import integer, settings_instance
    from ...results import default_stations

    settings = settings_instance(ANCFSettings, settings, "ancf")
    n = integer("mode_shapes", "n", n, low=1)
    p = params
    if stations is None:
        x = default_stations(p.length, settings.n_stations)
    else:
        x = np.asarray(stations, dtype=float)
        if x.ndim != 1 or not np.all(np.isfinite(x)) or np.any(x < 0) \
                or np.any(x > p.length * (1 + 1e-12)):
            raise ValueError(f"mode_shapes: stations must be positions in [0, L = "
                             f"{p.length:g}] m, got {stations!r}")
        x = np.minimum(x, p.length)
    model = build_model(p, settings, None, linear=True)
    mbs, link = model.mbs, model.link
    M, _, K, G = X.linear_system(mbs)
    T = null_space(G) if G.size else np.eye(M.shape[0])
    Mr, Kr = T.T @ M @ T, T.T @ K @ T
    # Exudyn's numerical Jacobian: asymmetric by differentiation noise only
    omega2, y = eigh(0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T))
    f = np.sqrt(np.clip(omega2, 0.0, None)) / (2 * np.pi)
    keep = f > 1e-2 * _first_frequency(p)
    f, q = f[keep], T @ y[:, keep]
    if len(f) < n:
        raise ValueError(f"the ancf model with ANCFSettings.n_elements = {settings.n_elements} "
                         f"has {len(f)} flexible frequencies; ask for n <= {len(f)} or raise "
                         f"n_elements")
    f, q = f[:n], q[:, :n]
    hub = q[X.ode2_index(mbs, model.hub_node, 2)]
    nodal = np.stack([q[[X.ode2_index(mbs, k, c) for c in range(4)]] for k in link.nodes])
    W = _station_weights(x, len(link.nodes) - 1, link.element_length)
    # (n_nodes, 4, n) -> (n, n_nodes*4); the straight link's r_x(x) = x adds -x sin θ ~ 0
    flat = np.moveaxis(nodal, -1, 0).reshape(n, -1)
    shapes = flat @ W[1].T - hub[:, None] * x[None, :]
    shapes[:, x == 0.0] = 0.0            # the clamp is at the pivot
    return f, hub, shapes


def linear_plant(params: LinkParams, settings: ANCFSettings | None = None):
    """The ANCF model linearised about rest, as a :class:`flm_exu.control.SecondOrderPlant`
    (use :func:`flm_exu.linearize` as the entry point).

    M, C, K and the joint constraints from Exudyn's own linearisation of the assembled system
    (:func:`flm_exu.models.exudyn_adapter.linear_system`: hub, rotor and joint spring, cables with their
    Kelvin–Voigt damping β K, bearing damping G² c_b, payload); the constraints (pivot, clamp,
    payload joint) are eliminated by :meth:`~flm_exu.control.SecondOrderPlant.from_constrained`.
    Coulomb friction is left out (not differentiable at rest); the centrifugal terms vanish
    there. Input: G on the drive coordinate (the rotor's with a joint spring, the hub's
    otherwise). Outputs, linearised on the nodal displacements (tip node y, hub angle θ):
    ``tip_deflection`` y_L − L θ, ``tip_acceleration`` ÿ_L,
    ``root_strain`` (thickness/2) y''(0) from the first element's Hermite shape functions,
    ``hub_angle``, ``hub_rate``; the derived ``endpoint`` L θ + (y_L − L θ) is made on the
    nodal coordinates before the constraints are eliminated, and is y_L exactly (its θ
    entries L − L cancel to 0).
    """
    from ..plant import SecondOrderPlant

    settings = settings or ANCFSettings()
    p = params
    model = build_model(p, settings, None, plant=True)
    mbs, link, parts = model.mbs, model.link, model.drive
    M, Cd, K, G = X.linear_system(mbs)
    n = M.shape[0]

    def row(node, coordinate, value=1.0):
        r = np.zeros(n)
        r[X.ode2_index(mbs, node, coordinate)] = value
        return r

    zero = np.zeros(n)
    hub = row(model.hub_node, 2)
    tip_y = row(link.nodes[-1], 1)
    d2 = _hermite(np.array([0.0]), link.element_length, 2)[0]
    # y''(0) = d2 . [y0, y0', y1, y1'] (NodePoint2DSlope1 coordinates x, y, x', y')
    curvature = (row(link.nodes[0], 1, d2[0]) + row(link.nodes[0], 3, d2[1])
                 + row(link.nodes[1], 1, d2[2]) + row(link.nodes[1], 3, d2[3]))
    outputs = {"hub_angle": (hub, zero, zero), "hub_rate": (zero, hub, zero),
               "tip_deflection": (tip_y - p.length * hub, zero, zero),
               "tip_acceleration": (zero, zero, tip_y),
               "root_strain": (0.5 * p.thickness * curvature, zero, zero)}
    b = row(parts.drive_node, parts.drive_coordinate, p.gear_ratio)
    plant = SecondOrderPlant.from_constrained(
        M, Cd, K, G, b, outputs, model="ancf",
        notes=f"ancf, {settings.n_elements} elements, Exudyn's linearisation about rest, "
              f"friction left out", params=p)
    return _rigid_mode_first(plant)


def _rigid_mode_first(plant):
    """The plant on coordinates whose first is the rigid rotation about the pivot, with its
    stiffness row and column exactly zero.

    The assembled K holds the rigid rotation's zero stiffness only to round-off (‖K r‖ ~
    1e-12 ‖K‖, axial modes up to 1e6 rad/s), and the state matrix's double eigenvalue at 0 is
    defective: its round-off split it into a real pair ±8e-5 1/s on the paper case (±9e-3
    with a 0.2 kg payload), so the plant looked unstable. In coordinates (rigid rotation r,
    an M-orthogonal complement) the first row and column of K are round-off and set to
    zero: the poles at 0 are exact, as for the AMM and the CMS (whose hub angle is such a
    coordinate); every other pole, the damping (a bearing's G² c_b acts on r) and all
    transfer functions are unchanged.
    """
    import scipy.linalg as sl

    from ..plant import SecondOrderPlant

    M, Cd, K = plant.mass, plant.damping, plant.stiffness
    values, vectors = sl.eigh(K, M)
    k = int(np.argmin(np.abs(values)))
    scale = float(np.max(np.abs(values)))
    if abs(values[k]) > 1e-9 * scale:            # no rigid mode (e.g. a clamped hub)
        return plant
    rigid = vectors[:, k]
    # an M-orthogonal complement of r: the other eigenvectors (M-orthonormal already)
    T = np.column_stack([rigid, np.delete(vectors, k, axis=1)])
    K2, M2, C2 = T.T @ K @ T, T.T @ M @ T, T.T @ Cd @ T
    K2[0, :] = K2[:, 0] = 0.0
    # C = β K + bearing: the rigid row's β K part is K's round-off too (the bearing's is not)
    noise = np.abs(C2[0]) <= 1e-10 * float(np.max(np.abs(C2), initial=0.0))
    C2[0, noise] = C2[noise, 0] = 0.0
    M2, K2, C2 = (0.5 * (a + a.T) for a in (M2, K2, C2))
    rows = {name: tuple(c @ T for c in triple) for name, triple in plant.outputs.items()}
    names = ("rigid_rotation",) + tuple(f"r_{i + 2}" for i in range(T.shape[1] - 1))
    return SecondOrderPlant(mass=M2, damping=C2, stiffness=K2, input=T.T @ plant.input,
                            outputs=rows, coordinates=names, model=plant.model,
                            notes=plant.notes, params=plant.params)
