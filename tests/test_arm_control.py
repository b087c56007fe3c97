"""Feedback, linear plants and equilibria of arms (flm_exu.models.amm.arm, .ancf.arm,
.amm.arm_plant, .ancf.arm_plant): physics, not snapshots.

References, each beside its test: a PD's set-point (a free arm without gravity or friction
comes to rest where the PD's torque vanishes); the two models against each other; the same
control law written twice (a LinearController and a Python function); the model's own
linear plant against its nonlinear run at small amplitude (the quadratic velocity terms
vanish with the amplitude squared); Exudyn's eigenvalues of the assembled ANCF arm; the
rigid chain's gravity torques (flm_exu.arm.rigid_dynamics, Lagrange's equations of rods and
bodies); the Euler–Bernoulli cantilever's static tip deflection q L⁴/(8EI) + P L³/(3EI);
the compound pendulum's ω² = m g d / J_O.
"""

import math

import numpy as np
import pytest

from flm_exu import (BangBang, CallableMotion, Feedback, LinkParams, TabulatedTorque, linearize,
                     natural_frequencies, simulate)
from flm_exu.arm import ArmParams, rigid_dynamics
from flm_exu.control import arm_equilibrium
from flm_exu.controllers import LinearController
from flm_exu.outputs import arm_outputs

LINK = LinkParams.from_preset("paper_table1")
OFF = dict(max_truncation_error=None, max_stiffening_error=None)


def two_links(gravity=None, angles=(0.3, -0.5), damping=None, factor=None):
    """The two-segment arm of tests/test_arm_amm.py: link 1 carries the second motor's
    housing (offset 2 cm), joint 2 a geared rotor (G = 10) and a hub of its own."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4, payload_offset=0.02)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    if damping is not None:
        s1, s2 = s1.replace(damping_ratio=damping), s2.replace(damping_ratio=damping)
    if factor is not None:
        s1, s2 = (s.replace(youngs_modulus=s.youngs_modulus * factor) for s in (s1, s2))
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


# a PD per joint about the target, ω ≈ 2π rad/s and ζ ≈ 0.5 on the rigid chain's diagonal
# inertias (0.20 and 0.020 kg m² at the joints); motor side (joint 2: G = 10)
TARGET = np.array([0.4, -0.4])
KP, KD = np.array([7.9, 0.079]), np.array([1.26, 0.0125])
READS = arm_outputs(2, ("joint_angle", "joint_rate"))


def pd(t, y):
    q = np.array([y["joint_angle_1"], y["joint_angle_2"]])
    rate = np.array([y["joint_rate_1"], y["joint_rate_2"]])
    return -KP * (q - TARGET) - KD * rate


def pd_controller(sample_time=5e-4, integral=0.0):
    """The PD as a MIMO LinearController (static), or with an integral action of gain
    ``integral`` [N m/(rad s)] on each joint's angle (a state per joint)."""
    import control as ct

    D = np.zeros((2, 4))
    D[0, 0], D[1, 1], D[0, 2], D[1, 3] = -KP[0], -KP[1], -KD[0], -KD[1]
    setpoint = {"joint_angle_1": TARGET[0], "joint_angle_2": TARGET[1]}
    if integral == 0.0:
        system = ct.ss(np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((2, 0)), D, inputs=READS)
    else:
        # z_{k+1} = z_k + T e_k (the angles' errors), u = D e − ki z
        T = sample_time
        B = np.zeros((2, 4))
        B[0, 0] = B[1, 1] = T
        system = ct.ss(np.eye(2), B, -integral * np.eye(2), D, inputs=READS, dt=T)
    return LinearController(system, sample_time, setpoint=setpoint)


# ------------------------------------------------------------------ (a) feedback on arms
@pytest.mark.slow        # (4 s; the cms arm's PD against the ancf arm stays)
def test_a_pd_per_joint_reaches_its_set_point_and_the_models_agree():
    # the PD brings the free arm from (0.3, -0.5) to (0.4, -0.4) rad; no gravity, no
    # friction: it comes to rest where the torques vanish. Measured at 2 s: 2e-5 and 4e-4
    # rad from the target in both models (the slow closed-loop pole still settling)
    arm = two_links()
    drive = Feedback(pd, outputs=READS, sample_time=5e-4)
    amm = simulate("amm", arm, drive, 2.0, settings=dict(n_modes=4)).check()
    ancf = simulate("ancf", arm, drive, 2.0, settings=dict(dt=2.5e-4)).check()
    for r in (amm, ancf):
        assert np.all(np.abs(r.joint_angle[-1] - TARGET) < 1e-3)
    # measured: joints 5e-5 and 1.8e-4 rad apart (of a 0.1 rad move), torques 3.8 % and
    # 2.2 % of their peaks, tips 0.16 % and 1.5 % (the two-link bang-bang's agreement:
    # tests/test_arm_amm.py)
    assert np.abs(amm.joint_angle - ancf.joint_angle).max() < 5e-4
    peak = np.abs(ancf.applied_torque).max(axis=0)
    assert np.all(np.abs(amm.applied_torque - ancf.applied_torque).max(axis=0) < 6e-2 * peak)
    for a, b in zip(amm.tip_deflection, ancf.tip_deflection):
        assert np.abs(a - b).max() < 3e-2 * np.abs(b).max()


def test_the_mimo_linear_controller_is_the_same_law_as_a_python_function():
    # u = D (y − r): the same arithmetic, so the same history to round-off
    arm = two_links()
    controller = pd_controller()
    a = simulate("amm", arm, controller.feedback(), 0.3, settings=dict(OFF, n_modes=4))
    b = simulate("amm", arm, Feedback(pd, outputs=READS, sample_time=5e-4), 0.3,
                 settings=dict(OFF, n_modes=4))
    assert a.success and b.success
    np.testing.assert_allclose(a.joint_angle, b.joint_angle, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.applied_torque, b.applied_torque, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(a.tip_deflection[1], b.tip_deflection[1], rtol=0, atol=1e-14)


class Counting:
    """A PD that counts its calls; with ``resettable`` a reset() (companions then run a
    deep copy), without it a state the companions must not touch (they replay)."""

    def __init__(self, resettable):
        self.calls = 0
        if resettable:
            self.reset = lambda: None

    def __call__(self, t, y):
        self.calls += 1
        return pd(t, y)


@pytest.mark.parametrize("model, settings", [("amm", dict(n_modes=4)),
                                             ("ancf", dict(dt=2.5e-4))])
def test_the_companions_leave_the_controller_as_the_run_left_it(model, settings):
    arm = two_links()
    T, t_end = 5e-4, 0.1
    samples = 200
    # a stateful MIMO LinearController (PI): its end state with the checks on (companions
    # closing the loop with fresh copies) is the one without them
    states = []
    for checks in (True, False):
        c = pd_controller(T, integral=2.0)
        extra = {} if checks else (OFF if model == "amm" else dict(max_mesh_error=None))
        r = simulate(model, arm, c.feedback(), t_end, settings=dict(settings, **extra))
        states.append((c._z.copy(), r))
    assert states[0][1].success, states[0][1].message
    np.testing.assert_array_equal(states[0][0], states[1][0])
    assert np.abs(states[0][0]).max() > 0
    np.testing.assert_array_equal(states[0][1].joint_angle, states[1][1].joint_angle)
    # a counting controller: called once a sample by the run only, whether its companions
    # ran a deep copy (it has reset()) or replayed the torques (it has not)
    for resettable in (True, False):
        c = Counting(resettable)
        drive = Feedback(c, outputs=READS, sample_time=T)
        assert (drive.fresh() is None) == (not resettable)
        r = simulate(model, arm, drive, t_end, settings=settings)
        assert r.success, r.message
        assert c.calls == samples
        key = "truncation_error" if model == "amm" else "mesh_error"
        assert r.stats[key] >= 0


def test_saturation_per_joint_clips_each_joint():
    arm = two_links()
    drive = Feedback(pd, outputs=READS, sample_time=5e-4, saturation=(0.2, 0.005))
    r = simulate("amm", arm, drive, 0.2, settings=dict(OFF, n_modes=4))
    assert r.success
    assert np.abs(r.applied_torque[:, 0]).max() == pytest.approx(0.2)
    assert np.abs(r.applied_torque[:, 1]).max() == pytest.approx(0.005)


# ------------------------------------------------------------------ (b) linear plants
def _linear_run(plant, t, u):
    import control as ct

    return ct.forced_response(plant, T=t, U=u).outputs


@pytest.mark.parametrize("model, settings, tolerance", [
    # measured: joint angles 2e-5 / tips 3e-4 of their peaks (amm: the quadratic velocity
    # terms at this amplitude and RK4); ancf 1e-3 / 6e-3 (its time step's error)
    ("amm", dict(n_modes=4, output_step=1e-3), (2e-4, 2e-3)),
    ("ancf", dict(dt=2.5e-4, output_step=1e-3), (5e-3, 3e-2))])
def test_the_linear_plant_is_the_small_amplitude_run(model, settings, tolerance):
    # ramps of 1e-5 and -3e-6 N m (the arm turns by 1e-5 rad: M(q) changes by as much), breakpoints on the output grid (forced_response
    # interpolates the input linearly: exact for them)
    arm = two_links()
    names = arm_outputs(2, ("joint_angle", "tip_deflection"))
    plant = linearize(model, arm, outputs=names,
                      settings={k: v for k, v in settings.items() if k == "n_modes"})
    drives = (TabulatedTorque((0.0, 0.02, 0.1, 0.12), (0.0, 1e-5, 1e-5, 0.0)),
              TabulatedTorque((0.0, 0.03, 0.06, 0.09), (0.0, -3e-6, -3e-6, 0.0)))
    r = simulate(model, arm, drives, 0.3, settings=settings)
    assert r.success, r.message
    u = np.array([[d.torque(t) for t in r.t] for d in drives])
    y = _linear_run(plant, r.t, u)
    runs = [r.joint_angle[:, 0] - 0.3, r.joint_angle[:, 1] + 0.5, r.tip_deflection[0],
            r.tip_deflection[1]]
    for k, (lin, run) in enumerate(zip(y, runs)):
        bound = tolerance[0] if k < 2 else tolerance[1]
        assert np.abs(lin - run).max() < bound * np.abs(run).max(), names[k]


@pytest.mark.parametrize("configuration", [(0.3, -0.5), (0.0, 0.0), (1.0, 1.5)])
def test_a_free_arms_plant_has_2n_zero_poles_and_the_flexible_frequencies(configuration):
    # undamped links: the plant's poles are ±iω exactly. The AMM (8 modes per link) against
    # its own natural_frequencies (the same M, K: 1e-9) and against Exudyn's eigenvalues of
    # the ANCF arm (8 elements; measured 2e-5 apart); the ANCF plant against them (1e-8)
    arm = two_links(damping=0.0)
    amm = linearize("amm", arm, configuration=configuration, settings=dict(n_modes=8))
    ancf = linearize("ancf", arm, configuration=configuration)
    ref = natural_frequencies("ancf", arm, 4, configuration=configuration)
    own = natural_frequencies("amm", arm, 4, settings=dict(n_modes=8),
                              configuration=configuration)
    for plant, f, rtol in ((amm, own, 1e-9), (ancf, ref, 1e-8), (amm, ref, 1e-4)):
        poles = np.array(sorted(plant.poles(), key=abs))
        assert np.abs(poles[:4]).max() < 1e-9 * np.abs(poles).max()
        flexible = np.abs(poles[4::2][:4]) / (2 * np.pi)
        np.testing.assert_allclose(flexible, f, rtol=rtol)
        assert np.abs(poles[4:].real).max() < 1e-6 * np.abs(poles[4:]).max()
    assert list(amm.input_labels) == ["torque_1", "torque_2"]
    assert list(amm.output_labels) == ["joint_angle_1", "joint_angle_2"]
    # at low frequency the rigid chain: joint angles / torques → G M⁻¹ / s²
    M = rigid_dynamics(arm.replace(joint_angles=configuration), np.array(configuration),
                       np.zeros(2))[0]
    s = 1j * 2 * np.pi * 0.05
    G = np.diag([1.0, 10.0])
    for plant in (amm, ancf):
        np.testing.assert_allclose(plant(s) * s**2, np.linalg.solve(M, G), rtol=5e-3)


# ------------------------------------------------------------------ (c) gravity
@pytest.mark.parametrize("angles", [(0.3, -0.5), (-1.2, 2.0)])
def test_holding_torques_are_the_rigid_chains_gravity_torques(angles):
    # links 10⁴ times stiffer: the sag moves the torques by ~1e-6 (measured 3e-6, 5e-6)
    arm = two_links(gravity=9.81, angles=angles, factor=1e4)
    eq = arm_equilibrium("amm", arm, settings=dict(n_modes=4))
    g = rigid_dynamics(arm, np.array(angles), np.zeros(2))[2]
    np.testing.assert_allclose(eq.joint_torque, g, rtol=2e-5)
    np.testing.assert_allclose(eq.holding_torque * np.array([1.0, 10.0]), eq.joint_torque)
    # the plant carries the same equilibrium
    plant = linearize("amm", arm, settings=dict(n_modes=4))
    np.testing.assert_array_equal(plant.equilibrium.joint_torque, eq.joint_torque)


@pytest.mark.parametrize("n_modes, rtol", [(4, 1e-5), (8, 3e-7)])
def test_a_link_held_horizontal_sags_as_the_cantilever(n_modes, rtol):
    # Euler–Bernoulli: w(L) = −(q L⁴/(8EI) + P L³/(3EI)), q = ρA g, P = m_p g (a point
    # payload); the holding torque ρA g L²/2 + m_p g L. Measured: 4e-6 (4 modes), 7e-8 (8)
    s = LINK.replace(payload_mass=0.05)
    g = 9.81
    eq = arm_equilibrium("amm", ArmParams(segments=(s,), gravity=g), settings=dict(
        n_modes=n_modes))
    q, P, L, EI = s.mass_per_length * g, s.payload_mass * g, s.length, s.bending_stiffness
    assert eq.tip_deflection[0] == pytest.approx(-(q * L**4 / (8 * EI) + P * L**3 / (3 * EI)),
                                                 rel=rtol)
    assert eq.holding_torque[0] == pytest.approx(q * L**2 / 2 + P * L, rel=1e-6)
    assert eq.deflection[0][-1] == eq.tip_deflection[0]


def test_a_hanging_link_is_a_pendulum_and_an_upright_one_falls():
    # stiff link: the joint's poles ±i√(m g d / J_O) hanging, ±√(m g d / J_O) upright
    # (measured 4e-8 apart: the link's own flexibility)
    s = LINK.replace(youngs_modulus=LINK.youngs_modulus * 100, length=0.3, payload_mass=0.1,
                     payload_offset=0.02, payload_inertia=1e-5, damping_ratio=0.0)
    w = math.sqrt((s.link_mass * s.length / 2 + s.payload_mass * s.payload_radius) * 9.81
                  / s.rigid_inertia)
    for q0, kind in ((-math.pi / 2, "imag"), (math.pi / 2, "real")):
        plant = linearize("amm", ArmParams(segments=(s,), gravity=9.81, joint_angles=(q0,)),
                          settings=dict(n_modes=4))
        pair = sorted(plant.poles(), key=abs)[:2]
        values = sorted(abs(getattr(p, kind)) for p in pair)
        np.testing.assert_allclose(values, [w, w], rtol=1e-6)


# ------------------------------------------------------------------ (d) refusals
def _never(t, y):
    raise AssertionError("a refused run called its controller")


@pytest.mark.parametrize("drive, words", [
    (Feedback(_never, outputs=("hub_angle", "hub_rate"), sample_time=1e-3),
     ["single link's outputs", "joint_angle_1"]),
    (Feedback(_never, outputs=("joint_angle_3",), sample_time=1e-3),
     ["joint_angle_3", "2 joint(s)"]),
    (Feedback(_never, outputs=READS, sample_time=1e-3, saturation=(1.0, 2.0, 3.0)),
     ["Feedback.saturation", "3 limits"]),
    ((BangBang(), Feedback(_never, outputs=READS, sample_time=1e-3)),
     ["drives[1]", "Feedback", "pass it alone"]),
    # a prescribed joint motion: the amm and ancf arms' must start at rest (the cms has none)
    ((CallableMotion(angle_fn=lambda t: 0.1, rate_fn=lambda t: 0.0,
                     acceleration_fn=lambda t: 0.0), BangBang()), ["drives[0]", "prescribed"]),
])
@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_bad_arm_drives_refused_before_any_solve(model, drive, words):
    with pytest.raises(ValueError) as info:
        simulate(model, two_links(), drive, 0.1)
    for word in words:
        assert word in str(info.value)


def test_bad_feedback_and_plants_refused():
    import control as ct

    arm = two_links()
    # a MIMO law of 3 torques for 2 joints
    three = LinearController(ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((3, 0)),
                                   np.ones((3, 1)), inputs=["joint_angle_1"]), 1e-3)
    with pytest.raises(ValueError, match="3 torque"):
        simulate("amm", arm, three.feedback(), 0.1)
    # an arm's Feedback on a single link
    with pytest.raises(ValueError, match="an arm's"):
        simulate("amm", LINK, Feedback(_never, outputs=READS, sample_time=1e-3), 0.1)
    # a controller returning the wrong number of torques: named with the time
    with pytest.raises(ValueError, match="2 torques"):
        simulate("amm", arm, Feedback(lambda t, y: 0.1, outputs=READS, sample_time=1e-3),
                 0.1, settings=OFF)
    with pytest.raises(ValueError, match="configuration has 3"):
        linearize("amm", arm, configuration=(0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match=r"configuration\[1\]"):
        linearize("amm", arm, configuration=(0.1, math.inf))
    with pytest.raises(TypeError, match="arm's joint angles"):
        linearize("amm", LINK, configuration=(0.1,))
    with pytest.raises(ValueError, match="tip_deflection_3"):
        linearize("amm", arm, outputs=("tip_deflection_3",))
    # the cms arm holds no offset payload under gravity (its run refuses it too)
    with pytest.raises(ValueError, match=r"segments\[0\]\.payload_offset"):
        linearize("cms", arm.replace(gravity=9.81))
    # joint springs at any joint: tests/test_arm_plant_springs.py
