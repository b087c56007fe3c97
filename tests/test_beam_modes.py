"""Tests of flm_exu.models.beam_modes against physical reference values (sources beside each value)."""
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.optimize import brentq

from flm_exu.models.beam_modes import (BeamProblem, frequency_determinant, kelvin_voigt_coefficient,
                                modal_integrals, solve_modes)

# Paper Table I link (docs/design.md, "Reference values"): L, E, I, rho, A and the hub inertia.
L = 0.9
EI = 71e9 * 5.253e-11
RHO_A = 2710.0 * 0.0032 * 0.019
J_HUB = 5.8598e-4
HUB = BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB)
CLAMPED = BeamProblem(L, EI, RHO_A, root="clamped")
SPRING = BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, joint_stiffness=100.0, rotor_inertia=1e-4,
                     tip_mass=0.05, tip_inertia=1e-5)


def fe_frequencies(pb: BeamProblem, n: int, n_elements: int) -> np.ndarray:
    """Independent Hermite-cubic beam FE (consistent mass), first n flexible frequencies [rad/s].

    Dofs (w, h w') per node (rotations times the element length h, so that all dofs have one
    scale); hub, rotor angle (times h) and payload are lumped dofs. Discretisation error of
    omega ~ 7e-4 (beta h)^4 relative (h^4 convergence of this element): < 5e-7 for beta L < 16
    with 100 elements, < 8e-7 at beta L = 37 with 200. Eigensolver round-off ~ eps omega_max^2 /
    omega^2: measured < 3e-7 with 100 elements, < 2e-6 with 200 (lowest modes).
    """
    h = pb.length / n_elements
    ke = pb.bending_stiffness / h**3 * np.array(
        [[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]])
    me = pb.mass_per_length * h / 420 * np.array(
        [[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22], [-13, -3, -22, 4]])
    nb = 2 * (n_elements + 1)
    spring = pb.root == "hub" and pb.joint_stiffness is not None
    K, M = np.zeros((nb + spring,) * 2), np.zeros((nb + spring,) * 2)
    for e in range(n_elements):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += ke
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += me
    M[nb - 2, nb - 2] += pb.tip_mass
    M[nb - 1, nb - 1] += pb.tip_inertia / h**2
    if pb.root == "clamped":
        keep, rigid = np.arange(2, nb), 0
    else:
        M[1, 1] += pb.hub_inertia / h**2
        if spring:
            M[nb, nb] = pb.rotor_inertia / h**2
            K[np.ix_([1, nb], [1, nb])] += pb.joint_stiffness / h**2 * np.array([[1, -1], [-1, 1]])
        keep, rigid = np.arange(1, nb + spring), 1
    ev = eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    return np.sqrt(np.abs(ev[rigid:rigid + n]))


def gauss(n_panels=200, order=10):
    """Composite Gauss–Legendre rule on [0, L] (independent of the module's)."""
    t, w = np.polynomial.legendre.leggauss(order)
    h = L / n_panels
    return ((np.arange(n_panels)[:, None] + (t + 1) / 2) * h).ravel(), np.tile(w * h / 2, n_panels)


# --- frequencies ------------------------------------------------------------------------------

def test_hub_reference_frequencies():
    # docs/design.md "Reference values": 13.391, 35.316, 65.209, 116.564 Hz (quoted to 5 digits).
    f = solve_modes(HUB, 4).frequency_hz
    assert f == pytest.approx([13.391, 35.316, 65.209, 116.564], abs=5e-4)


def test_hub_frequency_equation():
    # (J_h beta^3/rhoA)(1 + cos bL cosh bL) + (sin bL cosh bL - cos bL sinh bL) = 0, solved here.
    j = J_HUB / (RHO_A * L**3)
    eq = lambda lam: j * lam**3 * (1 + np.cos(lam) * np.cosh(lam)) + (
        np.sin(lam) * np.cosh(lam) - np.cos(lam) * np.sinh(lam))
    ref = [brentq(eq, a, a + 2.0, xtol=1e-14) for a in (3.0, 5.5, 7.5, 10.5)]
    assert solve_modes(HUB, 4).beta * L == pytest.approx(ref, rel=1e-11)


def test_clamped_free():
    modes = solve_modes(CLAMPED, 3)
    # docs/design.md: 3.287, 20.598, 57.676 Hz, the roots 3.28687, 20.59845, 57.67626 Hz
    # rounded to 1 mHz (from beta L below);
    # Blevins, Formulas for Natural Frequency and Mode Shape, Table 8-1 (clamped-free):
    # beta L = 1.8751, 4.6941, 7.8548.
    assert modes.frequency_hz == pytest.approx([3.287, 20.598, 57.676], abs=5e-4)
    assert modes.beta * L == pytest.approx([1.87510, 4.69409, 7.85476], abs=5e-6)


def test_hub_limits():
    # J_h = 0: pinned-free, tan bL = tanh bL (Blevins Table 8-1): beta L = 3.9266, 7.0686.
    pinned = solve_modes(BeamProblem(L, EI, RHO_A, hub_inertia=0.0), 2)
    assert pinned.beta * L == pytest.approx([3.92660, 7.06858], abs=5e-6)
    # J_h -> infinity: clamped-free (the hub no longer turns).
    heavy = solve_modes(BeamProblem(L, EI, RHO_A, hub_inertia=1e4), 3)
    assert heavy.beta == pytest.approx(solve_modes(CLAMPED, 3).beta, rel=1e-6)


@pytest.mark.parametrize("pb", [
    BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, tip_mass=0.05, tip_inertia=1e-5),
    BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, tip_mass=0.2, tip_inertia=1e-5),
    BeamProblem(L, EI, RHO_A, root="clamped", tip_mass=0.2, tip_inertia=1e-5),
    SPRING,
    BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, joint_stiffness=100.0, rotor_inertia=1e-4),
], ids=["hub-mp0.05", "hub-mp0.2", "clamped-mp0.2", "spring-mp0.05", "spring"])
def test_against_fe(pb):
    # 100 Hermite elements, beta L < 16: discretisation + round-off < 1e-6 (see fe_frequencies).
    assert solve_modes(pb, 5).omega == pytest.approx(fe_frequencies(pb, 5, 100), rel=1e-6)


def test_many_roots_clamped():
    # Clamped-free: 1 + cos bL cosh bL = 0, written as cos bL + 1/cosh bL = 0 to avoid overflow.
    eq = lambda lam: np.cos(lam) + 1 / np.cosh(lam)
    ref = [brentq(eq, (i - 1) * np.pi, i * np.pi, xtol=1e-14) for i in range(1, 13)]
    assert solve_modes(CLAMPED, 12).beta * L == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("pb", [HUB, SPRING], ids=["hub", "spring"])
def test_many_roots_no_missed_or_spurious(pb):
    modes = solve_modes(pb, 12)
    # The first 12 FE roots pair one to one (200 elements: error < 3e-6, see fe_frequencies);
    # a missed or spurious root would shift the pairing by a whole gap (> 5 %).
    assert np.all(np.diff(modes.omega) > 0)
    assert modes.omega == pytest.approx(fe_frequencies(pb, 12, 200), rel=3e-6)
    assert np.abs(frequency_determinant(pb, modes.beta)).max() < 1e-12


def test_determinant_bounded_for_high_modes():
    beta = np.linspace(0.1, 300.0, 2001) / L
    d = frequency_determinant(SPRING, beta)
    assert np.all(np.isfinite(d)) and np.abs(d).max() < 10.0
    assert isinstance(frequency_determinant(HUB, 4.0), float)


# --- shapes -----------------------------------------------------------------------------------

def weighted_gram(modes):
    """The system's mass inner product, evaluated here from shape() and rotor_amplitude."""
    pb = modes.problem
    x, w = gauss()
    ws = modes.shape(x)
    tip, slope = modes.shape(L)[:, 0], modes.shape(L, 1)[:, 0]
    g = pb.mass_per_length * (ws * w) @ ws.T + pb.tip_mass * np.outer(tip, tip) \
        + pb.tip_inertia * np.outer(slope, slope)
    if pb.root == "hub":
        g += pb.hub_inertia * np.outer(modes.root_slope, modes.root_slope) \
            + pb.rotor_inertia * np.outer(modes.rotor_amplitude, modes.rotor_amplitude)
    return g


@pytest.mark.parametrize("pb", [
    HUB, CLAMPED, SPRING,
    BeamProblem(L, EI, RHO_A, root="clamped", tip_mass=0.2, tip_inertia=1e-5),
    BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, tip_mass=0.2, tip_inertia=1e-5),
], ids=["hub", "clamped", "spring", "clamped-payload", "hub-payload"])
def test_mass_orthonormal_and_boundary_conditions(pb):
    modes = solve_modes(pb, 8)
    assert weighted_gram(modes) == pytest.approx(np.eye(8), abs=1e-10)
    w2 = modes.omega**2
    at = lambda x, k: modes.shape(x, k)[:, 0]
    scale = EI * np.abs(modes.shape(np.linspace(0, L, 101), 2)).max()  # largest moment
    # Tip: EI w''(L) = J_p w^2 w'(L), EI w'''(L) = -m_p w^2 w(L) (variational boundary terms).
    assert EI * at(L, 2) - pb.tip_inertia * w2 * at(L, 1) == pytest.approx(0, abs=1e-9 * scale)
    assert EI * at(L, 3) + pb.tip_mass * w2 * at(L, 0) == pytest.approx(
        0, abs=1e-9 * scale * modes.beta.max())
    assert at(0.0, 0) == pytest.approx(0, abs=1e-12)
    if pb.root == "clamped":
        assert at(0.0, 1) == pytest.approx(0, abs=1e-12)
        assert np.all(modes.rotor_amplitude == 0) and np.all(modes.root_slope == 0)
        return
    theta, alpha = modes.root_slope, modes.rotor_amplitude
    if pb.joint_stiffness is None:
        assert alpha == pytest.approx(theta, rel=1e-14)
        torque = np.zeros_like(theta)
    else:
        # Rotor: -J_r w^2 alpha + K (alpha - theta) = 0.
        K = pb.joint_stiffness
        assert -pb.rotor_inertia * w2 * alpha + K * (alpha - theta) == pytest.approx(
            0, abs=1e-9 * K * np.abs(alpha).max())
        torque = K * (alpha - theta)
    # Hub: J_h theta'' = EI w''(0) + K (alpha - theta).
    assert -pb.hub_inertia * w2 * theta - EI * at(0.0, 2) - torque == pytest.approx(
        0, abs=1e-9 * scale)


def test_frame_shape():
    modes = solve_modes(SPRING, 4)
    x = np.linspace(0, L, 7)
    assert modes.frame_shape(0.0) == pytest.approx(0, abs=1e-13)
    assert modes.frame_shape(0.0, 1) == pytest.approx(0, abs=1e-13)
    assert modes.frame_shape(x) == pytest.approx(modes.shape(x) - np.outer(modes.root_slope, x))
    assert modes.frame_shape(x, 2) == pytest.approx(modes.shape(x, 2))
    clamped = solve_modes(CLAMPED, 3)
    assert np.array_equal(clamped.frame_shape(x, 1), clamped.shape(x, 1))


def test_deterministic_signs():
    pb = BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, tip_mass=0.05)
    first = solve_modes(pb, 6).coefficients.copy()
    solve_modes.cache_clear()
    second = solve_modes(pb, 6)
    assert np.array_equal(first, second.coefficients)
    assert np.all(second.shape(L)[:, 0] > 0)


# --- modal integrals --------------------------------------------------------------------------

def test_clamped_modal_integrals_diagonal():
    pb = BeamProblem(L, EI, RHO_A, root="clamped", tip_mass=0.05, tip_inertia=1e-5)
    modes = solve_modes(pb, 10)
    mi = modal_integrals(modes)
    assert mi.mass == pytest.approx(np.eye(10), abs=1e-12)
    assert mi.stiffness / np.outer(modes.omega, modes.omega) == pytest.approx(np.eye(10), abs=1e-12)
    assert mi.link_inertia == pytest.approx(RHO_A * L**3 / 3 + 0.05 * L**2 + 1e-5, rel=1e-15)


@pytest.mark.parametrize("tip", [(0.0, 0.0), (0.2, 1e-5)], ids=["bare", "payload"])
def test_hub_modes_reproduce_frequencies_in_amm(tip):
    # w = x theta + sum v_i q_i: the rigid-joint AMM with the exact hub modes spans the exact
    # eigenvectors, so its eigenvalues are the exact omega_i (and 0 for the rigid mode).
    pb = BeamProblem(L, EI, RHO_A, hub_inertia=J_HUB, tip_mass=tip[0], tip_inertia=tip[1])
    n = 8
    modes = solve_modes(pb, n)
    mi = modal_integrals(modes)
    M = np.block([[np.array([[J_HUB + mi.link_inertia]]), mi.coupling[None, :]],
                  [mi.coupling[:, None], mi.mass]])
    K = np.zeros((n + 1, n + 1))
    K[1:, 1:] = mi.stiffness
    ev = eigh(K, M, eigvals_only=True)
    assert np.sqrt(ev[1:]) == pytest.approx(modes.omega, rel=1e-10)
    assert abs(ev[0]) < 1e-10 * ev[1]


def test_modal_integrals_definitions():
    modes = solve_modes(SPRING, 4)
    mi = modal_integrals(modes)
    x, w = gauss()
    v, dv = modes.frame_shape(x), modes.frame_shape(x, 1)
    mp, jp = SPRING.tip_mass, SPRING.tip_inertia
    assert mi.tip_value == pytest.approx(modes.frame_shape(L)[:, 0], rel=1e-14)
    assert mi.tip_slope == pytest.approx(modes.frame_shape(L, 1)[:, 0], rel=1e-14)
    assert mi.coupling == pytest.approx(RHO_A * v @ (w * x) + mp * L * mi.tip_value
                                        + jp * mi.tip_slope, rel=1e-12)
    assert mi.mass - mi.mass_centrifugal == pytest.approx(np.outer(mi.tip_slope, mi.tip_slope) * jp)
    N = RHO_A * (L**2 - x**2) / 2 + mp * L
    assert mi.geometric_stiffness == pytest.approx((dv * w * N) @ dv.T, rel=1e-12)


# --- parameters and input validation ----------------------------------------------------------

def link(**kw):
    base = dict(length=L, bending_stiffness=EI, mass_per_length=RHO_A, hub_inertia=J_HUB,
                reflected_rotor_inertia=2e-4, joint_stiffness=None, payload_mass=0.05,
                payload_inertia=1e-5, damping_ratio=0.02)
    return SimpleNamespace(**{**base, **kw})


def test_from_params_and_kelvin_voigt():
    rigid = BeamProblem.from_params(link())
    assert rigid.hub_inertia == pytest.approx(J_HUB + 2e-4) and rigid.rotor_inertia == 0.0
    flexible = BeamProblem.from_params(link(joint_stiffness=100.0), root="clamped")
    assert (flexible.hub_inertia, flexible.rotor_inertia, flexible.joint_stiffness) == (
        J_HUB, 2e-4, 100.0)
    # zeta_i = beta omega_i / 2 for stiffness-proportional damping: beta = 2 zeta / omega_1.
    assert kelvin_voigt_coefficient(link()) == pytest.approx(
        0.04 / solve_modes(rigid, 1).omega[0], rel=1e-15)


@pytest.mark.parametrize("kw, field", [
    (dict(length=0.0), "length"),
    (dict(bending_stiffness=-1.0), "bending_stiffness"),
    (dict(mass_per_length=float("nan")), "mass_per_length"),
    (dict(root="pinned"), "root"),
    (dict(hub_inertia=-1e-3), "hub_inertia"),
    (dict(tip_mass=-0.1), "tip_mass"),
    (dict(tip_inertia="a lot"), "tip_inertia"),
    (dict(joint_stiffness=0.0, rotor_inertia=1e-4), "joint_stiffness"),
    (dict(joint_stiffness=100.0), "rotor_inertia"),
    (dict(rotor_inertia=1e-4), "rotor_inertia"),
])
def test_bad_input(kw, field):
    args = {**dict(length=L, bending_stiffness=EI, mass_per_length=RHO_A), **kw}
    with pytest.raises(ValueError, match=field):
        BeamProblem(**args)


@pytest.mark.parametrize("n", [0, 2.0, True])
def test_bad_mode_count(n):
    with pytest.raises(ValueError, match="n must be"):
        solve_modes(HUB, n)
