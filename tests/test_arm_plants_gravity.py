"""Linear plants of the ``ancf`` and ``cms`` arms under gravity (flm_exu.models.ancf.arm_plant,
.cms.arm_plant, .exudyn_adapter.linear: the static equilibrium held by the joint torques and
the tangent with the constraint forces' stiffness): physics, not snapshots.

References, each beside its test: the compound pendulum's ω² = m g d / J_O (a stiff link
hanging from a free hub; upright, the same pair on the real axis); the rigid chain's gravity
torques g(q) (flm_exu.arm.rigid_dynamics, Lagrange's equations); the Euler–Bernoulli
cantilever's tip sag q L⁴/(8EI) + P L³/(3EI) and clamp moment q L²/2 + P L; the cubic
Hermite element's end moment, the exact one less the element's fixed-end moment q lₑ²/12;
the ``amm`` arm's plant under gravity (tests/test_arm_control.py holds it to these closed
forms), with its geometric stiffening for the ANCF (whose cables carry gravity's prestress)
and without for the CMS (a reduced body linear in its deformation has none); the nonlinear
ANCF arm's own free oscillation about the equilibrium.

Tolerances come from the discretisation: the ANCF's round-off floor on a small eigenvalue
is ε ω_max² (its cables' axial stiffness: a stiff link's pendulum pole on 4 elements 7e-7,
on 16 elements 4e-5); the coarse CMS mesh (L/16 bricks, 4 modes a link, ν = 0) puts the
flexible frequencies +5e-4 … +6.5e-3 above the 8-mode ``amm`` arm's (tests/test_arm_cms.py)
and its solid has the section's rotary inertia, which the rod's J leaves out (−2e-6 on the
pendulum); the generalized-α step's period error (ω dt)²/12.
"""

import math

import numpy as np
import pytest

from flm_exu import LinkParams, TabulatedTorque, linearize, simulate
from flm_exu.arm import ArmParams, rigid_dynamics
from flm_exu.control import arm_equilibrium

pytest.importorskip("exudyn")

LINK = LinkParams.from_preset("paper_table1")
G = 9.81
#: the coarse CMS mesh of tests/test_arm_cms_control.py (16 bricks along 0.6 m, a beam: ν = 0)
COARSE = dict(mesh_size=0.0375, n_modes=4, poisson_ratio=0.0)
#: a stiff 0.3 m link (E × 100) with a tip body: its pendulum is the rigid one to 4e-8
#: (the amm arm, tests/test_arm_control.py)
STIFF = LINK.replace(youngs_modulus=LINK.youngs_modulus * 100, length=0.3, payload_mass=0.1,
                     payload_inertia=1e-5, damping_ratio=0.0)


@pytest.fixture(scope="module", autouse=True)
def session_cache(tmp_path_factory):
    import os

    old = os.environ.get("FLM_EXU_CACHE")
    os.environ["FLM_EXU_CACHE"] = str(tmp_path_factory.mktemp("arm_plants_gravity_cache"))
    yield
    if old is None:
        del os.environ["FLM_EXU_CACHE"]
    else:
        os.environ["FLM_EXU_CACHE"] = old


def settings_of(model):
    return dict(n_elements=4) if model == "ancf" else COARSE


def two_links(angles, factor=1.0, offset=0.0, gravity=G):
    """tests/test_arm_control.py's two-link arm (the housing's offset for the ancf only: the
    cms refuses an offset payload under gravity), undamped, E × ``factor``."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4, payload_offset=offset,
                      damping_ratio=0.0)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4, damping_ratio=0.0)
    s1, s2 = (s.replace(youngs_modulus=s.youngs_modulus * factor) for s in (s1, s2))
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


def frequencies(plant):
    """Undamped frequencies [Hz] of an undamped plant's poles (±iω or ±σ), ascending."""
    return np.sort(np.abs(np.asarray(plant.poles())))[::2] / (2 * np.pi)


# ------------------------------------------------------------------ the pendulum
@pytest.mark.parametrize("model, offset, rtol", [
    # ancf: measured +7e-7 hanging, -1e-6 upright (round-off ε ω_max², the cables' axial
    # stiffness); cms: -2.0e-6 / -1.9e-6 (the solid's section rotary inertia ρ A t²/12 L,
    # -1.7e-6 of the rod's J, and the coarse mesh)
    ("ancf", 0.02, 5e-6),
    ("cms", 0.0, 5e-6),
])
def test_a_hanging_stiff_link_is_the_rigid_pendulum_and_an_upright_one_falls(model, offset,
                                                                              rtol):
    # compound pendulum about the free hub: ω² = m g d / J_O, J_O = I_h + ρAL³/3 + I_p +
    # m_p (L + e)² (LinkParams.rigid_inertia), m d = ρAL²/2 + m_p (L + e); upright, the
    # same pair is ±√(m g d / J_O) on the real axis (it falls)
    s = STIFF.replace(payload_offset=offset)
    w = math.sqrt((s.link_mass * s.length / 2 + s.payload_mass * s.payload_radius) * G
                  / s.rigid_inertia)
    for q0, kind in ((-math.pi / 2, "imag"), (math.pi / 2, "real")):
        plant = linearize(model, ArmParams(segments=(s,), gravity=G, joint_angles=(q0,)),
                          settings=settings_of(model))
        pair = sorted(plant.poles(), key=abs)[:2]
        values = sorted(abs(getattr(p, kind)) for p in pair)
        np.testing.assert_allclose(values, [w, w], rtol=rtol)
        other = "real" if kind == "imag" else "imag"
        assert max(abs(getattr(p, other)) for p in pair) < 1e-6 * w
        # hanging or upright, the link holds itself: no torque, no sag
        assert abs(plant.equilibrium.holding_torque[0]) < 1e-12
        if kind == "real":
            assert max(p.real for p in pair) > 0.99 * w        # an unstable pole



@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_a_stiff_two_link_arm_has_the_rigid_chains_pendulum_and_unstable_poles(model):
    # the rigid chain linearised about rest: M s² + ∂g/∂q = 0 (flm_exu.arm.rigid_dynamics; ∂g/∂q
    # by central differences of its closed form, ~1e-10): hanging two pendulum pairs, link 2
    # upright on a hanging link 1 one pair on each axis, both upright two unstable pairs.
    # E × 100 (unloaded links: no sag); measured within 1.1e-5 (ancf) / 6e-6 (cms)
    for angles, unstable in (((-math.pi / 2, 0.0), 0), ((-math.pi / 2, math.pi), 1),
                             ((math.pi / 2, 0.0), 2)):
        arm = two_links(angles, factor=100.0, offset=0.02 if model == "ancf" else 0.0)
        q = np.array(angles)
        M = rigid_dynamics(arm, q, np.zeros(2))[0]
        h = 1e-6
        dg = np.column_stack([(rigid_dynamics(arm, q + h * e, np.zeros(2))[2]
                               - rigid_dynamics(arm, q - h * e, np.zeros(2))[2]) / (2 * h)
                              for e in np.eye(2)])
        rigid = np.sort(np.linalg.eigvals(np.linalg.solve(M, -dg)).real)     # s² [1/s²]
        poles = np.asarray(linearize(model, arm, settings=settings_of(model)).poles())
        slow = poles[np.argsort(np.abs(poles))][:4]
        s2 = np.sort((slow**2).real)
        np.testing.assert_allclose(s2[::2], rigid, rtol=5e-5)
        np.testing.assert_allclose(s2[1::2], rigid, rtol=5e-5)
        assert int(np.sum(poles.real > 1e-3 * np.sqrt(np.abs(rigid)).min())) == unstable


# ------------------------------------------------------------------ the holding torques
@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_holding_torques_are_the_rigid_chains_gravity_torques(model, tmp_path, monkeypatch):
    # Exudyn's static solver writes solution/coordinatesSolution.txt into the working folder
    # unless told not to: the equilibrium writes nothing anywhere
    monkeypatch.chdir(tmp_path)
    # links 10⁴ times stiffer: the sag moves the lever arms by O(w/L) = 7e-6 (link 1's tip
    # slope turns link 2); measured 2.9e-6 / 5.2e-6 at (0.3, -0.5), 8.9e-6 / 1.3e-5 at
    # (-1.2, 2.0), the ancf and cms alike (the amm arm: 3e-6, 5e-6)
    for angles in ((0.3, -0.5), (-1.2, 2.0)):
        arm = two_links(angles, factor=1e4, offset=0.02 if model == "ancf" else 0.0)
        eq = arm_equilibrium(model, arm, settings=settings_of(model))
        g = rigid_dynamics(arm, np.array(angles), np.zeros(2))[2]
        np.testing.assert_allclose(eq.joint_torque, g, rtol=3e-5)
        np.testing.assert_allclose(eq.holding_torque * np.array([1.0, 10.0]), eq.joint_torque)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ the cantilever
@pytest.mark.parametrize("model, rtol", [
    # ancf: the Hermite cubic's nodes are exact for the linear beam, the cable's geometric
    # nonlinearity is O((w/L)²) = 1e-8 here (w/L = 9.4e-5; measured 1e-8); cms: the coarse
    # mesh and the solid's shear (measured -2.9e-3)
    ("ancf", 1e-5),
    ("cms", 5e-3),
])
def test_a_link_held_horizontal_sags_as_the_cantilever(model, rtol):
    # Euler–Bernoulli: w(L) = −(q L⁴/(8EI) + P L³/(3EI)), q = ρA g, P = m_p g (the tip body's
    # weight at the tip); the clamp moment, which the joint holds, q L²/2 + P L
    s = STIFF
    eq = arm_equilibrium(model, ArmParams(segments=(s,), gravity=G), settings=settings_of(model))
    q, P, L, EI = s.mass_per_length * G, s.payload_mass * G, s.length, s.bending_stiffness
    assert eq.tip_deflection[0] == pytest.approx(-(q * L**4 / (8 * EI) + P * L**3 / (3 * EI)),
                                                 rel=rtol)
    assert eq.holding_torque[0] == pytest.approx(q * L**2 / 2 + P * L, rel=1e-6)
    assert eq.deflection[0][-1] == eq.tip_deflection[0]
    assert eq.deflection[0][0] == 0.0
    if model == "ancf":
        # the root strain (t/2) κ(0) of the first element: its end moment is the exact
        # q L²/2 + P L less the element's fixed-end moment q lₑ²/12 (a cubic's curvature is
        # linear, the moment under a uniform load quadratic); 4 elements: 2.1e-3 below the
        # exact moment, this closed form measured to 1.2e-8
        le = L / 4
        moment = q * L**2 / 2 + P * L - q * le**2 / 12
        assert eq.root_strain[0] == pytest.approx(-0.5 * s.thickness * moment / EI, rel=1e-5)



def test_the_cms_sag_converges_to_the_cantilever_with_its_mesh():
    # the coarse mesh's -2.9e-3 is the mesh's: halving it divides the gap by 4.5 (measured
    # -2.87e-3, -6.3e-4; L/24: -1.7e-4), towards the beam (shear adds 7e-5 at t/L = 0.011)
    s = STIFF
    q, P, L, EI = s.mass_per_length * G, s.payload_mass * G, s.length, s.bending_stiffness
    beam = -(q * L**4 / (8 * EI) + P * L**3 / (3 * EI))
    gaps = [arm_equilibrium("cms", ArmParams(segments=(s,), gravity=G),
                            settings=dict(COARSE, mesh_size=h)).tip_deflection[0] / beam - 1
            for h in (0.0375, 0.01875, 0.0125)]
    assert gaps[0] / gaps[1] > 3.5
    assert gaps[1] / gaps[2] > 1.5**2
    assert abs(gaps[2]) < 3e-4


# ------------------------------------------------------------------ a flexible arm
def _gaps(model, settings, amm_settings, angles):
    """The plant's frequencies relative to the 8-mode amm arm's, under gravity and
    horizontal (the amm arm's first two, the joints', are 0 without gravity: skipped)."""
    arm = two_links(angles, factor=10.0)
    f_g = frequencies(linearize(model, arm, settings=settings))[:6]
    a_g = frequencies(linearize("amm", arm, settings=amm_settings))[:6]
    f_0 = frequencies(linearize(model, arm.replace(gravity=None), settings=settings))[2:6]
    a_0 = frequencies(linearize("amm", arm.replace(gravity=None),
                                settings=dict(n_modes=8)))[2:6]
    return f_g / a_g - 1, f_0 / a_0 - 1, a_g


@pytest.mark.parametrize("angles", [(-1.2, 0.5), (0.3, -0.5)])
def test_the_cms_arm_under_gravity_is_the_amm_arm_without_stiffening(angles):
    # both linear in the deformation: under gravity they part by the mesh's gap alone, the
    # horizontal one (+5e-4 … +6.5e-3); measured: the gravity gap less the horizontal one
    # within 4.3e-5 (flexible), the joints' pendulum poles 1e-5 / 5.4e-5 apart. Sags 0.7 % /
    # 1.5 % of link 1 (E × 10)
    gap, horizontal, _ = _gaps("cms", COARSE, dict(n_modes=8), angles)
    np.testing.assert_allclose(gap[:2], 0.0, atol=1.5e-4)
    np.testing.assert_allclose(gap[2:], horizontal, atol=1.5e-4)


@pytest.mark.parametrize("angles", [(-1.2, 0.5), (0.3, -0.5)])
def test_the_ancf_arm_under_gravity_is_the_stiffened_amm_arm(angles):
    # the cables carry gravity's prestress: the ANCF plant follows the amm arm with its
    # geometric stiffening (gravity's axial loads) to the AMM's own form error at these sags
    # (0.7 % / 1.5 % of link 1: measured 2.4e-4 / 1.0e-3 on f₁, at most 1.5e-3), the
    # unstiffened amm arm 4.8e-3 / 7.5e-3 off it on f₁
    gap, horizontal, _ = _gaps("ancf", dict(n_elements=8),
                               dict(n_modes=8, geometric_stiffening=True), angles)
    np.testing.assert_allclose(horizontal, 0.0, atol=5e-5)      # the meshes' own gap
    np.testing.assert_allclose(gap, 0.0, atol=2.5e-3)
    plain = frequencies(linearize("amm", two_links(angles, factor=10.0),
                                  settings=dict(n_modes=8)))[2]
    ancf_f1 = frequencies(linearize("ancf", two_links(angles, factor=10.0),
                                    settings=dict(n_elements=8)))[2]
    assert abs(gap[2]) < 0.25 * abs(ancf_f1 / plain - 1)


def _ring_frequency(t, y, f):
    """The first frequency [Hz] of a ring y(t): three damped sinusoids and a cubic (the
    joints' slow swing) fitted by least squares, started 1 % above the frequencies ``f``
    [Hz]; the fit must leave less than 2 % of the ring's range."""
    from scipy.optimize import least_squares

    def residual(p):
        cols = [t**k for k in range(4)]
        for w, s in zip(p[::2], p[1::2]):
            e = np.exp(-s * t)
            cols += [e * np.cos(w * t), e * np.sin(w * t)]
        A = np.column_stack(cols)
        return A @ np.linalg.lstsq(A, y, rcond=None)[0] - y

    start = np.ravel([[2 * np.pi * fk * 1.01, 1.0] for fk in f])
    fit = least_squares(residual, start, x_scale=np.maximum(np.abs(start), 1.0))
    assert np.sqrt(np.mean(fit.fun**2)) < 0.02 * np.ptp(y)
    return fit.x[0] / (2 * np.pi)


def test_the_nonlinear_ancf_arm_rings_at_its_plants_frequency():
    # released straight at (−1.2, 0.5) rad under the holding torques, the arm rings about
    # its equilibrium (amplitude the sag, 0.7 % of link 1); link 1's tip deflection fitted by
    # three damped sinusoids and a cubic (the joints' slow swing): its first frequency is the
    # plant's first flexible one to the step's (ω dt)²/12 = 9e-5 and the amplitude's
    # O((w/L)²) (measured -1.8e-4 at dt = 1e-4 s, -1.1e-4 at 5e-5 s)
    arm = two_links((-1.2, 0.5), factor=10.0, offset=0.02)
    settings = dict(n_elements=4, dt=1e-4, max_mesh_error=None)   # the same mesh as its plant
    plant = linearize("ancf", arm, settings=dict(n_elements=4))
    f = frequencies(plant)[2:5]
    t_end = 0.25
    drives = tuple(TabulatedTorque(times=(0.0, t_end), torques=(float(u), float(u)))
                   for u in plant.equilibrium.holding_torque)
    run = simulate("ancf", arm, drives, t_end, settings=settings)
    assert run.success, run.message
    t, y = run.t, run.tip_deflection[0]
    assert _ring_frequency(t, y, f) == pytest.approx(f[0], rel=5e-4)
    # and the ring is about the equilibrium's sag
    assert np.mean(y) == pytest.approx(plant.equilibrium.tip_deflection[0], rel=0.05)


# ------------------------------------------------------------------ validity
def test_the_cms_plant_refuses_where_gravity_would_stiffen_its_links(monkeypatch):
    # the Table I links sag 1.5 % … 14 % of their length: the amm arm with and without its
    # geometric stiffening part by 0.58 on f₁ (the ANCF: the unstiffened plant 30 % low);
    # refused before any mesh, with the advice
    from flm_exu.models.cms import arm as cms_arm

    def refuse(*args, **kwargs):
        raise AssertionError("a refused plant meshed its links")

    monkeypatch.setattr(cms_arm, "build_arm", refuse)
    monkeypatch.setattr(cms_arm, "mode_basis", refuse)
    arm = two_links((0.3, -0.5))
    for call in (linearize, arm_equilibrium):
        with pytest.raises(ValueError) as info:
            call("cms", arm, settings=COARSE)
        for word in ("max_stiffening_error", "'ancf'", "stiffen"):
            assert word in str(info.value)
    from flm_exu.models.amm.arm_plant import gravity_stiffening_estimate as stiffening_estimate

    assert stiffening_estimate(arm) > 0.1
    assert stiffening_estimate(arm.replace(gravity=None)) == 0.0
    # E × 10: 5e-3 / 8.5e-3 (the cms plant against the ancf's: 4.5e-3 / 7.9e-3 on f₁)
    assert stiffening_estimate(two_links((0.3, -0.5), factor=10.0)) < 0.02


def test_the_unstiffened_amm_plant_refuses_where_gravity_would_stiffen_its_links():
    # the same arm: the amm plant without geometric_stiffening is 30 % below the ancf's f₁
    # (the adversarial tester's case, returned as right before); the stiffened one, or the
    # user's acceptance, goes through
    arm = two_links((0.3, -0.5))
    with pytest.raises(ValueError) as info:
        linearize("amm", arm, settings={"n_modes": 2})
    for word in ("max_stiffening_error", "geometric_stiffening=True", "stiffen"):
        assert word in str(info.value)
    # (its links sag 14 % of their length: the stiffened plant's form is refused too, H1
    # below; accepted it goes through)
    linearize("amm", arm, settings={"n_modes": 2, "geometric_stiffening": True,
                                    "max_form_error": None})
    linearize("amm", arm, settings={"n_modes": 2, "max_stiffening_error": None,
                                    "max_form_error": None})
    # no gravity, nothing to estimate
    linearize("amm", arm.replace(gravity=None), settings={"n_modes": 2})


def test_the_cms_plant_refuses_an_offset_payload_under_gravity():
    arm = two_links((0.3, -0.5), factor=10.0, offset=0.02)
    with pytest.raises(ValueError, match=r"segments\[0\]\.payload_offset"):
        linearize("cms", arm, settings=COARSE)
    with pytest.raises(ValueError, match=r"segments\[0\]\.payload_offset"):
        arm_equilibrium("cms", arm, settings=COARSE)


def test_the_cms_plant_refuses_a_sag_beyond_its_linear_range():
    # the Table I link at a quarter of its E sags 4 × 7.5 % = 30 % of its length held
    # horizontal (q L⁴/(8EI) + 0): beyond CMSSettings.max_deflection = 0.15 (the stiffening
    # estimate, 0.103, refuses it too: off here); the ancf takes it
    s = LINK.replace(youngs_modulus=LINK.youngs_modulus / 4, damping_ratio=0.0)
    arm = ArmParams(segments=(s,), gravity=G)
    with pytest.raises(ValueError, match="max_deflection") as info:
        arm_equilibrium("cms", arm, settings=dict(COARSE, max_stiffening_error=None))
    assert "'ancf'" in str(info.value)
    sag = arm_equilibrium("ancf", arm, settings=dict(n_elements=8)).tip_deflection[0]
    assert -0.3 * s.length < sag < -0.15 * s.length     # foreshortened: below the linear 30 %


@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_the_tangent_is_the_derivative_of_exudyns_static_residual(model):
    # K_t = Exudyn's element Jacobian + the differences of the constraint forces and loads
    # (exudyn_adapter.linear) is −∂R/∂q of the whole static residual at the equilibrium's λ:
    # against its plain central differences (round-off ~1e-16 |f| / h on the stiff rows:
    # measured 5.7e-11 / 4.8e-14 of the largest entry), and symmetric (a conservative chain:
    # the Hessian of its Lagrangian; measured 7.6e-17 / 1.2e-15); Exudyn's own K lacks up to
    # 4.2 / 77 of it (N/m, N m/rad: the pivots' and clamps' forces, the cms gravity's turn)
    from flm_exu.models import exudyn_adapter as X

    arm = two_links((0.3, -0.5), factor=10.0, offset=0.02 if model == "ancf" else 0.0)
    if model == "ancf":
        from flm_exu.models.ancf.arm_plant import _loaded
        from flm_exu.models.ancf.settings import ANCFSettings

        system, _, _, state, _ = _loaded(arm, ANCFSettings(n_elements=4))
    else:
        from flm_exu.models.cms.arm_plant import _loaded
        from flm_exu.models.cms.settings import CMSSettings

        system, _, _, state, _ = _loaded(arm, CMSSettings(**COARSE))
    mbs = system.mbs
    _, _, K, _ = X.loaded_linear_system(mbs, state)
    residual = X.StaticResidual(mbs)
    q, lam, N = state.coordinates, state.multipliers, len(state.coordinates)
    h = 1e-6
    plain = np.column_stack([
        -(residual.residual(q + h * e, lam)[:N] - residual.residual(q - h * e, lam)[:N]) / (2 * h)
        for e in np.eye(N)])
    scale = np.abs(K).max()
    assert np.abs(K - plain).max() < 1e-8 * scale
    assert np.abs(K - K.T).max() < 1e-13 * scale
    exudyn_only = residual.matrices(q)[2]
    assert np.abs(K - exudyn_only).max() > 1.0



@pytest.mark.slow
def test_the_rings_frequency_gap_is_the_steps():
    # the ring of test_the_nonlinear_ancf_arm_rings_at_its_plants_frequency at dt and dt/2:
    # the gap's change is the generalized-α period error's, ¾ (ω dt)²/12 = 6.8e-5 (measured
    # 7.1e-5: -1.83e-4 -> -1.12e-4); what stays (-9e-5) is the ring's O((w/L)²)
    arm = two_links((-1.2, 0.5), factor=10.0, offset=0.02)
    plant = linearize("ancf", arm, settings=dict(n_elements=4))
    f = frequencies(plant)[2:5]
    t_end = 0.25
    drives = tuple(TabulatedTorque(times=(0.0, t_end), torques=(float(u), float(u)))
                   for u in plant.equilibrium.holding_torque)
    gaps = []
    for dt in (1e-4, 5e-5):
        run = simulate("ancf", arm, drives, t_end,
                       settings=dict(n_elements=4, dt=dt, max_mesh_error=None))
        gaps.append(_ring_frequency(run.t, run.tip_deflection[0], f) / f[0] - 1)
    w_dt = 2 * np.pi * f[0] * 1e-4
    assert gaps[1] - gaps[0] == pytest.approx(0.75 * w_dt**2 / 12, rel=0.2)
    assert abs(gaps[1]) < abs(gaps[0])


def test_the_amm_plant_refuses_a_sag_beyond_its_form():
    """An adversarial tester's arm (link 1 0.6 m carrying 0.2 kg, held horizontal),
    stiffened, 8 modes, against the converged ancf plant (8 and 32 elements agree to 1e-4):
    g = 8, sag 0.124 L: f₁ +7.4 %, the third flexible pole +15 %; g = 9.81, 0.151 L: +11 % /
    +25 %, returned as right before. The plant's form estimate 12 (sag/L)² refuses both,
    the sag beyond max_deflection L is refused as such; a light sag passes."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    settings = {"n_modes": 4, "geometric_stiffening": True}
    for g, words in ((8.0, "max_form_error"), (12.0, "max_deflection")):
        arm = ArmParams(segments=(s1, s2), gravity=g, joint_angles=(0.0, 0.0))
        for call in (linearize, arm_equilibrium):
            with pytest.raises(ValueError, match=words):
                call("amm", arm, settings=settings)
    light = ArmParams(segments=(s1, s2), gravity=2.0, joint_angles=(0.0, 0.0))
    plant = linearize("amm", light, settings=settings)       # sag 0.031 L: estimate 0.012
    assert abs(plant.equilibrium.tip_deflection[0]) < 0.05 * 0.6


def test_the_cms_plant_refuses_an_arm_softened_by_compression_near_upright():
    """The same arm near upright (q₁ = π/2 − 0.05): the links' compression softens them,
    which the reduced bodies lack; against the ancf arm (16 elements) the cms equilibrium's
    sag was 15 % / 5.8 % off, its holding torques 2.5 % / 3.5 %, f₁ 5.7 %, and returned
    (its stiffening estimate judged the frequencies only: below 0.1). The estimate now takes
    the sag's change too (0.147) and refuses, before any mesh."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    arm = ArmParams(segments=(s1, s2), gravity=G, joint_angles=(np.pi / 2 - 0.05, 0.0))
    with pytest.raises(ValueError, match="or of the sag"):
        arm_equilibrium("cms", arm, settings=COARSE)


def test_the_ancf_plants_slow_poles_hold_at_a_fine_mesh():
    """An adversarial tester's heavy arm (E × 10, 0.4 kg on link 2, q = (0, 0.3)): its slow
    pendulum pole 0.1337 Hz and unstable pair 0.503 Hz (the amm, the cms and the ancf at 4
    and 8 elements agree) went to 0.043 Hz / 0.523 Hz at 32 elements: the first-order form
    on the FE coordinates (M⁻¹K) lost them to round-off, while the generalised problem
    (K, M) held them at every mesh. On mass-normalised coordinates they hold."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4,
                      youngs_modulus=LINK.youngs_modulus * 10)
    s2 = LINK.replace(length=0.5, payload_mass=0.4, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4, youngs_modulus=LINK.youngs_modulus * 10)
    arm = ArmParams(segments=(s1, s2), gravity=G, joint_angles=(0.0, 0.3))

    def slow(elements):
        poles = np.asarray(linearize("ancf", arm, settings={"n_elements": elements}).poles())
        return np.sort(np.abs(poles[np.abs(poles) < 2 * np.pi * 5])) / (2 * np.pi)

    coarse, fine = slow(4), slow(32)
    assert len(coarse) == len(fine) == 4
    np.testing.assert_allclose(fine, coarse, rtol=1e-3)
    np.testing.assert_allclose(coarse, [0.1336, 0.1336, 0.503, 0.503], rtol=2e-3)
