"""The AMM's time grids and RK4 step: output times and knots, the automatic step rule
(:func:`step_size`), the step-count limit, and the energy residual that decides a step
refinement (:func:`_step_error`)."""

from __future__ import annotations

import math

import numpy as np

from ...drives import Drive
from ...results import SimulationResult
from .drives import kind_of
from .settings import AMMSettings
from .system import AMMSystem

__all__ = ["step_size", "step_from_spectrum"]

#: halvings of the automatic RK4 step allowed when a run's energy residual shows an error
#: the a-priori step rule did not foresee (each halving cuts RK4's error ~16 x)
_MAX_REFINEMENTS = 4
#: the automatic step is refined until the residual is below this fraction of
#: ``max_energy_residual``, so that an accepted run passes the validity check with margin
_REFINE_TARGET = 0.1
#: most RK4 steps one run may take; a run that needs more is refused before it starts. 1e8
#: steps take ~12 s with the default 2 modes (0.12 µs per step measured on the paper case,
#: dt = 1e-6 s) and grow ~ n_modes² per step (minutes to hours with many modes); it also
#: keeps every step count an exact integer and every step well above the rounding of t
#: (t_end/1e8 ≫ 2.2e-16 t_end: a step below it would not advance the time)
_MAX_STEPS = 10**8


def _peak_rate(drive: Drive, knots: np.ndarray) -> float:
    """Largest |θ̇| of a prescribed motion on the knots [rad/s] (0 for a torque drive)."""
    if kind_of(drive) != "prescribed":
        return 0.0
    return float(np.max(np.abs(np.asarray(drive.rate(knots), float)), initial=0.0))


def _spectrum(system: AMMSystem, drive: Drive, knots: np.ndarray) -> np.ndarray:
    """Eigenvalues the RK4 step must resolve: at rest, and at the peak prescribed rate."""
    if kind_of(drive) != "prescribed":
        return system.eigenvalues()
    rate = _peak_rate(drive, knots)
    return np.concatenate([system.eigenvalues(True, 0.0), system.eigenvalues(True, rate)])


def step_size(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
              knots: np.ndarray | None = None) -> tuple[float, str]:
    """The RK4 step [s] and the rule that set it ("stability", "accuracy", "output", "dt").

    Automatic step (``settings.dt`` None): the smallest of

    - stability: ``step_safety / max|λ|`` (RK4 is stable up to |hλ| ≈ 2.8 on the imaginary
      axis);
    - accuracy: for each oscillating eigenvalue λ = −ζω ± iω√(1−ζ²) (ω = |λ|), RK4's phase
      error over the mode's ringing time τ = min(t_end, 1/(ζω)) is ωτ (hω)⁴/120 (the RK4
      amplification factor's phase is z − z⁵/120 + O(z⁷), z = hω; its modulus error
      z⁶/144 is of higher order), bounded by ``max_phase_error``:
      h ≤ (120 ε / (ωτ))^(1/4) / ω;
      Only modes below the output grid's Nyquist frequency π/output_step count: a faster
      mode's phase is not represented in the sampled result (e.g. the 13 kHz mode of a
      near-rigid link), and it only needs stability;
    - the output step.

    λ are those of the linearised system with the hub free (torque drives), or of the modes
    alone at rest and at the peak rate of a prescribed motion. The drive's jumps cost no
    accuracy: steps end exactly on every breakpoint, so no step straddles a jump. What the
    spectrum at rest cannot foresee (fast transients of the nonlinear terms, e.g. a light hub
    whipping under a heavy payload) is caught by the energy residual after the run
    (:func:`simulate` halves the automatic step while it exceeds a tenth of the bound).
    """
    knots = np.array([0.0, t_end]) if knots is None else knots
    return step_from_spectrum(_spectrum(system, drive, knots), settings, t_end)


def step_from_spectrum(lam: np.ndarray, settings: AMMSettings, t_end: float
                       ) -> tuple[float, str]:
    """:func:`step_size`'s rule on the eigenvalues ``lam`` [1/s] of the linearised damped
    system (shared by the single link and the arm, :mod:`flm_exu.models.amm.arm`)."""
    lam = np.asarray(lam)
    lam_max = float(np.max(np.abs(lam)))
    if settings.dt is not None:
        if settings.dt * lam_max > 2.5:
            raise ValueError(
                f"AMMSettings.dt = {settings.dt:g} s is beyond RK4's stability limit for the "
                f"highest retained mode (|lambda| = {lam_max:.4g} 1/s, about "
                f"{lam_max / 2 / np.pi:.4g} Hz): use dt <= {2.5 / lam_max:.3g} s, fewer "
                f"modes, or dt=None for the automatic step")
        return settings.dt, "dt"
    bounds = {"output": settings.output_step,
              "stability": settings.step_safety / lam_max if lam_max > 0 else math.inf}
    # oscillating modes the output grid resolves: above its Nyquist frequency a mode's phase
    # is not represented in the sampled result, and RK4 needs only to stay stable there
    osc = lam[(lam.imag > 1e-9 * max(lam_max, 1.0))
              & (np.abs(lam) <= math.pi / settings.output_step)]
    if osc.size:
        omega = np.abs(osc)
        decay = np.maximum(-osc.real, 0.0)
        tau = np.minimum(t_end, 1.0 / np.maximum(decay, 1e-300))
        h_acc = (120.0 * settings.max_phase_error / (omega * tau)) ** 0.25 / omega
        bounds["accuracy"] = float(np.min(h_acc))
    rule = min(bounds, key=bounds.get)
    return float(bounds[rule]), rule


def _rk4_steps(knots: np.ndarray, h: float) -> float:
    """RK4 steps of a run on ``knots`` with the step ``h`` [s] (a float: 1e-30 s would
    overflow an integer count)."""
    return float(np.sum(np.maximum(1.0, np.ceil(np.diff(knots) / h - 1e-9))))


def _check_step_count(steps: float, h: float, rule: str, t_end: float) -> None:
    """Refuse a run of more than ``_MAX_STEPS`` RK4 steps, naming the setting behind it."""
    if steps <= _MAX_STEPS:
        return
    limit = f"more than the limit of {_MAX_STEPS:.0e} steps (about 12 s with 2 modes, twice " \
            f"that with the stiffening check, more with more modes)"
    if rule == "dt":
        raise ValueError(f"AMMSettings.dt = {h:g} s needs {steps:.3g} RK4 steps for t_end = "
                         f"{t_end:g} s, {limit}: use dt >= {t_end / _MAX_STEPS:.3g} s, or "
                         f"dt=None for the automatic step")
    raise ValueError(f"the automatic RK4 step {h:.3g} s (set by {rule}) needs {steps:.3g} "
                     f"steps for t_end = {t_end:g} s, {limit}: use fewer AMMSettings.n_modes, "
                     f"a shorter t_end, a larger AMMSettings.step_safety/max_phase_error, or "
                     f"AMMSettings.integrator='adaptive'")


def _step_memo(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
               knots: np.ndarray) -> tuple[float, str]:
    """:func:`step_size`, remembered on the system for the end time (and a prescribed
    motion's peak rate, which sets its spectrum)."""
    key = (float(t_end), _peak_rate(drive, knots) if kind_of(drive) == "prescribed" else None)
    memo = system.step_memo
    if key not in memo:
        if len(memo) > 64:
            memo.clear()
        memo[key] = step_size(system, settings, drive, t_end, knots)
    return memo[key]



def _step_error(result: SimulationResult, settings: AMMSettings) -> float | None:
    """The run's relative energy residual if the step, not the model's range, is to blame.

    None if the deflection left the range before anything else went wrong (a finer step will
    not bring it back); inf if the state diverged within the range.
    """
    residual = np.asarray(result.energy.residual)
    work = np.asarray(result.energy.input_work)
    tip = np.abs(np.asarray(result.tip_deflection))
    bound = (math.inf if settings.max_deflection is None
             else settings.max_deflection * result.params.length)
    if result.success and len(residual) == len(result.t):
        # the usual case, in three reductions: a finished run, every value finite
        peak_residual = float(np.max(np.abs(residual), initial=0.0))
        scale = result.energy.scale()
        peak_tip = float(np.max(tip, initial=0.0))
        if math.isfinite(peak_residual + scale + peak_tip):
            if not peak_tip <= bound:
                return None
            return 0.0 if scale == 0.0 else peak_residual / scale
    ok = np.isfinite(residual) & np.isfinite(work) & np.isfinite(tip)
    n = len(ok) if ok.all() else int(np.argmin(ok))
    tip = tip[:n]
    if np.any(~(tip <= bound)):
        return None
    if n < len(result.t) or not result.success:
        return math.inf if result.message.startswith("integration failed") else None
    scale = result.energy.scale(n)
    if scale == 0.0:
        return 0.0
    return float(np.max(np.abs(residual[:n]), initial=0.0)) / scale


