"""Feedback design on a linear plant: an LQR with a Kalman predictor (:func:`lqg_controller`).

The design is refused, with a message that says which output to add, when a Riccati
equation has no stabilising solution: a mode on the unit circle (the free hub's rigid angle,
an undamped flexible mode) that the weighted outputs, the measured outputs or the torque do
not see (PBH tests, :func:`_unit_circle_modes_unseen`, :func:`_rigid_motion_unobserved`).
python-control is imported only when a controller is designed.
"""

from __future__ import annotations

import numpy as np

from .. import _checks
from ..controllers import LinearController
from .plants import _check_outputs, _continuous_plant

__all__ = ["lqg_controller"]


def lqg_controller(plant, measured, sample_time: float, weights: dict,
                   torque_weight: float = 1.0, process_noise: float = 1.0,
                   measurement_noise: dict | None = None, setpoint: dict | None = None):
    """An LQR with a Kalman predictor (LQG), designed on a plant, as a LinearController.

    The plant is discretised with a zero-order hold at ``sample_time`` (x_{k+1} = Φx_k + Γu_k);
    the regulator u_k = −K x̂_k minimises Σ (Σᵢ wᵢ yᵢ² + R u²) (``dlqr``), the predictor
    x̂_{k+1} = Φx̂_k + Γu_k + L(y_k − C_m x̂_k) is the stationary Kalman filter for a torque
    disturbance of variance ``process_noise`` and the given measurement noises (``dlqe``).
    As a compensator from the measurements to the torque: z = x̂,
    A_c = Φ − ΓK − L C_m, B_c = L, C_c = −K, D_c = 0 (strictly proper: u_k needs only
    y up to k − 1, so the sampling at t_k⁻ of :class:`~flm_exu.drives.Feedback` fits it).

    Parameters
    ----------
    plant : control.StateSpace
        From :func:`linearize`: continuous-time (dt 0; it is discretised here), one input,
        with every output named in ``measured`` and ``weights`` (none of them with a
        feedthrough: not ``tip_acceleration``).
    measured : sequence of str
        The outputs the controller reads. With a free hub at least one must see the
        rigid-body angle (``hub_angle`` or ``endpoint``): from rates, deflections and strains
        alone the angle is unobservable and no predictor converges (ValueError).
    sample_time : float
        [s] > 0.
    weights : dict
        Output name → weight wᵢ ≥ 0 [1/unit²] of the regulator's cost; at least one > 0 (no
        weight is K = 0, a controller that does nothing).
    torque_weight : float
        R [1/(N m)²] > 0.
    process_noise : float
        Variance of the torque disturbance [(N m)²] > 0.
    measurement_noise : dict, optional
        Measured output name → noise variance [unit²] > 0 (default 1e-8: 0.1 mrad, 0.1 mm).
    setpoint : dict, optional
        The measured outputs' values at the target rest state (a free hub rests at any angle
        r: hub_angle r, endpoint L r, the others 0).

    Returns
    -------
    LinearController
        Use ``.feedback(saturation=...)`` for the drive; ``.gains`` holds (K, L), ``.poles``
        the regulator's and the estimator's discrete poles.
    """
    import control as ct

    from collections.abc import Mapping

    owner = "lqg_controller"
    _continuous_plant(owner, plant)
    T = _checks.real(owner, "sample_time", sample_time, low=0.0, low_open=True, high=1e100,
                     unit="s")
    measured = _check_outputs(measured, f"{owner}.measured")
    if not isinstance(weights, Mapping):
        raise TypeError(f"{owner}.weights must be a dict output name -> weight >= 0, got "
                        f"{type(weights).__name__}")
    labels = list(plant.output_labels)
    D = np.asarray(plant.D, float)[:, 0]
    for name in list(measured) + list(weights):
        if name not in labels:
            raise ValueError(f"{owner}: the plant has no output {name!r} (it has {labels})")
        if D[labels.index(name)] != 0.0:
            raise ValueError(f"{owner}: output {name!r} has a direct feedthrough; use outputs "
                             f"without one (not tip_acceleration)")
    R = _checks.real(owner, "torque_weight", torque_weight, low=0.0, low_open=True)
    W = _checks.real(owner, "process_noise", process_noise, low=0.0, low_open=True)
    Gd = ct.c2d(plant, T, "zoh")
    Phi, Gam, C = np.asarray(Gd.A), np.asarray(Gd.B), np.asarray(Gd.C)
    Q = np.zeros_like(Phi)
    for name, w in weights.items():
        w = _checks.real(owner, f"weights[{name!r}]", w, low=0.0)
        row = C[labels.index(name)]
        Q += w * np.outer(row, row)
    if not np.any(Q):
        raise ValueError(f"{owner}.weights must put a weight > 0 on at least one output, got "
                         f"{dict(weights)!r}: with no cost on the outputs the regulator is "
                         f"K = 0, a controller that does nothing")
    noise = dict(measurement_noise or {})
    rows = np.array([C[labels.index(n)] for n in measured])
    V = np.diag([_checks.real(owner, f"measurement_noise[{n!r}]", noise.get(n, 1e-8),
                              low=0.0, low_open=True) for n in measured])
    if _rigid_motion_unobserved(Phi, rows):
        # the predictor's Riccati equation would fail with a bare LinAlgError
        raise ValueError(f"{owner}.measured = {list(measured)}: the rigid-body (hub) angle "
                         f"cannot be observed from these outputs (rates, deflections and "
                         f"strains do not change when the whole link turns), so no predictor "
                         f"converges; measure hub_angle or endpoint as well")
    # Both Riccati equations have a stabilising solution only if no mode on the unit circle
    # (|z| = 1: an undamped flexible mode, the rigid angle) is invisible to their cost or
    # measurement rows, or out of reach of the torque. That is tested here (PBH) and not left
    # to the solver: scipy's solvers fail in a different order from version to version, and
    # scipy 1.17's dlqr returned a gain without error on such a plant.
    weighted = np.array([C[labels.index(n)] for n, w in weights.items() if w > 0])
    unseen = _unit_circle_modes_unseen(Phi, weighted)
    unreached = _unit_circle_modes_unseen(Phi.T, Gam.T)
    if unseen or unreached:
        which = unseen or unreached
        raise ValueError(f"{owner}.weights = {dict(weights)!r}: the regulator's Riccati "
                         f"equation has no stabilising solution: a mode of the plant that does "
                         f"not decay (|z| = {_format_modes(which, T)}) has no cost in these "
                         f"weights{'' if unseen else ' (the torque cannot move it)'}; weight an "
                         f"output that sees it ({_seeing_outputs(which)}), or add damping")
    unseen = _unit_circle_modes_unseen(Phi, rows)
    if unseen:
        # what the rigid-angle check above does not catch: an undamped flexible mode none of
        # the measured outputs sees (e.g. a strain gauge at a node of it, damping_ratio 0)
        raise ValueError(f"{owner}.measured = {list(measured)}: the Kalman predictor's "
                         f"Riccati equation has no stabilising solution: a mode of the plant "
                         f"that does not decay (|z| = {_format_modes(unseen, T)}) is not seen "
                         f"by these outputs; measure one that sees it "
                         f"({_seeing_outputs(unseen)}), or add damping")
    try:
        K, _, poles_r = ct.dlqr(Phi, Gam, Q, np.array([[R]]))
        L, _, poles_e = ct.dlqe(Phi, Gam, rows, np.array([[W]]), V)
    except (np.linalg.LinAlgError, ValueError) as error:   # scipy raises either
        raise ValueError(f"{owner}: a Riccati equation failed on a plant that passed the "
                         f"detectability tests ({error}); its modes may be too ill-conditioned "
                         f"at sample_time = {T:g} s: try a longer sample_time or fewer "
                         f"modes") from error
    for what, poles in (("regulator", poles_r), ("predictor", poles_e)):
        worst = float(np.max(np.abs(poles)))
        if not np.isfinite(worst) or worst >= 1.0:
            raise ValueError(f"{owner}: the {what}'s Riccati solution is not stabilising "
                             f"(largest |z| = {worst:.6g}); the solver lost accuracy on this "
                             f"plant: try a longer sample_time or fewer modes")
    K, L = np.asarray(K), np.asarray(L)
    compensator = ct.ss(Phi - Gam @ K - L @ rows, L, -K, np.zeros((1, len(measured))), dt=T,
                        inputs=list(measured), outputs=["torque"], name="lqg")
    controller = LinearController(compensator, T, setpoint=setpoint)
    controller.gains = (K, L)
    controller.poles = (np.asarray(poles_r), np.asarray(poles_e))
    return controller


# ------------------------------------------------------------------------------------------
# Detectability and stabilisability of the sampled plant (PBH tests)
# ------------------------------------------------------------------------------------------
def _unit_rows(rows, n: int) -> np.ndarray:
    """The nonzero rows scaled to unit norm (so that units do not matter), (k, n); (0, n)
    for none."""
    rows = np.atleast_2d(np.asarray(rows, float)) if np.size(rows) else np.zeros((0, n))
    norms = np.linalg.norm(rows, axis=1)
    return rows[norms > 0] / norms[norms > 0, None]


def _pbh_margin(Phi: np.ndarray, scaled: np.ndarray, z) -> float:
    """Smallest singular value of [Φ − zI; C] (C = ``scaled``, unit rows): zero to round-off
    when the mode of eigenvalue z is invisible to the rows. Real or complex arithmetic as
    ``scaled`` and z are."""
    n = Phi.shape[0]
    stacked = np.vstack([Phi - z * np.eye(n), scaled])
    return np.linalg.svd(stacked, compute_uv=False)[-1]


def _rigid_motion_unobserved(Phi: np.ndarray, rows: np.ndarray) -> bool:
    """Whether a motion the sampled plant keeps unchanged (Φ v = v: a free hub's rigid-body
    angle) is invisible to the measured rows (C_m v = 0): the PBH test at z = 1.

    The smallest singular value of [Φ − I; C_m] (rows scaled to unit norm, so units do not
    matter) is then zero to round-off (~1e-16); for an observed rigid mode it is of order
    T/(1 s) at small T (the angle moves by T θ̇ per sample): measured on Table I's AMM
    9.5e-4 at T = 1 ms, 1.0e-5 at 10 µs (16 modes: 2.2e-4 at 1 ms). The threshold leaves
    sample times down to ~1e-9 s.

    Not folded into :func:`_unit_circle_modes_unseen` (the same PBH test, through the same
    :func:`_pbh_margin`): this one tests z = 1 itself, whether or not ``eigvals`` puts an
    eigenvalue within 1e-6 of it, in real arithmetic, against 1e-12·n rather than 1e-9, and
    comes first so that a free hub measured without its angle gets its own message. The
    scan's looser 1e-9 would refuse rigid modes observed at sample times below ~1e-9 s that
    this one still admits; one threshold for both would change which plants are refused.
    """
    n = Phi.shape[0]
    return bool(_pbh_margin(Phi, _unit_rows(rows, n), 1.0) <= 1e-12 * max(1.0, n))


def _unit_circle_modes_unseen(Phi: np.ndarray, rows: np.ndarray,
                              circle_tolerance: float = 1e-9) -> list:
    """The eigenvalues z of Φ on the unit circle whose modes the rows do not see (PBH test).

    A mode with eigenvalue z is unobservable from the rows C when [Φ − zI; C] loses rank;
    with C's rows scaled to unit norm the smallest singular value is then zero to round-off,
    while a mode the rows see gives at least the size of its eigenvector's component along
    them (1.6e-2 for a 10 Hz oscillator's deflection). Pass (Φᵀ, Γᵀ) for the dual test:
    modes the input cannot reach. Only modes with ||z| − 1| ≤ ``circle_tolerance`` count (an
    undamped mode after the zero-order hold has |z| = 1 to ~1e-15; a damping ratio of 1e-4
    at 1 Hz and 1 ms is 6e-7 inside): damped modes never stop a Riccati equation.

    Returns
    -------
    list of complex
        The unseen eigenvalues, each once (empty when every mode on the circle is seen).
    """
    scaled = _unit_rows(rows, Phi.shape[0]).astype(complex)
    unseen = []
    for z in np.linalg.eigvals(Phi):
        if abs(z - 1.0) < 1e-6:
            # the rigid angle's double eigenvalue is defective: eigvals splits it by
            # ~sqrt(eps) around 1, so test z = 1 itself
            z = 1.0 + 0j
        if abs(abs(z) - 1.0) > circle_tolerance:
            continue
        if any(abs(z - u) < 1e-6 for u in unseen):
            continue
        if _pbh_margin(Phi, scaled, z) <= 1e-9:
            unseen.append(complex(z))
    return unseen


def _format_modes(eigenvalues: list, sample_time: float) -> str:
    """Unit-circle eigenvalues as 'z = 1 (rigid)' or '1 at 10 Hz' for messages."""
    parts = []
    for z in eigenvalues:
        f = abs(np.angle(z)) / (2 * np.pi * sample_time)
        if f < 1e-9 / sample_time:
            parts.append("1: the rigid angle")
        elif np.angle(z) > 0:
            parts.append(f"1 at {f:.4g} Hz")
    return ", ".join(parts) or "1"


def _seeing_outputs(eigenvalues: list) -> str:
    """Which outputs see the unseen modes, for the advice of a message."""
    names = []
    if any(abs(z - 1.0) < 1e-12 for z in eigenvalues):
        names.append("hub_angle or endpoint for the rigid angle")
    if any(abs(z - 1.0) >= 1e-12 for z in eigenvalues):
        names.append("tip_deflection or endpoint for the link's modes")
    return "; ".join(names)
