"""Feedback and the linear plant of the ``cms`` arm (flm_exu.models.cms.arm, .cms.arm_plant):
physics, not snapshots.

References, each beside its test: a PD's set point (a free arm without gravity or friction
comes to rest where the PD's torque vanishes) and the ``ancf`` arm under the same loop
(tests/test_arm_control.py's PD); the arm's own run at small amplitude against its plant
(the trapezoidal rule's O(dt²) error: a quarter at half the step); Exudyn's eigenvalues of
the same assembled chain (``natural_frequencies("cms", arm)``); the rigid chain's inertia
(flm_exu.arm.rigid_dynamics) at low frequency.

Tolerances come from the discretisation (tests/test_arm_cms.py): the coarse mesh (L/16
bricks, 4 modes a link, ν = 0 so that the solid is the beam) puts the arm's first four
frequencies +5e-4 … +6e-3 above the 8-mode ``amm`` arm's (measured here); the ANCF arm's
8 elements and both steps add their own phase error; a PD's derivative reads the joint rate,
which carries the links' high modes, so the torques differ more than the angles.
"""

import math

import numpy as np
import pytest

from flm_exu import (BangBang, CallableMotion, Feedback, LinkParams, SpinUp, TabulatedTorque,
                     linearize, natural_frequencies, simulate)
from flm_exu.arm import ArmParams, rigid_dynamics
from flm_exu.outputs import arm_outputs

pytest.importorskip("exudyn")

LINK = LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="module", autouse=True)
def session_cache(tmp_path_factory):
    import os

    old = os.environ.get("FLM_EXU_CACHE")
    os.environ["FLM_EXU_CACHE"] = str(tmp_path_factory.mktemp("cms_arm_control_cache"))
    yield
    if old is None:
        del os.environ["FLM_EXU_CACHE"]
    else:
        os.environ["FLM_EXU_CACHE"] = old


def two_links(gravity=None, angles=(0.3, -0.5), damping=None):
    """tests/test_arm_control.py's arm without the housing's offset (the cms arm holds an
    offset payload on segment 0 only without gravity; tests/test_arm_cms.py's arm)."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    if damping is not None:
        s1, s2 = s1.replace(damping_ratio=damping), s2.replace(damping_ratio=damping)
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


#: the coarse mesh (16 bricks along the 0.6 m link), the solid a beam (ν = 0)
COARSE = dict(mesh_size=0.0375, n_modes=4, poisson_ratio=0.0)
OFF = dict(max_step_error=None, max_stiffening_error=None)

# tests/test_arm_control.py's PD per joint (motor side; joint 2: G = 10)
TARGET = np.array([0.4, -0.4])
KP, KD = np.array([7.9, 0.079]), np.array([1.26, 0.0125])
READS = arm_outputs(2, ("joint_angle", "joint_rate"))


def pd(t, y):
    q = np.array([y["joint_angle_1"], y["joint_angle_2"]])
    rate = np.array([y["joint_rate_1"], y["joint_rate_2"]])
    return -KP * (q - TARGET) - KD * rate


# ------------------------------------------------------------------ (a) feedback
def test_a_pd_per_joint_reaches_its_set_point_and_agrees_with_the_ancf_arm():
    # from (0.3, -0.5) to (0.4, -0.4) rad in 2 s; both at dt = 5e-4 s (the PD's derivative
    # reads the rate at the sample: the same step in both, or the links' high modes in it
    # differ). Measured: 2.7e-4 and 5.2e-4 rad from the target in both (the slow pole still
    # settling); joints 5.7e-5 and 1.8e-4 rad apart (0.05 %, 0.11 % of their travel),
    # torques 4.2 % and 2.4 % of their peaks, tips 0.19 % and 2.0 %, the end effector
    # 1.7e-4 m: the amm arm's agreement with the ancf (tests/test_arm_control.py: 5e-4
    # rad, 6 % and 3 %)
    arm = two_links()
    drive = Feedback(pd, outputs=READS, sample_time=5e-4)
    cms = simulate("cms", arm, drive, 2.0, settings=dict(COARSE, **OFF))
    ancf = simulate("ancf", arm, drive, 2.0, settings=dict(max_mesh_error=None))
    assert cms.success and ancf.success, (cms.message, ancf.message)
    for r in (cms, ancf):
        assert np.all(np.abs(r.joint_angle[-1] - TARGET) < 1e-3)
    assert np.abs(cms.joint_angle - ancf.joint_angle).max() < 5e-4
    peak = np.abs(ancf.applied_torque).max(axis=0)
    assert np.all(np.abs(cms.applied_torque - ancf.applied_torque).max(axis=0) < 6e-2 * peak)
    for a, b in zip(cms.tip_deflection, ancf.tip_deflection):
        assert np.abs(a - b).max() < 3e-2 * np.abs(b).max()
    assert cms.drive == [drive.to_dict()]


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


@pytest.mark.parametrize("resettable", [True, False])
def test_the_companions_close_the_same_loop_or_replay_and_leave_the_controller(resettable):
    # called once a sample by the run only (200 samples in 0.1 s), whether the stiffening
    # pair (the amm arm) and the step companion ran a deep copy (at half the step: the loop
    # at twice it would not keep the sample instants) or replayed the torques the run held
    # (at twice the step: the replayed loads need no sample instants). Measured: stiffening
    # 7e-4, 1.1e-2 (copy) and 2.5e-3, 1.5e-2 (replay) of the tips, step 1.0e-2, 1.7e-2 and
    # 5.6e-3, 1.7e-2
    c = Counting(resettable)
    drive = Feedback(c, outputs=READS, sample_time=5e-4)
    assert (drive.fresh() is None) == (not resettable)
    r = simulate("cms", two_links(), drive, 0.1, settings=COARSE)
    assert r.success, r.message
    assert c.calls == 200
    for key in ("stiffening_errors", "step_errors"):
        assert all(v is not None and 0.0 <= v < 0.1 for v in r.stats[key]), key
    assert r.stats["step_companion"] == (2.5e-4 if resettable else 1e-3)
    r.check("joint_angle", "tip_deflection")


def test_saturation_per_joint_clips_each_joint():
    drive = Feedback(pd, outputs=READS, sample_time=5e-4, saturation=(0.2, 0.005))
    r = simulate("cms", two_links(), drive, 0.05, settings=dict(COARSE, **OFF))
    assert r.success, r.message
    assert np.abs(r.applied_torque[:, 0]).max() == pytest.approx(0.2)
    assert np.abs(r.applied_torque[:, 1]).max() == pytest.approx(0.005)


def test_a_loop_on_the_root_strain_runs_and_nothing_is_vouched_for():
    # root_strain_i is offered (the result's own), but the cms never vouches for it: a loop
    # closed on it vouches for no output
    names = READS + ("root_strain_1", "tip_deflection_2")
    seen = []

    def law(t, y):
        seen.append((y["root_strain_1"], y["tip_deflection_2"]))
        return pd(t, y)

    r = simulate("cms", two_links(), Feedback(law, outputs=names, sample_time=5e-4), 0.02,
                 settings=dict(COARSE, **OFF, output_step=5e-4))
    assert r.success, r.message
    # the readings are the result's histories at the sample instants
    strain, tip = np.array(seen).T
    np.testing.assert_allclose(strain[1:], r.root_strain[0][1:len(strain)], rtol=0,
                               atol=1e-12 * np.abs(strain).max())
    np.testing.assert_allclose(tip[1:], r.tip_deflection[1][1:len(tip)], rtol=0,
                               atol=1e-12 * np.abs(tip).max())
    assert np.abs(strain).max() > 0
    for name in ("joint_angle", "tip_deflection", "root_strain"):
        assert not r.coverage[name].vouched
    assert "root_strain_1" in r.coverage["joint_angle"].note


def test_a_one_segment_arm_under_an_arms_feedback_runs_the_chain():
    link = LINK.replace(payload_mass=0.05)
    arm = ArmParams(segments=(link,))
    law = Feedback(lambda t, y: [-2.0 * (y["joint_angle_1"] - 0.05) - 0.2 * y["joint_rate_1"]],
                   outputs=arm_outputs(1, ("joint_angle", "joint_rate")), sample_time=1e-3)
    r = simulate("cms", arm, law, 0.05, settings=dict(COARSE, mesh_size=0.9 / 16, **OFF))
    assert r.success, r.message
    assert "single_link" not in r.stats and r.joint_angle[-1, 0] > 0.0


# ------------------------------------------------------------------ (b) the linear plant
def test_the_linear_plant_is_the_small_amplitude_run():
    # tests/test_arm_control.py's ramps (the arm turns by 1e-5 rad). Measured at dt = 5e-4
    # s: joints 3.9e-4, 1.5e-4, tips 4.9e-3, 3.8e-3 of their peaks; at 2.5e-4 s 1.0e-4,
    # 3.7e-5, 1.2e-3, 9.5e-4: the run's O(dt²) step error, the plant is the run's model
    import control as ct

    arm = two_links()
    names = arm_outputs(2, ("joint_angle", "tip_deflection"))
    plant = linearize("cms", arm, outputs=names, settings=COARSE)
    drives = (TabulatedTorque((0.0, 0.02, 0.1, 0.12), (0.0, 1e-5, 1e-5, 0.0)),
              TabulatedTorque((0.0, 0.03, 0.06, 0.09), (0.0, -3e-6, -3e-6, 0.0)))
    r = simulate("cms", arm, drives, 0.3, settings=dict(COARSE, **OFF, output_step=1e-3))
    assert r.success, r.message
    u = np.array([[d.torque(t) for t in r.t] for d in drives])
    y = ct.forced_response(plant, T=r.t, U=u).outputs
    runs = [r.joint_angle[:, 0] - 0.3, r.joint_angle[:, 1] + 0.5, r.tip_deflection[0],
            r.tip_deflection[1]]
    for k, (lin, run) in enumerate(zip(y, runs)):
        bound = 1e-3 if k < 2 else 1e-2
        assert np.abs(lin - run).max() < bound * np.abs(run).max(), names[k]


@pytest.mark.parametrize("configuration", [(0.3, -0.5), (0.0, 0.0), (1.0, 1.5)])
def test_a_free_arms_plant_has_2n_zero_poles_and_the_natural_frequencies(configuration):
    # undamped links: the poles are ±iω. Against natural_frequencies("cms") of the same
    # chain (measured 1e-12 apart: the same M and K), and the 8-mode amm arm's
    # (+5e-4 … +6.7e-3 measured, the coarse mesh stiff: tests/test_arm_cms.py)
    arm = two_links(damping=0.0)
    plant = linearize("cms", arm, configuration=configuration, settings=COARSE)
    own = natural_frequencies("cms", arm, 8, COARSE, configuration=configuration)
    amm = natural_frequencies("amm", arm, 4, dict(n_modes=8), configuration=configuration)
    poles = np.array(sorted(plant.poles(), key=abs))
    assert len(poles) == 2 * (2 + 2 * 4)              # 2 rigid + 4 modes a link, doubled
    assert np.abs(poles[:4]).max() < 1e-9 * np.abs(poles).max()
    flexible = np.abs(poles[4::2]) / (2 * np.pi)
    np.testing.assert_allclose(flexible, own, rtol=1e-9)
    assert np.abs(poles[4:].real).max() < 1e-9 * np.abs(poles[4:]).max()
    np.testing.assert_allclose(flexible[:4], amm, rtol=1e-2)
    assert np.all(flexible[:4] > amm)
    assert list(plant.input_labels) == ["torque_1", "torque_2"]
    # at low frequency the rigid chain: joint angles / torques → G M⁻¹ / s² (measured
    # 1.0e-4 … 1.6e-4 of its largest entry: the links' flexibility at 0.05 Hz and the
    # solid's mass against the beam's)
    M = rigid_dynamics(arm.replace(joint_angles=configuration), np.array(configuration),
                       np.zeros(2))[0]
    s = 1j * 2 * np.pi * 0.05
    reference = np.linalg.solve(M, np.diag([1.0, 10.0]))
    assert np.abs(plant(s) * s**2 - reference).max() < 1e-3 * np.abs(reference).max()


# ------------------------------------------------------------------ (c) refusals
def _never(t, y):
    raise AssertionError("a refused run called its controller")


@pytest.fixture
def no_solver(monkeypatch):
    """Fail the test if anything is meshed or solved."""
    from flm_exu.models import exudyn_adapter
    from flm_exu.models.cms import arm as cms_arm

    def refuse(*args, **kwargs):
        raise AssertionError("a solver or a mesh was reached")

    monkeypatch.setattr(cms_arm, "build_arm", refuse)
    monkeypatch.setattr(cms_arm, "mode_basis", refuse)
    monkeypatch.setattr(exudyn_adapter, "run_dynamic", refuse)


@pytest.mark.parametrize("drive, words", [
    (Feedback(_never, outputs=("hub_angle", "hub_rate"), sample_time=1e-3),
     ["single link's outputs", "joint_angle_1"]),
    (Feedback(_never, outputs=("joint_angle_3",), sample_time=1e-3),
     ["joint_angle_3", "2 joint(s)"]),
    (Feedback(_never, outputs=READS, sample_time=1e-3, saturation=(1.0, 2.0, 3.0)),
     ["Feedback.saturation", "3 limits"]),
    (Feedback(_never, outputs=READS, sample_time=7e-4), ["CMSSettings.dt"]),
    ((BangBang(), Feedback(_never, outputs=READS, sample_time=1e-3)),
     ["drives[1]", "Feedback", "pass it alone"]),
    # prescribed joint motions (tests/test_arm_cms_prescribed.py): from rest, on the grid
    ((CallableMotion(angle_fn=lambda t: 0.1 + t, rate_fn=lambda t: 1.0,
                     acceleration_fn=lambda t: 0.0), BangBang()),
     ["drives[0]", "angle(0) = rate(0) = 0", "joint_angles"]),
    ((BangBang(), SpinUp(omega=1.0, t_ramp=0.0123)), ["breakpoint", "CMSSettings.dt"]),
])
def test_bad_arm_feedback_refused_before_any_solve(no_solver, drive, words):
    with pytest.raises(ValueError) as info:
        simulate("cms", two_links(), drive, 0.1, settings=COARSE)
    for word in words:
        assert word in str(info.value)


def test_bad_plants_refused_before_any_mesh(no_solver):
    arm = two_links()
    # under gravity these soft links would stiffen (the plant lacks it): refused before the
    # mesh (tests/test_arm_plants_gravity.py holds the plants under gravity)
    with pytest.raises(ValueError, match="max_stiffening_error"):
        linearize("cms", arm.replace(gravity=9.81), settings=COARSE)
    # joint springs at any joint: tests/test_arm_plant_springs.py
    offset = arm.replace(segments=(arm.segments[0], arm.segments[1].replace(
        payload_offset=0.01)))
    with pytest.raises(ValueError, match=r"segments\[1\]\.payload_offset"):
        linearize("cms", offset, settings=COARSE)
    with pytest.raises(ValueError, match="tip_deflection_3"):
        linearize("cms", arm, outputs=("tip_deflection_3",), settings=COARSE)
    with pytest.raises(ValueError, match="configuration has 3"):
        linearize("cms", arm, configuration=(0.1, 0.2, 0.3), settings=COARSE)
    with pytest.raises(ValueError, match=r"configuration\[1\]"):
        linearize("cms", arm, configuration=(0.1, math.inf), settings=COARSE)
    short = arm.replace(segments=(arm.segments[0], arm.segments[1].replace(length=0.1)))
    with pytest.raises(ValueError, match=r"segments\[1\].*mesh_size"):
        linearize("cms", short, settings=COARSE)


@pytest.mark.slow
def test_the_pd_with_every_check_on_is_vouched_for():
    # the 2 s PD run with its checks (the amm pair, the step companion at half the step),
    # as tests/test_arm_control.py checks the amm and ancf arms'
    arm = two_links()
    drive = Feedback(pd, outputs=READS, sample_time=5e-4)
    r = simulate("cms", arm, drive, 2.0, settings=COARSE).check()
    assert np.all(np.abs(r.joint_angle[-1] - TARGET) < 1e-3)
