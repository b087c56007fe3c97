"""The link's shape and sensors from the modal coordinates.

All from linear maps of the modal coordinates, derived once per basis
(:func:`station_operator`, 2 ms; 0.1 ms a run to apply):

- ``result.stations`` / ``deflection``: ``CMSSettings.n_stations`` (21) stations; the
  neutral-axis (y = z = 0) value of a quadratic least-squares fit of the mode vectors' u_y over
  the nodes of a slab one mesh size either side of each station; 0 at the clamp (the root
  face), the tip-face centre at L (exactly ``tip_deflection``). Paper case against the AMM's
  8 hub modes: 0.44 % of the tip peak at the tip, less inward.
- ``root_strain`` (thickness/2) κ(0) with κ(0) = M(0)/EI, M(0) the moment the modes' elastic
  forces put on the clamp (−ω² of ``mXRefTildePsi``'s z row, :func:`_root_curvature`). The
  solid's own strain at the clamp is not used: the clamped root face stops the Poisson
  contraction and disturbs it over about a width. Quasi-static strain of a slow torque: the
  rigid-body inertial load's to 1.4e-5; against the AMM (8 modes) 1.0 % of the peak.
- ``tip_acceleration``: :func:`flm_exu.control.tip_normal_acceleration`, with θ̈ and q̈ the
  second-order central differences of the every-step rates (not the solver's accelerations,
  which oscillate after torque jumps with ρ∞ = 1) and ψ the tip face's rotation; against the
  AMM 3.5 % of the peak at the torque steps (where the differences spread the jump), 1.6 %
  elsewhere.
- the linear plant's outputs (:mod:`flm_exu.models.cms.plant`) and the mode shapes of
  :func:`flm_exu.shapes.plot_mode_shapes` are these maps too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...params import LinkParams
from .basis import ModeBasis
from .settings import CMSSettings, section


@dataclass(frozen=True)
class ShapeOperator:
    """Linear maps from the modal coordinates q (m,) to the link's shape and sensors, derived
    once per basis from its FE mode vectors (:func:`station_operator`).

    Attributes
    ----------
    stations : ndarray (n_x,)
        Positions along the link [m].
    deflection : ndarray (n_x, m)
        Neutral-axis transverse deflection per unit modal coordinate [m]: v(x_k) =
        ``deflection[k] @ q + offset[k]``.
    offset : ndarray (n_x,)
        Reference-position offset: 0, except at the tip station, where it is the tip face's
        weighted mean reference y (≈ 1e-19 m) so that the last column equals
        ``tip_deflection`` to round-off.
    tip : ndarray (m,)
        Tip deflection per unit q: the tip-face centre, area-weighted (as ``tip_deflection``).
    tip_slope : ndarray (m,)
        Tip-face rotation about z per unit q [rad]: the area-weighted least-squares fit of
        u_x = −(y − y_c) ψ over the face (ψ = v'(L) of the beam).
    curvature : ndarray (m,)
        Beam curvature at the clamp κ(0) = M(0)/EI per unit q [1/m], from the root moment
        (:func:`_root_curvature`).
    """

    stations: np.ndarray
    deflection: np.ndarray
    offset: np.ndarray
    tip: np.ndarray
    tip_slope: np.ndarray
    curvature: np.ndarray


#: station operators of this process, by (basis key, mesh size, stations): (the reduced body
#: they were derived from, the operator); most recent last
_OPERATORS: dict = {}
_OPERATORS_MAX = 16


def _section_value_weights(positions: np.ndarray, x_k: float, half_width: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Nodes of the slab |x − x_k| ≤ half_width and the weights w of the least-squares value
    at (x_k, 0, 0) of u ≈ c₀ + c₁ dx + c₂ dx² + c₃ y + c₄ z + c₅ y² + c₆ z²: c₀ = w · u.

    The linear and quadratic terms in y, z take out the section's Poisson (anticlastic) and
    any torsion-like variation, so c₀ is the value on the neutral axis; dx, dx² the slope and
    curvature across the slab. A term is used only where the slab's nodes resolve it (three
    distinct coordinates for a square, two for a linear term): 8-node bricks have two node
    planes across the thickness (y² dropped: c₀ is the mean of the two faces, the exact
    mid-plane value of the elements' linear variation) and a slab of one element length
    may hold two node planes along x (dx² dropped).
    """
    x = positions[:, 0]
    for grow in (1.0, 1.5, 2.0, 3.0, 5.0):        # a slab with too few nodes is widened
        sel = np.flatnonzero(np.abs(x - x_k) <= grow * half_width)
        dx, y, z = x[sel] - x_k, positions[sel, 1], positions[sel, 2]
        columns = [np.ones_like(dx)]
        for values in (dx, y, z):
            levels = len(np.unique(np.round(values, 12)))
            if levels >= 2:
                columns.append(values)
            if levels >= 3:
                columns.append(values**2)
        A = np.column_stack(columns)
        if len(sel) >= 3 * A.shape[1] and np.linalg.matrix_rank(A) == A.shape[1]:
            return sel, np.linalg.pinv(A)[0]
    raise RuntimeError(f"no usable mesh slab at x = {x_k:g} m")  # pragma: no cover


def _root_curvature(basis: ModeBasis, params: LinkParams) -> np.ndarray:
    r"""Beam curvature at the clamp of each mode, κᵢ = Mᵢ/EI [1/m per unit modal coordinate],
    from the bending moment Mᵢ the mode's elastic forces put on the clamp.

    The solid's own strain at the clamp is not the beam's: the clamped root face stops the
    section's Poisson contraction, which disturbs the strain there over about one width. The
    root moment is free of that: the elastic forces of mode i on the free nodes are
    K Ψᵢ = ωᵢ² M Ψᵢ (the clamped eigenproblem), and the clamp holds their moment about z, so

        Mᵢ = −ωᵢ² (x̄̃ᵀ M Ψᵢ)_z = −ωᵢ² ``mXRefTildePsi[2, i]``,

    exact statics of the FE model (the payload's mass and rotary inertia are in M), one
    number per mode from the reduced body. For a beam mode this is EI vᵢ''(0) exactly (the
    AMM's definition). Checked (tests/test_cms_features.py): the quasi-static strain of a
    slow torque is the rigid-body inertial load's to 2e-5 (Table I, 50 g payload, 12 modes);
    a fit of the neutral-axis deflection away from the root by the clamped Euler–Bernoulli
    solution (:func:`_root_curvature_fit`) gives 0.7 % less for mode 1 with ν = 0.33 (the
    Poisson clamp stiffens the root: the far field looks clamped a little further out) and
    the same to 4e-5 with ν = 0.
    """
    omega2 = (2 * np.pi * np.asarray(basis.clamped_frequencies)) ** 2
    moment = -omega2 * np.asarray(basis.interface.mXRefTildePsi)[2]
    return moment / params.bending_stiffness


def _root_curvature_fit(basis: ModeBasis, params: LinkParams, clamped: bool = True
                        ) -> np.ndarray:
    r"""v''(0) of each mode from its neutral-axis deflection away from the clamp [1/m per unit q]
    (an independent check of :func:`_root_curvature`).

    u_y of every mesh node with 2 w ≤ x ≤ L − w (w the larger section side) is fitted (least
    squares) by the Euler–Bernoulli solution of the mode, β⁴ = ω² ρA/EI with ω its clamped
    frequency, in a basis that stays well conditioned at large βL: with ``clamped``, the one
    that satisfies v(0) = v'(0) = 0,
    v = a (e^{−βx} − cos βx + sin βx) + b (e^{−β(L−x)} − e^{−βL}(cos βx + sin βx)),
    v''(0) = 2β²(a + b e^{−βL}); else all four, c₁ cos βx + c₂ sin βx + c₃ e^{−βx} +
    c₄ e^{−β(L−x)}, v''(0) = β²(−c₁ + c₃ + c₄ e^{−βL}).
    """
    L = params.length
    positions = np.asarray(basis.interface.xRef).reshape(-1, 3)
    x = positions[:, 0]
    side = max(section(params))
    sel = (x >= 2.0 * side) & (x <= L - side)
    xx = x[sel]
    uy = np.asarray(basis.interface.modeBasis)[1::3][sel]
    omega = 2 * np.pi * np.asarray(basis.clamped_frequencies)
    betas = (omega**2 * params.mass_per_length / params.bending_stiffness) ** 0.25
    out = np.zeros(len(betas))
    for i, beta in enumerate(betas):
        far = math.exp(-beta * L)
        if clamped:
            f1 = np.exp(-beta * xx) - np.cos(beta * xx) + np.sin(beta * xx)
            f2 = np.exp(-beta * (L - xx)) - far * (np.cos(beta * xx) + np.sin(beta * xx))
            (a, b), *_ = np.linalg.lstsq(np.column_stack([f1, f2]), uy[:, i], rcond=None)
            out[i] = 2.0 * beta**2 * (a + b * far)
        else:
            A = np.column_stack([np.cos(beta * xx), np.sin(beta * xx), np.exp(-beta * xx),
                                 np.exp(-beta * (L - xx))])
            c, *_ = np.linalg.lstsq(A, uy[:, i], rcond=None)
            out[i] = beta**2 * (-c[0] + c[2] + c[3] * far)
    return out


def station_operator(basis: ModeBasis, params: LinkParams, settings: CMSSettings,
                     stations=None) -> ShapeOperator:
    """The maps from modal coordinates to the link's shape and sensors (once per basis).

    Parameters
    ----------
    basis : ModeBasis
    params : LinkParams
    settings : CMSSettings
        ``n_stations`` (when ``stations`` is None) and the mesh size (the slab width).
    stations : array_like, optional
        Positions along the link [m], in [0, L]; default
        ``default_stations(L, settings.n_stations)``.

    Returns
    -------
    ShapeOperator

    Notes
    -----
    Station 0 (the clamp, x = 0) is the root face, which the fixed-interface modes do not
    move: its row is 0. Station L is the tip face's area-weighted centre, the same point
    (and the same weighted sum) as ``tip_deflection``. Every station in between is the
    neutral-axis value (y = z = 0) of a least-squares fit of the mode vectors' u_y over the
    nodes of the slab |x − x_k| ≤ h (h the mesh size; quadratic in x, y and z,
    :func:`_section_value_weights`): a cross-section's nodes interpolated on its centroid.
    """
    from ...results import default_stations

    L = params.length
    stations = (default_stations(L, settings.n_stations) if stations is None
                else np.asarray(stations, dtype=float))
    h = settings.resolved_mesh_size(params)
    # the key names the basis, but the signs of its mode vectors are those of one eigensolve:
    # an entry is used only for the very interface it was derived from
    key = (basis.key, h, stations.tobytes())
    entry = _OPERATORS.pop(key, None)
    found = entry[1] if entry is not None and entry[0] is basis.interface else None
    if found is None:
        interface = basis.interface
        positions = np.asarray(interface.xRef).reshape(-1, 3)
        modes = np.asarray(interface.modeBasis)
        uy, ux = modes[1::3], modes[0::3]
        m = modes.shape[1]
        tip_nodes, w = np.asarray(basis.tip_nodes), np.asarray(basis.tip_weights)
        tip = w @ uy[tip_nodes]
        y = positions[tip_nodes, 1] - w @ positions[tip_nodes, 1]
        g = -w * y / float(w @ y**2)
        rows, offset = np.zeros((len(stations), m)), np.zeros(len(stations))
        for k, x_k in enumerate(stations):
            if x_k <= 1e-12 * L:
                continue                                  # the clamped root face
            if x_k >= L * (1 - 1e-12):
                rows[k], offset[k] = tip, w @ positions[tip_nodes, 1]
                continue
            sel, weights = _section_value_weights(positions, float(x_k), h)
            rows[k] = weights @ uy[sel]
        found = ShapeOperator(stations=stations, deflection=rows, offset=offset, tip=tip,
                              tip_slope=g @ ux[tip_nodes],
                              curvature=_root_curvature(basis, params))
    _OPERATORS[key] = (basis.interface, found)
    while len(_OPERATORS) > _OPERATORS_MAX:
        del _OPERATORS[next(iter(_OPERATORS))]
    return found


def _tip_positions(basis: ModeBasis, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Global position of the tip-face centre (rows, 3) [m]: what the tip marker
    (``MarkerSuperElementPosition``, the area-weighted mean of the face's mesh nodes) gives.

    Node i is at A(θ)(x̄ᵢ + Ψᵢ q) (the frame's origin is fixed at the pivot and only its z
    rotation is free, A = R_z(θ)), so the weighted mean is A(θ)(x̄_w + Ψ_w q) with the weighted
    reference position and mode rows of the face (checked against the marker to round-off,
    tests/test_cms.py).
    """
    interface, nodes, w = basis.interface, basis.tip_nodes, basis.tip_weights
    rows = (3 * np.asarray(nodes)[:, None] + np.arange(3)).ravel()
    x_ref = np.asarray(interface.xRef)[rows].reshape(-1, 3)
    modes = np.asarray(interface.modeBasis)[rows].reshape(len(nodes), 3, -1)
    local = w @ x_ref + q @ np.einsum("i,ijk->jk", w, modes).T
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1],
                     local[:, 2]], axis=1)


def _sensors(shape: ShapeOperator, params: LinkParams, q, qt, qtt, hub_rate,
             hub_acceleration) -> dict:
    """``root_strain`` and ``tip_acceleration`` (:data:`flm_exu.outputs.OUTPUTS`) of the rows.

    - root strain (thickness/2) κ(0), κ = ``shape.curvature`` · q = M(0)/EI the beam
      curvature of the moment at the clamp (:func:`_root_curvature`): the axial strain of the
      −y (trailing) surface, + in tension;
    - tip acceleration: :func:`flm_exu.control.tip_normal_acceleration` with v, v̇, v̈ the tip
      row applied to q, q̇, q̈, ψ the tip face's rotation, θ̇ recorded; θ̈ and q̈ are the
      second-order central differences of the every-step rates θ̇, q̇ (error O(dt²) where the
      motion is smooth; across a torque step the difference is the step's mean, so a jump of
      the acceleration is spread over two steps). Not the solver's accelerations: with
      ρ∞ = 1 (the trapezoidal rule) those keep an undamped step-to-step oscillation after
      every torque jump.
    """
    from ...outputs import tip_normal_acceleration

    tip_offset = shape.offset[-1] if shape.stations[-1] >= params.length * (1 - 1e-12) else 0.0
    return {"root_strain": 0.5 * params.thickness * (q @ shape.curvature),
            "tip_acceleration": tip_normal_acceleration(
                params.length, hub_rate, hub_acceleration, q @ shape.tip + tip_offset,
                qt @ shape.tip, qtt @ shape.tip, q @ shape.tip_slope)}
