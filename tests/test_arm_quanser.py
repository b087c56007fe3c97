"""The Quanser two-link arm: its preset against the data sheet, the whole-arm recording's
loader, the replay's chain, and the arm study's definition (cheap; the study itself runs in
`flm-study run arm`, its coarse version in the slow test below).

Hand computations from the maker's numbers (flm_exu/rig/data/quanser_2dsfl/README.md):

- with joint 2 locked the arm about joint 1 is stage 1 with the identified tip inertia as one
  rigid body: M11(q2 = 0) = quanser_2dsfl_stage1_identified's rigid inertia 0.235871 kg m²
  (the preset splits the 1.578 kg stage-2 assembly keeping its mass, first moment and inertia);
- link 2 about joint 2: the README's J22 = m(a² + b²)/12 + m L2² = 0.006429 kg m² (end mass
  0.157 kg, block 44.5 × 22.4 mm), strip 2 (steel 7850 kg/m³, 38.1 × 0.889 × 201.85 mm,
  0.053669 kg) m L²/3 = 7.289e-4, fixture 2 4.4455e-4, rotor 2 through 50:1 50² · 1.03e-6 =
  2.575e-3: M22 = 0.0101776 kg m²;
- the lumped stiffness of strip 2, 3EI/L = 6.858 N m/rad (the README's Ks 6.86).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flm_exu import LinkParams, rig
from flm_exu.arm import ArmParams, rigid_dynamics

PRESET = "quanser_2dsfl_arm"


@pytest.fixture(scope="module")
def arm():
    return ArmParams.from_preset(PRESET)


@pytest.fixture(scope="module")
def arm_run():
    return rig.load_arm_run()


def test_preset_reads_the_data_sheet(arm):
    s1, s2 = arm.segments
    assert arm.gravity is None and arm.joint_angles == (0.0, 0.0)     # horizontal rig
    assert (s1.length, s1.width, s1.thickness, s1.gear_ratio) == (0.202, 0.0762, 0.00127, 100)
    assert (s2.length, s2.gear_ratio) == (0.20185, 50.0)
    assert s2.width == pytest.approx(1.5 * 0.0254) and s2.thickness == pytest.approx(0.035 * 0.0254)
    assert s2.hub_inertia == 4.4455e-4 and s2.rotor_inertia == 1.03e-6
    assert s2.payload_mass == 0.157
    # the README's damping at joint 2's drive output, 1.5 N m s/rad, at the rotor
    assert s2.bearing_damping * 50**2 == pytest.approx(1.5)
    # strip 2's lumped stiffness, the README's Ks = 3 EI / L
    EI = s2.youngs_modulus * s2.width * s2.thickness**3 / 12
    assert 3 * EI / s2.length == pytest.approx(6.86, rel=1e-3)
    # no Coulomb friction in the preset (joint 2's is published nowhere)
    assert s1.friction_torque == 0.0 and s2.friction_torque == 0.0


def test_preset_rigid_inertias_match_hand_computations(arm):
    M, _, _ = rigid_dynamics(arm, np.zeros(2), np.zeros(2))
    stage1 = LinkParams.from_preset("quanser_2dsfl_stage1_identified")
    # joint 2 locked: the identified stage 1 as one rigid body (the split keeps the inertia)
    assert M[0, 0] == pytest.approx(stage1.rigid_inertia, rel=2e-6)
    assert M[0, 0] == pytest.approx(0.235871, rel=2e-6)
    m_strip2 = 7850 * 0.0381 * 0.000889 * 0.20185
    j22 = 0.157 * (0.0445**2 + 0.0224**2) / 12 + 0.157 * 0.20185**2
    assert j22 == pytest.approx(0.0064, rel=0.01)                  # the README's J22
    hand = j22 + m_strip2 * 0.20185**2 / 3 + 4.4455e-4 + 50**2 * 1.03e-6
    assert M[1, 1] == pytest.approx(hand, rel=1e-6)
    # the stage-2 assembly's mass kept: housing + strip 2 + end mass = 1.578 kg
    s1, s2 = arm.segments
    assert s1.payload_mass + s2.link_mass + s2.payload_mass == pytest.approx(1.578, rel=1e-6)
    # and its first moment about strip 1's end (centre 0.079 m beyond it)
    moment = s1.payload_mass * s1.payload_offset + s2.link_mass * s2.length / 2 \
        + s2.payload_mass * s2.length
    assert moment == pytest.approx(1.578 * 0.079, rel=1e-5)


def test_rig_table_of_the_arm_preset():
    setup = rig.ArmRigSetup.from_preset(PRESET)
    assert setup.torque_per_ampere == (8.925, 0.87)
    assert setup.torque_per_ampere[0] == pytest.approx(0.75 * 0.119 * 100)
    assert setup.torque_per_ampere[1] == pytest.approx(0.75 * 0.0232 * 50)
    assert setup.deflection_filter == (2.0, 0.9)
    u1, u2 = setup.motor_torques([np.array([1.0]), np.array([1.0])], [100.0, 50.0])
    assert u1[0] == pytest.approx(0.08925) and u2[0] == pytest.approx(0.0174)
    with pytest.raises(ValueError, match="torque_per_ampere"):
        rig.ArmRigSetup(torque_per_ampere=(1.0, -1.0))
    with pytest.raises(ValueError, match="no \\[rig\\] table"):
        rig.ArmRigSetup.from_preset("paper_table1")


def test_whole_arm_loader_reads_files_and_units(arm_run):
    r = arm_run
    assert r.kind == "arm" and len(r.t) == 9719
    assert r.sample_time == pytest.approx(0.002)
    for name in rig.arm_runs.ARM_SIGNALS:
        assert name in r.extra and len(r.extra[name]) == len(r.t)
    # angles in rad (the files hold degrees): the square waves ±25° and ±10°
    assert np.max(np.abs(r.reference)) == pytest.approx(math.radians(25.0))
    assert np.max(np.abs(r.extra["th21_ref"])) == pytest.approx(math.radians(10.0))
    # the encoders' resolution at the joints, 2π/4096/ratio
    for signal, ratio in ((r.hub_angle, 100), (r.extra["th21"], 50)):
        counts = signal / (2 * math.pi / 4096 / ratio)
        assert np.allclose(counts, np.round(counts), atol=1e-6)
    # currents in A, within the firmware's 0.94 A clip
    assert 0.5 < np.max(np.abs(r.extra["Im1"])) <= 0.94
    assert 0.5 < np.max(np.abs(r.extra["Im2"])) <= 0.94
    # the strain channel 1 is exactly 0 until 1.004 s (the report leaves that out)
    live = r.t[np.flatnonzero(r.deflection_angle != 0)[0]]
    assert live == pytest.approx(1.004)


def test_pieces_and_the_current_drives_joint_in_the_angle_sense(arm_run):
    pieces = rig.manoeuvres(arm_run)
    assert [p["name"] for p in pieces] == ["j1_1", "j2_1", "j1_2", "j2_2", "j1_3", "j2_3",
                                           "j1_4", "j2_4"]
    assert [p["joint"] for p in pieces] == [1, 2] * 4
    assert pieces[0]["step"] == pytest.approx(math.radians(-25.0))
    assert pieces[2]["step"] == pytest.approx(math.radians(50.0))
    # the sign convention: while joint 1 starts toward −25°, its current is negative
    first = (arm_run.t > 0.05) & (arm_run.t < 0.4)
    assert np.mean(arm_run.extra["Im1"][first]) < -0.2
    p = pieces[1]                                      # joint 2 toward −10°
    k = (arm_run.t > p["t0"]) & (arm_run.t < p["t0"] + 0.2)
    assert np.mean(arm_run.extra["Im2"][k]) < -0.2


def test_strain_filter_is_the_rigs_second_order_low_pass():
    dt = 0.002
    y = rig.arm_runs.strain_filter(np.ones(5000), dt, 2.0, 0.9)
    assert y[0] == 0.0 and y[-1] == pytest.approx(1.0, abs=1e-9)      # unit DC gain
    t = np.arange(20000) * dt
    out = rig.arm_runs.strain_filter(np.sin(2 * np.pi * 2.0 * t), dt, 2.0, 0.9)
    gain = np.max(np.abs(out[10000:]))
    assert gain == pytest.approx(1 / 1.8, rel=2e-3)                    # |H(jωn)| = 1/(2ζ)


def test_arm_study_definition_is_valid():
    from flm_exu.study import available_reports, load_study

    study = load_study("arm")
    assert available_reports()["arm"] == "ARM.md"
    assert study.models() == ["amm", "cms", "ancf"]
    assert study.cases() == [] and study.report_models() == ()
    d = study.definition
    ArmParams.from_preset(d["preset"])
    assert d["reference"] in study.models()
    from flm_exu.drives import drive_from_dict

    drives = [drive_from_dict(x) for x in d["manoeuvre"]["drives"]]
    assert len(drives) == ArmParams.from_preset(d["preset"]).n_joints
    assert (rig.QUANSER_2DSFL / d["replay"]["runs"]).is_dir()
    names = [p["name"] for p in rig.manoeuvres(rig.load_arm_run())]
    assert set(d["coarse"]["replay"]["pieces"]) <= set(names)
    LinkParams.from_preset(d["replay"]["friction_from"])


def test_arm_animation_draws_every_link(arm, tmp_path):
    from flm_exu import BangBang, simulate
    from flm_exu.figures.animation import arm_positions

    r = simulate("amm", arm, (BangBang(0.02, 0.0, 0.1, 0.2), BangBang(0.01, 0.0, 0.1, 0.2)),
                 0.3)
    assert r.success
    (x1, y1), (x2, y2) = arm_positions(r, 1.0, [0, len(r.t) - 1])
    assert x1[0, 0] == 0.0 and x2[0, -1] == pytest.approx(0.202 + 0.20185)
    # the drawn end at the last frame: the result's end effector (no shortening drawn)
    assert np.hypot(x2[-1, -1] - r.end_effector[-1, 0],
                    y2[-1, -1] - r.end_effector[-1, 1]) < 1e-3
    path = r.animate(tmp_path / "arm.gif", max_frames=4)
    assert path.stat().st_size > 0


@pytest.mark.slow
def test_arm_study_coarse_runs(tmp_path):
    from flm_exu.study import load_study, run_cases

    study = load_study("arm")
    run = run_cases(study.cases(coarse=True), jobs=1, cache=tmp_path / "cache",
                    progress=False)
    study.report(run, tmp_path, coarse=True)
    text = (tmp_path / "ARM.md").read_text()
    assert "## The measured whole-arm run, replayed from its currents" in text
    for name in ("arm_bang_bang", "arm_frames", "arm_frequencies", "arm_replay"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
