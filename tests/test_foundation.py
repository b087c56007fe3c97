"""Parameters, presets, drives and the result type."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from flm_exu import (BangBang, CallableMotion, LinkParams, SimulationError, SimulationResult,
                     SpinUp, TabulatedTorque, available_presets, simulate)
from flm_exu.drives import drive_from_dict


# ----------------------------------------------------------------------------- parameters
def test_presets_and_derived_quantities():
    assert {"paper_table1", "paper_table1_full", "paper_lsdyna"} <= set(available_presets())
    t1 = LinkParams.from_preset("paper_table1")
    # docs/design.md: rigid link of Table I I_total = 0.04062 kg m^2, the 32 mm link 0.06802 kg m^2
    assert t1.rigid_inertia == pytest.approx(0.04062, abs=5e-6)
    assert LinkParams.from_preset("paper_lsdyna").rigid_inertia == pytest.approx(0.06802, abs=5e-6)
    # Table I gives I directly (its own rectangle would give 5.188e-11 m^4)
    assert t1.second_moment == 5.253e-11
    assert t1.area == pytest.approx(0.019 * 0.0032)
    assert t1.mass_per_length == pytest.approx(2710 * 0.019 * 0.0032)
    assert t1.bending_stiffness == pytest.approx(71e9 * 5.253e-11)
    assert t1.rigid_joint and not LinkParams.from_preset("paper_table1_full").rigid_joint
    w, t = t1.section_rectangle   # the rectangle with Table I's A and I
    assert w * t == pytest.approx(t1.area) and w * t**3 / 12 == pytest.approx(t1.second_moment)


def test_replace_recomputes_rectangle_and_is_a_copy():
    p = LinkParams.from_preset("paper_lsdyna")
    q = p.replace(thickness=0.004)
    assert q.second_moment == pytest.approx(0.032 * 0.004**3 / 12)
    assert p.thickness == 0.0032
    t1 = LinkParams.from_preset("paper_table1")   # a pinned I stays only when given again
    assert t1.replace(width=0.02, second_moment=5.253e-11).second_moment == 5.253e-11
    with pytest.raises(ValueError, match="second_moment"):
        t1.replace(width=0.02)
    with pytest.raises(AttributeError):
        p.length = 1.0


def test_an_arm_preset_is_named_as_such_by_the_link():
    # the newcomer's flm-study simulate --preset quanser_2dsfl_arm: "a nested array
    # 'segments'"; now it says what the file is and how to load it
    with pytest.raises(ValueError, match=r"an arm preset.*ArmParams.from_preset"):
        LinkParams.from_preset("quanser_2dsfl_arm")


def test_preset_from_user_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[params]\nlength = 0.5\nwidth = 0.02\nthickness = 0.002\n'
                    'youngs_modulus = 7e10\ndensity = 2700\nhub_inertia = 1e-3\n'
                    'joint_stiffness = "rigid"\n')
    p = LinkParams.from_preset(path)
    assert p.length == 0.5 and p.joint_stiffness is None


@pytest.mark.parametrize("text, words", [
    ("length = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),   # RecursionError
    ("[params]\nlength = 0.9\n[params.x]\na = 1\n", "nested table 'x'"),   # was ignored
    ("length = {a = 1}\n", r"LinkParams.length must be a number \[m\], got a table"),
    ("[params]\nlength = [1, 2]\n", "got a array"),
    ("width = 0.02\n[params]\nlength = 0.9\n", r"\['width'\] stand outside"),
])
def test_a_crafted_preset_file_is_bad_input(tmp_path, text, words):
    """Every preset file is untrusted input: what it holds is refused as ValueError naming
    the file and the field, never an internal error or a silently dropped value."""
    path = tmp_path / "crafted.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=words) as info:
        LinkParams.from_preset(path)
    assert "crafted.toml" in str(info.value)


def test_a_preset_name_is_a_name(tmp_path, monkeypatch):
    """'../models/paper_table1' resolved inside the preset folder (to a shipped preset); a name
    with a path in it is a path, and only an existing .toml file is one."""
    monkeypatch.chdir(tmp_path)
    for name in ("../models/paper_table1", "models/paper_table1", "a/../b", "~/x"):
        with pytest.raises(ValueError, match="neither a preset name"):
            LinkParams.from_preset(name)
    with pytest.raises(ValueError, match="not a valid TOML"):   # a file given is read as one
        LinkParams.from_preset("/etc/passwd")
    assert LinkParams.from_preset("paper_table1").length == 0.9


@pytest.mark.parametrize("field, value, words", [
    ("length", 0.0, "length"), ("length", -1.0, "(0, inf)"), ("payload_mass", -0.1, "payload_mass"),
    ("damping_ratio", 1.0, "[0, 1)"), ("youngs_modulus", float("nan"), "youngs_modulus"),
    ("joint_stiffness", -5.0, "joint_stiffness"), ("gear_ratio", 0.0, "gear_ratio"),
    ("friction_torque", -1.0, "friction_torque"),
])
def test_bad_parameters_name_field_and_range(field, value, words):
    with pytest.raises(ValueError) as info:
        LinkParams.from_preset("paper_table1").replace(**{field: value})
    assert field in str(info.value) and words in str(info.value)


def test_other_bad_parameters():
    p = LinkParams.from_preset("paper_table1")
    with pytest.raises(TypeError, match="no field"):
        p.replace(lenght=1.0)
    with pytest.raises(ValueError, match="unknown preset"):
        LinkParams.from_preset("table_9")
    with pytest.raises(ValueError, match="rotor_inertia"):   # spring on a massless rotor
        p.replace(joint_stiffness=100.0)
    with pytest.raises(TypeError, match="real number"):
        p.replace(length="0.9")


def test_params_round_trip_through_dict():
    p = LinkParams.from_preset("paper_table1_full")
    assert LinkParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p


# ----------------------------------------------------------------------------- drives
def test_bang_bang_is_the_papers_input():
    u = BangBang()
    assert (u.amplitude, u.t_on, u.t_switch, u.t_off) == (0.3, 0.2, 0.5, 0.8)
    np.testing.assert_array_equal(u.torque([0.1, 0.2, 0.49, 0.5, 0.79, 0.8, 0.9]),
                                  [0, 0.3, 0.3, -0.3, -0.3, 0, 0])
    # a float takes the solvers' scalar path: the same switching, exactly
    assert [u.torque(t) for t in (0.1, 0.2, 0.49, 0.5, 0.79, 0.8, 0.9)] == \
        [0, 0.3, 0.3, -0.3, -0.3, 0, 0]
    np.testing.assert_array_equal(u.breakpoints(1.0), [0.2, 0.5, 0.8])
    with pytest.raises(ValueError, match="t_on <= t_switch"):
        BangBang(t_switch=0.1)


def test_spin_up_is_consistent():
    motion = SpinUp(omega=4.0, t_ramp=1.0)
    t = np.linspace(0.0, 2.0, 2001)
    dt = t[1] - t[0]
    # rate and acceleration are the derivatives of the angle (central differences, O(dt^2))
    np.testing.assert_allclose(np.gradient(motion.angle(t), dt)[1:-1], motion.rate(t)[1:-1],
                               atol=1e-4)
    np.testing.assert_allclose(np.gradient(motion.rate(t), dt)[1:-1],
                               motion.acceleration(t)[1:-1], atol=2e-2)
    assert motion.rate(1.5) == 4.0 and motion.angle(2.0) == pytest.approx(4.0 * 1.5)
    # a float takes the scalar path Exudyn's constraint calls (math, not numpy): the same
    # formula, so the two agree to the last bits' rounding (libm's cos against numpy's)
    for fn in (motion.angle, motion.rate, motion.acceleration):
        scalar = np.array([fn(float(x)) for x in t])
        assert all(type(fn(float(x))) is float for x in t[::100])
        np.testing.assert_allclose(scalar, fn(t), rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="t_ramp"):
        SpinUp(omega=1.0, t_ramp=0.0)


def test_tabulated_and_callable_drives():
    tab = TabulatedTorque(times=[0.0, 1.0, 2.0], torques=[0.0, 1.0, 0.0])
    assert tab.torque(0.5) == 0.5 and tab.torque(3.0) == 0.0
    with pytest.raises(ValueError, match="strictly increasing"):
        TabulatedTorque(times=[0.0, 0.0], torques=[1.0, 1.0])
    motion = CallableMotion(angle_fn=math.sin, rate_fn=math.cos,
                            acceleration_fn=lambda t: -math.sin(t), label="sine")
    assert motion.rate(0.0) == 1.0 and motion.to_dict()["label"] == "sine"
    assert drive_from_dict(BangBang(amplitude=0.2).to_dict()) == BangBang(amplitude=0.2)


def test_callable_motion_drives_the_amm():
    p = LinkParams.from_preset("paper_table1")
    spin = SpinUp(omega=2.0, t_ramp=0.5)
    same = CallableMotion(angle_fn=spin.angle, rate_fn=spin.rate,
                          acceleration_fn=spin.acceleration, breaks=(0.5,))
    a = simulate("amm", p, spin, 1.0).check()
    b = simulate("amm", p, same, 1.0).check()
    np.testing.assert_allclose(a.tip_deflection, b.tip_deflection, atol=1e-12)


# ----------------------------------------------------------------------------- results
@pytest.fixture(scope="module")
def result():
    return simulate("amm", LinkParams.from_preset("paper_table1_full"), BangBang(), 1.0)


def test_result_fields(result):
    n = len(result.t)
    for name in ("hub_angle", "hub_rate", "rotor_angle", "tip_deflection", "hub_torque"):
        assert getattr(result, name).shape == (n,)
    assert result.tip_position.shape == (n, 2)
    # the tip lies at distance ~L from the pivot (to first order in the deflection)
    radius = np.hypot(*result.tip_position.T)
    assert np.all(np.abs(radius - result.params.length) < result.tip_deflection.max() ** 2)
    assert np.allclose(result.energy_residual, result.energy.input_work
                       - (result.energy.kinetic + result.energy.strain + result.energy.joint
                          + result.energy.dissipated))
    assert result.success and result.model == "amm" and result.wall_time > 0
    assert "ok" in repr(result)


def test_save_load_round_trip(result, tmp_path):
    path = result.save(tmp_path / "run.npz")
    back = SimulationResult.load(path)
    for name in SimulationResult.SERIES:
        np.testing.assert_array_equal(getattr(back, name), getattr(result, name))
    np.testing.assert_array_equal(back.energy_residual, result.energy_residual)
    np.testing.assert_array_equal(back.extra["modal_coordinates"],
                                  result.extra["modal_coordinates"])
    assert back.params == result.params and back.settings["n_modes"] == 2
    assert back.drive == BangBang().to_dict()
    assert set(back.versions) >= {"flm_exu", "exudyn", "numpy"}
    assert not list(tmp_path.glob("*.tmp"))   # atomic write left nothing behind


def test_dataframe_and_plot(result, tmp_path):
    df = result.to_dataframe()
    assert len(df) == len(result.t) and "energy_residual" in df and "modal_coordinates_2" in df
    fig = result.plot(tmp_path / "run.png")
    assert (tmp_path / "run.png").stat().st_size > 1000
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_failed_result_raises_on_check(result):
    import dataclasses
    failed = dataclasses.replace(result, success=False, message="Newton diverged; reduce dt")
    with pytest.raises(SimulationError, match="reduce dt"):
        failed.check()


def test_numerical_core_never_imports_matplotlib():
    code = ("import sys, flm_exu; from flm_exu import results; "
            "from flm_exu.models import amm, beam_modes, registry; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
