"""The AMM's validity range for a run (:func:`validity_limits`, the one place its
:class:`~flm_exu.checks.validity.ValidityLimits` is built) and its two companion checks, both
through the shell :func:`flm_exu.checks.companion.companion_estimate`: the centrifugal
stiffening a run without ``geometric_stiffening`` lacks (the stiffened companion on the run's
grid and step; with more than 4 modes, or a coarse output, the 4-mode pair of
:func:`flm_exu.checks.companion.stiffening_pair`), and the mode truncation (a companion with
more modes, ``AMMSettings.max_truncation_error``)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from ...checks.companion import (COARSEST_OUTPUT, COMPANION_MODES, CompanionRun,
                                 coarse_output, companion_estimate, stiffening_pair)
from ...checks.validity import CompanionCheck, CompanionEstimate, ValidityLimits
from ...params import LinkParams
from ...results import SimulationResult
from .drives import DrivePlan, companion_plan, integrate
from .integrators import sensor_histories
from .kernels import _integrate_smooth
from .settings import _MAX_MODES, AMMSettings
from .stepping import _spectrum, _step_memo
from .system import AMMSystem, build_system, initial_vector

def _clamped_omega_lower_bound(p: LinkParams) -> float:
    """Dunkerley's lower bound on the first clamped-free angular frequency with the payload
    [rad/s]: 1/ω₁² ≤ 1/ω_b² + 1/ω_m² + 1/ω_J².

    The largest Rayleigh quotient of a sum of mass operators is at most the sum of each one's:
    ω_b = 1.8751² √(EI/(ρA L⁴)) for the bare link and, for the payload on a massless link,
    the trace of its flexibility times its mass matrix in (tip deflection, tip slope):
    1/ω_p² ≤ m_p L³/(3EI) + m_p e L²/EI + (J_p + m_p e²) L/EI (e: ``payload_offset``; with
    e = 0 the tip mass's 3EI/(m_p L³) and the tip inertia's EI/(J_p L)).
    """
    EI, L, m, e = p.bending_stiffness, p.length, p.payload_mass, p.payload_offset
    inverse = p.mass_per_length * L**4 / (1.8751040687 ** 4 * EI)
    inverse += m * L**3 / (3.0 * EI) + m * e * L**2 / EI + (p.payload_inertia + m * e**2) * L / EI
    return 1.0 / math.sqrt(inverse)


#: the stiffening companion is skipped when the first-order estimate is below this fraction
#: of ``max_stiffening_error`` (the estimate was 0.8 … 5.5 x the companion's error on the
#: paper's cases, but 1/19 of the true error on a calibration set's 2 m link under 2.3 N m)
_STIFFENING_SKIP = 0.02


def _first_order_stiffening(system: AMMSystem, t: np.ndarray, rate: np.ndarray) -> float:
    """κ (ω₁ ∫θ̇² dt + max θ̇²): the phase drift of the first mode over the run and the static
    change of its stiffness, from the stiffening's relative stiffness change κ θ̇² [-]."""
    kappa, omega = system.stiffening_sensitivity
    rate2 = rate * rate
    if len(t) < 2:
        return 0.0
    integral = float(np.dot(0.5 * (rate2[1:] + rate2[:-1]), np.diff(t)))
    return kappa * (omega * integral + float(np.max(rate2)))


#: the outputs beside the tip a companion run is compared by (the result's own names)
_SENSORS = SimulationResult.VOUCHED_BY_CHECKS


def _checked_outputs(result: SimulationResult, t: np.ndarray) -> tuple:
    """The checked run's outputs beside the tip at its first ``len(t)`` samples, for
    :func:`~flm_exu.checks.companion.companion_estimate`'s ``outputs``."""
    return t, {name: np.asarray(getattr(result, name))[:len(t)] for name in _SENSORS
               if getattr(result, name) is not None}


def _companion_tip(system: AMMSystem, settings: AMMSettings, plan: DrivePlan, t_end: float,
                   h: float | None, companion: AMMSystem | None = None,
                   initial=None) -> tuple[np.ndarray, dict]:
    """Tip deflection [m] at the run's samples of a companion of a run on the run's grid
    (``plan``: the run's drive plan, or its replay), and its other outputs there
    (:data:`_SENSORS`): by default the stiffened one (the same basis, modes and step,
    ``geometric_stiffening=True``; its system is cached like the run's own); a given
    ``companion`` (more modes) takes the smaller of the run's step and its stability
    limit."""
    grid = plan.grid
    if companion is None:
        companion = system.stiffened_companion
        if h is not None and settings.dt is None and plan.prescribed:
            # the spin stiffens the companion's modes: its spectrum at the peak rate is its own
            h = min(h, _step_memo(companion, companion.settings, plan.drive, t_end,
                                  grid[0])[0])
    elif h is not None:
        # stable for the companion's spectrum (its higher modes' phase need not be exact:
        # they only carry the part of the tip the run lacks)
        lam_max = float(np.max(np.abs(_spectrum(companion, plan.drive, grid[0]))))
        h = min(h, settings.step_safety / lam_max) if lam_max > 0 else h
    if (h is not None and plan.kind == "torque"
            and system.params.friction_torque == 0.0):
        # the default path: the kernel alone, no energies or result assembled
        knots, out_index, u_a, slope = grid
        nq, n = companion.n_coordinates, companion.mass.shape[0]
        m = 2 * nq + 2
        Y = np.zeros((len(out_index), m))
        u = np.zeros(len(out_index))
        filled, _, _ = _integrate_smooth(
            initial_vector(companion, initial)[0], knots, out_index, u_a, slope, h,
            *companion.kernel_arrays, Y, u, np.zeros((4, m)), np.zeros(m), np.zeros(nq),
            np.zeros(n))
        Y = Y[:filled]
        outputs = sensor_histories(companion, Y, u[:filled])
        outputs["_modes"] = _mode_contributions(Y[:, nq - n:nq], companion.tip_value)
        return Y[:, nq - n:nq] @ companion.tip_value, outputs
    result = integrate(plan, companion, companion.settings, t_end, h, initial).result
    outputs = {name: np.asarray(getattr(result, name)) for name in _SENSORS}
    modal = result.extra.get("modal_coordinates")
    if modal is not None:
        outputs["_modes"] = _mode_contributions(np.asarray(modal), companion.tip_value)
    return np.asarray(result.tip_deflection), outputs


def _mode_contributions(modal: np.ndarray, tip_value: np.ndarray) -> np.ndarray:
    """Each mode's largest share of the tip over the run, max_t |δ_k(t) v_k(L)| [m] (how
    fast the modes' contributions fall: the truncation check's rate)."""
    if modal.size == 0:
        return np.zeros(len(tip_value))
    return np.max(np.abs(modal * tip_value[None, :]), axis=0)


def _stiffening_estimate(plan, h: float | None, result: SimulationResult, simulate: Callable):
    """The stiffening check of a run without geometric stiffening, for ``finalize``: a
    callable (t, tip, threshold) -> :class:`flm_exu.checks.companion.StiffeningEstimate`.
    ``plan`` is the run's :class:`~flm_exu.models.amm.model.AMMPlan`, ``simulate`` the
    model's run (for the 4-mode pair)."""
    system, settings, dplan = plan.system, plan.settings, plan.drive_plan
    # under feedback the companion closes the same loop (or, for a controller that cannot
    # run again, replays the torques it held)
    loop_plan = companion_plan(dplan, plan.replay_grid)

    hub_rate = result.hub_rate

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        rate = np.asarray(hub_rate[:len(t)], dtype=float)
        coarse = coarse_output(t)
        # (a few samples of the rate underestimate its integral and peak: no skip then)
        first_order = math.inf if coarse else _first_order_stiffening(system, t, rate)
        if first_order <= _STIFFENING_SKIP * threshold:
            return CompanionEstimate(
                math.nan, None, time.perf_counter() - start,
                f"skipped: first-order estimate {first_order:.3g} <= {_STIFFENING_SKIP:g} x "
                f"max_stiffening_error")
        if (settings.n_modes > COMPANION_MODES or coarse) and dplan.kind != "feedback":
            # two cheap 4-mode runs instead of one with all the run's modes (and its step);
            # on their own fine grid when the run's is too coarse to give a tip's peak
            return stiffening_pair(simulate, AMMSettings(n_modes=COMPANION_MODES,
                                                         shapes="auto"),
                                   system.params, dplan.drive, plan.t_end, t,
                                   threshold=threshold, initial=plan.initial,
                                   outputs=True)

        def run():
            values, outputs = _companion_tip(system, settings, loop_plan, plan.t_end,
                                             h, initial=plan.initial)
            return CompanionRun(values[:len(t)],
                                outputs={k: v[:len(t)] for k, v in outputs.items()})

        return companion_estimate(t, tip, threshold, run, "the stiffened companion",
                                  diverged="the stiffened companion diverged", start=start,
                                  outputs=_checked_outputs(result, t))

    return estimate


def _relief_statics(params: LinkParams) -> tuple[float, float, float]:
    """Closed forms of the free hub's static (inertia-relief) flexibilities [SI], the sums
    over all its flexible modes k ≥ 1 (M-normalised, frequencies Ω_k, hub-angle component
    c_k, tip deflection v_k(L) in the hub frame) of the rigid joint's system:

    * A = Σ v_k(L) c_k / Ω_k² [m/(N m)]: the tip under a unit hub torque held, the link
      clamped in the hub frame that turns at α = 1/I₀ (I₀ the hub side's inertia) and bent
      by its own inertia load −ρA α x, the payload's −m_p α (L + e) at the tip and its
      moment −(m_p (L + e) e + J_p) α (the rigid mode takes no part in the hub-frame tip);
    * B = Σ v_k(L)² / Ω_k² = L³/(3EI) [m/N]: a tip force with its reaction on the hub
      turns nothing, the clamped cantilever's tip flexibility;
    * C = Σ c_k² / Ω_k² [rad/(N m)]: the hub angle under the same torque once the rigid
      rotation is removed, the work of the relief loads on their own deflection.
    """
    L, EI, rA = params.length, params.bending_stiffness, params.mass_per_length
    m, e, J = params.payload_mass, params.payload_offset, params.payload_inertia
    inertia = (params.hub_inertia + params.reflected_rotor_inertia + rA * L**3 / 3.0
               + m * (L + e) ** 2 + J)
    alpha = 1.0 / inertia
    q1 = -rA * alpha                          # the load q(x) = q1 x [N/m²]
    force = -m * alpha * (L + e)              # at the tip [N]
    moment = force * e - J * alpha            # at the tip [N m]
    # the cantilever's tip under q1 x, F and M (11 q1 L⁵/120, F L³/3, M L²/2, over EI), and
    # the loads' work on their deflection (∫ x v dx = 11 L⁷/(420 EI) per unit q1², and
    # Maxwell–Betti for the cross terms: v'(L) = q1 L⁴/8EI under q1 x)
    tip = (11.0 * q1 * L**5 / 120.0 + force * L**3 / 3.0 + moment * L**2 / 2.0) / EI
    work = (11.0 * q1**2 * L**7 / 420.0 + 2.0 * force * q1 * 11.0 * L**5 / 120.0
            + 2.0 * moment * q1 * L**4 / 8.0 + force**2 * L**3 / 3.0
            + force * moment * L**2 + moment**2 * L) / EI
    return tip, L**3 / (3.0 * EI), work


def _decay_envelope(tau: np.ndarray, sigma: float) -> np.ndarray:
    """(1 + στ) e^(−στ) [-]: a bound on the free response x(τ) of every damped oscillator
    with x(0) = 1, ẋ(0) = 0 whose slowest decay rate is at least σ [1/s] (underdamped:
    x = e^(−ζΩτ)(cos ω_d τ + ζΩ sin(ω_d τ)/ω_d) and |sin z| ≤ |z|; overdamped, rates
    s₁ < s₂: x = e^(−s₁τ)(s₂ − s₁ e^(−(s₂ − s₁)τ))/(s₂ − s₁) ≤ (1 + s₁τ) e^(−s₁τ));
    decreasing in στ, so a lower bound of the rates gives a bound of them all."""
    z = sigma * np.maximum(tau, 0.0)
    return (1.0 + z) * np.exp(-z)


#: the truncation bound's margin for the terms of the run's equations beyond the linear
#: ones (the spin's centrifugal softening and stiffening of the omitted modes, and the
#: retained modes' load on them through it): the bound is multiplied by 1 + _SPIN_MARGIN χ
#: and the tip's peak times _SPIN_MARGIN χ/(1 − ν) added, χ = max θ̇² (1/Ω_n² + κ) the relative
#: change of an omitted mode's stiffness by the spin (Ω_n the highest retained frequency;
#: κ the stiffening's largest K⁻¹K_g, with geometric_stiffening only), and it decides only
#: for χ ≤ _SPIN_LIMIT (docs/calibration.md)
_SPIN_MARGIN, _SPIN_LIMIT = 10.0, 0.01
#: the largest softening θ̇²/ω_c² of the first clamped mode at which the bound decides
_SOFTENING_LIMIT = 0.1
def truncation_bound(system: AMMSystem, grid: tuple, t: np.ndarray, tip: np.ndarray,
                     hub_rate: np.ndarray) -> tuple[float, str]:
    """A sound bound on the tip's mode-truncation error of a torque-driven run with the hub
    basis, relative to the tip's peak [-], and why it is inf where it cannot decide.

    Parameters
    ----------
    system : AMMSystem
        The run's system (hub basis, rigid joint, no friction, no bearing damping).
    grid : tuple
        The run's drive grid (knots [s], output index, u_a [N m], slope [N m/s]): the torque
        u(t) = u_a + slope (t − knot) on each knot interval, exactly.
    t, tip : ndarray
        The checked samples [s] and the run's tip deflection there [m].
    hub_rate : ndarray
        The run's hub rate at them [rad/s].

    Returns
    -------
    bound : float
        max_t |e(t)| / (max|tip| − max|e|), e the omitted modes' share of the tip (inf
        where it cannot decide): relative to the converged tip's peak, at least the
        denominator.
    why : str
        Empty, or why the bound does not apply.

    Notes
    -----
    With the hub basis the run's n modes are the first n eigenmodes of the linearised
    link on its hub, exactly; each omitted mode k > n obeys η̈ + 2ζ_kΩ_kη̇ + Ω_k²η = c_k u
    (Kelvin–Voigt damping: 2ζ_kΩ_k = βΩ_k²), so η_k = (u(t) − ∫ r_k(t − s) du(s))/Ω_k²
    with the free response r_k (|r_k(τ)| ≤ ρ(τ) of :func:`_decay_envelope`, rate
    σ = min(βΩ_n²/2, 1/β)) and the tip's error e = Σ_{k>n} v_k(L) η_k obeys
    |e(t)| ≤ |A_t| |u(t)| + √(B_t C_t) ∫ ρ(t − s) |du(s)| (Cauchy–Schwarz), A_t, B_t, C_t
    the closed forms of :func:`_relief_statics` less the retained modes' sums. du holds
    u(0) and every jump as atoms, the slopes as densities (bounded by ρ ≤ 1).
    """
    p = system.params
    if system.shapes != "hub" or not p.rigid_joint or p.friction_torque != 0.0 or \
            p.bearing_damping != 0.0:
        return math.inf, "not the hub basis of a rigid, frictionless joint"
    knots, _, u_a, slope = grid
    if u_a is None or len(t) < 2:
        return math.inf, "no torque table"
    a_all, b_all, c_all = _relief_statics(p)
    a_n, b_n, c_n, omega_1, omega_n = system.truncation_statics
    tiny = 1e-9
    a_tail = a_all - a_n
    b_tail = max(b_all - b_n, 0.0) + tiny * b_all
    c_tail = max(c_all - c_n, 0.0) + tiny * c_all
    s_abs = math.sqrt(b_tail * c_tail)
    a_tail = math.copysign(min(abs(a_tail) + tiny * abs(a_all), s_abs), a_tail)
    # the spin's terms: the omitted modes' stiffness changes by θ̇² (their centrifugal
    # softening, at most θ̇²/Ω_n² of it; with the stiffening term at most κ θ̇²), and the
    # retained modes' deflection loads them through it
    kappa = system.stiffening_sensitivity[0] if system.settings.geometric_stiffening else 0.0
    rate2 = float(np.max(np.square(hub_rate[:len(t)]), initial=0.0))
    chi = rate2 * (1.0 / omega_n**2 + kappa) if omega_n > 0 else math.inf
    if not chi <= _SPIN_LIMIT:
        return math.inf, f"the spin changes the modes' stiffness by {chi:.3g}"
    # the retained modes soften by up to θ̇²/ω_c² (ω_c the first clamped frequency, from
    # below by Dunkerley): what the omitted modes feed back into them is amplified by
    # 1/(1 − ν); near ν = 1 the linear model itself fails (an undamped 0.75 m link spun at
    # 0.96 ω_c was 0.55 % off 16 modes where the linear bound said 0.2 %)
    nu = rate2 / _clamped_omega_lower_bound(p) ** 2
    if not nu <= _SOFTENING_LIMIT:
        return math.inf, f"the spin softens the first clamped mode by {nu:.3g}"
    stiffness = np.diag(system.stiffness)
    beta = float(np.trace(system.damping) / np.sum(stiffness)) if np.sum(stiffness) else 0.0
    sigma = min(0.5 * beta * omega_n**2, 1.0 / beta) if beta > 0 else 0.0
    t = np.asarray(t, dtype=float)
    n_samples = len(t)
    knots = np.asarray(knots, dtype=float)
    u_a, slope = np.asarray(u_a, dtype=float), np.asarray(slope, dtype=float)
    used = int(np.searchsorted(knots, t[-1], side="right"))     # intervals started
    used = max(1, min(used, len(u_a)))
    k0, u0, s0 = knots[:used], u_a[:used], slope[:used]
    span = np.diff(knots[:used + 1]) if used < len(knots) else np.diff(knots)[:used]
    ends = u0 + s0 * span
    jumps = np.abs(u0 - np.concatenate(([0.0], ends[:-1])))
    atom = np.flatnonzero(jumps > 0.0)
    if not atom.size and not np.any(s0):
        return math.inf, "no torque"
    if not np.any(s0):
        # a torque held between its jumps: |u| is constant and the jumps' decay sum falls
        # between them, so the largest bound is at a first sample after a jump
        t = t[np.unique(np.minimum(np.searchsorted(t, k0[atom], side="right"), len(t) - 1))]
    # at each sample the torque from the left (at a knot: before its jump, whose atom is
    # then not yet counted; the omitted modes' coordinates are continuous there)
    index = np.clip(np.searchsorted(k0, t, side="left") - 1, 0, used - 1)
    u_t = np.abs(u0[index] + s0[index] * (t - k0[index]))
    # ∫ ρ(t − s)|du(s)|: the atoms (u(0) and the jumps) decay as ρ of their age; the ramps'
    # |u̇| ds with ρ ≤ 1 (their total variation so far)
    atoms = np.zeros(len(t))
    for chunk in np.array_split(atom, max(1, len(atom) * len(t) // _EXACT_WORK + 1)):
        lag = t[:, None] - k0[None, chunk]
        atoms += np.where(lag > 0.0, _decay_envelope(lag, sigma), 0.0) @ jumps[chunk]
    ramp = np.concatenate(([0.0], np.cumsum(np.abs(s0) * span)))
    ramps = ramp[index] + np.abs(s0[index]) * np.clip(t - k0[index], 0.0, span[index])
    tip_peak = float(np.max(np.abs(tip[:n_samples])))
    error = ((abs(a_tail) * u_t + s_abs * (atoms + ramps)) * (1.0 + _SPIN_MARGIN * chi)
             + _SPIN_MARGIN * chi * tip_peak / (1.0 - nu))
    worst = float(np.max(error))
    peak = tip_peak - worst
    if not peak > 0.0:
        return math.inf, "the bound exceeds the tip"
    return worst / peak, ""


#: sample × jump products per block of the jumps' decay sum
_EXACT_WORK = 400_000


def _truncation_modes(n: int) -> int:
    """Modes of the truncation check's companion: twice the run's up to 4, then 4 more (the
    tip's truncation error falls as about n⁻⁷ beyond 4 modes: 8e-4 → 6e-6 from 4 to 8 on
    the paper case, so 4 more modes cut it well over 4-fold; 2n modes would need an RK4 step
    for a mode (2n/n)² = 4x faster, 16 modes 25x the 8-mode run's cost), at most 40."""
    return min(n + min(n, 4), _MAX_MODES)


#: an estimate above this fraction of the bound is confirmed against a richer companion,
#: unless the companion's last mode carries at most _FAST_DECAY of the one before's share
_CONFIRM, _FAST_DECAY = 0.5, 0.25


#: AMMSettings.max_truncation_error's default: a relaxed bound still gets the companion's
#: estimate where the default's would (a study that keeps such runs lists them)
_TRUNCATION_DEFAULT = 0.1


def _bound_of(plan, t: np.ndarray, tip: np.ndarray, result: SimulationResult) -> float:
    """:func:`truncation_bound` of a run (``plan``: its AMMPlan), inf where it does not
    apply: a feedback (its torque answers the omitted modes) or prescribed drive, a run
    that starts with the link deformed or the hub turning."""
    dplan, initial = plan.drive_plan, plan.initial
    if dplan.kind != "torque" or (initial is not None and (
            not initial.link_at_rest or initial.hub_rate != 0.0)):
        return math.inf
    bound, _ = truncation_bound(plan.system, dplan.grid, t, tip,
                                np.asarray(result.hub_rate, dtype=float))
    return bound


def _truncation_estimate(plan, h: float | None, result: SimulationResult, simulate: Callable):
    """The mode-truncation check of a run, for ``finalize``: a callable (t, tip, threshold)
    -> :class:`flm_exu.checks.validity.CompanionEstimate` (see
    ``AMMSettings.max_truncation_error``); ``plan`` and ``simulate`` as for the stiffening.
    """
    system, settings, dplan = plan.system, plan.settings, plan.drive_plan
    more = _truncation_modes(settings.n_modes)
    most = _truncation_modes(more)

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        if more == settings.n_modes:
            return CompanionEstimate(math.nan, None, 0.0,
                                     f"skipped: {more} modes, the most the model takes")
        bound = _bound_of(plan, t, tip, result) if settings.truncation_bound else math.inf
        limit = min(threshold, _TRUNCATION_DEFAULT)
        if bound <= limit:
            # the tip's error is bounded within the bound: no companion. The outputs beside
            # the tip converge more slowly in the modes (the bound does not reach them): not
            # estimated, unless exact (the hub torque of a bare rigid joint is the drive's)
            exact = ({"hub_torque": 0.0} if system.params.reflected_rotor_inertia == 0.0
                     and result.hub_torque is not None else None)
            return CompanionEstimate(
                bound, None, time.perf_counter() - start,
                f"bounded: the a-posteriori bound {bound:.3g} <= {limit:g} decides the tip; "
                f"the {more}-mode companion, which alone estimates the outputs beside it, "
                f"did not run (set AMMSettings.truncation_bound=False to have them "
                f"estimated)", outputs=exact)
        runs = {}        # modes -> the companion's CompanionRun (each runs once)

        def companion_run(modes: int):
            def run():
                if modes not in runs:
                    runs[modes] = _companion_run(modes)
                return runs[modes]
            return run

        def _companion_run(modes: int) -> CompanionRun:
            companion = replace(settings, n_modes=modes, dt=None, max_truncation_error=None,
                                max_form_error=None,
                                max_stiffening_error=None, max_deflection=None,
                                output_step=min(settings.output_step, COARSEST_OUTPUT))
            if coarse_output(t) and plan.replay_grid is None:
                # on its own 1 ms grid: a few samples would miss the tip's peak
                finer = simulate(system.params, dplan.drive, plan.t_end, companion,
                                 plan.initial)
                return CompanionRun(np.asarray(finer.tip_deflection),
                                    np.asarray(finer.t, dtype=float),
                                    None if finer.success else (finer.message[:160] or None),
                                    outputs={name: np.asarray(getattr(finer, name))
                                             for name in _SENSORS})
            # the run's own grid (under feedback: the same loop, or the held torques)
            richer = build_system(system.params, companion, system.shapes)
            values, outputs = _companion_tip(system, settings,
                                             companion_plan(dplan, plan.replay_grid),
                                             plan.t_end, h, richer, plan.initial)
            values = values[:len(t)]
            return CompanionRun(values, np.asarray(t, dtype=float)[:len(values)],
                                outputs={k: v[:len(values)] for k, v in outputs.items()})

        def against(modes: int, factor: float):
            return companion_estimate(t, tip, threshold, companion_run(modes),
                                      f"the {modes}-mode companion", factor=factor,
                                      start=start, outputs=_checked_outputs(result, t))

        # e_n <= d + e_2n <= d + e_n/4 for an error that falls >= 4-fold per doubling (the
        # sensors' too: measured on the paper link, 2 to 8 modes, tests/test_coverage.py)
        found = against(more, 4.0 / 3.0)
        if most == more or not found.available or not (
                found.relative_error > _CONFIRM * threshold):
            return found
        modes = (runs[more].outputs or {}).get("_modes")
        if modes is not None and len(modes) >= 2 and modes[-2] > 0 and \
                modes[-1] <= _FAST_DECAY * modes[-2]:
            # the companion's last modes already fall fast (the paper case: its 4th mode
            # carries 0.03 of the 3rd's share of the tip): the 4-fold rate holds
            return found
        # near or beyond the bound: the modes' contributions may fall much more slowly (a
        # heavy payload on a light hub: the tester's 0.55 m link, 4/3 d = 0.083 against the
        # true 0.114). A second, richer companion gives the observed rate: with e_2n = r e_n,
        # d1 = |w_n − w_2n| = (1 − r) e_n and d2 = |w_n − w_4n| = (1 − r²) e_n, so
        # r = d2/d1 − 1 and e_n = d1 / (1 − r), between 4/3 (r = 1/4) and 3 (r = 2/3) d1
        d1 = found.relative_error * 0.75
        d2 = against(most, 1.0).relative_error
        rate = min(2.0 / 3.0, max(0.25, d2 / d1 - 1.0)) if d1 > 0 else 2.0 / 3.0
        return against(more, 1.0 / (1.0 - rate))

    return estimate


#: the model form's a-priori bound e <= C_ring f₁ ∫ (v̇_L/(ω₁L))² dt + C_static max (v_L/L)²
#: (v_L the tip's deflection, L the length, f₁ = ω₁/2π the first flexible frequency [Hz]):
#: the terms the AMM's equations drop are of order (v_L/L)² against those they keep; as a
#: shift of the frequencies of the modes that ring (the tip's velocity over ω₁ measures their
#: amplitude) they accumulate over the run's cycles, while a quasi-static deflection (a slow
#: spin-up) leaves only its own ψ². C_ring is 1.2 x the largest e/(f₁∫(v̇_L/ω₁L)²dt) on the
#: calibration set (87 cases, the stiffened AMM with 6 modes against a converged ANCF,
#: docs/calibration.md): 29.9, on a 0.6 m link carrying twice its mass on a light hub.
#: C_static bounds Kane's spin-up beam (0.26 % at ψ = 0.06, e/ψ² = 0.7) with margin
_FORM_RING, _FORM_STATIC = 36.0, 2.0
#: the geometrically exact companion: the ``ancf`` model with this many elements at half its
#: default step, its own companions off (its error, 0.02-0.7 % of the tip on the cases
#: measured, adds to the estimate)
_FORM_ELEMENTS = 8
#: AMMSettings.max_form_error's default
_FORM_DEFAULT = 0.1


def _first_flexible_hz(system: AMMSystem, prescribed: bool) -> float:
    """The first flexible frequency [Hz] the run's modes ring at: the free hub's (the
    linearised system's second eigenvalue), the clamped link's under a prescribed motion."""
    if prescribed or system.params.hub_inertia <= 0.0:
        return system.first_clamped_omega / (2 * math.pi)
    from scipy.linalg import eigh

    M, _, K = system.linear_matrices()
    omega2 = eigh(K, M, eigvals_only=True)
    return math.sqrt(max(float(omega2[1]), 0.0)) / (2 * math.pi) if len(omega2) > 1 else 0.0


def ring_bound(t: np.ndarray, tip: np.ndarray, length: float, f1: float,
               carried: float = 0.0) -> float:
    """The a-priori bound of the model form's error [-] for one link's tip history ``tip``
    [m] at ``t`` [s], of length ``length`` [m] and first flexible frequency ``f1`` [Hz]
    (see :data:`_FORM_RING`), times 1 + ``carried`` (at most :data:`_FORM_CARRIED_CAP`):
    the mass the link carries at its tip (payload, or the arm beyond) over its own [-]; inf
    for an output too coarse to give the tip's velocity (fewer than 10 samples a first
    period).

    The factor: a body at the tip follows the link's foreshortening, an axial inertia load
    the equations drop that grows with its mass (in a light hub's rattle at the first
    frequency, against the bending stiffness: about (m_p/m) (ω₁ ψ)² L³/EI). An independent
    tester's Table I link carrying 1 kg (6.7 times its mass) under 0.2 N m was 23 % off with a
    bound of 0.071 without it (0.55 with); the 87-case set, with payloads to 4 times the
    link's mass, had not reached that corner."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return 0.0
    tip = np.asarray(tip, dtype=float)
    if f1 <= 0.0 or (t[-1] - t[0]) / (len(t) - 1) > 0.1 / f1:
        return math.inf
    ring = (np.gradient(tip, t) / (2 * math.pi * f1 * length)) ** 2
    integral = float(np.dot(0.5 * (ring[1:] + ring[:-1]), np.diff(t)))
    bound = _FORM_RING * f1 * integral + _FORM_STATIC * float(np.max(tip * tip)) / length**2
    return min(1.0 + max(carried, 0.0), _FORM_CARRIED_CAP) * bound


#: the tip-mass factor's cap: the testers' cases needed 1.4-1.6 (×1.2 margin: up to 1.9), at
#: mass ratios of 2-6.7; uncapped, the Quanser rig's tip body (17.6 times its strip's mass)
#: made every small rig run (ψ ≈ 0.01) pay for a 4 GB, minutes-long ANCF companion
_FORM_CARRIED_CAP = 3.0


def carried_mass_ratio(params: LinkParams, beyond: float = 0.0) -> float:
    """The mass a link carries at its tip over its own [-]: its payload, the payload's rotary
    inertia as a mass at the tip (J_p/L²), and ``beyond`` [kg] (an arm's links and bodies
    past it)."""
    carried = params.payload_mass + params.payload_inertia / params.length**2 + beyond
    return carried / params.link_mass


#: a link carrying at least its own mass at the tip that rings for this many cycles of its
#: first mode (over the run, or its decay time 1/(ζω₁) if shorter) always has its companion
#: run: an independent tester's undamped pluck of the Table I link carrying 0.3 kg (twice its
#: mass), 60 cycles over 4 s, was 12.4 % off the ANCF (48 elements) at a bound of 0.078, its
#: error growing with the run's length rather than with the amplitude squared
_FORM_LONG_RING = 30.0


def form_bound(system: AMMSystem, t: np.ndarray, tip: np.ndarray, prescribed: bool) -> float:
    """:func:`ring_bound` of a single link's run; inf for a heavy tip that rings long
    (:data:`_FORM_LONG_RING`)."""
    params = system.params
    f1 = _first_flexible_hz(system, prescribed)
    carried = carried_mass_ratio(params)
    if carried >= 1.0 and len(t) > 1 and f1 > 0.0:
        span = float(t[-1] - t[0])
        decay = params.damping_ratio * 2 * math.pi * f1
        cycles = f1 * (span if decay * span <= 1.0 else 1.0 / decay)
        if cycles >= _FORM_LONG_RING:
            return math.inf
    return ring_bound(t, tip, params.length, f1, carried)


#: the companion's own phase error (the step's, :func:`~flm_exu.models.exudyn_adapter.
#: phase_error`) is kept within this fraction of the bound: it adds to the estimate
_FORM_PHASE_SHARE = 0.25


def exact_companion_step(f1: float, damping_ratio: float, drive, t_end: float,
                         threshold: float) -> float:
    """The ANCF companion's step [s]: half its default, 2.5e-4 s, or less where the trapezoidal
    rule's phase error of the first mode (``f1`` [Hz], ``damping_ratio``) over the run would
    exceed ``_FORM_PHASE_SHARE`` of ``threshold`` (a short or long undamped run), on a grid
    ``drive`` takes."""
    from .. import exudyn_adapter as ex
    from ..ancf.settings import ANCFSettings

    # half the model's default step: the trapezoidal rule's error of the modes above the
    # first, which the phase rule does not see, falls 4-fold (the 0.5 m Table I link: the
    # companion 3.0 % off a converged beam at 5e-4 s, 0.65 % at 2.5e-4 s)
    dt = ANCFSettings().dt / 2
    error = ex.phase_error(f1, damping_ratio, dt, t_end)
    limit = _FORM_PHASE_SHARE * threshold
    if error <= limit:
        return dt
    return ex.suggested_step(dt * math.sqrt(limit / error), drive, t_end)[0]


def staircase(knots, torques) -> object:
    """Torques held over knot intervals (``torques[k]`` [N m] on [knots[k], knots[k+1])) as a
    TabulatedTorque: what a companion that must not call the controller again replays."""
    from ...drives import TabulatedTorque

    knots = np.asarray(knots, dtype=float)
    torques = np.asarray(torques, dtype=float)
    eps = 1e-9 * float(np.min(np.diff(knots)))
    times = np.column_stack([knots[:-1], knots[1:] - eps]).ravel()
    values = np.repeat(torques[:len(knots) - 1], 2)
    return TabulatedTorque(times=tuple(times), torques=tuple(values))


def _replayed_torque(plan) -> object:
    """The motor torque a feedback run held (:func:`staircase`)."""
    knots, _, torque, _ = plan.replay_grid
    return staircase(knots, torque)


def _form_estimate(plan, h: float | None, result: SimulationResult):
    """The model-form check of a run, for ``finalize``: a callable (t, tip, threshold) ->
    :class:`~flm_exu.checks.validity.CompanionEstimate`. Where the a-priori bound
    (:func:`form_bound`) is within ``threshold`` it decides (skipped, nothing run); beyond,
    the geometrically exact ``ancf`` companion (:data:`_FORM_ELEMENTS` elements) runs the
    same case (under feedback the same loop, or the torque the run held) and the tips'
    difference is the estimate. A run without ``geometric_stiffening`` is represented by
    its stiffened companion (same modes, grid and step): the missing stiffening is the
    stiffening check's (its user may accept it, ``max_stiffening_error=None``), the form of
    the equations this one's; the run's error is at most the sum of the two."""
    system, dplan, settings = plan.system, plan.drive_plan, plan.settings
    prescribed = dplan.kind == "prescribed"

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        bound = form_bound(system, t, tip, prescribed)
        # (a bound relaxed beyond the default still gets its estimate where the default's
        # would: a study that keeps such runs lists them)
        if bound <= min(threshold, _FORM_DEFAULT):
            return CompanionEstimate(
                math.nan, None, time.perf_counter() - start,
                f"skipped: the a-priori bound {bound:.3g} <= "
                f"{min(threshold, _FORM_DEFAULT):g}")
        drive = dplan.drive
        if getattr(drive, "feedback", False):
            fresh = drive.fresh()
            drive = fresh if fresh is not None else (
                _replayed_torque(plan) if plan.replay_grid is not None else None)
        if drive is None:
            # beyond the a-priori bound with no companion: nothing vouches for the run
            return CompanionEstimate(
                math.nan, None, time.perf_counter() - start,
                f"not estimated: the a-priori bound {bound:.3g} is beyond max_form_error and "
                f"this Feedback's controller cannot run again", 0.0)

        def run():
            from ..registry import get_model

            from .. import exudyn_adapter as ex

            # only as far as the part checked (a run cut early, by a divergence or an
            # earlier check, needs no more of the dear companion)
            end = min(plan.t_end, float(t[-1]))
            f1 = ex.kind_of(drive).phase_frequency(system.params, drive, end)
            dt = exact_companion_step(f1, float(system.params.damping_ratio), drive, end,
                                      threshold)
            exact = get_model("ancf").simulate(
                system.params, drive, end,
                # on a fine grid (the checked samples interpolate it; the peak is its own)
                dict(n_elements=_FORM_ELEMENTS, dt=dt, max_mesh_error=None,
                     max_step_error=None,
                     output_step=max(min(plan.settings.output_step, COARSEST_OUTPUT), dt)),
                plan.initial)
            times = np.asarray(exact.t, dtype=float)
            return CompanionRun(np.asarray(exact.tip_deflection), times,
                                None if exact.success else (exact.message[:160] or None),
                                outputs={name: np.asarray(getattr(exact, name))
                                         for name in _SENSORS})

        checked, outputs = tip, _checked_outputs(result, t)
        if not settings.geometric_stiffening:
            values, sensors = _companion_tip(system, settings,
                                             companion_plan(dplan, plan.replay_grid),
                                             plan.t_end, h, initial=plan.initial)
            rows = min(len(t), len(values))
            if rows < len(t) or not np.all(np.isfinite(values[:rows])):
                return CompanionEstimate(
                    math.nan, None, time.perf_counter() - start,
                    "not estimated: the stiffened companion that stands for this run "
                    "diverged", 0.0)
            checked = values[:rows]
            outputs = (np.asarray(t, dtype=float)[:rows],
                       {k: v[:rows] for k, v in sensors.items() if not k.startswith("_")})
        return companion_estimate(t, checked, threshold, run,
                                  f"the geometrically exact companion ({_FORM_ELEMENTS} ANCF "
                                  f"elements)", start=start, outputs=outputs)

    return estimate


def divergence_advice(settings: AMMSettings) -> str:
    """What to change when an AMM run diverges (added to the solver's message too)."""
    if settings.integrator == "adaptive":
        step = "tighter AMMSettings.rtol/atol or another method"
    elif settings.dt is not None:
        step = "a smaller AMMSettings.dt (or dt=None) or step_safety"
    else:
        step = "a smaller AMMSettings.step_safety"
    return (f"try {step}, "
            + ("AMMSettings.geometric_stiffening=True, "
               if not settings.geometric_stiffening else "")
            + "or the 'ancf' model")


def validity_limits(plan, result: SimulationResult, simulate: Callable) -> ValidityLimits:
    """The AMM's range for the run ``plan`` (an :class:`~flm_exu.models.amm.model.AMMPlan`)
    with advice that fits it, and its companion checks (``simulate``: the model's own run,
    for a companion on its own grid)."""
    system, settings = plan.system, plan.settings
    h = result.stats.get("step", plan.step)
    stiffening_estimate = None
    if not settings.geometric_stiffening and settings.max_stiffening_error is not None:
        stiffening_estimate = _stiffening_estimate(plan, h, result, simulate)
    companions = ()
    if settings.max_truncation_error is not None:
        more = _truncation_modes(settings.n_modes)
        companions = (CompanionCheck(
            "truncation", settings.max_truncation_error,
            _truncation_estimate(plan, h, result, simulate),
            f"from the mode truncation (estimate: its change against {more} modes)",
            "AMMSettings.max_truncation_error",
            f"{settings.n_modes} modes do not resolve this run; raise AMMSettings.n_modes "
            f"(e.g. to {more}), or set max_truncation_error=None to accept the truncation"),)
    if settings.max_form_error is not None:
        companions += (CompanionCheck(
            "form", settings.max_form_error, _form_estimate(plan, h, result),
            "from the model's small-deformation form (estimate: its difference from the "
            "geometrically exact ancf companion)", "AMMSettings.max_form_error",
            "the link deflects too far, for too many cycles, for the assumed-modes equations "
            "(linear in the deformation); use the 'ancf' model, or set max_form_error=None "
            "to accept the AMM's result"),)
    unvouched = {}
    if settings.max_truncation_error is None:
        # the sensors converge more slowly in the modes than the tip: on the paper link
        # with 2 modes the root strain is 37 % off where the tip is 6 % off
        unvouched = dict.fromkeys(SimulationResult.VOUCHED_BY_CHECKS, (
            "not estimated: the mode truncation, which decides the accuracy of the "
            "outputs beside the tip (2 modes on the paper link: the root strain 37 % off "
            "where the tip is 6 % off), is not checked (AMMSettings.max_truncation_error="
            "None); set it (default 0.1) to have them estimated"))
    # the hub rate reached (for a prescribed motion, the motion's own rate)
    rate = float(np.max(np.abs(result.hub_rate), initial=0.0))
    spin = ""
    # the spin changes the first clamped frequency by about (rate/omega_c)^2: advise the
    # stiffening where that is 10 % or more. Dunkerley's lower bound decides most runs
    # without solving the clamped beam (a few ms for every new parameter set)
    if (not settings.geometric_stiffening and rate > 0.3 * _clamped_omega_lower_bound(
            system.params) and rate > 0.3 * system.first_clamped_omega):
        omega_c = system.first_clamped_omega
        spin = (f"set AMMSettings.geometric_stiffening=True (the hub turns at up to "
                f"{rate:.3g} rad/s against a first clamped frequency of {omega_c:.3g} rad/s: "
                f"without the centrifugal stiffening the spin softens the link, and beyond "
                f"that frequency the linear model diverges), or ")
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual,
        owner="AMMSettings",
        range_advice=f"{spin}use the 'ancf' model for large deflection",
        residual_advice=("use a smaller AMMSettings.dt (or dt=None: the automatic step is "
                         "refined until the residual is below a tenth of the bound), or "
                         "integrator='adaptive'"),
        divergence_advice=divergence_advice(settings),
        max_stiffening_error=(None if settings.geometric_stiffening
                              else settings.max_stiffening_error),
        stiffening_estimate=stiffening_estimate,
        stiffening_advice=("set AMMSettings.geometric_stiffening=True (the same run with the "
                           "stiffening term; or the 'ancf' model), or "
                           "AMMSettings.max_stiffening_error=None to accept the linear result"),
        companions=companions, unvouched=unvouched)
