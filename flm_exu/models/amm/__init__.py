r"""Assumed-modes Euler–Lagrange model of the flexible link (``"amm"``).

Coordinates
-----------
With a joint spring: q = [φ, θ, δ₁ … δₙ], φ the gearbox output angle of the rotor (the rotor
itself turns by α = G φ), θ the hub angle and δᵢ the modal coordinates of the deflection
v(x, t) = Σ vᵢ(x) δᵢ(t) in the frame clamped to the hub (v(0) = v'(0) = 0). With a rigid joint
φ ≡ θ and q = [θ, δ₁ … δₙ].

Energies (the paper's eqs. (2)–(7) with the ½ and the integral restored)
------------------------------------------------------------------------
A point at x of the link moves with velocity (−v θ̇, v̇ + x θ̇) in the hub frame, so

    T_link = ½ ∫ ρA [(x² + v²) θ̇² + v̇² + 2 x θ̇ v̇] dx,
    T_payload = ½ m_p [(X² + Y²) θ̇² + Ẏ² + 2 X θ̇ Ẏ] + ½ J_p (θ̇ + v̇'_L)²,

with the payload's centre of mass at (X, Y) = (L + e, v_L + e v'_L) in the hub frame (e the
``payload_offset``; the payload moves rigidly with the tip's deflection and slope), and

    T_hub = ½ I_h θ̇²,   T_rotor = ½ I_r α̇² = ½ G² I_r φ̇²,
    V = ½ ∫ EI v''² dx + ½ K_s (φ − θ)².

With the modal integrals of :mod:`flm_exu.models.beam_modes` (mass M, centrifugal mass M̃, coupling
b, stiffness K) T = ½ (I₀ + δᵀM̃δ) θ̇² + θ̇ bᵀδ̇ + ½ δ̇ᵀMδ̇ + ½ G²I_r φ̇², and Lagrange's equations
are

    G² I_r φ̈ = G (u + T_f − c_b α̇) − K_s (φ − θ)
    (I₀ + δᵀM̃δ) θ̈ + bᵀδ̈ + 2 θ̇ δᵀM̃δ̇ = K_s (φ − θ)
    b θ̈ + M δ̈ − θ̇² M̃ δ + K δ + β K δ̇ = 0

(rigid joint: the first two rows add up, with G² I_r in I₀). β K δ̇ is Kelvin–Voigt damping,
½ β ∫ EI v̇''² dx as dissipation function, β = 2ζ₁/ω₁ so that the first flexible mode has the
damping ratio ζ₁ (every mode i then has ζᵢ = β ωᵢ / 2).

Geometric (centrifugal) stiffening, off by default as in the paper: the axial foreshortening
u_f(x) = −½ ∫₀ˣ v'² ds of a point turning at θ̇ lowers its kinetic energy by ½ θ̇² δᵀK_gδ with
K_g = ∫ N(x) vᵢ' vⱼ' dx + m_p X e vᵢ'(L) vⱼ'(L), N(x) = ρA (L² − x²)/2 + m_p X. Kept to second order in δ, this is the
replacement M̃ → M̃ − K_g in T above: the δ equation gains the stiffening force +θ̇² K_g δ and the
energy stays consistent (the kinetic energy reported includes the correction).

Mode shapes
-----------
``shapes="hub"``: vᵢ = wᵢ − x wᵢ'(0) with wᵢ the eigenmodes of the beam clamped to the
hub (hub, rotor and joint spring, payload in the boundary conditions). Together with θ (and φ)
they span the first n+1 exact eigenmodes of the linear system, so the linearised AMM reproduces
the frequency equation's first n frequencies exactly. ``shapes="clamped"``: the clamped-free
modes with the payload; a Ritz basis whose frequencies converge from above as n grows, and the
exact modes when the hub is a constraint. ``shapes="auto"`` (default) takes the hub modes for a
torque drive and the clamped modes for a prescribed hub motion: a kinematically driven hub is
a constraint, and the hub modes of a light hub have nearly zero curvature at the root, where
the bending moment is largest (Kane, Ryan & Banerjee's spin-up beam: 31 % low in the peak tip
deflection with 2 hub modes, 0.05 % off a converged ANCF beam with 2 clamped modes).

Validity
--------
The model is linear in the deformation (to second order with stiffening). Every result goes
through :func:`flm_exu.checks.validity.finalize`: a tip deflection beyond ``max_deflection`` · L
(default 0.15 L), a non-finite state, or an energy residual beyond ``max_energy_residual``
(default 1 % of the peak input work) marks it failed, keeps the part before the event, and says
what to change (``geometric_stiffening``, the ``ancf`` model, the step).

Friction (the paper's eq. (9), at the rotor bearing)
----------------------------------------------------
Coulomb friction with stiction is resolved as a switched (hybrid) system, not regularised:
while the rotor slips, T_f = −T_s sign(α̇); when α̇ crosses zero, the step is cut at the
crossing (located on the integrator's own solution by a secant/bisection search to 1e-13 s)
and the rotor sticks if the torque needed to hold it is within ±T_s. While it sticks, α̇ = 0 is
imposed exactly, the holding torque follows from the rotor's equation, and the stick ends at
the located instant where it reaches T_s. So a link at rest stays exactly at rest under
|u| < T_s, and the only error of the friction model is that of the integrator itself: the
switching instants are located on the numerical solution to round-off, which keeps RK4's
fourth order and the adaptive integrator's tolerance (no smoothing error, no chattering).

Integrators
-----------
``"rk4"``: fixed-step classical Runge–Kutta as in the paper, compiled with numba (the kernel
without friction is separate from the stick/slip one, so a run without friction never
compiles the switching logic). Steps end exactly on every output time and every breakpoint
of the drive. The automatic step
(:func:`step_size`) is the smallest of the stability step ``step_safety / max|λ|`` (λ the
eigenvalues of the linearised damped system; RK4 is stable up to |hλ| ≈ 2.8), an accuracy step
that holds RK4's phase error ωτ (hω)⁴/120 of every oscillating mode below ``max_phase_error``
over its ringing time τ, and the output step; if the run's energy residual still exceeds a
tenth of ``max_energy_residual`` (nonlinear transients the spectrum at rest does not show),
the step is halved and the run repeated (at most 4 times; a run whose residual is below
that, as the paper case's is, runs once). ``"adaptive"``:
``scipy.integrate.solve_ivp`` (DOP853 by default) with the switching instants as terminal
events. The dissipated energy and the input work are integrated as extra states by the same
integrator, so the energy balance measures the integrator's error alone.

Under a :class:`~flm_exu.drives.Feedback` drive the RK4 steps end at every sample instant.
A :class:`flm_exu.control.LinearController` (PD, LQR, LQG, any discrete linear law on outputs
linear in the state) runs inside the compiled sample loop, at about the cost of a plain
torque; any other controller is called from Python once a sample (~4 µs a call, several
times the RK4 work between two samples of the paper case). Both give the same history.

Layout
------
:mod:`~flm_exu.models.amm.settings` (:class:`AMMSettings`), :mod:`~flm_exu.models.amm.system`
(the matrices: :class:`AMMSystem`, :func:`build_system`), :mod:`~flm_exu.models.amm.kernels`
(the compiled equations, RK4 step and loops), :mod:`~flm_exu.models.amm.stepping` (the step
rule), :mod:`~flm_exu.models.amm.drives` (the one drive dispatch: time grids, and which
integrator each drive kind reaches), :mod:`~flm_exu.models.amm.integrators` and
:mod:`~flm_exu.models.amm.feedback` (the integration paths),
:mod:`~flm_exu.models.amm.histories` (the result's assembly),
:mod:`~flm_exu.models.amm.checks` (the validity range and the companion checks),
:mod:`~flm_exu.models.amm.plant` (the linear plant) and :mod:`~flm_exu.models.amm.model`
(the :class:`~flm_exu.models.base.Model`: build, run, validity limits). A serial arm
(:class:`~flm_exu.arm.ArmParams`): :mod:`~flm_exu.models.amm.arm` (its modes, plan, run,
result and checks) and :mod:`~flm_exu.models.amm.arm_kernels` (its compiled equations).
"""

from .model import AMM, AMMPlan, memory_estimate, mode_shapes, natural_frequencies, simulate
from .settings import AMMSettings
from .stepping import step_size
from .system import AMMSystem, build_system, resolve_shapes

__all__ = ["AMMSettings", "AMMSystem", "simulate", "natural_frequencies", "memory_estimate",
           "step_size", "mode_shapes", "build_system", "resolve_shapes", "AMM", "AMMPlan"]
