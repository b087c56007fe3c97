"""Linear plants of arms with joint springs at any joint (flm_exu.models.{amm,ancf,cms}.arm_plant,
issue #24): physics, not snapshots.

A sprung joint i has its rotor, the gearbox output's angle ψᵢ in its housing, on the spring
K_s (ψᵢ − qᵢ); the motor torque acts on the rotor (the single link's plant's convention), and
under gravity the spring carries the holding torque: K_s (ψ₀ − q₀) = Gᵢ u₀.

References, each beside its test: two inertias on a spring, ω² = K_s (1/(G² I_r) + 1/J)
(joint 2's rotor against a stiff link 2, joint 1 held by a huge hub); the rigid chain's
gravity torques g(q) (flm_exu.arm.rigid_dynamics, Lagrange's equations); the three models
against each other (the same physics, their discretisations: the 8-mode ``amm`` arm, the
``ancf`` arm's cubic cables, the coarse ``cms`` mesh); each model's own nonlinear run at small
amplitude (the plant is the run's linearisation).
"""

import numpy as np
import pytest
from scipy.linalg import eigh

from flm_exu import LinkParams, TabulatedTorque, linearize, simulate
from flm_exu.arm import ArmParams, rigid_dynamics
from flm_exu.control import arm_equilibrium
from flm_exu.outputs import arm_outputs

pytest.importorskip("exudyn")

LINK = LinkParams.from_preset("paper_table1")
#: the coarse CMS mesh of tests/test_arm_cms_control.py (16 bricks along 0.6 m, a beam: ν = 0)
COARSE = dict(mesh_size=0.0375, n_modes=4, poisson_ratio=0.0)
SETTINGS = {"amm": dict(n_modes=8), "ancf": dict(), "cms": COARSE}
#: the joint springs [N m/rad] (joint 1 on a geared rotor; joint 2 as tests/test_arm_joints.py)
K_S = (5.0, 2.0)


@pytest.fixture(scope="module", autouse=True)
def session_cache(tmp_path_factory):
    import os

    old = os.environ.get("FLM_EXU_CACHE")
    os.environ["FLM_EXU_CACHE"] = str(tmp_path_factory.mktemp("arm_plant_springs_cache"))
    yield
    if old is None:
        del os.environ["FLM_EXU_CACHE"]
    else:
        os.environ["FLM_EXU_CACHE"] = old


def two_links(factor=1.0, springs=K_S, gravity=None, angles=(0.3, -0.5), hub_1=None):
    """tests/test_arm_cms_control.py's two-link arm (no offset payload: the cms holds none
    beyond segment 0), undamped links, E × ``factor``, joint springs ``springs`` (None:
    rigid); joint 1 on a geared rotor (G = 3) so that its spring has a rotor to carry."""
    E = LINK.youngs_modulus * factor
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4, damping_ratio=0.0,
                      youngs_modulus=E, rotor_inertia=1e-5, gear_ratio=3.0,
                      joint_stiffness=springs[0])
    if hub_1 is not None:
        s1 = s1.replace(hub_inertia=hub_1)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, payload_inertia=2e-5, rotor_inertia=2e-6,
                      gear_ratio=10.0, hub_inertia=1e-4, damping_ratio=0.0, youngs_modulus=E,
                      joint_stiffness=springs[1])
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


def frequencies(plant) -> np.ndarray:
    """The plant's undamped natural frequencies ω [rad/s], ascending (eig of K, M)."""
    return np.sqrt(np.abs(eigh(plant.stiffness, plant.mass, eigvals_only=True)))


def plant_of(model, arm, settings=None):
    from flm_exu.models.registry import get_model

    entry = get_model(model)
    s = entry.make_settings(SETTINGS[model] if settings is None else settings)
    return entry.load().linear_arm_plant(arm, s)


# ------------------------------------------------------------------ two inertias on a spring
@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_a_sprung_joints_mode_is_two_inertias_on_the_spring(model):
    # joint 2's rotor (G² I_r = 2e-4 kg m² at the joint) against link 2 as a rigid body about
    # joint 2 (J = I_h + m L²/3 + m_p L² + J_p): ω² = K_s (1/(G² I_r) + 1/J), 100.512 rad/s.
    # Links E × 1e6, joint 1 held by a 1e3 kg m² hub, its spring rigid. Measured at E × 1e4:
    # −4.3e-5 in all three (link 2's flexibility; it falls as 1/E), hub 1 at 1e5 instead of
    # 1e3 moves it by 5e-7; at E × 1e6: amm 1.6e-8, cms 2.7e-9, ancf −5.0e-7 (its axial
    # stiffness' round-off on the smaller eigenvalues)
    arm = two_links(factor=1e6, springs=(None, K_S[1]), hub_1=1e3)
    s = arm.segments[1]
    J = (s.hub_inertia + s.link_mass * s.length ** 2 / 3 + s.payload_mass * s.length ** 2
         + s.payload_inertia)
    omega = np.sqrt(K_S[1] * (1.0 / (s.gear_ratio ** 2 * s.rotor_inertia) + 1.0 / J))
    w = frequencies(plant_of(model, arm, dict(n_modes=4) if model == "amm" else None))
    assert np.sum(w < 1e-2 * omega) == 2                     # the two free joints
    near = w[np.abs(w / omega - 1.0) < 0.1]
    assert len(near) == 1                                    # one spring mode, no other
    assert near[0] == pytest.approx(omega, rel=2e-6)


def test_the_amm_plant_names_its_rotors_and_drives_them():
    # the rotors' coordinates phi_i (as the single link's phi), the motor torque on them:
    # at low frequency the free chain turns rigidly, joint angles / torques → G M⁻¹ / s²
    # with M the rigid chain's (the springs don't act on a rigid motion)
    arm = two_links(factor=1e4)
    plant = linearize("amm", arm, outputs=arm_outputs(2, "joint_angle"),
                      settings=dict(n_modes=4))
    assert plant.state_labels[-2:] == ["phi_1_dot", "phi_2_dot"]
    assert list(plant.input_labels) == ["torque_1", "torque_2"]
    s = 1e-2j                          # far below the first spring mode (101 rad/s)
    H = np.array(plant(s)) * s ** 2
    M = rigid_dynamics(arm, np.array(arm.joint_angles), np.zeros(2))[0]
    expected = np.linalg.solve(M, np.diag([3.0, 10.0]))
    # the links at E × 1e4 turn rigidly to ~(s/ω)² and their flexibility (5e-5)
    np.testing.assert_allclose(H.real, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())


# ------------------------------------------------------------------ the three models agree
def test_the_three_models_plants_poles_agree_with_springs_at_both_joints():
    # the Table I arm, springs at both joints, horizontal: 2n poles at 0 and the flexible
    # (spring and link) poles, the first five (14 … 50 Hz). Measured: ancf (8 elements a
    # link) 8e-7 … 2.5e-5 from the 8-mode amm arm (its cubic cables' h⁴ error grows with
    # the mode: 1.7e-4 on the sixth, 95 Hz; README: the arms' frequencies 3e-7 … 4e-5
    # apart), the coarse cms +3.1e-4 … +1.8e-3 above it (its mesh stiff: +5e-4 … +7e-3
    # without springs, tests/test_arm_cms.py)
    arm = two_links()
    w = {m: frequencies(plant_of(m, arm)) for m in ("amm", "ancf", "cms")}
    for m, v in w.items():
        assert np.all(v[:2] < 1e-6 * v[2]), m                # the two rigid motions
    amm, ancf, cms = (w[m][2:7] for m in ("amm", "ancf", "cms"))
    np.testing.assert_allclose(ancf, amm, rtol=1e-4)
    np.testing.assert_allclose(cms, amm, rtol=1e-2)
    assert np.all(cms > amm * (1 - 1e-5))
    # Rayleigh's constraint theorem: the rigid joints are the sprung arm with ψᵢ = qᵢ imposed,
    # so each of its frequencies is at or above the sprung arm's of the same rank (measured:
    # the first 106.1 rad/s rigid, 88.7 sprung)
    rigid = frequencies(plant_of("amm", two_links(springs=(None, None))))[2:12]
    assert np.all(w["amm"][2:12] <= rigid * (1 + 1e-12))
    assert amm[0] < 0.9 * rigid[0]
    # natural_frequencies (joints free, no plant) of the same sprung arm: the plants' poles
    # in every model (the cms refused a spring beyond joint 1 before; its eigenvalues count
    # one rigid motion per joint, a rigid joint's angle or a sprung joint's rotor)
    from flm_exu import natural_frequencies

    for m in ("amm", "ancf", "cms"):
        f = natural_frequencies(m, arm, 5, SETTINGS[m] or None)
        np.testing.assert_allclose(2 * np.pi * f, w[m][2:7], rtol=1e-6, err_msg=m)


# ------------------------------------------------------------------ the run's linearisation
RAMPS = (TabulatedTorque((0.0, 0.02, 0.1, 0.12), (0.0, 1e-5, 1e-5, 0.0)),
         TabulatedTorque((0.0, 0.03, 0.06, 0.09), (0.0, -3e-6, -3e-6, 0.0)))


def _linear_against_run(model, settings, run_settings, t_end=0.3):
    import control as ct

    arm = two_links()
    names = arm_outputs(2, ("joint_angle", "tip_deflection"))
    plant = linearize(model, arm, outputs=names, settings=settings)
    r = simulate(model, arm, RAMPS, t_end, settings=dict(settings, **run_settings))
    assert r.success, r.message
    u = np.array([[d.torque(t) for t in r.t] for d in RAMPS])
    response = ct.forced_response(plant, T=r.t, U=u, return_x=True)
    runs = [r.joint_angle[:, 0] - 0.3, r.joint_angle[:, 1] + 0.5, r.tip_deflection[0],
            r.tip_deflection[1]]
    errors = [np.abs(lin - run).max() / np.abs(run).max()
              for lin, run in zip(response.outputs, runs)]
    return plant, r, response, errors


def test_the_amm_plant_is_its_small_amplitude_run():
    # torques of 1e-5 N m (the arm turns by ~2e-5 rad: the neglected terms, quadratic in the
    # motion, are ~1e-5 of the linear ones), 4 modes a link in both, the run's checks off
    # (they would run companions of this same model). Measured: joints 9.4e-6 / 7.1e-6, tips
    # 6.0e-6 / 1.1e-5 of their peaks, the rotors' angles (ArmResult.extra["rotor_angle"]
    # against the plant's phi_1, phi_2) 1.0e-5 / 7.0e-6: the amplitude's nonlinearity; the
    # RK4 step's error is below it
    plant, r, response, errors = _linear_against_run(
        "amm", dict(n_modes=4), dict(output_step=1e-3, max_stiffening_error=None,
                                     max_truncation_error=None, max_form_error=None))
    assert max(errors) < 1e-4, errors
    x = response.states
    for k, name in enumerate(("phi_1", "phi_2")):
        lin = x[plant.state_labels.index(name)]
        run = r.extra["rotor_angle"][:, k] - (0.3, -0.5)[k]
        assert np.abs(lin - run).max() < 1e-4 * np.abs(run).max(), name


@pytest.mark.slow
@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_the_exudyn_plants_are_the_limit_of_their_small_amplitude_runs(model):
    # the same ramps; the generalized-α step's O(dt²) error dominates (the spring modes at
    # 14 and 18 Hz ring through the run). Measured at dt = 5e-4 s: joints 1.2e-3 / 7.5e-4,
    # tips 5.2e-3 / 7.9e-3 of their peaks (ancf; cms 1.2e-3 / 7.3e-4, 5.2e-3 / 8.2e-3); at
    # 2.5e-4 s all 3.9-4.1 times smaller: the run converges to the plant as dt²
    off = dict(max_step_error=None, max_stiffening_error=None) if model == "cms" else \
        dict(max_mesh_error=None)
    errors = [np.array(_linear_against_run(model, SETTINGS[model],
                                           dict(off, output_step=1e-3, dt=dt))[3])
              for dt in (5e-4, 2.5e-4)]
    assert errors[0][:2].max() < 3e-3 and errors[0][2:].max() < 2e-2, errors[0]
    ratio = errors[0] / errors[1]
    assert np.all((ratio > 3.0) & (ratio < 5.0)), ratio


# ------------------------------------------------------------------ under gravity
@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_under_gravity_the_springs_carry_the_holding_torques(model, tmp_path, monkeypatch):
    # links E × 1e4: the sag moves the lever arms by O(w/L) ~ 7e-6 (tests/test_arm_plants_
    # gravity.py: 2.9e-6 / 5.2e-6 at (0.3, -0.5) without springs; measured with them
    # 2.8e-6 / 5.1e-6 there and 8.5e-6 / 1.3e-5 at (-1.2, 2.0) in all three: the springs
    # move no weight). The rotor sits at q + G u / K_s, the spring (relaxed at a run's
    # start) pre-loaded by the holding torque: measured to round-off (1.3e-15) in the ancf
    # and cms, whose Newton finds the rotor free (the amm sets it from ∂V/∂q)
    monkeypatch.chdir(tmp_path)
    settings = dict(n_modes=4, geometric_stiffening=True) if model == "amm" else \
        dict(n_elements=4) if model == "ancf" else COARSE
    for angles in ((0.3, -0.5), (-1.2, 2.0)):
        arm = two_links(factor=1e4, gravity=9.81, angles=angles)
        eq = arm_equilibrium(model, arm, settings=settings)
        g = rigid_dynamics(arm, np.array(angles), np.zeros(2))[2]
        np.testing.assert_allclose(eq.joint_torque, g, rtol=3e-5)
        np.testing.assert_allclose(eq.joint_torque, eq.holding_torque * np.array([3.0, 10.0]))
        deflection = eq.rotor_angle - np.array(angles)
        np.testing.assert_allclose(deflection, eq.joint_torque / np.array(K_S), rtol=1e-10)
    assert list(tmp_path.iterdir()) == []


def test_under_gravity_the_amm_plant_is_its_run_released_about_the_equilibrium():
    # the run starts with the springs relaxed (ψ = q) and the links straight; driven by the
    # constant holding torques it rings about the equilibrium, which the plant, started
    # from x₀ = (start − z₀, 0), must reproduce: the rotors G u/K_s behind their equilibrium
    # (the pre-load), the links δ₀ above their sag. Stiff springs (K_s 2000, 400 N m/rad:
    # deflections 3.4e-5 … 1.7e-4 rad), links E × 30, nearly hanging (−1.2, 0.3), g/4 (the
    # amplitude ~1e-3 rad), 0.25 s. Measured at the automatic step: joints 1.1e-3 / 2.8e-3,
    # tips 1.3e-3 / 3.0e-3 of their peaks, mostly the RK4 step's phase (at dt = 2e-5 s
    # 6.2e-4 / 2.1e-3, 4.5e-4 / 7.0e-4: the amplitude's nonlinearity, ×3 at g); the plant
    # started with its rotors at their equilibrium instead (no pre-load released) is off by
    # 8.5e-2 … 0.65
    import control as ct

    from flm_exu.models.amm.arm import build_arm_system
    from flm_exu.models.amm.arm_plant import _equilibrium_state
    from flm_exu.models.amm.settings import AMMSettings

    angles = (-1.2, 0.3)
    arm = two_links(factor=30.0, springs=(2000.0, 400.0), gravity=9.81 / 4, angles=angles)
    settings = dict(n_modes=4, geometric_stiffening=True)
    names = arm_outputs(2, ("joint_angle", "tip_deflection"))
    plant = linearize("amm", arm, outputs=names, settings=settings)
    system = build_arm_system(arm, AMMSettings(**settings))
    z0, u0, _ = _equilibrium_state(system)
    np.testing.assert_allclose(u0, plant.equilibrium.holding_torque, rtol=1e-12)
    t_end = 0.25
    drives = tuple(TabulatedTorque((0.0, t_end), (u, u)) for u in u0)
    r = simulate("amm", arm, drives, t_end, settings=dict(
        settings, output_step=1e-3, max_truncation_error=None, max_form_error=None))
    assert r.success, r.message
    eq = plant.equilibrium
    runs = [r.joint_angle[:, 0] - angles[0], r.joint_angle[:, 1] - angles[1],
            r.tip_deflection[0] - eq.tip_deflection[0],
            r.tip_deflection[1] - eq.tip_deflection[1]]

    def errors(x0):
        y = ct.initial_response(plant, T=r.t, X0=x0).outputs
        return np.array([np.abs(lin - run).max() / np.abs(run).max()
                         for lin, run in zip(y, runs)])

    x0 = np.concatenate([system.start() - z0, np.zeros_like(z0)])
    e = errors(x0)
    assert e.max() < 1e-2, e
    no_preload = x0.copy()
    rotors = [plant.state_labels.index(f"phi_{i + 1}") for i in range(2)]
    no_preload[rotors] = 0.0
    assert errors(no_preload).max() > 30 * e.max(), (errors(no_preload), e)


def test_under_gravity_the_three_models_plants_agree():
    # links E × 30 (sag 0.5 % of link 1: the amm's stiffening tracks the ancf's prestress to
    # ~1e-3, tests/test_arm_plants_gravity.py), springs at both joints, pre-loaded. Measured
    # against the amm's: the ancf's pendulum pair −3.8e-5 / −3.8e-5 (its round-off floor on
    # small eigenvalues), its flexible poles 1.8e-8, 3.3e-8, 1.2e-4, 4.5e-6 (the cubic
    # cables' h⁴ error on the third); the coarse cms 1.2e-5 … 1.3e-3 (its mesh)
    arm = two_links(factor=30.0, gravity=9.81)
    poles = {}
    for m, s in (("amm", dict(n_modes=8, geometric_stiffening=True)), ("ancf", {}),
                 ("cms", dict(COARSE, max_stiffening_error=None))):
        plant = linearize(m, arm, settings=s)
        poles[m] = np.sort(np.abs(plant.poles()))[::2][:6]
    np.testing.assert_allclose(poles["ancf"][:2], poles["amm"][:2], rtol=2e-4)
    np.testing.assert_allclose(poles["ancf"][2:], poles["amm"][2:], rtol=5e-4)
    np.testing.assert_allclose(poles["cms"], poles["amm"], rtol=5e-3)


@pytest.mark.parametrize("springs", [K_S, (None, None)])
def test_friction_is_left_out_of_the_plant(springs):
    # Coulomb friction has no linearisation at rest (the single link's plant leaves it out):
    # the plants with friction at both joints are those without, in every model. Built with
    # it, the ancf and cms joints ≥ 2 carry their stick constraint, which locks joint 2's
    # rotor to its housing (measured before the fix, on main too: with springs the first
    # flexible pole 112 rad/s instead of 88.7; without, joint 2 locked, one rigid motion
    # gone: 0, 30.9, 128.6 rad/s instead of 0, 0, 106.1)
    for model in ("amm", "ancf", "cms"):
        arm = two_links(springs=springs)
        rough = arm.replace(segments=tuple(s.replace(friction_torque=1e-3)
                                           for s in arm.segments))
        np.testing.assert_allclose(frequencies(plant_of(model, rough)),
                                   frequencies(plant_of(model, arm)), rtol=1e-10, atol=1e-6)
