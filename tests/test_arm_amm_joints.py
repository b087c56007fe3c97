"""Joint springs, Coulomb friction and prescribed joint motions in the ``amm`` arm
(flm_exu.models.amm.arm, kernels in amm.arm_kernels): physics, not snapshots.

References: two inertias on a spring, ω² = K_s (1/(G² I_r) + 1/J_link) (the rotor at the
gearbox output, its housing held); Coulomb's law with stiction (a joint torque below the
stiction threshold holds the joint, above it the rigid link accelerates at
G (u − T_f)/(J_link + G² I_r)); the energy balance (input work = kinetic + strain + gravity
+ the joint springs' potential + dissipation, the prescribed joints' constraint work Σ τ q̇
in the input); the single link's own AMM (the same physics: a one-segment arm run through
the arm's equations equals it in the same basis, step and grid); the rigid chain's inverse
dynamics τ = M(q) q̈ + c + g (flm_exu.arm.rigid_dynamics) for stiff links with every joint
prescribed; the ``ancf`` arm (nonlinear cable elements with the same joints,
exudyn_adapter.add_joint_drive / add_joint_motion) on the cases of tests/test_arm_joints.py
and tests/test_arm_prescribed.py.
"""

import math

import numpy as np
import pytest

from flm_exu import BangBang, CallableMotion, Feedback, LinkParams, SpinUp, TabulatedTorque, \
    natural_frequencies, \
    simulate
from flm_exu.arm import ArmParams
from flm_exu.models.amm import arm as amm_arm
from flm_exu.models.amm.settings import AMMSettings
from flm_exu.outputs import arm_outputs

from arm_helpers import (G, I_R, held_base_arm, link_inertia, rigid_joint_torques, ring_frequency,
                         stiff, stiff_arm)

LINK = LinkParams.from_preset("paper_table1")
#: the checks off where a test compares two code paths or holds a closed form (not the
#: model against the beam)
UNCHECKED = dict(max_truncation_error=None, max_stiffening_error=None, max_form_error=None)


def energy_arm(spring=2.0, friction1=0.03, gravity=9.81) -> ArmParams:
    """tests/test_arm_joints.py's energy case: flexible links, joint 2 with stiction, a
    spring (or rigid) and bearing damping, friction at joint 1 too."""
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=1e-5, payload_offset=0.02,
                      friction_torque=friction1, bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=2e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, joint_stiffness=spring, friction_torque=0.004,
                      bearing_damping=1e-4)
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=(-0.3, 0.4))


def energy_drives(scale=1.0):
    return (BangBang(0.6 * scale, 0.05, 0.2, 0.35), BangBang(0.03 * scale, 0.1, 0.2, 0.3))


# ------------------------------------------------------------------ (a) joint springs
def test_joint_2_spring_oscillates_at_two_inertias_on_a_spring():
    # a 2 ms torque pulse at joint 2, then free: closed form 160.69 rad/s; measured
    # -7.7e-5 (the stiff link's own flexibility; the ancf arm -8.2e-5)
    K = 5.0
    arm = held_base_arm(joint_stiffness=K)
    pulse = TabulatedTorque(times=(0.0, 0.002, 0.004), torques=(0.0, 0.02, 0.0))
    r = simulate("amm", arm, (BangBang(0.0), pulse), 0.2, settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    exact = math.sqrt(K * (1.0 / (G ** 2 * I_R) + 1.0 / link_inertia(arm.segments[1])))
    t = r.t[r.t > 0.01]
    rate = r.joint_rate[r.t > 0.01, 1]

    w = ring_frequency(t, rate, exact)
    assert abs(w / exact - 1.0) < 5e-4, (w, exact)
    assert np.abs(r.joint_angle[:, 0]).max() < 1e-6                # held
    # the rotor is its own coordinate, the spring's potential in the record (measured
    # residual 4e-11: RK4 at the stability step)
    assert r.extra["rotor_angle"].shape == (len(r.t), 1)
    assert r.energy.joint.max() > 0.5 * r.energy.input_work[-1]
    assert r.relative_energy_residual < 1e-8


def test_linearised_spring_mode_is_the_two_inertias():
    # the arm linearised at rest (the step's spectrum, natural_frequencies): with joint 1's
    # hub 1e3 kg m² and a stiff link 2, one frequency is the two-inertia mode of joint 2
    K = 5.0
    arm = held_base_arm(joint_stiffness=K)
    exact = math.sqrt(K * (1.0 / (G ** 2 * I_R) + 1.0 / link_inertia(arm.segments[1])))
    f = natural_frequencies("amm", arm, 1, dict(n_modes=2))
    assert 2 * math.pi * f[0] == pytest.approx(exact, rel=5e-4)


# ------------------------------------------------------------------ (b) friction
@pytest.mark.parametrize("ratio", [0.8, 1.5])
def test_joint_2_friction_holds_below_stiction_and_slips_above(ratio):
    Tf = 0.01
    arm = held_base_arm(friction_torque=Tf)
    u = ratio * Tf
    r = simulate("amm", arm, (BangBang(0.0), BangBang(u, 0.0, 1.0, 1.0)), 0.1,
                 settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    q = r.joint_angle[:, 1] - arm.joint_angles[1]
    friction = r.extra["friction_torque"][:, 1]
    if ratio < 1:
        # stuck: not a bit of motion; the friction holds the whole torque (motor side),
        # exactly: the held coordinate's own equation
        assert np.all(q == 0.0) and np.all(r.joint_rate[:, 1] == 0.0)
        np.testing.assert_allclose(friction, -u, rtol=1e-12)
        assert r.energy.dissipated[-1] == 0.0
    else:
        np.testing.assert_allclose(friction, -Tf, rtol=1e-12)
        a = G * (u - Tf) / (link_inertia(arm.segments[1]) + G ** 2 * I_R)
        # measured 4.4e-5 relative: link 1's and the stiff links' own small motions
        late = r.t > 0.005
        fit = np.polyfit(r.t[late], q[late], 2)
        assert 2 * fit[0] == pytest.approx(a, rel=1e-4)
        # its dissipation G T_f times the joint's turn (RK4 integrates the constant-torque
        # power exactly: measured 4e-15)
        assert r.energy.dissipated[-1] == pytest.approx(G * Tf * q[-1], rel=1e-9)
        assert r.relative_energy_residual < 1e-6


def test_both_joints_stick_under_torques_below_their_stiction():
    # two frictional joints, each below its threshold: neither moves, each friction holds
    # its own torque (the partitioned solve with both rotors held)
    arm = energy_arm(spring=None, gravity=None)
    drives = (BangBang(0.02, 0.0, 1.0, 1.0), BangBang(0.003, 0.0, 1.0, 1.0))
    r = simulate("amm", arm, drives, 0.05, settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    assert np.all(r.joint_rate == 0.0)
    np.testing.assert_array_equal(r.joint_angle, np.broadcast_to(arm.joint_angles,
                                                                 r.joint_angle.shape))
    np.testing.assert_allclose(r.extra["friction_torque"], [[-0.02, -0.003]] * len(r.t),
                               rtol=1e-12)
    assert np.abs(r.tip_deflection[0]).max() == 0.0


# ------------------------------------------------------------------ (c) energy balances
@pytest.mark.parametrize("spring", [2.0, None])
def test_energy_balance_with_springs_and_friction_under_gravity(spring):
    # flexible links under gravity, both joints driven and frictional (sticking and slipping
    # in turn), joint 2 sprung (or rigid), bearing and structural damping. RK4's balance:
    # measured 1.8e-7 (spring), 5.6e-7 (rigid)
    r = simulate("amm", energy_arm(spring), energy_drives(), 0.5,
                 settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    assert r.relative_energy_residual < 5e-6
    friction = r.extra["friction_torque"]
    for j, Ts in ((0, 0.03), (1, 0.004)):
        assert np.abs(friction[:, j]).max() <= Ts * (1 + 1e-12)
    # joint 2 sticks and slips in turn (joint 1, falling under gravity, slips from 25 ms on)
    slipping = np.isclose(np.abs(friction[:, 1]), 0.004, rtol=1e-12, atol=0.0)
    assert slipping.mean() > 0.3 and (~slipping).sum() > 20
    assert r.stats["events"] > 4
    if spring is not None:
        assert r.energy.joint.max() > 0.005
    else:
        assert np.all(r.energy.joint == 0.0)
    assert r.energy.dissipated[-1] > 0.1 * r.energy.input_work.max()


def test_energy_balance_with_springs_at_both_joints():
    # a sprung joint 1 too (its rotor on the ground, geared 3:1), both frictional, horizontal:
    # two rotor coordinates, both joints sticking and slipping; measured 1.2e-6
    arm = energy_arm(2.0, gravity=None)
    arm = arm.replace(segments=(arm.segments[0].replace(joint_stiffness=20.0,
                                                        rotor_inertia=1e-5, gear_ratio=3.0),
                                arm.segments[1]))
    r = simulate("amm", arm, energy_drives(0.5), 0.5, settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    assert r.extra["rotor_angle"].shape == (len(r.t), 2)
    assert r.relative_energy_residual < 1e-5
    for j, Ts in ((0, 0.03), (1, 0.004)):
        slipping = np.isclose(np.abs(r.extra["friction_torque"][:, j]), Ts, rtol=1e-12)
        assert 0.3 < slipping.mean() < 0.95
    assert r.energy.joint.max() > 0.01


# ------------------------------------------------------------------ (d) the single link
def _one_segment(link, drive, t_end):
    """The single link's AMM and the arm's own equations on the same link (gravity 0: not
    the single link's path), the same clamped basis, step and grid."""
    settings = AMMSettings(shapes="clamped", max_truncation_error=None,
                           max_stiffening_error=None, max_deflection=None,
                           max_form_error=None)
    single = simulate("amm", link, drive, t_end, settings=settings)
    arm = ArmParams(segments=(link,))
    drives = (drive,)
    system = amm_arm.build_arm_system(arm, settings, amm_arm.prescribed_joints(drives))
    plan = amm_arm.AMMArmPlan(arm, drives, t_end, settings, system,
                              amm_arm._arm_grid(drives, settings, t_end),
                              step=single.stats["step"])
    return single, amm_arm.run_arm(plan)


def test_the_arms_sprung_frictional_joint_is_the_single_links():
    # the single link's drive train (its rotor α at the gearbox output, the spring K_s
    # (α − θ), friction on the rotor with stiction, bearing) against the arm's rotor
    # coordinate ψ: the same equations, so equal to round-off and the switches' location
    # (1e-13 s): measured 1.4e-12 of the peaks (the friction torque 5e-11)
    link = LINK.replace(payload_mass=0.05, friction_torque=0.02, joint_stiffness=30.0,
                        rotor_inertia=1e-5, gear_ratio=2.0, bearing_damping=1e-3)
    drive = BangBang(0.3, 0.02, 0.1, 0.18)
    single, general = _one_segment(link, drive, 0.25)
    assert single.success and general.success
    assert single.stats["events"] > 2
    pairs = [(single.hub_angle, general.joint_angle[:, 0]),
             (single.tip_deflection, general.tip_deflection[0]),
             (single.extra["friction_torque"], general.extra["friction_torque"][:, 0]),
             (single.energy.joint, general.energy.joint),
             (single.energy.kinetic, general.energy.kinetic),
             (single.energy.dissipated, general.energy.dissipated),
             (single.energy.input_work, general.energy.input_work)]
    for a, b in pairs:
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * np.abs(a).max())


def test_the_arms_prescribed_joint_is_the_single_links_prescribed_hub():
    # the single link's prescribed hub (RK4 on the modes, the motion at each stage, the hub
    # torque that drives them) against the arm's held coordinate (the motion's quintic
    # Hermite between the RK4 nodes, exact at them): measured 6e-11 of the peaks
    link = LINK.replace(payload_mass=0.05, payload_offset=0.01, payload_inertia=1e-6,
                        rotor_inertia=1e-6, gear_ratio=3.0)
    drive = SpinUp(omega=3.0, t_ramp=0.2)
    single, general = _one_segment(link, drive, 0.3)
    assert single.success and general.success
    pairs = [(single.hub_angle, general.joint_angle[:, 0]),
             (single.hub_rate, general.joint_rate[:, 0]),
             (single.hub_torque, general.applied_torque[:, 0]),
             (single.tip_deflection, general.tip_deflection[0]),
             (single.energy.input_work, general.energy.input_work)]
    for a, b in pairs:
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-8 * np.abs(a).max())


# ------------------------------------------------------------------ (e) prescribed joints


@pytest.mark.parametrize("gravity, start", [
    (None, 0.0), pytest.param(9.81, 0.3, marks=pytest.mark.slow)])   # (~3 s each)
def test_prescribed_stiff_arm_takes_the_rigid_inverse_dynamics(gravity, start):
    arm = stiff_arm(gravity)
    drives = (SpinUp(omega=2.0, t_ramp=0.4), SpinUp(omega=-3.0, t_ramp=0.5))
    r = simulate("amm", arm, drives, 0.55, settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    # the rigid chain's torques for the motions (its rotors bypassed by the ideal drives)
    q, qd, tau = rigid_joint_torques(arm, drives, r.t)
    # the joints follow their motions to round-off (set at every node from the motion)
    np.testing.assert_allclose(r.joint_angle, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.joint_rate, qd, rtol=0, atol=1e-12)
    peak = np.abs(tau).max(axis=0)
    window = r.t >= start
    error = np.abs(r.applied_torque - tau)[window].max(axis=0)
    # measured: horizontal 3.4e-4 and 6.0e-4 of the peaks (the links' residual ringing at
    # ~140 Hz, as the ancf arm's); vertical from 0.3 s 6.9e-5 and 1.1e-4
    assert np.all(error < 1e-3 * peak), (error, peak)
    if gravity is not None:
        assert np.abs(tau[window, 0]).min() > 0.3 * peak[0]
    # the constraints' work is the input; RK4's balance (measured 2e-11)
    assert r.relative_energy_residual < 1e-8


def test_energy_balance_counts_the_prescribed_joints_work():
    # tests/test_arm_prescribed.py's case: flexible links under gravity, joint 1 prescribed,
    # joint 2 a motor torque with bearing damping
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.01)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    drives = (SpinUp(omega=2.0, t_ramp=0.25), BangBang(0.03, 0.1, 0.2, 0.3))
    r = simulate("amm", arm, drives, 0.4, settings=dict(UNCHECKED, n_modes=3,
                                                        output_step=2e-4))
    assert r.success, r.message
    e = r.energy
    # the input work (integrated with the state) against joint 1's trapezoidal Σ τ Δq of
    # its recorded constraint torques and joint 2's G u Δq (u constant between samples):
    # equal to the trapezoidal rule's error at 2e-4 s (measured 8.5e-6 of the work)
    tau, q = r.applied_torque[:, 0], r.joint_angle[:, 0]
    w1 = np.concatenate([[0.0], np.cumsum(0.5 * (tau[1:] + tau[:-1]) * np.diff(q))])
    u2 = 5.0 * drives[1].torque(0.5 * (r.t[1:] + r.t[:-1]))
    w2 = np.concatenate([[0.0], np.cumsum(u2 * np.diff(r.joint_angle[:, 1]))])
    np.testing.assert_allclose(e.input_work, w1 + w2, rtol=0, atol=2e-5 * abs(w1[-1]))
    assert abs(w1[-1]) > 0.1
    assert abs(e.input_work[-1] - w1[-1]) < 0.5 * abs(w1[-1])
    # the balance closes to RK4's error (measured 1.8e-9)
    assert r.relative_energy_residual < 1e-6
    assert e.strain.max() > 1e-3 and e.dissipated[-1] > 0


def _carried_body(s1: LinkParams, s2: LinkParams) -> LinkParams:
    """Link 1 carrying tip body 1, hub 2, link 2 and payload 2 as one rigid body (joint 2
    held straight): its mass, centre beyond link 1's tip along the tangent, inertia."""
    parts = [(s1.payload_mass, s1.payload_offset, s1.payload_inertia),
             (0.0, 0.0, s2.hub_inertia),
             (s2.link_mass, 0.5 * s2.length, s2.link_mass * s2.length**2 / 12.0),
             (s2.payload_mass, s2.length + s2.payload_offset, s2.payload_inertia)]
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    J = sum(p[2] + p[0] * (p[1] - c) ** 2 for p in parts)
    return s1.replace(payload_mass=m, payload_offset=c, payload_inertia=J)


def test_spun_up_arm_with_joint_2_held_is_the_single_link_carrying_link_2():
    # joint 2 prescribed (held) and link 2 stiff (E x 1e3): the arm beyond joint 2 is one
    # rigid body on link 1's tip, so link 1 is the single link carrying it (link 1's modes
    # see the held joint locked: the same clamped basis). They differ at second order in the
    # tip's slope: the arm turns link 2 with the slope exactly, the single link's payload is
    # linearised in it. Measured 2.6e-4 of the tip peak (9.6 mm) and 1.8e-4 of the torque's,
    # 5.3e-5 and 3.9e-5 at half the spin (a fifth: second order, and link 2's stiff ringing)
    s1 = LINK.replace(length=0.6, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.02,
                      damping_ratio=0.0)
    s2 = stiff(LINK, 1e3).replace(length=0.3, payload_mass=0.05, hub_inertia=1e-5,
                                  rotor_inertia=1e-6, gear_ratio=5.0)
    hold = CallableMotion(angle_fn=lambda t: 0.0, rate_fn=lambda t: 0.0,
                          acceleration_fn=lambda t: 0.0, label="hold")
    settings = dict(UNCHECKED, n_modes=2, shapes="clamped", max_deflection=None)
    errors = []
    for omega in (0.25, 0.125):
        drive = SpinUp(omega=omega, t_ramp=0.3)
        r = simulate("amm", ArmParams(segments=(s1, s2)), (drive, hold), 0.4,
                     settings=settings)
        one = simulate("amm", _carried_body(s1, s2), drive, 0.4, settings=settings)
        assert r.success and one.success, (r.message, one.message)
        np.testing.assert_array_equal(r.joint_angle[:, 1], 0.0)
        peak = np.abs(one.tip_deflection).max()
        assert peak > 4e-3
        tip = np.abs(r.tip_deflection[0] - one.tip_deflection).max() / peak
        torque = (np.abs(r.applied_torque[:, 0] - one.hub_torque).max()
                  / np.abs(one.hub_torque).max())
        errors.append((tip, torque))
    assert errors[0][0] < 5e-4 and errors[0][1] < 5e-4, errors
    assert errors[1][0] < errors[0][0] / 3 and errors[1][1] < errors[0][1] / 3, errors


# ------------------------------------------------------------------ (f) against the ANCF
def test_sprung_frictional_arm_agrees_with_the_ancf_arm():
    # the energy case horizontal at a fifth of its torques (tips 1.3 % and 0.2 % of the
    # lengths: the AMM's small-deformation range), joint 2 sprung, friction at both joints.
    # Measured against the ANCF arm at 8 elements and dt = 1e-4 s (4 modes): joints 0.09 %
    # and 0.18 % of their travel, tips 0.16 % and 0.26 % of their peaks, the springs' peak
    # energy 1e-4; against 16 elements at 5e-5 s (6 modes) half of that (0.05 %, 0.04 %,
    # 0.08 %, 0.15 %): the gap is the ANCF's step and mesh, converging
    pytest.importorskip("exudyn")
    arm = energy_arm(spring=2.0, gravity=None)
    r = simulate("amm", arm, energy_drives(0.2), 0.5,
                 settings=dict(UNCHECKED, n_modes=4, geometric_stiffening=True))
    ref = simulate("ancf", arm, energy_drives(0.2), 0.5,
                   settings=dict(n_elements=8, dt=1e-4, max_mesh_error=None,
                                 max_step_fraction=None, max_phase_error=None))
    assert r.success and ref.success, (r.message, ref.message)
    np.testing.assert_allclose(r.t, ref.t, rtol=0, atol=1e-12)
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < 5e-3 * travel)
    for i in range(2):
        peak = np.abs(ref.tip_deflection[i]).max()
        assert np.abs(r.tip_deflection[i] - ref.tip_deflection[i]).max() < 1e-2 * peak
    assert r.energy.joint.max() == pytest.approx(ref.energy.joint.max(), rel=2e-3)
    # what the friction and bearings dissipate, and the work put in (measured 1.3e-4,
    # 1.0e-4). (The holding torques while stuck carry the rotor's reaction to its housing's
    # ringing, model by model, and breakaways near the threshold shift by a few ms: not
    # compared sample by sample)
    assert r.energy.dissipated[-1] == pytest.approx(ref.energy.dissipated[-1], rel=2e-3)
    assert r.energy.input_work[-1] == pytest.approx(ref.energy.input_work[-1], rel=2e-3)


@pytest.mark.slow      # ~3.3 s (the sprung, frictional case above stays in the default run)
def test_prescribed_and_sprung_arm_agrees_with_the_ancf_arm():
    # any mix: joint 1 prescribed (a spin-up), joint 2 a motor torque on a sprung,
    # frictional joint; horizontal. Measured (4 modes; ANCF 8 elements, dt = 1e-4 s): joint
    # 1 to 2e-16 rad, joint 2 1.2e-4 of its travel, tips 5.1e-4 and 2.3e-3 of their peaks,
    # joint 1's torque 2.3e-3 of its peak, the springs' peak energy 4e-5, the work 9e-5
    # (ANCF 16 elements at 5e-5 s, 6 modes: 8.9e-5, 4.8e-4, 1.5e-3, 6.9e-4: the ANCF's step)
    pytest.importorskip("exudyn")
    arm = energy_arm(spring=2.0, friction1=0.0, gravity=None)
    drives = (SpinUp(omega=1.0, t_ramp=0.25), BangBang(0.006, 0.1, 0.2, 0.3))
    r = simulate("amm", arm, drives, 0.4,
                 settings=dict(UNCHECKED, n_modes=4, geometric_stiffening=True))
    ref = simulate("ancf", arm, drives, 0.4,
                   settings=dict(n_elements=8, dt=1e-4, max_mesh_error=None,
                                 max_step_fraction=None, max_phase_error=None))
    assert r.success and ref.success, (r.message, ref.message)
    np.testing.assert_allclose(r.joint_angle[:, 0], ref.joint_angle[:, 0], rtol=0, atol=1e-12)
    travel = np.abs(ref.joint_angle[:, 1] - ref.joint_angle[0, 1]).max()
    assert np.abs(r.joint_angle[:, 1] - ref.joint_angle[:, 1]).max() < 1e-3 * travel
    for i in range(2):
        peak = np.abs(ref.tip_deflection[i]).max()
        assert np.abs(r.tip_deflection[i] - ref.tip_deflection[i]).max() < 5e-3 * peak
    peak = np.abs(ref.applied_torque[:, 0]).max()
    assert np.abs(r.applied_torque[:, 0] - ref.applied_torque[:, 0]).max() < 5e-3 * peak
    assert r.energy.joint.max() == pytest.approx(ref.energy.joint.max(), rel=1e-3)
    assert r.energy.input_work[-1] == pytest.approx(ref.energy.input_work[-1], rel=1e-3)


# ------------------------------------------------------------------ (g) the checks
def test_companions_run_the_same_joints():
    # the truncation and stiffening companions of a sprung, frictional, partly prescribed
    # arm get its joints and drives. Measured: the 4-mode companion's tips 1.2e-3 and 2.2e-2
    # of the run's peaks, the stiffened one's 2.6e-3 and 5.5e-3; the same arm with joint 2
    # rigid and frictionless (what a companion without the joints would run) 0.22 and 0.88
    arm = energy_arm(spring=2.0, gravity=None)
    drives = (SpinUp(omega=1.0, t_ramp=0.25), BangBang(0.006, 0.1, 0.2, 0.3))
    settings = AMMSettings(n_modes=2, max_form_error=None)
    plan = amm_arm.build_arm_plan(arm, drives, 0.4, settings)
    assert plan.system.prescribed == (True, False) and plan.system.n_rotors == 1
    r = amm_arm.run_arm(plan)
    assert r.success, r.message
    peaks = [np.abs(r.tip_deflection[i]).max() for i in range(2)]
    for name, other in (("truncation", replace_settings(plan, n_modes=4)),
                        ("stiffening", replace_settings(plan, geometric_stiffening=True))):
        tips = amm_arm._companion_tips(plan, other)()
        errors = [np.abs(tips[i] - r.tip_deflection[i]).max() / peaks[i] for i in range(2)]
        assert max(errors) < 0.05, (name, errors)
    bare = arm.replace(segments=(arm.segments[0], arm.segments[1].replace(
        joint_stiffness=None, friction_torque=0.0)))
    without = simulate("amm", bare, drives, 0.4, settings=dict(UNCHECKED, n_modes=2))
    errors = [np.abs(without.tip_deflection[i] - r.tip_deflection[i]).max() / peaks[i]
              for i in range(2)]
    assert min(errors) > 0.1, errors
    # the run with its checks: the estimates are the ones above
    checked = simulate("amm", arm, drives, 0.4, settings=dict(n_modes=2, max_form_error=None))
    assert checked.success, checked.message
    assert max(checked.stats["truncation_errors"]) < 0.05
    assert max(checked.stats["stiffening_errors"]) < 0.05


def replace_settings(plan, **change):
    from dataclasses import replace

    return replace(plan.settings, dt=None, max_truncation_error=None, max_form_error=None,
                   max_stiffening_error=None, max_deflection=None, **change)


def test_feedback_closes_the_loop_with_springs_and_friction():
    # a PD per joint on the sprung, frictional arm: the friction state carries over from
    # sample to sample; the balance closes (measured 7e-7) and the joints settle near their
    # set points (within the stiction's dead band T_s / K_p: measured 3.2e-3 and 7.0e-3 rad
    # off, the bands 0.03 and 0.02 rad)
    arm = energy_arm(spring=2.0, gravity=None)
    target = np.array(arm.joint_angles) + (0.1, -0.1)

    def pd(t, y):
        return [-1.0 * (y["joint_angle_1"] - target[0]) - 0.1 * y["joint_rate_1"],
                -0.2 * (y["joint_angle_2"] - target[1]) - 0.01 * y["joint_rate_2"]]

    fb = Feedback(pd, outputs=arm_outputs(2, ("joint_angle", "joint_rate")), sample_time=1e-3)
    r = simulate("amm", arm, fb, 1.0, settings=dict(UNCHECKED, n_modes=2))
    assert r.success, r.message
    assert r.relative_energy_residual < 5e-6
    assert r.stats["events"] > 2
    friction = r.extra["friction_torque"]
    assert np.abs(friction[:, 0]).max() <= 0.03 * (1 + 1e-12)
    err = np.abs(r.joint_angle[-1] - target)
    assert err[0] < 0.03 / 1.0 + 1e-3 and err[1] < 0.004 / 0.2 + 1e-3


# ------------------------------------------------------------------ (h) refusals
@pytest.mark.parametrize("drives, words", [
    ((CallableMotion(angle_fn=lambda t: 0.1 + t, rate_fn=lambda t: 1.0,
                     acceleration_fn=lambda t: 0.0), BangBang()),
     ["drives[0]", "angle(0) = rate(0) = 0", "joint_angles"]),
    ((BangBang(), SpinUp(omega=1.0, t_ramp=0.1), BangBang()), ["3 drive(s)", "2 joints"]),
    ((BangBang(), CallableMotion(angle_fn=lambda t: 0.0 if t < 0.05 else math.nan,
                                 rate_fn=lambda t: 0.0, acceleration_fn=lambda t: 0.0)),
     ["drives[1]", "not finite", "t = 0.05"]),
])
def test_bad_drives_refused_before_any_solve(drives, words, monkeypatch):
    def no_run(*args, **kwargs):
        raise AssertionError("the integrator ran")

    monkeypatch.setattr(amm_arm, "_arm_rk4", no_run)
    arm = energy_arm(gravity=None)
    with pytest.raises(ValueError) as info:
        simulate("amm", arm, drives, 0.1)
    for word in words:
        assert word in str(info.value)


# ------------------------------------------------------------------ the joints checked too
def test_the_truncation_check_compares_the_joints_rates_not_only_the_tips():
    """The adversarial tester's stiff, geared, sprung arm under sine torques (0.28 s): with 4
    modes per link its tips were 0.033 / 0.067 of their peaks off the converged ancf arm (16
    elements, dt 2.5e-5 s) but joint_rate_2 0.192 of its peak (joint 2 turns with link 1's
    tip slope, which converges slower in the modes than the tip), and the run was a success
    vouching for it; 8 modes: all within 0.3 %. The check now compares each joint's travel
    and rate with the companion's too, and names the output that decided."""
    t = np.linspace(0.0, 1.0, 401)
    s1 = LINK.replace(length=0.8, payload_mass=0.05, rotor_inertia=2e-5, gear_ratio=50.0,
                      joint_stiffness=200.0, friction_torque=0.002)
    s2 = LINK.replace(length=0.35, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=20.0,
                      hub_inertia=3e-5, joint_stiffness=100.0, friction_torque=0.0008)
    arm = ArmParams(segments=(s1, s2), joint_angles=(0.0, 0.6))
    drives = tuple(TabulatedTorque(tuple(t), tuple(a * np.sin(2 * np.pi * f * t)))
                   for a, f in ((0.006, 6.0), (0.0012, 9.0)))
    r = simulate("amm", arm, drives, 0.28, {"n_modes": 4, "geometric_stiffening": True})
    assert not r.success
    assert "link 2: joint_rate_2 off by up to" in r.message
    # the estimate (the 8-mode companion, x 4/3) bounds the true 0.192
    assert r.stats["truncation_errors"][1] > 0.192
    assert r.stats["truncation_output_2"] == "joint_rate_2"
