"""The assumed-modes model's numerical settings (:class:`AMMSettings`) and their bounds."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..._checks import boolean, choice, integer, real

__all__ = ["AMMSettings"]

_SHAPES = ("auto", "hub", "clamped")
_INTEGRATORS = ("rk4", "adaptive")
_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
_MAX_MODES = 40
#: smallest rtol solve_ivp uses as given (100 machine epsilons)
_MIN_RTOL = 100 * float(np.finfo(float).eps)

@dataclass(frozen=True)
class AMMSettings:
    """Numerical options of the assumed-modes model.

    Parameters
    ----------
    n_modes : int
        Number of flexible modes n, 1 ≤ n ≤ 40 (the paper: 2).
    shapes : {"auto", "hub", "clamped"}
        Mode shapes: ``"hub"``, eigenmodes of the beam on the free hub (exact frequencies of the
        torque-driven system); ``"clamped"``, clamped-free modes with the payload (the exact
        basis when the hub is a constraint); ``"auto"`` (default): ``"hub"`` for torque drives,
        ``"clamped"`` for prescribed hub motions. Under a prescribed motion the hub modes of a
        light hub have almost no curvature at the root, where the bending moment is largest
        (Kane, Ryan & Banerjee's spin-up beam: peak tip deflection 31 % low with 2 hub modes,
        0.05 % off the converged ANCF beam with 2 clamped modes). The basis used is in
        ``result.stats["shapes"]``.
    geometric_stiffening : bool
        Include the centrifugal stiffening of the modes (see the module docstring).
    integrator : {"rk4", "adaptive"}
        Fixed-step RK4 (compiled) or scipy's adaptive ``solve_ivp``.
    dt : float or None
        RK4 step [s], > 0. None (default) chooses it automatically (:func:`step_size`): the
        smallest of the stability step ``step_safety / max|λ|``, the accuracy step that keeps
        the phase error of every retained mode below ``max_phase_error``, and the output step;
        then, if the run's energy residual still exceeds a tenth of ``max_energy_residual``
        (fast transients of the nonlinear terms that the spectrum at rest does not show), the
        step is halved and the run repeated, up to 4 times. A given dt is used as it is; it must
        be within RK4's stability limit for the highest retained mode, and a run whose residual
        then exceeds ``max_energy_residual`` is reported as failed.
    step_safety : float
        |h λ_max| of the automatic RK4 step, 0 < value ≤ 2 (stability ends near 2.8).
    max_phase_error : float
        Largest phase error [rad] the automatic RK4 step may give any retained, oscillating
        mode over its ringing time, 0 < value ≤ 1. RK4 turns a mode of angular frequency ω by
        z − z⁵/120 + O(z⁷) per step instead of z = hω, so the phase error accumulated over
        the time τ is ωτ · z⁴/120; τ = min(t_end, 1/(ζω)), the mode's amplitude decay time.
        The bound gives h ≤ (120 ε / (ω τ))^(1/4) / ω, for the modes below the output
        grid's Nyquist frequency π/output_step (see :func:`step_size`). The default 0.01 rad leaves
        the paper case at the 1 ms output step (its 35 Hz mode, ζ = 0.026, accumulates 8e-4 rad).
    output_step : float
        Sampling interval of the result [s], 0 < value < inf.
    method : str
        ``solve_ivp`` method for the adaptive integrator (RK45, RK23, DOP853, Radau, BDF,
        LSODA).
    rtol, atol : float
        Tolerances of the adaptive integrator, 100 eps = 2.22e-14 ≤ rtol ≤ 1e-2 (the
        smallest ``solve_ivp`` honours), 0 < atol ≤ 1 (atol on states in rad, rad/s, J).
    max_events : int
        Most stick/slip switches allowed in one run before it is reported as failed, ≥ 1.
    max_deflection : float or None
        Largest tip deflection of a valid run, as a fraction of the link length L, 0 < value
        ≤ 1; None switches the range check off. The model is linear in the deformation: for a
        cantilever under a tip load the linear tip deflection exceeds the elastica's by 0.26 %
        at w/L = 0.05, 1.0 % at w/L = 0.1, 4 % at 0.2 and 9 % at 0.3 (shooting solution of the
        inextensible elastica, θ'' = −(PL²/EI) cos θ; the foreshortening is 0.6 % of L at
        w/L = 0.1). The default 0.15 (about 2 %, growing as (w/L)²) is the same bound as the
        ``cms`` model's, the other linear-in-deformation model: one criterion for the same
        physics. The dynamic error of the missing stiffening is checked separately
        (``max_stiffening_error``).
    max_energy_residual : float
        Largest |energy residual| of a valid run, as a fraction of its peak |input work|,
        0 < value ≤ 1 (default 0.01). The residual is the integrator's error alone (the
        dissipated energy and input work are integrated with the state).
    n_stations : int
        Stations along the link at which ``result.deflection`` is given, ≥ 2 (default 21,
        equally spaced from the clamp to the tip: :func:`flm_exu.results.default_stations`).
    max_stiffening_error : float or None
        Largest estimated tip-deflection error from the centrifugal stiffening a run without
        ``geometric_stiffening`` lacks, as a fraction of the tip peak, 0 < value ≤ 1; None
        switches the check off (it never runs with ``geometric_stiffening=True``). The
        estimate (:mod:`flm_exu.checks.stiffening`) is max|w − w_s| / max|w_s|, w this run's tip and
        w_s the same run with the stiffening (same modes, step and grid; with more than 4
        modes, the 4-mode pair of :func:`flm_exu.checks.stiffening.estimate`). Table I link, the
        paper's bang-bang: L = 0.5 m 0.25 (fails; with the stiffening 0.7 % off the converged
        ANCF), payload 0.2 kg 0.28 (fails), the paper's 0.9 m 0.042 (passes). The companion
        is skipped when the first-order estimate κ (ω₁ ∫θ̇² dt + max θ̇²) is below a fifth of
        the bound (κ the largest eigenvalue of K⁻¹K_g, ω₁ the modes' first frequency with the
        hub held; measured 1.0 … 5.5 x the companion's value on the cases above, 0.8 x with
        a 1.5 m link): the stiffening cannot matter there. ``stats["stiffening_error"]``
        (None when skipped) and ``stats["stiffening_time"]`` record it.
    max_truncation_error : float or None
        Largest estimated tip-deflection error of the mode truncation, as a fraction of the
        tip's peak, 0 < value ≤ 10; None switches the check off. A companion with twice the
        modes up to 4, then 4 more (at most 40; the same basis kind, stiffening and drive, on
        the run's grid with the run's step or its own stability limit) runs the case, and
        e_n ≤ 4d/3 with d its tip's change (for an error that falls at least 4-fold with the
        added modes). Measured against 24 stiffened modes,
        2 modes: the paper case 0.060 (estimate 0.080, passes), a 2 m link 0.21 (0.25, fails:
        its hub angle was 22 % off as a success); 4 modes 8e-4 and 0.055. The default 2
        modes are the paper's: the check says where they stop being enough.
        ``stats["truncation_error"]`` and ``stats["truncation_time"]`` record it. Where
        ``truncation_bound`` is on and its a-posteriori bound decides, the bound is the
        estimate and the companion does not run.
    truncation_bound : bool
        Decide the truncation check by its a-posteriori bound where that is within the
        bound (default False, as the ANCF's indicators: where it decides, the root strain and
        the tip acceleration are not vouched for, which the default vouches for through the
        companion; :func:`flm_exu.models.amm.checks.truncation_bound`: a torque
        drive without feedback, the hub basis, a rigid frictionless joint without bearing
        damping, a slow spin; the omitted modes' tip share from the closed-form static
        flexibilities of the beam on its hub, docs/calibration.md): the paper case's bound
        0.097 (the companion's estimate 0.079, the true error 0.060), at no companion's
        cost. The bound reaches the tip only: the outputs beside it (``root_strain``,
        ``tip_acceleration``) then are not vouched for by the truncation check; False runs
        the companion always, which estimates them too. (A single link's check: an arm's
        runs its companion always.)
    max_form_error : float or None
        Largest estimated tip-deflection error of the model's form, as a fraction of the
        tip's peak, 0 < value ≤ 10; None switches the check off. The AMM's equations are
        linear in the deformation (to second order with the stiffening): the terms they drop
        are of order ψ² = (v_L/L)² against those kept and, as a shift of the modes'
        frequencies, accumulate over the run's cycles. The a-priori bound
        (36 f₁∫(v̇_L/ω₁L)²dt + 2 max ψ²) min(1 + m_c/m, 3) (f₁ = ω₁/2π the first flexible frequency
        [Hz], v̇_L the tip's velocity, m_c the mass at the tip over the link's m; calibrated
        in docs/calibration.md) decides where it is within the bound, at no cost (the paper
        case: 0.05); beyond, the geometrically exact ``ancf`` companion (8 elements, half its
        default step) runs the case and the tips' difference is the estimate (a 0.6 m link
        carrying twice its mass on a light hub, stiffened: 16.8 % off, estimate 0.170,
        fails). A run without the stiffening is judged by its stiffened companion (the
        missing stiffening is ``max_stiffening_error``'s).
        ``stats["form_error"]`` and ``stats["form_time"]`` record it.
    """

    n_modes: int = 2
    shapes: str = "auto"
    geometric_stiffening: bool = False
    integrator: str = "rk4"
    dt: float | None = None
    step_safety: float = 0.5
    max_phase_error: float = 0.01
    output_step: float = 1e-3
    method: str = "DOP853"
    rtol: float = 1e-9
    atol: float = 1e-12
    max_events: int = 100_000
    max_deflection: float | None = 0.15
    max_energy_residual: float = 0.01
    max_stiffening_error: float | None = 0.1
    n_stations: int = 21
    max_truncation_error: float | None = 0.1
    max_form_error: float | None = 0.1
    truncation_bound: bool = False

    def __post_init__(self) -> None:
        # the class defaults themselves are valid: the registry builds AMMSettings() for
        # every default run, and checking them again cost 5 µs of a 0.4 ms run
        if all(getattr(self, name) is value for name, value in _DEFAULT_SETTINGS):
            return
        owner = "AMMSettings"
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        setv("n_modes", integer(owner, "n_modes", self.n_modes, low=1, high=_MAX_MODES))
        setv("shapes", choice(owner, "shapes", self.shapes, _SHAPES))
        setv("geometric_stiffening", boolean(owner, "geometric_stiffening",
                                             self.geometric_stiffening))
        setv("integrator", choice(owner, "integrator", self.integrator, _INTEGRATORS))
        if self.dt is not None:
            setv("dt", real(owner, "dt", self.dt, low=0.0, low_open=True, unit="s"))
        setv("step_safety", real(owner, "step_safety", self.step_safety, low=0.0,
                                 low_open=True, high=2.0))
        setv("max_phase_error", real(owner, "max_phase_error", self.max_phase_error, low=0.0,
                                     low_open=True, high=1.0, unit="rad"))
        setv("output_step", real(owner, "output_step", self.output_step, low=0.0,
                                 low_open=True, unit="s"))
        setv("method", choice(owner, "method", self.method, _METHODS))
        # solve_ivp replaces an rtol below 100 eps by 100 eps (with a warning): the run would
        # not be what was asked
        setv("rtol", real(owner, "rtol", self.rtol, low=_MIN_RTOL, high=1e-2))
        setv("atol", real(owner, "atol", self.atol, low=0.0, low_open=True, high=1.0))
        setv("max_events", integer(owner, "max_events", self.max_events, low=1))
        if self.max_deflection is not None:
            setv("max_deflection", real(owner, "max_deflection", self.max_deflection,
                                        low=0.0, low_open=True, high=1.0))
        setv("max_energy_residual", real(owner, "max_energy_residual",
                                         self.max_energy_residual, low=0.0, low_open=True,
                                         high=1.0))
        setv("n_stations", integer(owner, "n_stations", self.n_stations, low=2,
                                   high=100_000))
        if self.max_stiffening_error is not None:
            setv("max_stiffening_error", real(owner, "max_stiffening_error",
                                              self.max_stiffening_error, low=0.0,
                                              low_open=True, high=1.0))
        if self.max_truncation_error is not None:
            setv("max_truncation_error", real(owner, "max_truncation_error",
                                              self.max_truncation_error, low=0.0,
                                              low_open=True, high=10.0))
        if self.max_form_error is not None:
            setv("max_form_error", real(owner, "max_form_error", self.max_form_error,
                                        low=0.0, low_open=True, high=10.0))
        setv("truncation_bound", boolean(owner, "truncation_bound", self.truncation_bound))


#: (field, default) of AMMSettings: an instance holding exactly these objects needs no checks
_DEFAULT_SETTINGS = tuple((f.name, f.default) for f in fields(AMMSettings))

