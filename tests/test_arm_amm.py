"""The ``amm`` model of a serial arm (flm_exu.models.amm.arm): physics, not snapshots.

References: the single link's own ``amm`` run (a one-segment arm without gravity runs its
code path; the arm's own equations with one segment are the single link's clamped-basis
equations); the rigid chain's equations of motion (flm_exu.arm.rigid_simulate: Lagrange's
equations of rods, hubs, tip bodies and rotors, DOP853 to 1e-10) for very stiff links; the
energy balance (work of the joint drives = change of kinetic, strain and gravity's potential
energy + dissipation); the ``ancf`` arm (nonlinear cable elements, the reference model) in
time and its eigenfrequencies linearised by Exudyn (flm_exu.models.exudyn_adapter.linear).

Tolerances come from the discretisation: RK4's step error (fourth order) and, against the
ANCF, its trapezoidal step's O(dt²) phase error and the AMM's missing centrifugal
stiffening, which grows as the square of the joint rates (measured below).
"""

import math

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, TabulatedTorque, simulate
from flm_exu.arm import ArmParams, rigid_simulate
from flm_exu.arm_results import ArmResult
from flm_exu.models.amm import arm as amm_arm
from flm_exu.models.amm.settings import AMMSettings

LINK = LinkParams.from_preset("paper_table1")


def stiff(link: LinkParams, factor: float = 1e4) -> LinkParams:
    return link.replace(youngs_modulus=link.youngs_modulus * factor)


def two_links(gravity=None, factor=None, angles=(0.3, -0.5)):
    """The ANCF arm's test arm (tests/test_arm_ancf.py): link 1 carries the second motor's
    housing (a rigid tip body, offset 2 cm), joint 2 a geared rotor (G = 10) on it."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4, payload_offset=0.02)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    if factor is not None:
        s1, s2 = stiff(s1, factor), stiff(s2, factor)
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


def drives(scale=1.0):
    return (BangBang(0.3 * scale, 0.0, 0.15, 0.3), BangBang(-0.02 * scale, 0.05, 0.15, 0.25))


# ------------------------------------------------------------------ (a) one segment
@pytest.mark.parametrize("change", [
    # a rigid payload body (offset), a geared rotor on the rigid joint, bearing damping
    dict(payload_mass=0.05, payload_offset=0.01, payload_inertia=1e-6, rotor_inertia=1e-6,
         gear_ratio=3.0, bearing_damping=1e-3),
    # Coulomb friction and a joint spring with its own rotor (the single link's path only)
    dict(payload_mass=0.05, friction_torque=0.02, joint_stiffness=30.0, rotor_inertia=1e-5,
         gear_ratio=2.0)])
def test_one_segment_arm_is_the_single_link_bit_for_bit(change):
    link = LINK.replace(**change)
    drive = BangBang(0.3, 0.02, 0.1, 0.18)
    single = simulate("amm", link, drive, 0.25)
    arm = simulate("amm", ArmParams(segments=(link,)), (drive,), 0.25)
    assert isinstance(arm, ArmResult)
    assert arm.success == single.success and arm.message == single.message
    same = [(single.t, arm.t), (single.hub_angle, arm.joint_angle[:, 0]),
            (single.hub_rate, arm.joint_rate[:, 0]),
            (single.tip_deflection, arm.tip_deflection[0]),
            (single.deflection, arm.deflection[0]), (single.stations, arm.stations[0]),
            (single.root_strain, arm.root_strain[0]), (single.tip_position, arm.end_effector)]
    same += [(getattr(single.energy, f), getattr(arm.energy, f))
             for f in ("kinetic", "strain", "joint", "dissipated", "input_work")]
    for a, b in same:
        np.testing.assert_array_equal(a, b)
    assert arm.relative_energy_residual == single.relative_energy_residual
    # the torque the kernels held: the drive's, on the interval ending at each sample
    held = np.concatenate([[drive.torque(0.0)], drive.torque(arm.t[1:] - 1e-9)])
    np.testing.assert_array_equal(arm.applied_torque[:, 0], held)


@pytest.mark.parametrize("stiffening", [False, True])
def test_the_arms_equations_with_one_segment_are_the_single_links(stiffening):
    # the arm's own path (Jacobians of the chain, Cholesky solve) on one segment against the
    # single link's closed-form equations in the same clamped basis, step and grid: equal to
    # round-off (measured 5e-15 of the peaks; 7e-14 with the foreshortening, which for one
    # link is the single link's M̃ → M̃ − K_g); a payload body with offset and inertia, a
    # geared rotor, bearing and structural damping: every term of the kinetic energy
    link = LINK.replace(payload_mass=0.05, payload_offset=0.01, payload_inertia=1e-6,
                        rotor_inertia=1e-6, gear_ratio=3.0, bearing_damping=1e-3)
    drive = BangBang(0.3, 0.02, 0.1, 0.18)
    # (the checks off: this compares two code paths of one model, not the model with the
    # beam; the clamped basis of a torque-driven light hub is a poor one, 33 % off the ANCF)
    settings = AMMSettings(shapes="clamped", max_truncation_error=None,
                           max_stiffening_error=None, max_deflection=None,
                           max_form_error=None, geometric_stiffening=stiffening)
    single = simulate("amm", link, drive, 0.25, settings=settings)
    arm = ArmParams(segments=(link,))
    system = amm_arm.build_arm_system(arm, settings)
    plan = amm_arm.AMMArmPlan(arm, (drive,), 0.25, settings, system,
                              amm_arm._arm_grid((drive,), settings, 0.25),
                              step=single.stats["step"])
    general = amm_arm.run_arm(plan)
    assert single.success and general.success
    assert general.stats["steps"] == single.stats["steps"]
    pairs = [(single.hub_angle, general.joint_angle[:, 0]),
             (single.tip_deflection, general.tip_deflection[0]),
             (single.energy.kinetic, general.energy.kinetic),
             (single.energy.dissipated, general.energy.dissipated),
             (single.energy.input_work, general.energy.input_work),
             (single.root_strain, general.root_strain[0])]
    if not stiffening:
        # (with the stiffening the arm's end effector is foreshortened, the single link's
        # tip position is not)
        pairs.append((single.tip_position, general.end_effector))
    for a, b in pairs:
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max())
    assert general.relative_energy_residual == pytest.approx(single.relative_energy_residual,
                                                             rel=1e-6)


# ------------------------------------------------------------------ (b) rigid limit
@pytest.mark.parametrize("gravity", [None, 9.81])
def test_two_stiff_links_follow_the_rigid_chain(gravity):
    # E x 1e4: the links' own deflection is ~1.4e-6 m (2.4e-6 rad over 0.6 m); measured
    # error 2.4e-6 and 2.1e-6 rad of a 0.10 and 0.34 rad travel (horizontal), 2.4e-6 and
    # 2.0e-6 rad of 1.2 and 1.0 rad (falling under gravity): the links' flexibility, RK4's
    # error at the stability step (9.8e-6 s) being far below it
    arm = two_links(gravity=gravity, factor=1e4)
    r = simulate("amm", arm, drives(), 0.4, settings=dict(max_truncation_error=None))
    assert r.success, r.message
    gear = np.array([s.gear_ratio for s in arm.segments])
    _, q, _ = rigid_simulate(arm, lambda t: gear * np.array([d.torque(t) for d in drives()]),
                             0.4, times=r.t)
    travel = np.abs(q - q[0]).max(axis=0)
    error = np.abs(r.joint_angle - q).max(axis=0)
    assert np.all(travel > 0.1)
    assert np.all(error < 5e-5 * travel), (error, travel)
    tip_scale = [s.length * 1e-5 for s in arm.segments]
    assert all(np.abs(w).max() < b for w, b in zip(r.tip_deflection, tip_scale))
    assert r.applied_torque[:, 0].max() == pytest.approx(0.3)
    assert r.applied_torque[:, 1].min() == pytest.approx(-0.02)
    assert r.relative_energy_residual < 1e-6


# ------------------------------------------------------------------ (c) energy balance
def test_two_link_energy_balance_with_gravity():
    # the ANCF arm's energy case: flexible links (0.5 and 0.4 m) starting straight in a
    # vertical plane, sagging and ringing while both joints are driven; bearing damping at
    # both joints (relative at joint 2), Kelvin-Voigt damping in both links
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.01,
                      bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    d = (BangBang(0.6, 0.05, 0.2, 0.35), BangBang(0.03, 0.1, 0.2, 0.3))
    # the case is beyond the AMM's form: measured against the ANCF arm (16 elements, dt
    # 1e-4 s) the linear arm's tips are 81 % / 74 % off, the stiffened 14 % / 16 % (link 1
    # sags and swings to 9.6 % of its length), and the form check says so; the balance
    # holds for the model's own equations regardless
    refused = simulate("amm", arm, d, 0.5, settings=dict(n_modes=4, max_stiffening_error=None))
    assert not refused.success and "max_form_error" in refused.message
    r = simulate("amm", arm, d, 0.5, settings=dict(n_modes=4, max_stiffening_error=None,
                                                   max_form_error=None))
    assert r.success, r.message
    e = r.energy
    change = np.abs(e.gravity - e.gravity[0]).max()
    assert change > 0.1 and np.abs(e.input_work).max() > 0.1       # both matter
    assert e.dissipated[-1] > 0.01 and e.strain.max() > 0.01
    assert np.all(r.extra["dissipated_structural"][1:] > 0)
    # measured 4.6e-9 of (peak work + peak potential change): RK4's error alone (the
    # dissipation and work are integrated with the state)
    assert r.relative_energy_residual < 1e-5
    for x, d, tip in zip(r.stations, r.deflection, r.tip_deflection):
        assert x[0] == 0.0 and np.all(d[:, 0] == 0.0)
        np.testing.assert_array_equal(d[:, -1], tip)
        assert np.abs(tip).max() > 1e-3
    # the truncation check ran on both links (4 against 8 modes)
    assert all(v is not None and v < 0.1 for v in r.stats["truncation_errors"])
    phi = np.cumsum(arm.joint_angles)
    start = sum(s.length * np.array([math.cos(a), math.sin(a)])
                for s, a in zip(arm.segments, phi))
    np.testing.assert_allclose(r.end_effector[0], start, atol=1e-12)
    r.check("joint_angle", "tip_deflection")


def test_a_turned_start_is_the_same_motion_turned():
    # no gravity: the arm started at q1 = 1.1 rad moves as the one started at 0, turned
    a = simulate("amm", two_links(angles=(0.0, -0.5)), drives(0.1), 0.25,
                 settings=dict(n_modes=4))
    b = simulate("amm", two_links(angles=(1.1, -0.5)), drives(0.1), 0.25,
                 settings=dict(n_modes=4))
    assert a.success and b.success
    np.testing.assert_allclose(b.joint_angle - [1.1, 0.0], a.joint_angle, rtol=0, atol=1e-12)
    for x, y in zip(a.tip_deflection, b.tip_deflection):
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-10 * np.abs(x).max())
    turn = np.array([[math.cos(1.1), -math.sin(1.1)], [math.sin(1.1), math.cos(1.1)]])
    np.testing.assert_allclose(b.end_effector, a.end_effector @ turn.T, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ (d) against the ANCF
def test_two_link_bang_bang_agrees_with_the_ancf_arm():
    # a tenth of the rigid-limit case's torques (tip peaks 1.8e-3 and 1.2e-3 m, joint rates
    # up to 0.35 and 0.67 rad/s): measured against the ANCF arm at its default 8 elements
    # and dt = 5e-4 s, joints 0.50 % and 0.21 % of their travel, tips 2.1 % and 1.5 % of
    # their peaks (4 modes per link), nearly all the ANCF step's phase error (dt = 1e-4 s,
    # 16 elements: 0.18 %, 0.06 %, 0.78 %, 0.37 %; at a hundredth of the torques 0.033 %,
    # 0.013 %, 0.14 %, 0.08 %: tests slow below)
    pytest.importorskip("exudyn")
    arm = two_links()
    r = simulate("amm", arm, drives(0.1), 0.4, settings=dict(n_modes=4))
    ref = simulate("ancf", arm, drives(0.1), 0.4)
    assert r.success and ref.success, (r.message, ref.message)
    np.testing.assert_array_equal(r.t, ref.t)
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < 0.01 * travel)
    for mine, theirs in zip(r.tip_deflection, ref.tip_deflection):
        assert np.abs(mine - theirs).max() < 0.03 * np.abs(theirs).max()
    np.testing.assert_allclose(r.end_effector, ref.end_effector, rtol=0, atol=2e-4)


@pytest.mark.slow
@pytest.mark.parametrize("scale, stiffening, joints, tips", [
    # a hundredth of the torques: measured 3.3e-4, 1.3e-4 of the joints' travel, 1.4e-3,
    # 7.7e-4 of the tips' peaks (8 modes per link)
    (0.01, False, 1e-3, 5e-3),
    # a quarter, with the stiffening: 9.5e-4, 3.8e-4 and 3.9e-3, 1.7e-3 (6 modes; without
    # it 3.3e-3, 1.1e-3 and 1.4e-2, 7.0e-3: the error that falls as the square of the
    # torques with it, as the torques without)
    (0.25, True, 2e-3, 8e-3)])
def test_motion_agrees_with_a_fine_ancf_arm(scale, stiffening, joints, tips):
    pytest.importorskip("exudyn")
    arm = two_links()
    r = simulate("amm", arm, drives(scale), 0.4,
                 settings=dict(n_modes=8 if scale < 0.1 else 6, max_truncation_error=None,
                               geometric_stiffening=stiffening, max_stiffening_error=None))
    ref = simulate("ancf", arm, drives(scale), 0.4,
                   settings=dict(n_elements=16, dt=1e-4, output_step=1e-3))
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < joints * travel)
    for mine, theirs in zip(r.tip_deflection, ref.tip_deflection):
        assert np.abs(mine - theirs).max() < tips * np.abs(theirs).max()


def test_fast_motion_fails_the_stiffening_check_and_passes_with_the_stiffening():
    # the full torques: joint rates up to 3.4 and 6.7 rad/s, a tenth to a third of link 1's
    # first clamped frequency with the arm beyond at its tip; against the ANCF arm at 16
    # elements and dt = 1e-4 s link 1's tip is 9.0 % of its peak off without the centrifugal
    # stiffening, 5.3 % with it (measured; 6 modes per link). The stiffened companion says
    # 0.14 for link 1's tip (0.22 for its joint's rate, which the check compares too) and
    # fails the run, naming the link; with the stiffening it passes
    r = simulate("amm", two_links(), drives(), 0.4, settings=dict(n_modes=4))
    assert not r.success and r.stats["failed_check"] == "stiffening"
    assert r.message.startswith("link 1:") and "geometric_stiffening=True" in r.message
    assert 0.1 < r.stats["stiffening_error"] < 0.3
    assert 0.0 < r.t[-1] < 0.4 and len(r.tip_deflection[1]) == len(r.t)
    s = simulate("amm", two_links(), drives(), 0.4,
                 settings=dict(n_modes=4, geometric_stiffening=True))
    assert s.success, s.message
    assert s.relative_energy_residual < 1e-6            # measured 1.5e-8
    assert "stiffening_error" not in s.stats


def test_an_arm_falling_under_gravity_agrees_with_the_ancf_arm_with_the_stiffening():
    # the energy case's arm released at rest, joints free: it falls through 1.5 and 0.7 rad
    # in 0.5 s, the links loaded axially by gravity and the swing. Without the stiffening the
    # stiffened companion finds link 1's tip 0.36 of its peak off (and the ANCF arm at 16
    # elements, dt = 1e-4 s, 9.1 %); with it, measured against the ANCF arm at its defaults
    # joints 6.0e-6 and 2.3e-5 of their travel, tips 0.59 % and 0.65 % of their peaks (the
    # ANCF's step: at 16 elements and dt = 1e-4 s 1.2e-6, 8.3e-6, 0.059 %, 0.074 %)
    pytest.importorskip("exudyn")
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.01,
                      bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    rest = (BangBang(0.0), BangBang(0.0))
    linear = simulate("amm", arm, rest, 0.5, settings=dict(n_modes=4))
    assert not linear.success and linear.stats["failed_check"] == "stiffening"
    r = simulate("amm", arm, rest, 0.5, settings=dict(n_modes=4, geometric_stiffening=True))
    ref = simulate("ancf", arm, rest, 0.5)
    assert r.success and ref.success, (r.message, ref.message)
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(travel > 0.5)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < 1e-4 * travel)
    for mine, theirs in zip(r.tip_deflection, ref.tip_deflection):
        assert np.abs(mine - theirs).max() < 0.01 * np.abs(theirs).max()
    assert r.relative_energy_residual < 1e-8                 # measured 1.3e-12


def test_an_arm_hanging_at_rest_passes_its_balance():
    # hanging straight down, undriven: nothing moves but round-off, the balance's scale is
    # round-off too (1e-16 J); its floor is the round-off of gravity's potential (of order
    # 1 J from its datum at the base), which the residual stays below
    s1, s2 = two_links().segments
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-math.pi / 2, 0.0))
    r = simulate("amm", arm, (BangBang(0.0), BangBang(0.0)), 0.2,
                 settings=dict(geometric_stiffening=True, max_truncation_error=None))
    assert r.success, r.message
    assert np.abs(r.joint_angle - r.joint_angle[0]).max() < 1e-12


def test_two_modes_fail_the_truncation_check_naming_the_link():
    # 2 modes per link against 4: the tips 13 % and 19 % of their peaks off 8 modes
    # (measured), the companion's estimate 4/3 d above the bound on link 2
    r = simulate("amm", two_links(), drives(0.1), 0.4, settings=dict(n_modes=2))
    assert not r.success and r.stats["failed_check"] == "truncation"
    assert r.message.startswith("link ") and "n_modes" in r.message
    assert max(r.stats["truncation_errors"]) > 0.1


def test_a_large_deflection_fails_the_range_naming_the_link():
    # a soft second link (E / 100) under the full torque: its tip leaves 0.15 L first
    s1, s2 = two_links().segments
    soft = s2.replace(youngs_modulus=s2.youngs_modulus / 100)
    r = simulate("amm", ArmParams(segments=(s1, soft), joint_angles=(0.3, -0.5)),
                 (BangBang(0.3, 0.0, 0.15, 0.3), BangBang(0.05, 0.0, 0.15, 0.3)), 0.4,
                 settings=dict(max_stiffening_error=None, max_truncation_error=None))
    assert not r.success and r.stats["failed_check"] == "max_deflection"
    assert r.message.startswith("link 2's tip deflection exceeds")
    assert np.abs(r.tip_deflection[1]).max() <= 0.15 * soft.length


# ------------------------------------------------------------------ (e) frequencies
def test_flexible_frequencies_match_the_ancf_arms_eigenvalues():
    # linearised about the start (free joints, no gravity): the AMM arm with 8 clamped modes
    # per link against Exudyn's eigenvalues of the ANCF arm at 16 elements: measured
    # 16.58525 / 16.58526, 28.72491 / 28.72480, 43.40282 / 43.40242, 71.0245 / 71.0215 Hz
    # (relative gaps 3e-7, 4e-6, 9e-6, 4e-5; the ANCF's own mesh error at 8 elements: 6e-6,
    # 7e-6, 2e-5, 6e-5 of these)
    pytest.importorskip("exudyn")
    from flm_exu import natural_frequencies
    from flm_exu.models.ancf.arm import build_arm
    from flm_exu.models.ancf.settings import ANCFSettings
    from flm_exu.models.exudyn_adapter.linear import eigenfrequencies

    arm = two_links()
    mine = natural_frequencies("amm", arm, 4, settings=dict(n_modes=8))
    system = build_arm(arm, ANCFSettings(n_elements=16), (BangBang(0.0), BangBang(0.0)))
    ref = eigenfrequencies(system.mbs, 1.0)[:4]
    np.testing.assert_allclose(mine, ref, rtol=1e-4)
    # 2 modes per link (the default): the first 0.05 % high, the fourth 11 % (a Ritz basis,
    # from above)
    two = natural_frequencies("amm", arm, 4, settings=dict(n_modes=2))
    assert np.all(two >= mine * (1 - 1e-9)) and two[0] < 1.001 * mine[0]


# ------------------------------------------------------------------ (f) refusals
@pytest.mark.parametrize("bad, error, words", [
    ((BangBang(), Feedback(controller=lambda t, y: 0.0, outputs=("hub_angle",),
                           sample_time=1e-3)),
     ValueError, ["drives[1]", "Feedback", "motor torques only"]),
    # (prescribed joints and joint springs / friction: tests/test_arm_amm_joints.py)
    ((BangBang(),), ValueError, ["1 drive(s)", "2 joints"]),
    (BangBang(), TypeError, ["one drive per joint"]),
])
def test_bad_drives_refused_before_any_solve(bad, error, words):
    with pytest.raises(error) as info:
        simulate("amm", two_links(), bad, 0.1)
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("settings, word", [
    (dict(integrator="adaptive"), "integrator"), (dict(shapes="hub"), "shapes"),
    (dict(output_step=0.2), "output_step")])
def test_settings_the_arm_does_not_take_refused(settings, word):
    with pytest.raises(ValueError, match=word):
        simulate("amm", two_links(), (BangBang(), BangBang()), 0.1, settings=settings)


def test_an_arm_under_gravity_with_one_segment_runs_the_arms_equations():
    # the single link has no gravity: a one-segment arm in a vertical plane runs the arm's
    # own equations; a stiff link released near the bottom swings as the compound pendulum
    # T = 2π √(J_O / (m g d)) (1 + θ₀²/16) (measured 3e-6 off: the link's flexibility)
    s = stiff(LINK, 100).replace(length=0.3, payload_mass=0.1, payload_offset=0.02,
                                 payload_inertia=1e-5, damping_ratio=0.0)
    a0, g = 0.02, 9.81
    arm = ArmParams(segments=(s,), gravity=g, joint_angles=(-math.pi / 2 + a0,))
    J = s.rigid_inertia
    md = s.link_mass * s.length / 2 + s.payload_mass * s.payload_radius
    period = 2 * math.pi * math.sqrt(J / (md * g)) * (1 + a0**2 / 16)
    r = simulate("amm", arm, BangBang(0.0), 1.3 * period,
                 settings=dict(output_step=1e-4, max_truncation_error=None))
    assert r.success, r.message
    x = r.joint_angle[:, 0] + math.pi / 2
    k = np.flatnonzero(np.sign(x[:-1]) * np.sign(x[1:]) < 0)
    crossing = r.t[k] - x[k] * (r.t[k + 1] - r.t[k]) / (x[k + 1] - x[k])
    assert len(crossing) >= 3
    assert (crossing[2] - crossing[0]) / period == pytest.approx(1.0, abs=2e-5)
    assert r.relative_energy_residual < 1e-8


def test_initial_state_refused_for_an_arm():
    from flm_exu.initial import InitialState

    with pytest.raises((ValueError, NotImplementedError), match="arm"):
        simulate("amm", two_links(), (BangBang(), BangBang()), 0.1,
                 initial=InitialState(hub_rate=1.0))


@pytest.mark.slow
def test_three_stiff_links_follow_the_rigid_chain_under_gravity():
    # three segments, each joint's rotor geared differently, tip bodies with inertia: the
    # chain's indexing beyond two links
    def seg(**change):
        return stiff(LINK).replace(**change)

    arm = ArmParams(segments=(
        seg(length=0.5, payload_mass=0.15, payload_inertia=5e-5, payload_offset=0.02),
        seg(length=0.4, payload_mass=0.08, rotor_inertia=2e-6, gear_ratio=8.0,
            hub_inertia=5e-5, payload_inertia=2e-5),
        seg(length=0.3, payload_mass=0.03, rotor_inertia=1e-6, gear_ratio=5.0,
            hub_inertia=2e-5)), gravity=9.81, joint_angles=(0.4, -0.6, 0.5))
    d = (BangBang(0.5, 0.0, 0.15, 0.3), BangBang(0.05, 0.05, 0.15, 0.25),
         BangBang(-0.01, 0.0, 0.1, 0.2))
    r = simulate("amm", arm, d, 0.4, settings=dict(max_truncation_error=None))
    assert r.success, r.message
    gear = np.array([s.gear_ratio for s in arm.segments])
    _, q, _ = rigid_simulate(arm, lambda t: gear * np.array([x.torque(t) for x in d]), 0.4,
                             times=r.t)
    travel = np.abs(q - q[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - q).max(axis=0) < 5e-5 * travel)


@pytest.mark.slow
def test_three_flexible_links_agree_with_the_ancf_arm():
    # the three-link arm above, flexible (the paper's strip), horizontal, a tenth of the
    # torques, with the stiffening: against the ANCF arm at 16 elements and dt = 1e-4 s,
    # measured joints 0.24 %, 0.13 %, 0.023 % of their travel, tips 0.22 %, 0.33 %, 1.6 % of
    # their peaks (4.9e-3, 1.0e-3, 1.2e-4 m). At the full torques under gravity (link 1's tip
    # 9.5 % of its length) 20 %, 21 %, 8.9 %: the AMM's limit at large deflection, the single
    # link's too (its stiffened AMM 13 % off on a link at 5 % of its length, as the arm's
    # path with one segment)
    pytest.importorskip("exudyn")
    arm = ArmParams(segments=(
        LINK.replace(length=0.5, payload_mass=0.15, payload_inertia=5e-5, payload_offset=0.02),
        LINK.replace(length=0.4, payload_mass=0.08, rotor_inertia=2e-6, gear_ratio=8.0,
                     hub_inertia=5e-5, payload_inertia=2e-5),
        LINK.replace(length=0.3, payload_mass=0.03, rotor_inertia=1e-6, gear_ratio=5.0,
                     hub_inertia=2e-5)), joint_angles=(0.4, -0.6, 0.5))
    d = (BangBang(0.05, 0.0, 0.15, 0.3), BangBang(0.005, 0.05, 0.15, 0.25),
         BangBang(-0.001, 0.0, 0.1, 0.2))
    r = simulate("amm", arm, d, 0.4, settings=dict(n_modes=4, geometric_stiffening=True))
    ref = simulate("ancf", arm, d, 0.4, settings=dict(n_elements=16, dt=1e-4, output_step=1e-3))
    assert r.success and ref.success, (r.message, ref.message)
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < 5e-3 * travel)
    for mine, theirs in zip(r.tip_deflection, ref.tip_deflection):
        assert np.abs(mine - theirs).max() < 0.03 * np.abs(theirs).max()


@pytest.mark.slow
def test_three_links_tabulated_torques_off_grid_end():
    arm = ArmParams(segments=(LINK.replace(length=0.4, payload_mass=0.05),) * 3,
                    gravity=9.81, joint_angles=(0.2, 0.3, -0.4))
    drive = TabulatedTorque(times=(0.0, 0.1, 0.2, 0.3), torques=(0.0, 0.02, -0.02, 0.0))
    r = simulate("amm", arm, (drive, drive, drive), 0.30025,
                 settings=dict(n_modes=4, max_stiffening_error=None))
    assert r.success, r.message
    assert r.t[-1] == pytest.approx(0.30025)
    assert r.relative_energy_residual < 1e-5
    assert r.joint_angle.shape == (len(r.t), 3)


def test_a_link_too_stiff_to_check_leaves_its_tip_unvouched():
    # an independent tester's case: two 6 mm links falling from horizontal under gravity;
    # link 1's tip (3e-4 m) is below 1e-3 of its 1.5 m travel, so the companion checks skip
    # it, and without the stiffening it is 11.4 % off the ANCF arm (16 elements, dt 1e-4 s;
    # the stiffened AMM 0.1 %): the joints and the end effector are vouched for, the tips
    # and shapes are not
    thick = dict(thickness=0.006, second_moment=None)
    arm = ArmParams(segments=(LINK.replace(length=0.5, payload_mass=0.1, **thick),
                              LINK.replace(length=0.4, hub_inertia=1e-4, payload_mass=0.05,
                                           **thick)), gravity=9.81)
    r = simulate("amm", arm, (BangBang(0.0), BangBang(0.0)), 0.8)
    assert r.success
    assert None in r.stats["stiffening_errors"]
    assert not r.coverage["tip_deflection"].vouched and "link(s) 1" in r.coverage[
        "tip_deflection"].note
    r.check("joint_angle", "end_effector")
