"""The AMM's result assembly: the link's histories at the stored states (energies, tip,
shape and sensors, from one product with :func:`_output_map` and the compiled
``_row_histories``) and the :class:`~flm_exu.results.SimulationResult` (:func:`_assemble`)."""

from __future__ import annotations

import numpy as np

from ...results import EnergyRecord, SimulationResult
from .kernels import _row_histories
from .settings import AMMSettings
from .system import AMMSystem


def _output_map(system: AMMSystem, n_stations: int, width: int, d: int, dv: int
                ) -> np.ndarray:
    """W (width, n + 8 + n_x): one product Y @ W of the stored states (δ in columns d:d+n,
    δ̇ in dv:dv+n) gives every linear quantity the link's outputs need (remembered per
    layout): a = M̃δ (n), a·g, l·g, a·M⁻¹v_L, l·M⁻¹v_L (l = −Kδ − βKδ̇ the elastic and
    damping force, g = M⁻¹b, v_L = vᵢ(L)), the tip's v, v̇, slope ψ, the root strain
    (thickness/2) δ·vᵢ''(0) and the deflection at the stations."""
    key = (n_stations, width, d, dv)
    memo = system._station_memo
    if key not in memo:
        Mc, K, C, Minv, g, _, _ = system.kernel_arrays
        n = Mc.shape[0]
        _, shapes = system.station_shapes(n_stations)
        tip_accel = Minv @ system.tip_value
        W = np.zeros((width, n + 8 + shapes.shape[1]))
        rows, rates = slice(d, d + n), slice(dv, dv + n)
        W[rows, :n] = Mc
        W[rows, n] = Mc @ g
        W[rows, n + 1] = -K @ g
        W[rates, n + 1] = -C @ g
        W[rows, n + 2] = Mc @ tip_accel
        W[rows, n + 3] = -K @ tip_accel
        W[rates, n + 3] = -C @ tip_accel
        W[rows, n + 4] = system.tip_value
        W[rates, n + 5] = system.tip_value
        W[rows, n + 6] = system.tip_slope
        W[rows, n + 7] = 0.5 * system.params.thickness * system.root_curvature
        W[rows, n + 8:] = shapes
        memo[key] = W
    return memo[key]


def _link_histories(system: AMMSystem, settings: AMMSettings, Y: np.ndarray, d: int, dv: int,
                    rate: np.ndarray, theta: np.ndarray, inertia: float, accel=None,
                    hub_terms=None, stuck=None) -> tuple[dict, dict]:
    """The link's histories at the stored states Y (δ in columns d:d+n, δ̇ in dv:dv+n):
    (energies and tip: ``kinetic`` of hub side and link, ``strain``, ``tip``,
    ``tip_position``; the shape and sensors: ``stations``,
    ``deflection`` = δ · vᵢ(stations), ``root_strain`` = (thickness/2) Σ δᵢ vᵢ''(0), + in
    tension on the trailing − surface (v'' > 0 stretches y = −h/2), ``tip_acceleration``
    along the deformed normal at the tip (:func:`flm_exu.control.tip_normal_acceleration`)).

    ``accel``: θ̈ of a prescribed motion; None for a torque drive, whose θ̈ follows from the
    equations with ``hub_terms`` (the torque on the hub besides the link's) and ``stuck``.
    """
    Mc, _, _, _, g, _, c = system.kernel_arrays
    n = Mc.shape[0]
    rows = len(Y)
    R = Y @ _output_map(system, settings.n_stations, Y.shape[1], d, dv)
    free_hub = accel is None
    accel = np.zeros(rows) if free_hub else np.ascontiguousarray(accel, dtype=float)
    if hub_terms is None:
        hub_terms = np.zeros(rows)
    if stuck is None:
        stuck = np.zeros(rows, dtype=bool)
    kinetic, strain, tip_acc = np.zeros(rows), np.zeros(rows), np.zeros(rows)
    tip_position = np.zeros((rows, 2))
    _row_histories(R, Y[:, d:d + n], Y[:, dv:dv + n], np.ascontiguousarray(rate, dtype=float),
                   np.ascontiguousarray(theta, dtype=float), np.ascontiguousarray(hub_terms),
                   np.ascontiguousarray(stuck), free_hub, accel, n, float(c[0] - c[7]),
                   float(inertia), float(g @ system.tip_value), system.params.length,
                   system.mass, system.stiffness, system.coupling, kinetic, strain, tip_acc,
                   tip_position)
    stations, _ = system.station_shapes(settings.n_stations)
    link = {"kinetic": kinetic, "strain": strain, "tip": R[:, n + 4],
            "tip_position": tip_position}
    outputs = {"stations": stations, "deflection": R[:, n + 8:], "root_strain": R[:, n + 7],
               "tip_acceleration": tip_acc}
    return link, outputs


def _torque_link_histories(system, settings, Y, u, friction, stuck) -> tuple[dict, dict]:
    """:func:`_link_histories` of a torque drive: θ̈ from ``_accel``'s equations at the
    stored states, the input ``u`` and the ``friction`` torque as the run had them, θ̈ = 0
    where a rigid-joint rotor is ``stuck``."""
    c = system.kernel_arrays[6]
    Ks, G, cb = c[2], c[3], c[4]
    n = system.mass.shape[0]
    h = 1 if system.has_rotor else 0
    nq = h + 1 + n
    if h == 1:
        hub_terms, stuck = Ks * (Y[:, 0] - Y[:, 1]), None
    else:
        hub_terms = G * (u - cb * G * Y[:, nq] + friction)
    return _link_histories(system, settings, Y, h + 1, nq + h + 1, Y[:, nq + h], Y[:, h],
                           system.hub_side_inertia, hub_terms=hub_terms, stuck=stuck)


def _assemble(system, drive, t, q, qd, dissipated, input_work, hub_torque, joint, h_idx,
              success, message, stats, extra, link, outputs):
    """SimulationResult from coordinates (h_idx: index of θ in q), the link's histories and
    its shape and sensors (:func:`_link_histories`)."""
    p = system.params
    n = system.mass.shape[0]
    theta, theta_d = q[:, h_idx], qd[:, h_idx]
    kinetic = link["kinetic"]
    if system.has_rotor and h_idx == 1:
        kinetic = kinetic + 0.5 * system.rotor_inertia * qd[:, 0] ** 2
        rotor = p.gear_ratio * q[:, 0]
    else:
        rotor = p.gear_ratio * theta
    energy = EnergyRecord(kinetic=kinetic, strain=link["strain"], joint=joint,
                          dissipated=dissipated, input_work=input_work)
    extra = dict(extra, modal_coordinates=q[:, h_idx + 1:].reshape(len(t), n))
    return SimulationResult(model="amm", t=t, hub_angle=theta, hub_rate=theta_d,
                            rotor_angle=rotor, tip_deflection=link["tip"],
                            tip_position=link["tip_position"], hub_torque=hub_torque,
                            energy=energy, success=success, message=message, params=p,
                            settings=system.settings, drive=drive.to_dict(), stats=stats,
                            extra=extra, **outputs)


