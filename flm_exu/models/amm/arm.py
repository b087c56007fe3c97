r"""The ``amm`` model of a serial arm (:class:`~flm_exu.arm.ArmParams`): assumed modes per
link in the closed-form Lagrangian of planar flexible arms of De Luca & Siciliano (1991,
"Closed-form dynamic model of planar multilink lightweight robots", IEEE Trans. SMC 21(4)).

Kinematics (linear in the deformation, as the single link's AMM)
----------------------------------------------------------------
Link i lies in a frame turning with its hub at the absolute angle φᵢ from +x; its points are
r = Pᵢ + x eᵢ + wᵢ(x) nᵢ, wᵢ(x, t) = Σ_k φᵢₖ(x) δᵢₖ(t) (φᵢₖ(0) = φᵢₖ'(0) = 0). Joint i+1
sits at link i's deformed tip, Pᵢ₊₁ = Pᵢ + Lᵢ eᵢ + wᵢ(Lᵢ) nᵢ, on the tip body i, which turns
with the tip's slope: φᵢ₊₁ = φᵢ + wᵢ'(Lᵢ) + qᵢ₊₁ (q₁ absolute, qᵢ relative to link i−1's tip
tangent, as :class:`~flm_exu.arm_results.ArmResult` reports them). Tip body i: its centre at
Pᵢ + (Lᵢ + e) eᵢ + (wᵢ(Lᵢ) + e wᵢ'(Lᵢ)) nᵢ (e = ``payload_offset``, the single link's
linearised payload), turning at φ̇ᵢ + ẇᵢ'(Lᵢ). Hubs 2 … n are massless (their mass is the tip
body before them) with ``hub_inertia``; rotor i rides on tip body i−1 (the ground for i = 1)
turning at ω_{i−1} + Gᵢ q̇ᵢ, kinetic energy ½ I_r (ω_{i−1} + G q̇ᵢ)², as
:func:`flm_exu.arm.rigid_dynamics`. No foreshortening, unless ``geometric_stiffening``: then
every point, the next joint and the tip body's centre move back along the link by
uᵢ(x) = ½ δᵢᵀ Sᵢ(x) δᵢ, Sᵢ(x) = ∫₀ˣ φᵢ'φᵢ'ᵀ ds (the centre by ½ e wᵢ'(Lᵢ)² more), the terms
of the kinetic energy of second order in δ kept (:mod:`~flm_exu.models.amm.arm_kernels`):
the centrifugal stiffening by each link's own spin and by the pull of the arm beyond, and
gravity's axial load; for one link exactly the single link's M̃ → M̃ − K_g.

Equations
---------
M(z) z̈ + h(z, ż) + K z + D ż = B G u + f_g(z), z = (q, δ), built each step by the compiled
"sum over bodies of Jacobians" of :mod:`flm_exu.models.amm.arm_kernels` from each link's
precomputed Gram matrix ∫ρA ψψᵀ (ψ = 1, x, φᵢₖ) and its tip body (for rigid joints
without friction the same sums in each link's frame, :mod:`flm_exu.models.amm.arm_fast`,
equal to round-off and 2-3x cheaper: :func:`_kernels`); K = blocks ∫EI φᵢ''φᵢ''ᵀ,
D = βᵢ K (Kelvin–Voigt, βᵢ = 2ζ/ω₁ of link i as a single link: ``kelvin_voigt_coefficient``,
as the ``ancf`` arm) plus the bearings Gᵢ² c_b on q̇ᵢ (relative at joints ≥ 2); gravity g along
−y as a potential. Exact Lagrange equations of that kinetic energy (no term dropped beyond
the kinematics), so the energy balance measures the integrator alone.

Joints (as the single link's drive train, at any joint; ``ArmSystem.joint_cols``)
--------------------------------------------------------------------------------
A sprung joint (``joint_stiffness``) gets a rotor coordinate ψᵢ, the gearbox output's turn
in its housing (tip body i−1, the ground for i = 1), appended to z: the rotor turns at
ω_{i−1} + Gᵢ ψ̇ᵢ (kinetic energy ½ I_r (ω_{i−1} + G ψ̇)², its reaction on the housing in
M(z)), the motor torque G u, the bearing G² c_b ψ̇ and Coulomb friction act on ψ, the
spring K_s (ψᵢ − qᵢ) between rotor and joint (its potential in ``energy.joint``); a rigid
joint has ψᵢ = qᵢ. Friction with stiction per joint, the single link's rule: a rotor that
sticks is a held coordinate (ψ̈ = 0; its holding torque the held row's force / G), it slips
once that exceeds T_s (several at once: the one that exceeds its T_s most first), a
slipping rotor (friction −T_s sign) sticks or reverses where its rate reaches zero; the
switches located inside the step (Illinois regula falsi to 1e-13 s), the friction's work
in ``energy.dissipated``, the torque (motor side) in ``extra["friction_torque"]``. A
prescribed joint (a :class:`~flm_exu.drives.PrescribedMotion`, qᵢ(t) = qᵢ(0) + θ(t) from
rest, as the ``ancf`` arm's) is an ideal drive, its rotor, bearing, spring and friction
bypassed: qᵢ is held, the free accelerations solve M_ff z̈_f = rhs_f − M_fh θ̈, the held
row gives the torque its constraint takes (``applied_torque``, joint side) and its power
τ q̇ is in the input work; the motion enters the compiled RK4 as its quintic Hermite
interpolant between the RK4 nodes (exact there), and the modes of the link before see that
joint locked (:func:`_outboard`).

Mode shapes
-----------
Link i's clamped modes (:func:`flm_exu.models.beam_modes.solve_modes`, root "clamped") with
its tip loaded by its tip body and, for i < n, the rest of the arm beyond lumped at the tip
(the clamped-mass modes of De Luca & Siciliano), put in the beam problem's tip mass, offset
and inertia. The choice (:data:`_LUMP`): "pinned", the default, the arm beyond as its mass
at the tip with only hub i+1 and rotor i+1 turning with the tip's slope (the next joint is
torque-driven, free in the modes); "locked", the arm beyond as one rigid body (joints
locked: its mass, first moment and inertia about the tip in the straight configuration).
Both are Ritz bases, the coupling between the links is in M(z); measured on a two-link arm
with 2 modes per link, pinned gives the first frequency 0.05 % high and locked 3.1 % (see
:data:`_LUMP`); with 4 modes both are within 0.2 %.

Integrator
----------
Compiled fixed-step RK4 (as the single link's, ``AMMSettings.integrator="rk4"`` only): the
step from the eigenvalues of the chain linearised about its start configuration
(:func:`flm_exu.models.amm.stepping.step_from_spectrum`: stability, phase accuracy, output),
steps ending on every output time and every drive's breakpoint; dissipated energy and input
work are integrated with the state; the automatic step is halved (up to 4 times) while the
energy residual exceeds a tenth of ``max_energy_residual``, as the single link's.

A one-segment arm without gravity runs the single link's code path
(:func:`flm_exu.models.amm.model.simulate`, its checks included) and is returned as an
ArmResult: the single link's numbers bit for bit. Under gravity (the single link has none)
it runs the arm's equations, which for one segment equal the single link's in the clamped
basis to round-off (tests/test_arm_amm.py).

Checks (:func:`flm_exu.checks.validity.finalize_arm`)
----------------------------------------------------
Divergence; each link's tip within ``max_deflection`` Lᵢ; without ``geometric_stiffening``
the missing centrifugal stiffening per link (each link's tip against the stiffened companion
arm on the run's grid and step; not skipped on a first-order estimate as the single link's:
the axial loads of a chain also come from the joints' accelerations and gravity); the mode
truncation per link against a companion arm of ``n_modes + min(n_modes, 4)``
modes per link (bound 4d/3 of that link's tip peak, as the single link's; these two compare
each link's joint travel and rate too, :func:`_joint_histories`); the energy
balance. The companions run only as far as the part checked (:func:`_grid_until`). The
link that leaves a bound first decides and is named in the message. Under one
arm's :class:`~flm_exu.drives.Feedback` (:func:`_integrate_feedback`: the controller sampled
in Python between compiled RK4 stretches, no step refinement) the companions close the same
loop with ``Feedback.fresh()`` or replay the torques held. The
companions run the same joints (springs, friction, the prescribed motions). Not for arms yet
(refused): initial states, ``integrator="adaptive"``, ``shapes="hub"``, torques that are
not piecewise linear; the outputs beside the tips (root strain) are not estimated
(:data:`~flm_exu.arm_results.ArmResult.NOT_VOUCHED`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.linalg import eigvals

from ..beam_modes import BeamProblem, _gauss, kelvin_voigt_coefficient, solve_modes
from ...arm import ArmParams, check_drives, check_torque_drives, drive_records, is_feedback
from ...outputs import parse_arm_output
from ...arm_results import ArmEnergy, ArmResult
from ...checks.companion import CompanionRun, companion_estimate, worst_link_estimate
from ...checks.validity import (_NEGLIGIBLE_TIP, CompanionCheck, CompanionEstimate,
                                ValidityLimits)
from ...results import default_stations
from . import arm_fast
from .arm_kernels import _arm_rk4, _arm_rows
from .checks import _truncation_modes, divergence_advice
from .drives import _output_times, _torque_segments
from .settings import AMMSettings
from .stepping import (_MAX_REFINEMENTS, _MAX_STEPS, _REFINE_TARGET, _check_step_count,
                       _rk4_steps, step_from_spectrum)

__all__ = ["ArmSystem", "AMMArmPlan", "check_arm_run", "build_arm_system", "build_arm_plan",
           "run_arm", "arm_validity_limits", "arm_frequencies", "single_as_arm",
           "routes_single", "memory_estimate"]

_OWNER = "the amm model of an arm"
#: how the arm beyond link i loads link i's modes: "pinned" (its mass at the tip, the next
#: joint free: only hub i+1 and its rotor turn with the tip) or "locked" (one rigid body,
#: joints locked: mass, first moment and inertia about the tip). Measured on the two-link
#: bang-bang of tests/test_arm_amm.py against 8 modes per link: with 2 modes per link the
#: first frequency 0.05 % high pinned, 3.1 % locked; the tips 13 % and 19 % of their peaks
#: off pinned, 54 % and 16 % locked; with 4 modes 0.08 %, 0.19 % and 0.12 %, 0.13 %
_LUMP = "pinned"


@dataclass(frozen=True, eq=False)
class ArmSystem:
    """The AMM arm's constant arrays (:func:`build_arm_system`).

    Attributes
    ----------
    params : ArmParams
    settings : AMMSettings
    n, m : int
        Joints, modes per link; N = n + n m coordinates.
    lengths : ndarray (n,)
        Lᵢ [m].
    gram : ndarray (n, m + 2 + ms, m + 2 + ms)
        Each link's ∫ρA ψψᵀ dx + m_p ψ_c ψ_cᵀ, ψ = (1, x, φ₁ … φ_m) [kg, kg m, kg m², ...];
        with the geometric stiffening (ms = m²) also the foreshortening's S_kl(x) =
        ∫₀ˣ φ_k'φ_l' ds, kept against 1 and x only (see :mod:`.arm_kernels`).
    tip_value, tip_slope : ndarray (n, m)
        φᵢₖ(Lᵢ), φᵢₖ'(Lᵢ).
    rows : ndarray (n, N)
        aᵢ: φᵢ = aᵢ · z.
    rotations : ndarray (N, N)
        The constant mass of the rotations (hubs, rotors, tip bodies' J_p) [kg m², ...].
    stiffness, damping : ndarray (n, m, m)
        Modal stiffness and Kelvin–Voigt damping blocks.
    gear, bearing : ndarray (n,)
        Gᵢ, c_b,ᵢ (motor side) [N m s/rad].
    gravity : float
        g [m/s²] (0 without).
    modes : list of BeamModes
        Each link's clamped modes with its tip load.
    tip_loads : list of tuple
        (mass [kg], offset [m], inertia about the centre [kg m²]) each link's modes carry.
    betas : ndarray (n,)
        Kelvin–Voigt coefficients [s].
    shortening : ndarray (n, m, m)
        S(Lᵢ) = ∫₀ᴸ φᵢ'φᵢ'ᵀ dx (used with the stiffening only).
    joint_cols : ndarray (n,) of int
        The coordinate joint i's drive train acts on: i (a rigid joint), its rotor's ψᵢ
        (a sprung joint: coordinates n + n m + r, r = 0 … n_r − 1), −1 (a prescribed joint,
        an ideal drive: no rotor, bearing, spring or friction).
    joint_par : ndarray (n, 4)
        (Gᵢ, c_b,ᵢ [N m s/rad, motor side], K_s,ᵢ [N m/rad] (0: rigid), T_s,ᵢ [N m, motor
        side] (0: none)) per joint, zeros but G for a prescribed joint.
    prescribed : tuple of bool
        Which joints are prescribed (the system is built for them: no rotor there, and the
        modes of the link before see the arm beyond locked at that joint).
    n_rotors : int
        Sprung, not prescribed joints (their rotor coordinates).
    """

    params: ArmParams
    settings: AMMSettings
    n: int
    m: int
    lengths: np.ndarray
    gram: np.ndarray
    tip_value: np.ndarray
    tip_slope: np.ndarray
    rows: np.ndarray
    rotations: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    gear: np.ndarray
    bearing: np.ndarray
    gravity: float
    modes: list
    tip_loads: list
    betas: np.ndarray
    shortening: np.ndarray = None
    joint_cols: np.ndarray = None
    joint_par: np.ndarray = None
    prescribed: tuple = ()
    n_rotors: int = 0

    @property
    def N(self) -> int:
        return self.n + self.n * self.m + self.n_rotors

    def joint_args(self) -> tuple:
        """(joint_cols, joint_par, start joint angles) for the RK4 kernel."""
        return (self.joint_cols, self.joint_par,
                np.asarray(self.params.joint_angles, dtype=float))

    def joint_energy(self, Z: np.ndarray) -> np.ndarray:
        """The joint springs' potential Σ ½ K_s (ψᵢ − qᵢ)² [J] at each row of Z (k, ≥ N)."""
        energy = np.zeros(len(Z))
        for i, c in enumerate(self.joint_cols):
            k = self.joint_par[i, 2]
            if c >= 0 and k > 0:
                energy = energy + 0.5 * k * (Z[:, c] - Z[:, i]) ** 2
        return energy

    @property
    def ms(self) -> int:
        """Foreshortening basis functions per link: m² with the stiffening, else 0."""
        return self.gram.shape[1] - 2 - self.m

    def kernel_args(self) -> tuple:
        """(n, m, ms, L, Q, tip values, S(L), rows, g) for the kernels."""
        return (self.n, self.m, self.ms, self.lengths, self.gram, self.tip_value,
                self.shortening, self.rows, self.gravity)

    def mass_matrix(self, z) -> np.ndarray:
        """M(z) [kg, kg m, kg m²]."""
        M = np.zeros((self.N, self.N))
        Y = np.zeros((1, 2 * self.N + 2))
        Y[0, :self.N] = z
        _arm_rows(Y, *self.kernel_args(), self.rotations, np.zeros(1), np.zeros(1),
                  np.zeros((1, 2)), M)
        return M

    def linear_matrices(self, z=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """M, D, K linearised about the configuration z (default: the start, undeformed),
        gravity and velocity terms left out (free joints; friction left out, the springs
        and bearings on each joint's drive coordinate)."""
        if z is None:
            z = self.start()
        N, n, m = self.N, self.n, self.m
        K, D = np.zeros((N, N)), np.zeros((N, N))
        for i in range(n):
            sl = slice(n + i * m, n + (i + 1) * m)
            K[sl, sl] = self.stiffness[i]
            D[sl, sl] = self.damping[i]
            c = int(self.joint_cols[i])
            if c >= 0:
                G, cb, ks = self.joint_par[i, :3]
                D[c, c] += G ** 2 * cb
                if ks > 0:
                    K[np.ix_([c, i], [c, i])] += ks * np.array([[1.0, -1.0], [-1.0, 1.0]])
        return self.mass_matrix(z), D, K

    def start(self) -> np.ndarray:
        """z at the start: the joint angles, undeformed links, each rotor at its joint's
        angle (the joint springs relaxed)."""
        z = np.zeros(self.N)
        z[:self.n] = self.params.joint_angles
        for i, c in enumerate(self.joint_cols):
            if c >= self.n:
                z[c] = self.params.joint_angles[i]
        return z

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues λ of the linearised damped chain at its start [1/s] (the prescribed
        joints held)."""
        M, D, K = self.linear_matrices()
        free = [a for a in range(self.N)
                if not (a < self.n and self.joint_cols[a] < 0)]
        M, D, K = (X[np.ix_(free, free)] for X in (M, D, K))
        N = len(free)
        A = np.zeros((2 * N, 2 * N))
        A[:N, N:] = np.eye(N)
        A[N:, :N] = -np.linalg.solve(M, K)
        A[N:, N:] = -np.linalg.solve(M, D)
        return eigvals(A)


def _outboard(arm: ArmParams, i: int, prescribed: tuple = ()) -> tuple[float, float, float]:
    """Link i's tip load for its modes: (mass [kg], centre's offset beyond the tip along the
    link [m], inertia about that centre [kg m²]) of its tip body and, for i < n − 1, the arm
    beyond in the straight configuration as :data:`_LUMP` says; a prescribed joint
    (``prescribed[j]``, held by its motion) is locked whatever :data:`_LUMP` says: the
    segments up to the next free joint turn with the tip as one rigid body (their
    prescribed drives without rotor)."""
    segs = arm.segments
    p = segs[i]
    # (mass, first moment, inertia) about link i's tip, x along the straight arm
    mass = p.payload_mass
    first = p.payload_mass * p.payload_offset
    inertia = p.payload_inertia + p.payload_mass * p.payload_offset ** 2
    if i == arm.n_joints - 1:
        return p.payload_mass, p.payload_offset, p.payload_inertia
    d = 0.0                           # joint j's distance from link i's tip
    for j in range(i + 1, arm.n_joints):
        s = segs[j]
        held = j < len(prescribed) and prescribed[j]
        inertia += s.hub_inertia + (0.0 if held else s.rotor_inertia)
        if _LUMP == "pinned" and not held:
            # joint j free: the arm beyond translates with the joint (its mass there); only
            # hub j and its rotor, clamped to the body before, turn with the tip's slope
            rest = sum(t.link_mass + t.payload_mass for t in segs[j:])
            mass += rest
            first += rest * d
            inertia += rest * d ** 2
            break
        for m_b, x, J in ((s.link_mass, d + 0.5 * s.length, s.link_mass * s.length ** 2
                           / 12.0),
                          (s.payload_mass, d + s.length + s.payload_offset,
                           s.payload_inertia)):
            mass += m_b
            first += m_b * x
            inertia += J + m_b * x ** 2
        d += s.length
    if mass <= 0.0:
        return 0.0, 0.0, inertia
    offset = first / mass
    return mass, offset, max(inertia - mass * offset ** 2, 0.0)


def check_arm_run(arm: ArmParams, drives, t_end: float, settings: AMMSettings) -> tuple:
    """Check a multi-segment arm's run before anything is built; return the drives.

    Any joint may be driven by a motor torque (piecewise linear in time) or a prescribed
    motion (:class:`~flm_exu.drives.PrescribedMotion`, qᵢ(t) = qᵢ(0) + θ(t) from rest, as
    the ``ancf`` arm's), or all by one Feedback; joint springs and Coulomb friction at any
    joint.

    Raises
    ------
    TypeError, ValueError
        When ``drives`` is not one drive per joint (a torque not piecewise linear, a
        motion not starting at rest), or a setting the arm does not take yet is set
        (``integrator="adaptive"``, ``shapes="hub"``).
    """
    drives = check_drives(arm, drives)
    check_torque_drives(drives, _OWNER, prescribed=True)
    for i, d in enumerate(() if is_feedback(drives) else drives):
        if not d.prescribed and not d.piecewise_linear:
            raise ValueError(f"drives[{i}]: {_OWNER} takes piecewise-linear torques "
                             f"(BangBang, TabulatedTorque, ShapedTorque of them); tabulate "
                             f"{type(d).__name__} with TabulatedTorque(times, torques)")
    if settings.integrator != "rk4":
        raise ValueError(f"AMMSettings.integrator = {settings.integrator!r}: {_OWNER} runs "
                         f"the compiled RK4 only yet; use integrator='rk4'")
    if settings.shapes == "hub":
        raise ValueError(f"AMMSettings.shapes = 'hub': {_OWNER} uses each link's clamped "
                         f"modes with the arm beyond lumped at its tip; use shapes='auto' or "
                         f"'clamped'")
    if settings.output_step > t_end:
        raise ValueError(f"AMMSettings.output_step = {settings.output_step:g} s exceeds "
                         f"t_end = {t_end:g} s")
    return drives


def prescribed_joints(drives) -> tuple:
    """Which joints the (checked) drives prescribe: a tuple of bool, () under a Feedback."""
    if is_feedback(drives):
        return ()
    return tuple(bool(d.prescribed) for d in drives)


@lru_cache(maxsize=16)
def build_arm_system(arm: ArmParams, settings: AMMSettings,
                     prescribed: tuple = ()) -> ArmSystem:
    """The arm's modes and constant arrays (cached: the arguments are frozen); a rotor
    coordinate for each sprung joint, none at the joints ``prescribed`` (a tuple of bool
    per joint, () none: :func:`prescribed_joints`)."""
    n, m = arm.n_joints, settings.n_modes
    held = tuple(bool(p) for p in prescribed) + (False,) * (n - len(prescribed))
    cols = np.zeros(n, dtype=np.int64)
    par = np.zeros((n, 4))
    n_rotors = 0
    for i, p in enumerate(arm.segments):
        par[i, 0] = p.gear_ratio
        if held[i]:
            cols[i] = -1              # an ideal drive: its rotor, bearing, spring bypassed
            continue
        par[i, 1:] = (p.bearing_damping, p.joint_stiffness or 0.0, p.friction_torque)
        if p.rigid_joint:
            cols[i] = i
        else:
            cols[i] = n + n * m + n_rotors
            n_rotors += 1
    N = n + n * m + n_rotors
    ms = m * m if settings.geometric_stiffening else 0
    lengths = np.array([s.length for s in arm.segments], dtype=float)
    gram = np.zeros((n, m + 2 + ms, m + 2 + ms))
    SL = np.zeros((n, m, m))
    tv, ts = np.zeros((n, m)), np.zeros((n, m))
    Kb, Cb = np.zeros((n, m, m)), np.zeros((n, m, m))
    modes, loads, betas = [], [], np.zeros(n)
    for i, p in enumerate(arm.segments):
        mass, offset, inertia = _outboard(arm, i, held)
        problem = BeamProblem(length=p.length, bending_stiffness=p.bending_stiffness,
                              mass_per_length=p.mass_per_length, root="clamped",
                              tip_mass=mass, tip_inertia=inertia, tip_offset=offset)
        md = solve_modes(problem, m)
        modes.append(md)
        loads.append((mass, offset, inertia))
        x, wq = _gauss(p.length, 400)
        psi = np.vstack([np.ones_like(x), x, md.shape(x)])
        vL, sL = md.shape(p.length)[:, 0], md.shape(p.length, 1)[:, 0]
        tv[i], ts[i] = vL, sL
        e = p.payload_offset
        centre = np.concatenate([[1.0, p.length + e], vL + e * sL])
        gram[i, :m + 2, :m + 2] = (p.mass_per_length * (psi * wq) @ psi.T
                                   + p.payload_mass * np.outer(centre, centre))
        dv = md.shape(x, 1)
        SL[i] = (dv * wq) @ dv.T
        if ms:
            # ∫ρA S dx = ∫ φ'φ'ᵀ ρA (L − x) dx, ∫ρA x S dx = ∫ φ'φ'ᵀ ρA (L² − x²)/2 dx; the
            # tip body's centre at S(L) + e φ'(L)φ'(L)ᵀ, at L + e along the link
            rA, Lp = p.mass_per_length, p.length
            Sc = SL[i] + e * np.outer(sL, sL)
            first = (dv * (wq * rA * (Lp - x))) @ dv.T + p.payload_mass * Sc
            second = ((dv * (wq * rA * (Lp ** 2 - x ** 2) / 2)) @ dv.T
                      + p.payload_mass * (Lp + e) * Sc)
            gram[i, 0, m + 2:] = gram[i, m + 2:, 0] = first.ravel()
            gram[i, 1, m + 2:] = gram[i, m + 2:, 1] = second.ravel()
        ddv = md.shape(x, 2)
        Kb[i] = p.bending_stiffness * (ddv * wq) @ ddv.T
        betas[i] = kelvin_voigt_coefficient(p) if p.damping_ratio > 0 else 0.0
        Cb[i] = betas[i] * Kb[i]
    # the hubs' absolute angles φᵢ = aᵢ·z, the tip bodies' φᵢ + wᵢ'(Lᵢ), the rotors'
    # ω_{i−1} + G ψ̇ᵢ on the body before (ψᵢ = qᵢ at a rigid joint; none at a prescribed one)
    rows = np.zeros((n, N))
    rot = np.zeros((N, N))
    a = np.zeros(N)
    for i, p in enumerate(arm.segments):
        housing = a
        a = a.copy()
        a[i] += 1.0
        rows[i] = a
        tip = a.copy()
        tip[n + i * m:n + (i + 1) * m] += ts[i]
        rot += (p.hub_inertia * np.outer(a, a) + p.payload_inertia * np.outer(tip, tip))
        if cols[i] >= 0:
            rotor = housing.copy()
            rotor[cols[i]] += p.gear_ratio
            rot += p.rotor_inertia * np.outer(rotor, rotor)
        a = tip
    gear = np.array([s.gear_ratio for s in arm.segments], dtype=float)
    bearing = np.array([s.bearing_damping for s in arm.segments], dtype=float)
    system = ArmSystem(arm, settings, n, m, lengths, np.ascontiguousarray(gram), tv, ts,
                       rows, rot, Kb, Cb, gear, bearing,
                       0.0 if arm.gravity is None else float(arm.gravity), modes, loads,
                       betas, SL, cols, par, held, n_rotors)
    M = system.mass_matrix(system.start())
    free = [a for a in range(N) if not (a < n and held[a])]
    M = M[np.ix_(free, free)]
    if np.linalg.eigvalsh(M)[0] <= 1e-12 * np.abs(M).max():
        raise ValueError(f"{_OWNER}: the mass matrix at the start is singular (a joint "
                         f"without inertia beyond it?); give each segment hub_inertia or "
                         f"rotor_inertia > 0, or mass beyond its joint")
    return system


@dataclass
class AMMArmPlan:
    """An AMM arm run, built and checked.

    Attributes
    ----------
    params : ArmParams
    drive : tuple of TorqueDrive
    t_end : float
        [s].
    settings : AMMSettings
    system : ArmSystem or None
        None for a one-segment arm (the single link's path: ``single``).
    grid : tuple
        (knots [s], output index, u_a (intervals, n) [N m], slope [N m/s]).
    step : float
        The RK4 step [s] before any refinement; ``rule`` what set it.
    single : object
        A one-segment arm: the single link's finalized SimulationResult after the run.
    single_simulate : callable or None
        A one-segment arm: the single link's ``simulate(link, drive, t_end, settings)``
        (the model's, passed in so that this module does not import the model).
    result : ArmResult or None
        Set by the run.
    step_used : float or None
        The RK4 step of the returned run [s] (after any refinement).
    """

    params: ArmParams
    drive: tuple
    t_end: float
    settings: AMMSettings
    system: ArmSystem | None
    grid: tuple | None = None
    step: float | None = None
    rule: str | None = None
    single: object = None
    single_simulate: object = None
    result: ArmResult | None = None
    step_used: float | None = None
    #: under a Feedback: the drive, and after the run the torques it held (knots, output
    #: index, torque per knot interval (intervals, n) [N m], zero slopes) for a replay
    feedback: object = None
    replay_grid: tuple | None = None


def _arm_grid(drives: tuple, settings: AMMSettings, t_end: float) -> tuple:
    """Output times and every drive's breakpoints as knots, each torque drive's table (zero
    for a prescribed joint), and the prescribed joints' motions: (knots, output index, u_a,
    slope, motions), ``motions`` a drive or None per joint."""
    outputs = _output_times(t_end, settings.output_step)
    knots = outputs
    for d in drives:
        knots = np.union1d(knots, d.breakpoints(t_end))
    keep = np.concatenate([[True], np.diff(knots) > 1e-12 * max(1.0, t_end)])
    knots = knots[keep]
    index = np.searchsorted(knots, outputs - 1e-12 * max(1.0, t_end))
    zero = np.zeros(len(knots) - 1)
    tables = [(zero, zero) if d.prescribed else _torque_segments(d, knots) for d in drives]
    u_a = np.ascontiguousarray(np.column_stack([t[0] for t in tables]))
    slope = np.ascontiguousarray(np.column_stack([t[1] for t in tables]))
    motions = tuple(d if d.prescribed else None for d in drives)
    return knots, index, u_a, slope, motions


def _motion_tables(knots: np.ndarray, h: float, motions: tuple, n: int) -> tuple:
    """The prescribed motions at the RK4 nodes (each knot interval cut into the kernel's
    equal steps ≤ h): (node times, values (nodes, n, 3) = angle change, rate, acceleration,
    each interval's first node); placeholders without a prescribed joint. An interval's end
    nodes take the acceleration from inside it (a motion's jump sits on a knot)."""
    if not any(m is not None for m in motions):
        return np.zeros(2), np.zeros((2, n, 3)), np.zeros(len(knots), dtype=np.int64)
    times, inside, offsets = [], [], [0]
    for a, b in zip(knots[:-1], knots[1:]):
        n_sub = max(1, int(math.ceil((b - a) / h - 1e-9)))
        t = a + (b - a) * np.arange(n_sub + 1) / n_sub
        t[-1] = b
        eps = 1e-9 * (b - a)
        times.append(t)
        inside.append(np.clip(t, a + eps, b - eps))
        offsets.append(offsets[-1] + n_sub + 1)
    t, ti = np.concatenate(times), np.concatenate(inside)
    values = np.zeros((len(t), n, 3))
    for j, d in enumerate(motions):
        if d is not None:
            values[:, j, 0] = np.broadcast_to(np.asarray(d.angle(t), dtype=float), t.shape)
            values[:, j, 1] = np.broadcast_to(np.asarray(d.rate(t), dtype=float), t.shape)
            values[:, j, 2] = np.broadcast_to(np.asarray(d.acceleration(ti), dtype=float),
                                              t.shape)
            bad = ~np.all(np.isfinite(values[:, j]), axis=1)
            if bad.any():
                raise ValueError(f"drives[{j}] ({type(d).__name__}): its angle, rate or "
                                 f"acceleration is not finite at t = {t[bad][0]:g} s; a "
                                 f"prescribed joint motion must be finite over [0, t_end]")
    return t, np.ascontiguousarray(values), np.array(offsets, dtype=np.int64)


def _feedback_grid(drive, settings: AMMSettings, t_end: float) -> tuple:
    """A Feedback run's grid: the output times and the sample instants as knots, zero
    torques (the loop fills them in sample by sample)."""
    outputs = _output_times(t_end, settings.output_step)
    knots = np.union1d(outputs, drive.sample_times(t_end))
    keep = np.concatenate([[True], np.diff(knots) > 1e-12 * max(1.0, t_end)])
    knots = knots[keep]
    index = np.searchsorted(knots, outputs - 1e-12 * max(1.0, t_end))
    return knots, index


def measurement_rows(system: ArmSystem, names: tuple) -> np.ndarray:
    """Rows c (len(names), 2N + 2) with value = c · y of the arm outputs ``names``
    (:data:`flm_exu.outputs.ARM_OUTPUT_KINDS`) on the RK4 state y = (z, ż, E, W): qᵢ, q̇ᵢ,
    wᵢ(Lᵢ) = φᵢ(Lᵢ) · δᵢ and (tᵢ/2) φᵢ''(0) · δᵢ."""
    n, m, N = system.n, system.m, system.N
    rows = np.zeros((len(names), 2 * N + 2))
    for r, name in enumerate(names):
        kind, j = parse_arm_output(name)
        i = j - 1
        sl = slice(n + i * m, n + (i + 1) * m)
        if kind == "joint_angle":
            rows[r, i] = 1.0
        elif kind == "joint_rate":
            rows[r, N + i] = 1.0
        elif kind == "tip_deflection":
            rows[r, sl] = system.tip_value[i]
        else:                                    # root_strain
            rows[r, sl] = 0.5 * system.params.segments[i].thickness * \
                system.modes[i].shape(0.0, 2)[:, 0]
    return rows


def routes_single(arm: ArmParams, drives=None) -> bool:
    """Whether the arm runs the single link's code path: one segment, no gravity (the single
    link has none), and not under an arm's Feedback (whose outputs are the arm's)."""
    return arm.n_joints == 1 and arm.gravity is None and not is_feedback(drives)


def build_arm_plan(arm: ArmParams, drives, t_end: float, settings: AMMSettings,
                   single_simulate=None) -> AMMArmPlan:
    """Check and build an arm's run (a one-segment arm without gravity: the single link's
    ``single_simulate``, run later)."""
    drives = check_drives(arm, drives)
    if routes_single(arm, drives):
        return AMMArmPlan(arm, drives, t_end, settings, None,
                          single_simulate=single_simulate)
    drives = check_arm_run(arm, drives, t_end, settings)
    system = build_arm_system(arm, settings, prescribed_joints(drives))
    feedback = drives if is_feedback(drives) else None
    if feedback is not None:
        knots, index = _feedback_grid(feedback, settings, t_end)
        zero = np.zeros((len(knots) - 1, arm.n_joints))
        grid = (knots, index, zero, zero.copy())
    else:
        grid = _arm_grid(drives, settings, t_end)
    h, rule = step_from_spectrum(system.eigenvalues(), settings, t_end)
    _check_step_count(_rk4_steps(grid[0], h), h, rule, t_end)
    if len(grid) > 4:
        _motion_tables(grid[0], h, grid[4], arm.n_joints)     # a motion not finite: refused
    _check_truncation_steps(arm, settings, grid[0], h, t_end, system.prescribed)
    return AMMArmPlan(arm, drives, t_end, settings, system, grid, h, rule, feedback=feedback)


def _kernels(system: ArmSystem) -> tuple:
    """(RK4 loop, output rows) for the system: the fast path (:mod:`.arm_fast`, the same
    equations assembled in each link's frame, the same signatures) where it covers the arm
    (rigid joints without friction, none prescribed), else the general kernels of
    :mod:`.arm_kernels`."""
    if arm_fast.covers(system):
        return arm_fast.fast_rk4, arm_fast.fast_rows
    return _arm_rk4, _arm_rows


def _integrate(system: ArmSystem, grid: tuple, h: float, extra: dict | None = None) -> tuple:
    """RK4 on the grid (knots, output index, u_a, slope[, motions]); (Y, U, status, steps),
    and into ``extra`` (if given) each joint's friction torque at the outputs
    ("friction", motor side [N m]) and the friction switches ("events")."""
    knots, index, u_a, slope = grid[:4]
    motions = grid[4] if len(grid) > 4 else (None,) * system.n
    N, n = system.N, system.n
    y = np.zeros(2 * N + 2)
    y[:N] = system.start()
    Y = np.zeros((len(index), 2 * N + 2))
    U = np.zeros((len(index), n))
    FR = np.zeros((len(index), n))
    fst = _rest_friction(n)
    with np.errstate(over="ignore", invalid="ignore"):
        filled, status, steps, events = _kernels(system)[0](
            y, knots, index, u_a, slope, h, *system.kernel_args(), system.rotations,
            system.stiffness, system.damping, *system.joint_args(),
            *_motion_tables(knots, h, motions, n), fst, system.settings.max_events, Y, U, FR)
    if extra is not None:
        extra.update(friction=FR[:filled], events=int(events))
    return Y[:filled], U[:filled], status, steps


def _rest_friction(n: int) -> np.ndarray:
    """The friction state (stick, slip sign, undecided) per joint of an arm at rest: every
    rotor undecided (the first step decides whether it sticks)."""
    fst = np.zeros((n, 3))
    fst[:, 2] = 1.0
    return fst


def _integrate_feedback(system: ArmSystem, grid: tuple, h: float, drive,
                        extra: dict | None = None) -> tuple:
    """RK4 under an arm's sampled controller (zero-order hold), as the single link's
    (:func:`flm_exu.models.amm.feedback._integrate_feedback`): steps end at every sample
    instant t_k; there ``drive.evaluate_joints(t_k, y)`` is called once with the arm's
    outputs of the state reached (:func:`measurement_rows`), and its n torques are held on
    [t_k, t_{k+1}). Returns (Y, U, status, steps, held): ``held`` the torque per knot
    interval (intervals, n) [N m], for a replay."""
    knots, index = grid[:2]
    n, N = system.n, system.N
    t_end = float(knots[-1])
    samples = drive.sample_times(t_end)
    scale = 1e-12 * max(1.0, t_end)
    bounds = np.append(np.searchsorted(knots, samples - scale), len(knots) - 1)
    first = np.searchsorted(index, bounds[:-1], side="right")
    last = np.searchsorted(index, bounds[1:], side="right")
    width = int((last - first).max(initial=0)) + 1
    rows = measurement_rows(system, drive.outputs)
    names = drive.outputs
    y = np.zeros(2 * N + 2)
    y[:N] = system.start()
    Y, U = np.zeros((len(index), 2 * N + 2)), np.zeros((len(index), n))
    FR, FRs = np.zeros((len(index), n)), np.zeros((width, n))
    fst = _rest_friction(n)                 # carried from sample to sample
    events = 0
    Ys, Us = np.zeros((width, 2 * N + 2)), np.zeros((width, n))
    local = np.zeros(width, dtype=np.int64)
    held = np.zeros((len(knots) - 1, n))
    zero = np.zeros((len(knots) - 1, n))
    Y[0] = y
    filled, status, steps = 1, 0, 0
    args = (*system.kernel_args(), system.rotations, system.stiffness, system.damping,
            *system.joint_args())
    pt, pv = np.zeros(2), np.zeros((2, n, 3))        # (no prescribed joint under feedback)
    poff = np.zeros(len(knots), dtype=np.int64)
    rk4 = _kernels(system)[0]
    for k in range(len(samples)):
        a, b = int(bounds[k]), int(bounds[k + 1])
        u = drive.evaluate_joints(float(samples[k]), dict(zip(names, (rows @ y).tolist())), n)
        held[a:b] = u          # (U[0] stays 0: before any sample, as the single link's)
        count = int(last[k] - first[k])
        local[1:count + 1] = index[first[k]:last[k]] - a
        with np.errstate(over="ignore", invalid="ignore"):
            got, status, done, switches = rk4(
                y, knots[a:b + 1], local[:count + 1], held[a:b], zero[a:b], h, *args, pt, pv,
                poff[:b - a + 1], fst, system.settings.max_events - events, Ys, Us, FRs)
        if k == 0:
            FR[0] = FRs[0]
        Y[filled:filled + got - 1] = Ys[1:got]
        U[filled:filled + got - 1] = Us[1:got]
        FR[filled:filled + got - 1] = FRs[1:got]
        filled += got - 1
        steps += done
        events += switches
        if status != 0:
            break
    if extra is not None:
        extra.update(friction=FR[:filled], events=int(events))
    return Y[:filled], U[:filled], status, steps, held


def _tips(system: ArmSystem, Y: np.ndarray) -> list:
    n, m = system.n, system.m
    return [Y[:, n + i * m:n + (i + 1) * m] @ system.tip_value[i] for i in range(n)]


def _collect(plan: AMMArmPlan, Y, U, status, steps, h, kernel: dict | None = None
             ) -> ArmResult:
    """The ArmResult of a run's samples; ``kernel``: what :func:`_integrate` gave besides
    (each joint's friction torque at the samples, the friction switches)."""
    system, settings, arm = plan.system, plan.settings, plan.params
    kernel = kernel or {}
    n, m, N = system.n, system.m, system.N
    knots, index = plan.grid[:2]
    rows = len(Y)
    t = knots[index][:rows]
    Y = np.ascontiguousarray(Y)
    kinetic, potential, end = np.zeros(rows), np.zeros(rows), np.zeros((rows, 2))
    with np.errstate(over="ignore", invalid="ignore"):
        _kernels(system)[1](Y, *system.kernel_args(), system.rotations, kinetic,
                            potential, end, np.zeros((N, N)))
    strain = np.zeros(rows)
    structural = np.zeros(rows)
    tips, stations, shapes, strains = [], [], [], []
    for i, p in enumerate(arm.segments):
        sl = slice(n + i * m, n + (i + 1) * m)
        d = Y[:, sl]
        strain = strain + 0.5 * np.einsum("tk,kl,tl->t", d, system.stiffness[i], d)
        x = default_stations(p.length, settings.n_stations)
        v = system.modes[i].shape(x)
        v[:, 0] = 0.0
        v[:, -1] = system.tip_value[i]
        tip = d @ system.tip_value[i]
        shape = d @ v
        shape[:, -1] = tip
        tips.append(tip)
        stations.append(x)
        shapes.append(shape)
        strains.append(0.5 * p.thickness * (d @ system.modes[i].shape(0.0, 2)[:, 0]))
    q, qd = Y[:, :n], Y[:, N:N + n]
    hub_angle = Y[:, :N] @ system.rows.T
    # each joint's drive coordinate's rate ψ̇ (q̇ at a rigid joint, 0 at a prescribed one)
    cols = system.joint_cols
    drive_rate = np.where(cols >= 0, Y[:, N + np.maximum(cols, 0)], 0.0)
    G, cb = system.joint_par[:, 0], system.joint_par[:, 1]
    bearing = -(G * cb) * drive_rate
    friction = np.asarray(kernel.get("friction", np.zeros((rows, n))))[:rows]
    ok = status == 0
    if status == 2:
        message = (f"more than max_events = {settings.max_events} stick/slip switches: "
                   f"friction chatters; raise AMMSettings.max_events or check the segments' "
                   f"friction_torque")
    else:
        message = ("ok" if ok else "integration failed (non-finite state): the state "
                   "diverged after the last sample returned; " + divergence_advice(settings))
    stats = {"integrator": "rk4", "step": h, "steps": int(steps), "step_rule": plan.rule,
             "n_joints": n, "n_modes": m, "shapes": "clamped",
             "tip_loads": [list(map(float, load)) for load in system.tip_loads]}
    if "events" in kernel:
        stats["events"] = kernel["events"]
    energy = ArmEnergy(kinetic=kinetic, strain=strain, joint=system.joint_energy(Y),
                       dissipated=Y[:, 2 * N], input_work=Y[:, 2 * N + 1], gravity=potential)
    extra = {"hub_angle": hub_angle, "hub_rate": Y[:, N:2 * N] @ system.rows.T,
             "bearing_torque": bearing,
             "friction_torque": friction.copy(),
             "dissipated_structural": structural,
             "modal_coordinates": Y[:, n:n + n * m].copy()}
    if system.n_rotors:
        extra["rotor_angle"] = Y[:, n + n * m:N].copy()     # ψ of the sprung joints [rad]
    # the structural part of the dissipation: ∫ δ̇ᵀ βK δ̇ dt is in E_dissipated; the
    # bearings' and friction's part by the trapezoidal rule on the samples, the rest
    # structural
    if rows > 1:
        p_b = np.sum(G ** 2 * cb * drive_rate ** 2 - G * friction * drive_rate, axis=1)
        bearing_work = np.concatenate([[0.0], np.cumsum(0.5 * (p_b[1:] + p_b[:-1])
                                                        * np.diff(t))])
        extra["dissipated_structural"] = Y[:, 2 * N] - bearing_work
    return ArmResult(model="amm", t=t, joint_angle=q.copy(), joint_rate=qd.copy(),
                     applied_torque=U.copy(), tip_deflection=tips, stations=stations,
                     deflection=shapes, root_strain=strains, end_effector=end,
                     energy=energy, success=ok, message=message, params=arm,
                     settings=settings, drive=drive_records(plan.drive),
                     stats=stats, extra=extra)


def _residual_error(result: ArmResult, settings: AMMSettings) -> float | None:
    """The run's relative energy residual if the step may be to blame (None: a link left
    the deflection range first; inf: diverged)."""
    if not result.success:
        return math.inf
    bound = settings.max_deflection
    if bound is not None:
        for s, tip in zip(result.params.segments, result.tip_deflection):
            if not float(np.max(np.abs(tip), initial=0.0)) <= bound * s.length:
                return None
    value = result.relative_energy_residual
    return value if math.isfinite(value) else math.inf


def run_arm(plan: AMMArmPlan) -> ArmResult:
    """Integrate the plan (the automatic step halved while the energy residual shows a step
    error, as the single link's); a one-segment arm runs the single link."""
    if plan.system is None:
        link, drive = plan.params.segments[0], plan.drive[0]
        plan.single = plan.single_simulate(link, drive, plan.t_end, plan.settings)
        plan.result = single_as_arm(plan.single, plan.params, plan.drive, plan.t_end)
        return plan.result
    system, settings = plan.system, plan.settings
    h = plan.step
    if plan.feedback is not None:
        # the user's controller closes the loop once (a rerun would call it again for the
        # same samples: no step refinement, as the single link's); the companions close
        # it with a fresh copy, or replay the torques held here
        kernel: dict = {}
        Y, U, status, steps, held = _integrate_feedback(system, plan.grid, h, plan.feedback,
                                                        kernel)
        plan.replay_grid = (plan.grid[0], plan.grid[1], held, np.zeros_like(held))
        result = _collect(plan, Y, U, status, steps, h, kernel)
        result.stats["refinements"] = 0
        result.stats["samples"] = int(len(plan.feedback.sample_times(plan.t_end)))
        plan.step_used = h
        plan.result = result
        return result
    kernel: dict = {}
    Y, U, status, steps = _integrate(system, plan.grid, h, kernel)
    result = _collect(plan, Y, U, status, steps, h, kernel)
    refinements = 0
    error = _residual_error(result, settings)
    while (settings.dt is None and refinements < _MAX_REFINEMENTS and error is not None
           and error > _REFINE_TARGET * settings.max_energy_residual
           and _rk4_steps(plan.grid[0], 0.5 * h) <= _MAX_STEPS):
        h, refinements = 0.5 * h, refinements + 1
        del result
        Y, U, status, steps = _integrate(system, plan.grid, h, kernel)
        finer = _collect(plan, Y, U, status, steps, h, kernel)
        finer_error = _residual_error(finer, settings)
        result, improved = finer, finer_error is not None and finer_error < 0.5 * error
        error = finer_error
        if not improved:
            break
    result.stats["refinements"] = refinements
    plan.step_used = h
    plan.result = result
    return result


def single_as_arm(single, arm: ArmParams, drives: tuple, t_end: float) -> ArmResult:
    """A single link's finalized :class:`~flm_exu.results.SimulationResult` as the
    one-segment arm's ArmResult (the same arrays; the applied torque from the drive's table
    on the same knots, as the kernels hold it: the input on the interval ending at each
    sample)."""
    rows = len(single.t)
    t = np.asarray(single.t)
    drive = drives[0]
    settings = single.settings
    from .drives import _knots

    if rows > 1:
        knots, _ = _knots(t_end, settings.output_step, drive)
        u_a, slope = _torque_segments(drive, knots)
        seg = np.clip(np.searchsorted(knots, t, side="left") - 1, 0, len(u_a) - 1)
        applied = u_a[seg] + slope[seg] * (t - knots[seg])
    else:
        applied = np.asarray(drive.torque(t), dtype=float).reshape(rows)
    p = arm.segments[0]
    gravity = np.zeros(rows)          # no gravity: routes_single
    e = single.energy
    energy = ArmEnergy(kinetic=e.kinetic, strain=e.strain, joint=e.joint,
                       dissipated=e.dissipated, input_work=e.input_work, gravity=gravity)
    rate = np.asarray(single.hub_rate)
    friction = np.asarray(single.extra.get("friction_torque", np.zeros(rows)))
    extra = {"hub_angle": np.asarray(single.hub_angle)[:, None],
             "hub_rate": rate[:, None],
             "bearing_torque": (-p.gear_ratio * p.bearing_damping * rate)[:, None],
             "friction_torque": friction[:, None]}
    for key, value in single.extra.items():
        if key not in extra:
            extra[key] = value
    stats = dict(single.stats, n_joints=1, single_link=True)
    return ArmResult(model="amm", t=t, joint_angle=np.asarray(single.hub_angle)[:, None],
                     joint_rate=rate[:, None], applied_torque=np.asarray(applied)[:, None],
                     tip_deflection=[np.asarray(single.tip_deflection)],
                     stations=[np.asarray(single.stations)],
                     deflection=[np.asarray(single.deflection)],
                     root_strain=[np.asarray(single.root_strain)],
                     end_effector=np.asarray(single.tip_position), energy=energy,
                     success=single.success, message=single.message, params=arm,
                     settings=settings, drive=[d.to_dict() for d in drives], stats=stats,
                     extra=extra)


# ------------------------------------------------------------------------ the checks


def _per_link_estimate(plan: AMMArmPlan, name: str, label: str, factor: float,
                       companion_tips, checked_tips=None):
    """A companion check's estimate for ``finalize_arm``: (t, tip, threshold) ->
    CompanionEstimate, each link's tip against the companion's (``companion_tips(rows)`` -> a
    list of tips on the run's grid, at least its first ``rows`` samples: the part checked);
    the link that leaves the bound first decides (its
    error, and ``stats["<name>_worst_link"]``, 1-based), else the largest; per-link errors in
    ``stats["<name>_errors"]``. ``checked_tips(rows)``: the tips compared, if not the run's
    own (the form check's stiffened stand-in)."""
    result = plan.result
    cache: dict = {}

    def tips(rows):
        if "tips" not in cache:
            cache["tips"] = companion_tips(rows)
        return cache["tips"]

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        rows = len(t)
        angles = np.asarray(result.extra["hub_angle"])[:rows]
        found, errors = [], []
        checked = result.tip_deflection if checked_tips is None else checked_tips(rows)
        for i, s in enumerate(plan.params.segments):
            tip = np.asarray(checked[i])[:rows]
            if len(tip) < rows or not np.all(np.isfinite(tip)):
                return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                         f"not estimated: {label} has no finite history of "
                                         f"link {i + 1}", 0.0)
            travel = s.length * float(np.max(np.abs(angles[:, i] - angles[0, i]), initial=0.0))
            if float(np.max(np.abs(tip), initial=0.0)) <= _NEGLIGIBLE_TIP * travel:
                errors.append(None)             # a stiff link: nothing to decide
                continue

            def run(i=i) -> CompanionRun:
                # a diverged companion ends early: the shell says so
                return CompanionRun(tip=np.asarray(tips(rows)[i])[:rows])

            one = companion_estimate(t, tip, threshold, run, label, factor=factor,
                                     start=start)
            what = f"tip_deflection_{i + 1}"
            # joint i's angle (its travel) and rate against the companion's too: joint i + 1
            # turns with link i's tip slope, which converges slower in the modes than the
            # tip (the adversarial tester's sprung, geared arm: its tips within 0.07 at 4
            # modes, joint_rate_2 0.19 of its peak off)
            joints = getattr(companion_tips, "joints", None)
            if joints is not None and not math.isnan(one.relative_error):
                tips(rows)
                for output, mine, theirs in _joint_histories(result, joints, i, rows):
                    other = companion_estimate(
                        t, mine, threshold,
                        lambda theirs=theirs: CompanionRun(tip=theirs), label,
                        factor=factor, start=start)
                    if _decides_before(other, one):
                        one, what = other._replace(decided_by=output), output
            result.stats[f"{name}_output_{i + 1}"] = what
            found.append((i, one))
            errors.append(one.relative_error)
        result.stats[f"{name}_errors"] = errors
        return worst_link_estimate(found, start, result.stats, name)

    return estimate


def _joint_histories(result, joints, i: int, rows: int):
    """(output name, the run's history, the companion's) of joint i's travel q − q(0) and
    rate, for the per-link comparison; a joint that does not move (travel and rate below
    1e-9 rad, rad/s: a prescribed or locked one) is left out."""
    angles, rates = joints()
    out = []
    q, c = np.asarray(result.joint_angle)[:rows, i], np.asarray(angles)[:rows, i]
    if len(c) == len(q) == rows:
        if np.max(np.abs(q - q[0]), initial=0.0) > 1e-9:
            out.append((f"joint_angle_{i + 1}", q - q[0], c - c[0]))
        w, cw = np.asarray(result.joint_rate)[:rows, i], np.asarray(rates)[:rows, i]
        if np.max(np.abs(w), initial=0.0) > 1e-9:
            out.append((f"joint_rate_{i + 1}", w, cw))
    return out


def _decides_before(other, one) -> bool:
    """Whether the estimate ``other`` decides over ``one`` (the same link's): it leaves the
    bound earlier, or neither leaves it and its error is larger (nan decides)."""
    if other.first_time is not None:
        return one.first_time is None or other.first_time < one.first_time
    if one.first_time is not None:
        return False
    return not other.relative_error <= one.relative_error


def _grid_until(grid: tuple, rows: int | None) -> tuple:
    """The grid (knots, output index, ...) up to its output sample ``rows`` − 1 (None or
    all rows: the grid itself); the knot tables after it (u_a, slope) cut alike."""
    knots, index = grid[0], grid[1]
    if rows is None or rows >= len(index) or rows < 1:
        return grid
    last = int(index[rows - 1])
    if last < 1:
        return grid
    # (a prescribed grid's motions, grid[4], are functions of time: kept whole)
    return (knots[:last + 1], index[:rows]) + tuple(table[:last] for table in grid[2:4]) \
        + tuple(grid[4:])


def _companion_tips(plan: AMMArmPlan, settings: AMMSettings):
    """``tips(rows)`` of a companion arm with ``settings`` on the run's grid, with the run's
    step or the companion's stability limit if smaller, as far as the run's first ``rows``
    samples (the part checked: a run cut early by the deflection range or an earlier check
    needs no more of its companion, whose first rows do not depend on what follows, the
    steps being cut per knot interval)."""
    h_run = plan.step_used or plan.step

    def tips(rows=None):
        # the same joints: springs, friction and the prescribed ones (the grid's motions)
        other = build_arm_system(plan.params, settings, plan.system.prescribed)
        lam = float(np.max(np.abs(other.eigenvalues())))
        h = min(h_run, plan.settings.step_safety / lam) if lam > 0 else h_run
        if plan.feedback is not None:
            # the same loop with a controller that starts anew (Feedback.fresh: the
            # companion sees how the loop answers its own error), or where the controller
            # cannot run again the torques the run held
            fresh = plan.feedback.fresh()
            if fresh is not None:
                Y = _integrate_feedback(other, _grid_until(plan.grid, rows), h, fresh)[0]
            else:
                Y = _integrate(other, _grid_until(plan.replay_grid, rows), h)[0]
        else:
            Y, _, _, _ = _integrate(other, _grid_until(plan.grid, rows), h)
        state["joints"] = (Y[:, :plan.system.n], Y[:, other.N:other.N + plan.system.n])
        return _tips(other, Y)

    state: dict = {}
    # the companion's joint angles and rates, once tips() has run (the joint comparison)
    tips.joints = lambda: state["joints"]
    return tips


def _truncation_settings(settings: AMMSettings, more: int) -> AMMSettings:
    """The truncation companion arm's settings: ``more`` modes per link, its own step, no
    checks of its own."""
    return replace(settings, n_modes=more, dt=None, max_truncation_error=None,
                   max_form_error=None, max_stiffening_error=None, max_deflection=None)


def _check_truncation_steps(arm: ArmParams, settings: AMMSettings, knots, h: float,
                            t_end: float, prescribed: tuple = ()) -> None:
    """Refuse, before anything is solved, a run whose truncation companion arm would take
    more than the RK4 step limit (the run's own is :func:`_check_step_count`'s): its higher
    modes set its step (the Quanser arm's stiff steel strips with ζ₁ = 0.11: the 8-mode
    companion's Kelvin–Voigt eigenvalue −β ω₈² of 3.8e6 1/s, a step of 1.3e-7 s, 7.6e6
    steps and ~6 min a simulated second)."""
    if settings.max_truncation_error is None:
        return
    more = _truncation_modes(settings.n_modes)
    if more <= settings.n_modes:
        return
    other = build_arm_system(arm, _truncation_settings(settings, more), prescribed)
    lam = float(np.max(np.abs(other.eigenvalues())))
    hc = min(h, settings.step_safety / lam) if lam > 0 else h
    steps = _rk4_steps(knots, hc)
    if steps > _MAX_STEPS:
        raise ValueError(
            f"AMMSettings.max_truncation_error: the truncation check's companion arm "
            f"({more} modes per link) needs {steps:.3g} RK4 steps of {hc:.3g} s (its highest "
            f"mode's |lambda| = {lam:.4g} 1/s) for t_end = {t_end:g} s, more than the limit "
            f"of {_MAX_STEPS:.0e}; use fewer AMMSettings.n_modes, a shorter t_end, the "
            f"'ancf' model, or max_truncation_error=None to accept the truncation unchecked")


def _truncation_estimate(plan: AMMArmPlan, more: int):
    """The truncation check: each link's tip against a companion arm of ``more`` modes per
    link (bound 4d/3, as the single link's)."""
    companion = _truncation_settings(plan.settings, more)
    return _per_link_estimate(plan, "truncation", f"the {more}-mode companion arm", 4.0 / 3.0,
                              _companion_tips(plan, companion))


def _stiffening_estimate(plan: AMMArmPlan):
    """The stiffening check of an arm without geometric stiffening: each link's tip against
    the stiffened companion arm (same modes, grid and step). Never skipped on a first-order
    estimate as the single link's is: in a chain the axial loads also come from the joints'
    accelerations and gravity, which the spin alone does not measure (a stiff link, whose
    tip is negligible, is not checked, as in the truncation check)."""
    stiffened = replace(plan.settings, geometric_stiffening=True, max_truncation_error=None,
                        max_form_error=None,
                        max_stiffening_error=None, max_deflection=None)
    return _per_link_estimate(plan, "stiffening", "the stiffened companion arm", 1.0,
                              _companion_tips(plan, stiffened))


#: elements per link of the form check's geometrically exact companion arm (as the single
#: link's, flm_exu.models.amm.checks._FORM_ELEMENTS)
_FORM_ELEMENTS = 8


def _form_estimate(plan: AMMArmPlan):
    """The model-form check of an arm (see ``AMMSettings.max_form_error``): each link's
    a-priori bound (:func:`flm_exu.models.amm.checks.ring_bound`, with the arm's first
    flexible frequency at its configuration) decides where every link's is within the bound;
    beyond, each link's tip against the geometrically exact ``ancf`` arm's (8 elements a
    link; under feedback the same loop, or the torques the run held)."""
    from .checks import carried_mass_ratio, exact_companion_step, ring_bound, staircase

    result, arm = plan.result, plan.params
    threshold = plan.settings.max_form_error

    def companion_tips(rows=None):
        # (the whole run: the ANCF companion's step depends on the run's length)
        from ..registry import get_model

        drive = plan.drive
        if plan.feedback is not None:
            drive = plan.feedback.fresh()
            if drive is None:
                knots, _, held, _ = plan.replay_grid
                drive = tuple(staircase(knots, held[:, j]) for j in range(arm.n_joints))
        f1 = float(arm_frequencies(arm, 1)[0])
        zeta = min(float(s.damping_ratio) for s in arm.segments)
        if plan.feedback is not None and not isinstance(drive, tuple):
            grid_drive = drive
        else:
            # a prescribed joint's breakpoints must lie on the ANCF's step grid
            grid_drive = next((d for d in drive if d.prescribed), drive[0])
        dt = exact_companion_step(f1, zeta, grid_drive, plan.t_end, threshold)
        exact = get_model("ancf").simulate(arm, drive, plan.t_end, dict(
            n_elements=_FORM_ELEMENTS, dt=dt, max_mesh_error=None, max_step_error=None,
            # (the step is phase-limited above, on the arm's own first frequency)
            max_phase_error=None, output_step=max(plan.settings.output_step, dt)))
        t = np.asarray(result.t, dtype=float)
        te = np.asarray(exact.t, dtype=float)
        rows = int(np.searchsorted(t, te[-1] * (1 + 1e-12), side="right"))
        return [np.interp(t[:rows], te, np.asarray(exact.tip_deflection[i]))
                for i in range(arm.n_joints)]

    stand_in = None
    if not plan.settings.geometric_stiffening:
        # the stiffened companion arm stands for a run without the stiffening (as the
        # single link's form check: the missing stiffening is the stiffening check's)
        stand_in = _companion_tips(plan, replace(
            plan.settings, geometric_stiffening=True, max_truncation_error=None,
            max_form_error=None, max_stiffening_error=None, max_deflection=None))
    compare = _per_link_estimate(plan, "form", "the geometrically exact companion arm "
                                 f"({_FORM_ELEMENTS} ANCF elements a link)", 1.0,
                                 companion_tips, stand_in)

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        f1 = float(arm_frequencies(arm, 1)[0])
        # each link carries its tip body and everything beyond it
        masses = [s.link_mass + s.payload_mass for s in arm.segments]
        bounds = [ring_bound(t, np.asarray(result.tip_deflection[i])[:len(t)], s.length, f1,
                             carried_mass_ratio(s, sum(masses[i + 1:])))
                  for i, s in enumerate(arm.segments)]
        result.stats["form_bounds"] = bounds
        if max(bounds) <= min(threshold, 0.1):     # (as the single link's: _FORM_DEFAULT)
            return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                     f"skipped: the links' a-priori bounds "
                                     f"{', '.join(f'{b:.3g}' for b in bounds)} <= "
                                     f"{min(threshold, 0.1):g}")
        return compare(t, tip, threshold)

    return estimate


def arm_validity_limits(plan: AMMArmPlan) -> ValidityLimits:
    """The range of an arm's run: the deflection range per link, the truncation companion
    (``max_truncation_error``), the energy balance (a one-segment arm: none left, the single
    link's checks ran)."""
    settings = plan.settings
    if plan.system is None:
        return ValidityLimits(max_deflection=None, max_energy_residual=None, owner="AMMSettings",
                              range_advice="", residual_advice="", divergence_advice="")
    companions = ()
    if settings.max_stiffening_error is not None and not settings.geometric_stiffening:
        companions += (CompanionCheck(
            "stiffening", settings.max_stiffening_error, _stiffening_estimate(plan),
            "from the missing centrifugal stiffening (estimate: each link's tip against the "
            "stiffened companion arm)", "AMMSettings.max_stiffening_error",
            "the links turn fast enough for the centrifugal stiffening to matter; set "
            "AMMSettings.geometric_stiffening=True (or use the 'ancf' model), or "
            "max_stiffening_error=None to accept the linear result"),)
    if settings.max_truncation_error is not None:
        more = _truncation_modes(settings.n_modes)
        if more > settings.n_modes:
            companions += (CompanionCheck(
                "truncation", settings.max_truncation_error, _truncation_estimate(plan, more),
                f"from the mode truncation (estimate: each link's tip "
                f"against a companion arm of {more} modes per link)",
                "AMMSettings.max_truncation_error",
                f"{settings.n_modes} modes per link do not resolve this run; raise "
                f"AMMSettings.n_modes (e.g. to {more}), or set max_truncation_error=None to "
                f"accept the truncation"),)
    if settings.max_form_error is not None:
        companions += (CompanionCheck(
            "form", settings.max_form_error, _form_estimate(plan),
            "from the model's small-deformation form (estimate: each link's tip against the "
            "geometrically exact ancf companion arm)", "AMMSettings.max_form_error",
            "the links deflect too far, for too many cycles, for the assumed-modes equations "
            "(linear in the deformation); use the 'ancf' model, or set max_form_error=None "
            "to accept the AMM's result"),)
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual,
        owner="AMMSettings",
        range_advice="use the 'ancf' model for large deflection",
        residual_advice=("use a smaller AMMSettings.dt (or dt=None: the automatic step is "
                         "refined until the residual is below a tenth of the bound)"),
        divergence_advice=divergence_advice(settings), companions=companions)


def arm_frequencies(arm: ArmParams, n: int, settings: AMMSettings | None = None
                    ) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the AMM arm linearised about its
    ``joint_angles`` (undeformed, at rest), joints free, gravity and damping left out."""
    # without settings n modes per link, enough for n frequencies (as the single link's)
    settings = AMMSettings(n_modes=min(n, 40)) if settings is None else settings
    system = build_arm_system(arm.replace(gravity=None), settings)
    M, _, K = system.linear_matrices()
    from scipy.linalg import eigh

    omega2 = eigh(K, M, eigvals_only=True)[arm.n_joints:]    # the n free joints' zeros
    if len(omega2) < n:
        raise ValueError(f"the amm arm with AMMSettings.n_modes = {settings.n_modes} has "
                         f"{len(omega2)} flexible frequencies; ask for n <= {len(omega2)} or "
                         f"raise n_modes")
    return np.sqrt(np.clip(omega2[:n], 0.0, None)) / (2 * np.pi)


def memory_estimate(arm: ArmParams, drives, t_end: float, settings: AMMSettings) -> int:
    """Bytes of an arm run's arrays at their peak (the states and the histories at the
    output samples; twice for the truncation companion)."""
    n, m = arm.n_joints, settings.n_modes
    N = n + n * m
    samples = math.floor(t_end / settings.output_step + 1e-9) + 2
    N += sum(not s.rigid_joint for s in arm.segments)       # the sprung joints' rotors
    per_sample = 2 * (2 * N + 2) + 5 * n + 10 + n * (2 * settings.n_stations + 3)
    return int(8 * samples * per_sample)
