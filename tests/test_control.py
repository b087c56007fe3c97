"""Control design: input shapers, the Feedback drive, the AMM's linear plant.

Reference values and their sources are beside each test. Closed forms of the undamped
shapers' residual vibration, with r = ω/ω₀ (Singer & Seering 1990; Singhose, Seering &
Singer 1994):  ZV  V = |cos(πr/2)|,  ZVD  V = cos²(πr/2),
EI  V = |(1 − V_tol)/2 + (1 + V_tol)/2 · cos(πr)|.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import scipy.linalg as sl

from flm_exu import BangBang, Feedback, LinkParams, TabulatedTorque, linearize, shape_input
from flm_exu import natural_frequencies, simulate
from flm_exu.control import SHAPERS, residual_vibration, shaper_impulses
from flm_exu.drives import OUTPUTS, ShapedTorque, drive_from_dict

ct = pytest.importorskip("control")

F0 = 13.39        # Hz, first mode of paper_table1 (docs/design.md reference values)


def _unit(method, zeta, tolerance=0.05):
    """Shaper designed for ω₀ = 1 rad/s: V(r) is then residual_vibration at r / 2π Hz."""
    return shaper_impulses(1 / (2 * np.pi), zeta, method, tolerance)


# ------------------------------------------------------------------------------ shapers
@pytest.mark.parametrize("method", SHAPERS)
@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.1, 0.3])
def test_shaper_amplitudes_sum_to_one_and_times_start_at_zero(method, zeta):
    t, a = shaper_impulses(F0, zeta, method)
    assert math.isclose(a.sum(), 1.0, abs_tol=1e-14)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and np.all(a > 0)


@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.1, 0.3])
def test_zv_and_zvd_leave_no_vibration_at_the_design_frequency(zeta):
    # ZV: A₁ − K A₂ ... cancel exactly (Singer & Seering 1990): zero to round-off
    for method in ("ZV", "ZVD"):
        t, a = shaper_impulses(F0, zeta, method)
        assert residual_vibration(t, a, F0, zeta) < 1e-14


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_zvd_is_flat_in_frequency_and_zv_is_not(zeta):
    # ZVD: V = ∂V/∂ω = 0 at ω₀, so V ~ ε² off it; ZV: V ~ (π/2) ε undamped (closed form)
    eps = 1e-4
    zvd = _unit("ZVD", zeta)
    zv = _unit("ZV", zeta)
    v_zvd = residual_vibration(*zvd, (1 + eps) / (2 * np.pi), zeta)
    v_zv = residual_vibration(*zv, (1 + eps) / (2 * np.pi), zeta)
    assert v_zvd < 10 * eps**2
    assert v_zv > 0.5 * eps
    if zeta == 0.0:
        assert math.isclose(v_zv / eps, math.pi / 2, rel_tol=1e-3)


@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.1, 0.3])
def test_ei_meets_its_tolerance_with_a_flat_hump_and_two_zeros(zeta):
    t, a = _unit("EI", zeta)
    V = lambda r: residual_vibration(t, a, np.asarray(r) / (2 * np.pi), zeta)  # noqa: E731
    assert math.isclose(V(1.0), 0.05, abs_tol=1e-12)
    eps = 1e-5
    assert abs(V(1 + eps) - V(1 - eps)) / (2 * eps) < 1e-6     # hump at the design frequency
    r = np.linspace(0.6, 1.4, 8001)
    v = V(r)
    below, above = r < 1, r > 1
    assert v[below].min() < 1e-3 and v[above].min() < 1e-3   # a zero on either side
    assert np.all(v[(r > 0.86) & (r < 1.14)] <= 0.05 + 1e-12)  # V ≤ V_tol between them


def test_ei_undamped_is_the_closed_form():
    # Singhose, Seering & Singer 1994: A = [(1+V)/4, (1-V)/2, (1+V)/4] at t = [0, T/2, T]
    for tol in (0.02, 0.05, 0.1):
        t, a = _unit("EI", 0.0, tol)
        assert np.allclose(a, [(1 + tol) / 4, (1 - tol) / 2, (1 + tol) / 4], atol=1e-12)
        assert np.allclose(t, [0.0, np.pi, 2 * np.pi], atol=1e-10)


@pytest.mark.parametrize("zeta", [0.05, 0.1, 0.2])
def test_ei_damped_amplitudes_match_singhoses_curve_fits(zeta):
    # Singhose's published polynomial fits of the damped EI amplitudes in V_tol and ζ (W.
    # Singhose, "Command generation for flexible systems", PhD thesis, MIT 1997; the same
    # fits are in Vaughan's Input Shaping toolbox):
    # A₁ = 0.24968 + 0.24961 V + 0.80008 ζ + 1.23328 Vζ + 0.49599 ζ² + 3.17316 Vζ²,
    # A₃ = 0.25149 + 0.21474 V − 0.83249 ζ + 1.41498 Vζ + 0.85181 ζ² − 4.90094 Vζ².
    # They are fits (to ~1e-3 for ζ ≤ 0.3); our impulses solve the conditions exactly.
    v = 0.05
    a1 = 0.24968 + 0.24961 * v + 0.80008 * zeta + 1.23328 * v * zeta + 0.49599 * zeta**2 \
        + 3.17316 * v * zeta**2
    a3 = 0.25149 + 0.21474 * v - 0.83249 * zeta + 1.41498 * v * zeta + 0.85181 * zeta**2 \
        - 4.90094 * v * zeta**2
    _, a = _unit("EI", zeta, v)
    assert abs(a[0] - a1) < 1.5e-3 and abs(a[2] - a3) < 1.5e-3


def test_robustness_curves_match_the_closed_forms():
    r = np.linspace(0.5, 1.5, 101)
    closed = {"ZV": np.abs(np.cos(np.pi * r / 2)), "ZVD": np.cos(np.pi * r / 2) ** 2,
              "EI": np.abs(0.475 + 0.525 * np.cos(np.pi * r))}
    for method, expected in closed.items():
        assert np.allclose(residual_vibration(*_unit(method, 0.0), r / (2 * np.pi), 0.0),
                           expected, atol=1e-12)
    # ±5 % frequency error: ZV leaves 7.8 % (|cos(1.05 π/2)| = 0.07846), ZVD 0.62 %, EI 4.4 %
    at = lambda m, x: residual_vibration(*_unit(m, 0.0), x / (2 * np.pi), 0.0)  # noqa: E731
    for x in (0.95, 1.05):
        assert math.isclose(at("ZV", x), 0.078459, rel_tol=1e-4)
        assert math.isclose(at("ZVD", x), 0.0061558, rel_tol=1e-4)
        assert math.isclose(at("EI", x), 0.043538, rel_tol=1e-4)


def test_insensitivity_widths_are_the_published_ones():
    # Width of the band of r = ω/ω₀ with V ≤ 5 % (Singhose, Seering & Singer 1994 quote
    # 0.06, 0.29 and 0.40): closed forms 4 asin(0.05)/π = 0.0637, 4 asin(√0.05)/π = 0.2871,
    # and for EI 2 (1 − acos(−0.425/0.525)/π) = 0.3993
    r = np.linspace(0.5, 1.5, 200001)
    expected = {"ZV": 4 * math.asin(0.05) / math.pi,
                "ZVD": 4 * math.asin(math.sqrt(0.05)) / math.pi,
                "EI": 2 * (1 - math.acos(-0.425 / 0.525) / math.pi)}
    for method, width in expected.items():
        ok = residual_vibration(*_unit(method, 0.0), r / (2 * np.pi), 0.0) <= 0.05
        assert math.isclose(np.ptp(r[ok]), width, abs_tol=2e-5)
    assert [round(w, 2) for w in expected.values()] == [0.06, 0.29, 0.40]


@pytest.mark.parametrize("method", SHAPERS)
def test_multi_mode_shaper_cancels_every_mode(method):
    freqs, zetas = [13.39, 35.32], [0.01, 0.026]
    s = shape_input(BangBang(), freqs, zetas, method)
    assert isinstance(s, ShapedTorque)
    assert math.isclose(sum(s.amplitudes), 1.0, abs_tol=1e-13)
    assert len(s.times) == (2 if method == "ZV" else 3) ** 2
    target = 0.0 if method != "EI" else 0.05
    for f, z in zip(freqs, zetas):
        # the other mode's shaper scales V by its own gain at f, ≤ 1
        assert residual_vibration(s.times, s.amplitudes, f, z) <= target + 1e-12


def _integral(drive, t_end, power=0):
    """∫₀^t_end tᵖ u(t) dt of a piecewise-constant torque, exact (midpoints of the pieces)."""
    edges = np.concatenate([[0.0], drive.breakpoints(t_end), [t_end]])
    a, b = edges[:-1], edges[1:]
    moment = (b ** (power + 1) - a ** (power + 1)) / (power + 1)     # ∫ₐᵇ tᵖ dt
    return float(np.sum(drive.torque(0.5 * (a + b)) * moment))


def test_shaped_torque_keeps_net_impulse_and_rigid_motion():
    pulse = BangBang(amplitude=0.3, t_on=0.2, t_switch=0.5, t_off=0.5)   # one +0.3 N m pulse
    s = shape_input(pulse, [F0, 35.32], [0.01, 0.01], "ZVD")
    assert math.isclose(_integral(s, 2.0), 0.3 * 0.3, rel_tol=1e-13)
    # bang-bang: ∫u = 0, and the final rigid angle (1/J)(t∫u − ∫t u) is unchanged
    bb = BangBang()
    sb = shape_input(bb, [F0], [0.01], "EI")
    assert abs(_integral(sb, 2.0)) < 1e-15
    assert math.isclose(_integral(sb, 2.0, 1), _integral(bb, 2.0, 1), rel_tol=1e-12)


def test_shaped_torque_values_breakpoints_and_round_trip():
    bb = BangBang()
    s = ShapedTorque(bb, (0.0, 0.03, 0.05), (0.25, 0.5, 0.25))
    t = np.linspace(0.0, 1.2, 1201)
    expected = 0.25 * bb.torque(t) + 0.5 * bb.torque(t - 0.03) + 0.25 * bb.torque(t - 0.05)
    assert np.array_equal(s.torque(t), expected)
    assert s.torque(0.21) == pytest.approx(0.25 * 0.3)
    assert isinstance(s.torque(0.21), float)
    assert set(np.round(s.breakpoints(1.0), 12)) >= {0.2, 0.23, 0.25, 0.5, 0.53, 0.55, 0.8,
                                                      0.83, 0.85}
    assert np.all(s.breakpoints(0.5) < 0.5) and np.all(s.breakpoints(1.0) > 0)
    assert s.piecewise_linear
    assert drive_from_dict(s.to_dict()) == s
    nested = ShapedTorque(s, (0.0, 0.1), (0.5, 0.5))
    assert drive_from_dict(nested.to_dict()) == nested
    from flm_exu.study import _check_drive
    _check_drive(shape_input(bb, [F0], [0.01], "ZVD"))     # a study case accepts it


def test_shaped_table_holds_its_first_value_before_its_start():
    table = TabulatedTorque((0.0, 1.0), (0.2, 0.4))
    s = ShapedTorque(table, (0.0, 0.5), (0.5, 0.5))
    assert s.torque(0.0) == pytest.approx(0.2)          # continuous at the start
    assert 0.5 in s.breakpoints(2.0)                    # the delayed table's kink


@pytest.mark.parametrize("call, words", [
    (lambda: shape_input(BangBang(), [0.0], [0.01]), "shape_input.frequencies[0]"),
    (lambda: shape_input(BangBang(), [-3.0], [0.01]), "frequencies[0]"),
    (lambda: shape_input(BangBang(), [float("nan")], [0.01]), "frequencies[0]"),
    (lambda: shape_input(BangBang(), [10.0, 20.0], [0.01, 1.0]), "damping_ratios[1]"),
    (lambda: shape_input(BangBang(), [10.0], [-0.1]), "damping_ratios[0]"),
    (lambda: shape_input(BangBang(), [10.0], [0.6], method="EI"), "damping_ratios[0] = 0.6"),
    (lambda: shaper_impulses(0.0, 0.01), "shaper_impulses.frequency"),
    (lambda: shaper_impulses(1.0, 1.0, "ZVD"), "shaper_impulses.damping_ratio"),
    (lambda: shape_input(BangBang(), [10.0, 20.0, 30.0], [0.01, 0.02]), "one value for each"),
    (lambda: shape_input(BangBang(), [], []), "at least one"),
    (lambda: shape_input(BangBang(), [10.0], [0.01], method="ZVDD"), "shape_input.method"),
    (lambda: shape_input(BangBang(), [10.0], [0.01], method="EI", tolerance=0.0), "tolerance"),
    (lambda: shape_input(BangBang(), "10", [0.01]), "frequencies"),
    (lambda: ShapedTorque(BangBang(), (0.0, 0.0), (0.5, 0.5)), "strictly increasing"),
    (lambda: ShapedTorque(BangBang(), (-0.1,), (1.0,)), "ShapedTorque.times[0]"),
    (lambda: ShapedTorque(BangBang(), (0.0, 0.1), (1.0,)), "equal length"),
    (lambda: ShapedTorque(BangBang(), (0.0,), (float("inf"),)), "ShapedTorque.amplitudes[0]"),
    (lambda: shape_input(Feedback(lambda t, y: 0.0, ("hub_angle",)), [10.0], [0.0]), "drive"),
])
def test_shaper_inputs_are_checked(call, words):
    with pytest.raises((TypeError, ValueError), match=re.escape(words)):
        call()


def test_shape_input_broadcasts_one_damping_ratio():
    a = shape_input(BangBang(), [10.0, 20.0], 0.02, "ZV")
    b = shape_input(BangBang(), [10.0, 20.0], [0.02, 0.02], "ZV")
    assert a == b


# ------------------------------------------------------------------------------ Feedback
def _pd(t, y):
    return 6.4 * (0.5 - y["hub_angle"]) - 0.7 * y["hub_rate"]


def test_feedback_evaluates_the_controller_with_only_its_outputs():
    seen = {}

    def law(t, y):
        seen.update(t=t, keys=set(y), y=y)
        return np.float32(1.5)

    d = Feedback(law, outputs=("hub_angle", "root_strain"), sample_time=2e-3)
    u = d.evaluate(0.004, {"hub_angle": 0.1, "root_strain": 1e-5, "hub_rate": 3.0})
    assert u == 1.5 and type(u) is float
    assert seen["t"] == 0.004 and seen["keys"] == {"hub_angle", "root_strain"}
    with pytest.raises(TypeError):
        seen["y"]["hub_angle"] = 0.0                        # read-only
    assert Feedback(_pd, ("hub_angle", "hub_rate")).evaluate(
        0.0, {"hub_angle": 0.0, "hub_rate": 0.0}) == pytest.approx(3.2)
    assert d.feedback and not d.prescribed and not d.piecewise_linear
    assert not BangBang().feedback and BangBang().piecewise_linear


def test_feedback_saturation_clips_both_ways():
    d = Feedback(lambda t, y: 10 * y["hub_angle"], ("hub_angle",), 1e-3, saturation=0.3)
    assert d.evaluate(0.0, {"hub_angle": 1.0}) == 0.3
    assert d.evaluate(0.0, {"hub_angle": -1.0}) == -0.3
    assert d.evaluate(0.0, {"hub_angle": 0.01}) == pytest.approx(0.1)
    assert d.evaluate(0.0, {"hub_angle": 0.0}) == 0.0


@pytest.mark.parametrize("value, error, words", [
    (float("nan"), ValueError, "nan"),
    (float("inf"), ValueError, "inf"),
    (np.array([0.1]), TypeError, r"shape \(1,\)"),
    (np.array(0.1 + 0j), TypeError, "complex"),
    (1 + 2j, TypeError, "complex"),
    (True, TypeError, "True"),
    ("0.1", TypeError, "'0.1'"),
    (None, TypeError, "None"),
])
def test_feedback_refuses_bad_torques_naming_time_and_value(value, error, words):
    d = Feedback(lambda t, y: value, ("hub_angle",), 1e-3)
    with pytest.raises(error, match=words) as info:
        d.evaluate(0.25, {"hub_angle": 0.0})
    assert "t = 0.25 s" in str(info.value)


def test_feedback_accepts_numpy_and_zero_d_torques():
    for value in (np.float64(0.2), np.int64(1), np.array(0.2), 0.2, 1):
        assert Feedback(lambda t, y, v=value: v, ("hub_angle",)).evaluate(
            0.0, {"hub_angle": 0.0}) == float(value)


def test_feedback_controller_errors_carry_time_and_outputs():
    d = Feedback(lambda t, y: y["hub_rate"], ("hub_angle",), 1e-3)
    with pytest.raises(KeyError) as info:
        d.evaluate(0.5, {"hub_angle": 0.0, "hub_rate": 1.0})
    assert any("t = 0.5 s" in note for note in info.value.__notes__)
    with pytest.raises(KeyError, match="hub_angle"):
        d.evaluate(0.5, {"hub_rate": 1.0})                  # the model gave too little


@pytest.mark.parametrize("kwargs, error, words", [
    (dict(outputs=("hub_angel",)), ValueError, r"Feedback.outputs\[0\] = 'hub_angel'"),
    (dict(outputs=("hub_angle", "tip")), ValueError, r"outputs\[1\] = 'tip'"),
    (dict(outputs=()), TypeError, "non-empty"),
    (dict(outputs=("hub_angle", "hub_angle")), ValueError, "repeated"),
    (dict(sample_time=0.0), ValueError, "Feedback.sample_time = 0.0"),
    (dict(sample_time=-1e-3), ValueError, "Feedback.sample_time"),
    (dict(sample_time=float("nan")), ValueError, "Feedback.sample_time = nan"),
    (dict(sample_time=float("inf")), ValueError, "Feedback.sample_time = inf"),
    (dict(sample_time="1e-3"), TypeError, "Feedback.sample_time"),
    (dict(saturation=0.0), ValueError, "Feedback.saturation"),
    (dict(saturation=float("nan")), ValueError, "Feedback.saturation"),
    (dict(controller=3.0), TypeError, "Feedback.controller"),
])
def test_feedback_inputs_are_checked(kwargs, error, words):
    args = dict(controller=_pd, outputs=("hub_angle", "hub_rate"), sample_time=1e-3)
    with pytest.raises(error, match=words):
        Feedback(**{**args, **kwargs})


def test_feedback_one_output_name_and_all_outputs():
    assert Feedback(_pd, "hub_angle").outputs == ("hub_angle",)
    assert Feedback(_pd, OUTPUTS).outputs == OUTPUTS


def test_feedback_samples_breakpoints_and_steps():
    d = Feedback(_pd, ("hub_angle", "hub_rate"), sample_time=1e-3)
    assert np.allclose(d.sample_times(0.005), [0, 1e-3, 2e-3, 3e-3, 4e-3])
    bp = d.breakpoints(1.0)
    assert len(bp) == 999 and bp[0] == 1e-3 and bp[-1] == pytest.approx(0.999)
    assert bp[500] == 501 * 1e-3                        # k·T, no accumulated drift
    assert d.steps_per_sample(5e-4) == 2 and d.steps_per_sample(1e-3) == 1
    with pytest.raises(ValueError, match="Feedback.sample_time = 0.001 s is off the time step"):
        d.steps_per_sample(3e-4)
    with pytest.raises(ValueError, match="off the time step"):
        d.steps_per_sample(2e-3)


def test_feedback_is_not_data():
    d = Feedback(_pd, ("hub_angle", "hub_rate"), 1e-3, saturation=1.0)
    data = d.to_dict()
    assert data == {"type": "Feedback", "controller": f"{__name__}._pd",
                    "outputs": ["hub_angle", "hub_rate"], "sample_time": 1e-3,
                    "saturation": 1.0}
    with pytest.raises(ValueError, match="holds code"):
        drive_from_dict(data)
    with pytest.raises(TypeError, match="no torque"):
        d.torque(0.1)
    from flm_exu.study import _check_drive
    with pytest.raises(TypeError, match="cannot be rebuilt"):
        _check_drive(d)


# ------------------------------------------------------------------------------ AMM plant
@pytest.fixture(scope="module")
def table1():
    return LinkParams.from_preset("paper_table1")


def _oscillatory(poles):
    return np.sort(np.abs(poles[np.abs(poles) > 1e-3])) / (2 * np.pi)


def test_plant_is_labelled(table1):
    G = linearize("amm", table1, outputs=OUTPUTS)
    assert G.input_labels == ["torque"]
    assert G.output_labels == list(OUTPUTS)
    assert G.state_labels == ["theta", "delta_1", "delta_2", "theta_dot", "delta_1_dot",
                              "delta_2_dot"]
    mag, phase, omega = ct.frequency_response(G[0, 0], [1.0, 10.0])
    assert np.all(np.isfinite(mag))


@pytest.mark.parametrize("shapes", ["auto", "clamped"])
def test_plant_poles_are_the_natural_frequencies(table1, shapes):
    # rigid joint, Kelvin-Voigt damping on the modes only: C = βK in every coordinate, so the
    # poles' |s| are the undamped frequencies exactly; those of the frequency equation are
    # 13.391, 35.316, 65.209, 116.564 Hz (docs/design.md, 200-element Hermite beam), which the
    # hub basis gives exactly and the clamped (Ritz) basis from above (0.05 % at mode 4)
    settings = {"n_modes": 4, "shapes": shapes}
    G = linearize("amm", table1, settings=settings)
    f = _oscillatory(G.poles())[::2]
    assert np.allclose(f, natural_frequencies("amm", table1, 4, settings=settings), rtol=1e-10)
    reference = np.array([13.391, 35.316, 65.209, 116.564])
    if shapes == "auto":
        assert np.allclose(f, reference, atol=6e-4)
    else:
        assert np.all(f > reference - 6e-4) and np.allclose(f, reference, rtol=6e-4)
    # Kelvin-Voigt: ζᵢ = β ωᵢ / 2 with β = 2ζ₁/ω₁ of the hub modes (ζ₁ as given for "auto")
    poles = G.poles()[np.abs(G.poles()) > 1e-3]
    zeta = np.sort(-poles.real / np.abs(poles))[::2]
    beta = 2 * table1.damping_ratio / (2 * np.pi * natural_frequencies("amm", table1, 1)[0])
    assert np.allclose(zeta, beta * 2 * np.pi * f / 2, rtol=1e-9)


def test_joint_spring_plant_has_the_extra_mode():
    p = LinkParams.from_preset("paper_table1_full").replace(damping_ratio=0.0,
                                                            bearing_damping=0.0)
    G = linearize("amm", p, settings={"n_modes": 3})
    assert G.nstates == 2 * (3 + 2) and G.state_labels[0] == "phi"
    poles = G.poles()
    assert np.allclose(poles.real, 0.0, atol=1e-6 * np.abs(poles).max())   # undamped
    f = np.sort(np.abs(poles.imag[poles.imag > 1e-3])) / (2 * np.pi)
    expected = natural_frequencies("amm", p, 4, settings={"n_modes": 3})
    assert len(f) == 4 and np.allclose(f, expected, rtol=1e-9)
    rigid = natural_frequencies("amm", p.replace(joint_stiffness=None, rotor_inertia=0.0), 3)
    assert not np.allclose(expected[:3], rigid, rtol=1e-2)      # the spring changes them


def test_free_hub_has_two_poles_at_zero(table1):
    G = linearize("amm", table1, settings={"n_modes": 3})
    A = G.A
    # θ carries neither stiffness nor damping: its column of A is zero and θ̇'s is e_θ, a
    # Jordan block at s = 0 (eig only finds it to ~√eps ‖A‖, so count on the structure)
    assert np.all(A[:, 0] == 0.0)
    assert np.linalg.matrix_rank(A) == A.shape[0] - 1
    assert np.linalg.matrix_rank(A @ A) == A.shape[0] - 2
    assert np.sum(np.abs(G.poles()) < 1e-3) == 2
    # bearing damping keeps one pole at 0 and moves the other to ≈ −G²c_b/J
    p = table1.replace(bearing_damping=1e-3)
    poles = linearize("amm", p, settings={"n_modes": 3}).poles()
    slow = np.sort(poles[np.abs(poles) < 1.0].real)
    assert len(slow) == 2 and abs(slow[1]) < 1e-9
    assert math.isclose(slow[0], -p.gear_ratio**2 * p.bearing_damping / p.rigid_inertia,
                        rel_tol=1e-3)


@pytest.mark.parametrize("changes", [{}, dict(payload_mass=0.1, payload_inertia=1e-5),
                                     dict(gear_ratio=5.0, rotor_inertia=2e-5),
                                     dict(gear_ratio=3.0, rotor_inertia=1e-4,
                                          joint_stiffness=100.0)])
def test_low_frequency_hub_gain_is_rigid(table1, changes):
    # θ/u → G/(J s²) as s → 0, J = I_h + G²I_r + ρAL³/3 + m_p L² + J_p (a rigid link); the
    # flexible modes add c (ω/ω₁)² (measured c = 12-30 for the hub, 1.5-2.8 for the endpoint).
    # ω = 0.05 rad/s: (ω/ω₁)² ≈ 4e-7, and (sI − A) is still well conditioned (at 1e-3 rad/s
    # the joint-spring plant's round-off, ~eps ‖A‖/ω², is 7e-6)
    p = table1.replace(**changes)
    G = linearize("amm", p, outputs=("hub_angle", "endpoint"))
    w = 0.05
    bound = 50 * (w / (2 * np.pi * natural_frequencies("amm", p, 1)[0])) ** 2
    s = 1j * w
    assert abs(G(s)[0, 0] * s**2 * p.rigid_inertia / p.gear_ratio - 1) < bound
    assert abs(G(s)[1, 0] * s**2 * p.rigid_inertia / (p.gear_ratio * p.length) - 1) < bound


def test_hub_rate_dc_gain_with_bearing_damping(table1):
    # steady spin: G u = G² c_b θ̇ (the undeformed link needs no torque), θ̇/u = 1/(G c_b)
    p = table1.replace(bearing_damping=2e-3, gear_ratio=4.0, rotor_inertia=1e-5)
    G = linearize("amm", p, outputs=("hub_rate",))
    assert math.isclose(complex(G(1e-4j)).real, 1 / (p.gear_ratio * p.bearing_damping),
                        rel_tol=1e-5)


@pytest.mark.parametrize("changes", [{}, dict(payload_mass=0.2), dict(damping_ratio=0.0),
                                     dict(joint_stiffness=100.0, rotor_inertia=1e-4)])
def test_hub_angle_channel_is_minimum_phase(table1, changes):
    # collocated torque and angle: interlacing poles and zeros on (or left of) the jω axis
    z = ct.zeros(linearize("amm", table1.replace(**changes), settings={"n_modes": 6}))
    assert len(z) > 0 and np.all(z.real <= 1e-8 * np.abs(z).max())


def _fe_endpoint_zeros(p, n_elements):
    """Zeros s² = −ω² of torque → endpoint of a Hermite-cubic FE link on the hub, written
    independently of the models (the validation study's, studies/validation.py::_fe_model:
    absolute deflection w(x) with nodal (w, w'), w(0) = 0 and w'(0) = θ, hub inertia
    I_h + G²I_r, payload m_p, J_p at the tip; the endpoint is w(L) = Lθ + v(L)). The
    transmission zeros are the s where [[Ms² + K, −b], [c, 0]] is singular, i.e. the
    eigenvalues of the pencil with the hub's row (b = e_θ) and the tip's column (c = e_wL)
    removed: the link with its tip held on the arc and the torque whatever keeps it there.
    """
    from flm_exu.studies.validation import _fe_model

    K, M, i_torque, i_tip = _fe_model(p, n_elements)
    rows = np.delete(np.arange(len(K)), i_torque)
    cols = np.delete(np.arange(len(K)), i_tip)
    omega2 = sl.eig(K[np.ix_(rows, cols)], M[np.ix_(rows, cols)], right=False)
    return omega2[np.isfinite(omega2)]


@pytest.mark.parametrize("payload", [0.0, 0.05])
def test_endpoint_channel_has_a_real_rhp_zero(table1, payload):
    # Cannon & Schmitz 1984: the non-collocated tip channel is non-minimum phase, a real pair
    # ±σ. Independent reference: the FE link above (40 elements: σ = 65.70693 rad/s for
    # Table I, converged to 1e-7 against 80). The AMM's hub modes converge to it from above
    # (measured, Table I: 73.6 with 2 modes, 65.92 with 4, 65.711 with 8, 65.7073 with 12)
    p = table1.replace(damping_ratio=0.0, payload_mass=payload)
    omega2 = _fe_endpoint_zeros(p, 40)
    sigma_fe = math.sqrt(-omega2[omega2.real < 0].real.max())
    z = ct.zeros(linearize("amm", p, outputs=("endpoint",), settings={"n_modes": 8}))
    real_rhp = np.sort(z[(z.real > 0) & (np.abs(z.imag) < 1e-9 * np.abs(z))].real)
    assert len(real_rhp) >= 1
    assert math.isclose(real_rhp[0], sigma_fe, rel_tol=2e-4)
    assert np.any(np.isclose(z, -real_rhp[0], rtol=1e-6))    # its mirror image ±σ
    if payload == 0.0:
        assert math.isclose(sigma_fe, 65.70693, rel_tol=1e-6)
    # the zeros do not depend on the hub (its row only sets the torque): same σ on a heavy hub
    z_heavy = ct.zeros(linearize("amm", p.replace(hub_inertia=0.01), outputs=("endpoint",),
                                 settings={"n_modes": 8}))
    assert np.min(np.abs(z_heavy - real_rhp[0])) < 2e-4 * real_rhp[0]


def test_tip_acceleration_is_the_endpoints_second_derivative(table1):
    G = linearize("amm", table1, outputs=("endpoint", "tip_acceleration"))
    assert G.D[1, 0] != 0.0 and G.D[0, 0] == 0.0
    for w in (0.3, 40.0, 300.0):
        s = 1j * w
        assert abs(G(s)[1, 0] - s**2 * G(s)[0, 0]) < 1e-10 * abs(G(s)[1, 0])


def test_root_strain_quasi_static_limit(table1):
    # At low frequency the link is a cantilever under its own inertial load ρA x θ̈ (and the
    # payload's): root moment EI v''(0) = −(ρAL³/3 + m_p L² + J_p) θ̈, θ̈ = G u / J, so
    # ε/u → −(t/2)(J − I_h − G²I_r) G / (J EI) (negative: the trailing surface in compression).
    # The modal sum converges slowly (measured: 46 % low with 2 modes, 5.5 % with 4, 0.6 %
    # with 8, 0.07 % with 16; ~n⁻³)
    p = table1.replace(payload_mass=0.05)
    link = p.link_inertia + p.payload_mass * p.length**2 + p.payload_inertia
    expected = -0.5 * p.thickness * link * p.gear_ratio / (p.rigid_inertia * p.bending_stiffness)
    G = linearize("amm", p, outputs=("root_strain",), settings={"n_modes": 16})
    assert abs(complex(G(1e-3j)).real / expected - 1) < 1.5e-3


def test_linear_response_matches_the_nonlinear_amm(table1):
    # ±0.003 N m bang-bang, 1.5 s. The linear response is exact here (ZOH of the
    # piecewise-constant torque, sampled at 1 ms with the switches on the grid). What the
    # nonlinear model adds is relative O(amplitude): the hub inertia's δᵀM̃δ (≈ 1e-6 of I₀ at
    # this tip deflection, 0.4 mm) and the Coriolis term; measured with the adaptive integrator
    # (rtol 1e-9): 2.4e-7 (hub angle), 3.2e-6 (tip), 6.2e-6 (hub rate) of the peaks, and ten
    # times less at 0.0003 N m. The default RK4 (dt 1 ms) adds its step error: 5.2e-6, 6.9e-5,
    # 1.7e-4 (and 3e-7, 3.5e-6, 6.9e-6 at dt = 0.25 ms: RK4's h⁴ and the nonlinear floor).
    drive = BangBang(amplitude=0.003)
    G = linearize("amm", table1, outputs=("hub_angle", "tip_deflection", "hub_rate"))
    dt = 1e-3
    t = np.arange(1501) * dt
    u = drive.torque(t)                              # the value on [t_k, t_k+1)
    y = ct.forced_response(ct.c2d(G, dt, "zoh"), T=t, U=u).outputs
    for settings, bounds in (({"integrator": "adaptive"}, (2e-6, 2e-5, 3e-5)),
                             ({}, (3e-5, 3e-4, 6e-4))):
        r = simulate("amm", table1, drive, 1.5, settings=settings)
        assert r.success and np.allclose(r.t, t)
        for row, series in enumerate((r.hub_angle, r.tip_deflection, r.hub_rate)):
            peak = np.abs(series).max()
            assert np.max(np.abs(y[row] - series)) < bounds[row] * peak
    # and the continuous-time call a control engineer makes, on a grid that resolves the
    # switches (linear interpolation of U between samples: error ~ amplitude dt²)
    fine = np.linspace(0.0, 1.5, 15001)
    yc = ct.forced_response(G, T=fine, U=drive.torque(fine)).outputs
    assert np.max(np.abs(yc[0][::10] - r.hub_angle)) < 2e-3 * np.abs(r.hub_angle).max()


def test_linearize_checks_its_inputs(table1):
    with pytest.raises(ValueError, match="unknown model"):
        linearize("fem", table1)
    with pytest.raises(ValueError, match=r"linearize.outputs\[1\] = 'tip'"):
        linearize("amm", table1, outputs=("hub_angle", "tip"))
    with pytest.raises(ValueError, match="repeated"):
        linearize("amm", table1, outputs=("hub_angle", "hub_angle"))
    with pytest.raises(TypeError, match="AMMSettings has no field"):
        linearize("amm", table1, settings={"modes": 3})
    assert linearize("amm", table1, outputs="endpoint").output_labels == ["endpoint"]


def _exact_response(G, drive, t_end, t_eval):
    """Output of the linear plant G at ``t_eval`` under a piecewise-constant torque, exact.

    Steps of x' = Ax + Bu between the drive's breakpoints and the output times, each by the
    matrix exponential of [[A, B], [0, 0]] Δ (the zero-order hold is exact for such a drive).
    """
    A, B, C, D = G.A, G.B, G.C, G.D
    n = A.shape[0]
    knots = np.union1d(np.union1d(drive.breakpoints(t_end), t_eval), [0.0, t_end])
    x = np.zeros(n)
    out = {}
    for a, b in zip(knots[:-1], knots[1:]):
        if np.isclose(a, t_eval).any():
            out[a] = C @ x + D[:, 0] * drive.torque(a)
        u = drive.torque(0.5 * (a + b))
        E = sl.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * (b - a))
        x = E[:n, :n] @ x + E[:n, n] * u
    return np.array([out[min(out, key=lambda k: abs(k - t))] for t in t_eval]).T


@pytest.mark.parametrize("method, left", [("ZV", 1e-9), ("ZVD", 1e-9), ("EI", 0.05)])
def test_shaper_designed_on_the_plant_stops_its_vibration(table1, method, left):
    # The AMM plant (2 hub modes, Kelvin-Voigt ζᵢ = ζ₁ ωᵢ/ω₁) under the paper's bang-bang:
    # once the shaped torque has ended, the tip rings on with the unshaped run's amplitude
    # times V of each mode: 0 for ZV and ZVD (round-off), at most V_tol = 5 % for EI
    G = linearize("amm", table1, outputs=("tip_deflection",))
    f = natural_frequencies("amm", table1, 2)
    zeta = table1.damping_ratio * f / f[0]
    shaped = shape_input(BangBang(), f, zeta, method)
    t_end = 0.8 + shaped.times[-1]
    late = t_end + np.linspace(0.0, 0.2, 401)              # after the input has ended
    plain = _exact_response(G, BangBang(), late[-1], late)[0]
    ringing = _exact_response(G, shaped, late[-1], late)[0]
    assert np.abs(ringing).max() <= left * np.abs(plain).max()


def test_tip_acceleration_feedthrough_is_a_truncation_artefact(table1):
    # the continuous link's tip does not react at once to a torque step: D → 0 as n⁻²
    # (measured 4.86 with 8 modes, 1.21 with 16, 0.304 with 32)
    d = [linearize("amm", table1, outputs=("tip_acceleration",),
                   settings={"n_modes": n}).D[0, 0] for n in (8, 16, 32)]
    assert 3.5 < d[0] / d[1] < 4.5 and 3.5 < d[1] / d[2] < 4.5


def test_second_order_plant_checks_what_a_model_returns():
    from flm_exu.control import SecondOrderPlant

    eye, zero = np.eye(2), np.zeros(2)
    good = dict(mass=eye, damping=0 * eye, stiffness=eye, input=[1.0, 0.0],
                outputs={"hub_angle": ([1.0, 0.0], zero, zero)}, coordinates=("a", "b"),
                model="x")
    plant = SecondOrderPlant(**good)
    A, B, C, D = plant.state_space_matrices(["hub_angle"])
    assert A.shape == (4, 4) and C.shape == (1, 4) and D.shape == (1, 1)
    for change, words in ((dict(mass=np.ones((2, 3))), "mass must be a finite square"),
                          (dict(stiffness=np.eye(3)), "must all be 2 x 2"),
                          (dict(input=[1.0]), "input must be 2"),
                          (dict(coordinates=("a",)), "coordinates"),
                          (dict(outputs={"tip": (zero, zero, zero)}), "'tip' is not an output"),
                          (dict(outputs={"hub_angle": (zero, zero)}), "three rows")):
        with pytest.raises(ValueError, match=words):
            SecondOrderPlant(**{**good, **change})


def test_a_model_without_a_plant_says_so(table1, monkeypatch):
    """The contract's default hook: one error, naming the model and what to use instead."""
    from flm_exu.models import base, registry

    class Bare(base.Model):   # a model that gives no linear_plant
        name, description, Settings = "cms", "no plant", dict
        build = run = validity_limits = natural_frequencies = None

    monkeypatch.setattr(registry.ModelEntry, "load", lambda self: Bare())
    monkeypatch.setattr(registry.ModelEntry, "make_settings", lambda self, s=None: s)
    with pytest.raises(base.HookMissing, match=r"'cms' model has no linear plant yet; use "
                                                r"linearize\('amm'"):
        linearize("cms", table1)


def test_exudyn_model_plants_come_from_their_linear_plant(table1, monkeypatch):
    from flm_exu.models import registry
    from flm_exu.models.amm import AMMSettings
    from flm_exu.models.amm.plant import linear_plant as amm_plant

    seen = {}
    plant = amm_plant(table1, AMMSettings())
    reference = linearize("amm", table1, outputs=("endpoint", "hub_angle"))

    class WithPlant:           # stands for flm_exu.models.cms once it has a linear_plant
        @staticmethod
        def linear_plant(params, settings):
            seen["args"] = (params, settings)
            return plant

    monkeypatch.setattr(registry.ModelEntry, "load", lambda self: WithPlant)
    monkeypatch.setattr(registry.ModelEntry, "make_settings", lambda self, s=None: "checked")
    G = linearize("cms", table1, outputs=("endpoint", "hub_angle"))
    assert seen["args"] == (table1, "checked")
    assert G.output_labels == ["endpoint", "hub_angle"] and G.name == "cms_plant"
    assert np.allclose(G(5j), reference(5j))

    class WithStateSpace:      # a model may also return a labelled StateSpace
        @staticmethod
        def linear_plant(params, settings):
            return reference

    monkeypatch.setattr(registry.ModelEntry, "load", lambda self: WithStateSpace)
    H = linearize("ancf", table1, outputs=("hub_angle",))
    assert H.output_labels == ["hub_angle"] and np.allclose(H(5j), reference(5j)[1, 0])
    with pytest.raises(NotImplementedError, match="no output"):
        linearize("ancf", table1, outputs=("root_strain",))


def _simulate_shaped(params, drive, t_end, settings=None):
    try:
        return simulate("amm", params, drive, t_end, settings=settings)
    except ValueError as error:   # until amm takes any drive with piecewise_linear = True
        if "piecewise-linear" in str(error):
            pytest.skip("the amm model does not take ShapedTorque yet (amm._torque_segments "
                        "should test drive.piecewise_linear)")
        raise


@pytest.mark.parametrize("method, bound", [("ZV", 0.05), ("ZVD", 0.01), ("EI", 0.05)])
def test_shaped_bang_bang_on_the_nonlinear_amm(table1, method, bound):
    # Shaper designed on the linear plant's two modes, run on the nonlinear AMM (0.3 N m): the
    # residual tip vibration relative to the plain bang-bang's. Not 0: the nonlinear terms
    # (Coriolis 2θ̇ δᵀM̃δ̇ on the hub, ~ amplitude²) ring the link too (measured, RK4 and
    # adaptive alike: ZV 3.2 %, ZVD 0.20 %, EI 2.4 %; ZV at 0.03 N m 3.2e-4, at 0.003 N m
    # 3e-6 adaptive / 2e-5 RK4 dt 1 ms). The final hub angle stays the rigid 0.6646 rad.
    f = natural_frequencies("amm", table1, 2)
    shaped = shape_input(BangBang(), f, table1.damping_ratio * f / f[0], method)
    r = _simulate_shaped(table1, shaped, 1.5)
    plain = simulate("amm", table1, BangBang(), 1.5)
    assert r.success
    late = r.t > 0.8 + shaped.times[-1]
    ratio = np.abs(r.tip_deflection[late]).max() / np.abs(plain.tip_deflection[late]).max()
    assert ratio < bound
    assert math.isclose(r.hub_angle[-1], 0.664622, rel_tol=2e-3)
    if method == "ZV":
        small = shape_input(BangBang(0.003), f, table1.damping_ratio * f / f[0], method)
        r = _simulate_shaped(table1, small, 1.5, {"integrator": "adaptive"})
        plain = simulate("amm", table1, BangBang(0.003), 1.5, settings={"integrator": "adaptive"})
        ratio = np.abs(r.tip_deflection[late]).max() / np.abs(plain.tip_deflection[late]).max()
        assert ratio < 3e-5


def test_import_stays_light():
    # python-control and scipy.optimize are imported only when a plant or an EI shaper is made
    import subprocess
    import sys

    code = ("import sys, flm_exu; flm_exu.shape_input(flm_exu.BangBang(), [10.0], [0.01], 'ZVD');"
            "print('control' in sys.modules, 'scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ------------------------------------------------------------------- linear closed loop
def test_linear_response_is_exact_for_piecewise_torques(table1):
    from flm_exu.control import linear_response

    G = linearize("amm", table1, outputs=("hub_angle", "tip_deflection"))
    t, y, u = linear_response(G, BangBang(), 1.2)
    dt = 1e-3
    ref = ct.forced_response(ct.c2d(G, dt, "zoh"), T=np.arange(1201) * dt,
                             U=BangBang().torque(np.arange(1201) * dt)).outputs
    assert np.allclose(t, np.arange(1201) * dt)
    for i, name in enumerate(("hub_angle", "tip_deflection")):
        assert np.max(np.abs(y[name] - ref[i])) < 1e-10 * np.abs(ref[i]).max()
    # a shaped torque: the superposition Σ Aᵢ y_base(t − tᵢ) of the delayed responses (the
    # impulse times are off the output grid, exactly resolved as breakpoints)
    s = ShapedTorque(BangBang(), (0.0, 0.0123456, 0.0371), (0.3, 0.5, 0.2))
    _, ys, us = linear_response(G, s, 1.2)
    assert np.allclose(us, s.torque(t))
    total = np.zeros_like(t)
    for t_i, a_i in zip(s.times, s.amplitudes):
        shifted = BangBang(0.3, 0.2 + t_i, 0.5 + t_i, 0.8 + t_i)
        total += a_i * linear_response(G, shifted, 1.2)[1]["tip_deflection"]
    assert np.max(np.abs(ys["tip_deflection"] - total)) < 1e-10 * np.abs(total).max()
    # ramps (TabulatedTorque) exactly too: python-control's continuous forced_response takes
    # the input linear between its time points, exact when the table's knots are among them
    table = TabulatedTorque((0.0, 0.1, 0.3), (0.0, 0.2, -0.1))
    tt, yt, _ = linear_response(G, table, 0.4)
    ref = ct.forced_response(G, T=tt, U=table.torque(tt)).outputs[0]
    assert np.max(np.abs(yt["hub_angle"] - ref)) < 1e-9 * np.abs(ref).max()


def test_feedback_loop_on_the_plant_is_python_controls_sampled_loop(table1):
    from flm_exu.control import LinearController, linear_response

    # PD on the hub, u_k = −kp (θ_k − 0.5) − kd θ̇_k held over [t_k, t_k+1): the closed loop of
    # the ZOH-discretised plant, x_{k+1} = (Φ − Γ K C) x_k + Γ kp r
    G = linearize("amm", table1, outputs=("hub_angle", "hub_rate"))
    T = 2e-3
    gains = np.array([[6.4, 0.7]])
    law = LinearController(ct.ss([], [], [], -gains, inputs=["hub_angle", "hub_rate"]), T,
                           setpoint={"hub_angle": 0.5})
    t, y, u = linear_response(G, law.feedback(), 2.0, output_step=T)
    Gd = ct.c2d(G, T, "zoh")
    Phi, Gam, C = Gd.A, Gd.B, Gd.C
    x = np.zeros(Phi.shape[0])
    expected = []
    for _ in t:
        expected.append(C @ x)
        x = (Phi - Gam @ gains @ C) @ x + Gam[:, 0] * gains[0, 0] * 0.5
    expected = np.array(expected).T
    assert np.max(np.abs(y["hub_angle"] - expected[0])) < 1e-10
    assert abs(y["hub_angle"][-1] - 0.5) < 1e-3         # it settles on the set point
    assert np.array_equal(linear_response(G, law.feedback(), 2.0, output_step=T)[1]["hub_angle"],
                          y["hub_angle"])                 # a drive can be run again


def test_linear_controller_with_state_and_reset():
    from flm_exu.control import LinearController

    # discrete integrator: z_{k+1} = z_k + T e_k, u_k = −2 z_k − e_k
    T = 1e-3
    K = ct.ss([[1.0]], [[T]], [[-2.0]], [[-1.0]], dt=T, inputs=["tip_deflection"])
    law = LinearController(K, T)
    d = law.feedback(saturation=10.0)
    run = lambda: [d.evaluate(k * T, {"tip_deflection": 1.0}) for k in range(4)]  # noqa: E731
    first = run()
    assert np.allclose(first, [-1.0, -1.0 - 2 * T, -1.0 - 4 * T, -1.0 - 6 * T])
    assert run() == first                                  # reset at t = 0
    # a continuous controller is discretised with Tustin's rule at the sample time
    Kc = ct.ss([[-10.0]], [[1.0]], [[5.0]], [[0.0]], inputs=["hub_angle"])
    law = LinearController(Kc, 1e-2)
    assert law.system.dt == 1e-2
    assert np.allclose(law.system.A, ct.c2d(Kc, 1e-2, "tustin").A)


@pytest.mark.parametrize("make, words", [
    (lambda: ct.ss([], [], [], [[1.0]], inputs=["hub_angel"]), "labelled 'hub_angel'"),
    (lambda: ct.ss([], [], [], [[1.0], [2.0]], inputs=["hub_angle"]), "one output"),
    (lambda: ct.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], dt=0.01, inputs=["hub_angle"]),
     "dt = 0.01"),
    (lambda: "PD", "StateSpace or TransferFunction"),
])
def test_linear_controller_checks_its_system(make, words):
    from flm_exu.control import LinearController

    with pytest.raises((TypeError, ValueError), match=words):
        LinearController(make(), 1e-3)
    with pytest.raises(ValueError, match="setpoint"):
        LinearController(ct.ss([], [], [], [[1.0]], inputs=["hub_angle"]), 1e-3,
                         setpoint={"hub_rate": 1.0})


def test_constraints_are_eliminated_by_projection(table1):
    from flm_exu.control import SecondOrderPlant
    from flm_exu.models.amm import AMMSettings
    from flm_exu.models.amm.plant import linear_plant as amm_plant

    # the AMM plant written on redundant coordinates [θ, δ, θ'] with the constraint θ' = θ
    # (as a joint would tie two bodies, given twice: redundant rows are harmless) has the
    # same transfer functions as the plant itself
    p = amm_plant(table1, AMMSettings())
    n = p.mass.shape[0]
    grow = lambda a: np.pad(a, ((0, 1), (0, 1)))  # noqa: E731
    M, C, K = grow(p.mass), grow(p.damping), grow(p.stiffness)
    M[0, 0] *= 0.25
    M[n, n] = 3 * p.mass[0, 0] / 4               # split the hub's inertia over θ and θ'
    G = np.zeros((2, n + 1))
    G[:, 0], G[:, n] = 1.0, -1.0
    outputs = {k: tuple(np.append(c, 0.0) for c in v) for k, v in p.outputs.items()}
    reduced = SecondOrderPlant.from_constrained(M, C, K, G, np.append(p.input, 0.0), outputs,
                                                model="test")
    assert reduced.mass.shape == (n, n)
    names = ("hub_angle", "endpoint", "tip_acceleration", "root_strain")
    systems = [ct.ss(*plant.state_space_matrices(names)) for plant in (p, reduced)]
    for s in (0.5j, 30j, 300j):
        assert np.allclose(systems[0](s), systems[1](s), rtol=1e-9)


@pytest.mark.parametrize("frequency, bound", [(5.0, 2e-6), (20.0, 1.5e-4)])
def test_bode_point_of_the_plant_matches_a_sine_torque_run(table1, frequency, bound):
    from flm_exu.control import harmonic_response

    # u = U sin ωt, tabulated every h = 1 ms, on the nonlinear AMM; ζ₁ = 0.1 so that the
    # start-up transient has decayed (e^{−ζω₁·2 s} ≈ 5e-8) when the fit starts at 2 s. A
    # piecewise-linear sine has the fundamental U sinc²(ωh/2) (1.3e-3 low at 20 Hz), which
    # the reference includes. Measured: 1.6e-7 (hub angle 3.2e-7) at 5 Hz; 1.0e-5 (1.6e-5)
    # at 20 Hz, RK4's phase error at dt = 1 ms.
    p = table1.replace(damping_ratio=0.1)
    G = linearize("amm", p, outputs=("hub_angle", "tip_deflection"))
    U, h = 0.003, 1e-3
    grid = np.arange(3001) * h
    drive = TabulatedTorque(tuple(grid), tuple(U * np.sin(2 * np.pi * frequency * grid)))
    r = simulate("amm", p, drive, 3.0)
    assert r.success
    expected = G(2j * np.pi * frequency) * np.sinc(frequency * h) ** 2
    for row, series in enumerate((r.hub_angle, r.tip_deflection)):
        measured = harmonic_response(r.t, series, frequency, since=2.0) / (-1j * U)
        assert abs(measured / expected[row, 0] - 1) < bound


def test_tip_normal_acceleration_is_the_tips_kinematics():
    from flm_exu.control import tip_normal_acceleration

    # an arbitrary smooth motion: θ(t), v(t), ψ(t); the tip's absolute position
    # R(θ)(L, v), differentiated twice numerically, projected on the rotated normal
    L = 0.9
    th = lambda t: 0.7 * t**2 + 0.3 * np.sin(5 * t)          # noqa: E731
    v = lambda t: 0.05 * np.sin(40 * t) + 0.02 * t           # noqa: E731
    psi = lambda t: 0.08 * np.cos(40 * t)                    # noqa: E731

    def tip(t):
        c, s = np.cos(th(t)), np.sin(th(t))
        return np.array([c * L - s * v(t), s * L + c * v(t)])

    t, h = 0.37, 1e-4
    acc = (tip(t + h) - 2 * tip(t) + tip(t - h)) / h**2
    d = lambda f, k: ((f(t + h) - f(t - h)) / (2 * h) if k == 1          # noqa: E731
                      else (f(t + h) - 2 * f(t) + f(t - h)) / h**2)
    normal = np.array([-np.sin(th(t) + psi(t)), np.cos(th(t) + psi(t))])
    got = tip_normal_acceleration(L, d(th, 1), d(th, 2), v(t), d(v, 1), d(v, 2), psi(t))
    assert math.isclose(got, acc @ normal, rel_tol=1e-5)
    # about rest it is the endpoint's acceleration L θ̈ + v̈
    assert tip_normal_acceleration(L, 0.0, 2.0, 0.0, 0.0, 3.0, 0.0) == pytest.approx(L * 2 + 3)


def test_lqg_controller_separates_and_settles(table1):
    from flm_exu.control import linear_response, lqg_controller

    # separation principle: the sampled closed loop [[Φ, −ΓK], [L C_m, Φ − ΓK − L C_m]] has
    # the regulator's poles eig(Φ − ΓK) and the estimator's eig(Φ − L C_m), nothing else
    G = linearize("amm", table1, outputs=("hub_angle", "tip_deflection", "endpoint"))
    T = 1e-3
    law = lqg_controller(G, ("hub_angle", "tip_deflection"), T,
                         weights={"endpoint": 1e2, "tip_deflection": 1e3}, torque_weight=1.0,
                         setpoint={"hub_angle": 0.5})
    K, L = law.gains
    Gd = ct.c2d(G, T, "zoh")
    Cm = Gd.C[:2]
    loop = np.block([[Gd.A, -Gd.B @ K], [L @ Cm, law.system.A]])
    expected = np.concatenate(law.poles)
    got = np.linalg.eigvals(loop)
    assert all(np.min(np.abs(got - e)) < 1e-7 for e in expected)
    assert np.all(np.abs(expected) < 1)
    # run as a Feedback on the plant: the hub goes to 0.5 rad and the link comes to rest
    t, y, u = linear_response(G, law.feedback(), 4.0)
    assert abs(y["hub_angle"][-1] - 0.5) < 1e-4 and abs(y["tip_deflection"][-1]) < 1e-6
    with pytest.raises(ValueError, match="feedthrough"):
        lqg_controller(linearize("amm", table1, outputs=("hub_angle", "tip_acceleration")),
                       ("hub_angle", "tip_acceleration"), T, weights={"hub_angle": 1.0})


# ------------------------------------------------------------ plants, measurements, weights
def test_a_discrete_plant_is_refused_where_a_continuous_one_is_integrated(table1):
    from flm_exu.control import linear_response, lqg_controller

    # linear_response takes expm(A h) and lqg_controller discretises A: a c2d plant's A would
    # be integrated once more (the tester's case: hub angle 9.3e-5 rad instead of 0.66)
    G = linearize("amm", table1, outputs=("hub_angle", "hub_rate"))
    Gd = ct.c2d(G, 1e-3)
    with pytest.raises(ValueError, match=r"linear_response.plant must be continuous-time.*"
                                         r"dt = 0.001"):
        linear_response(Gd, BangBang(), 1.0)
    with pytest.raises(ValueError, match=r"lqg_controller.plant must be continuous-time"):
        lqg_controller(Gd, ["hub_angle"], 1e-3, {"hub_angle": 1.0})
    with pytest.raises(TypeError, match=r"linear_response.plant must be a control.StateSpace"):
        linear_response(ct.tf([1.0], [1.0, 0.0, 0.0]), BangBang(), 1.0)
    two_inputs = ct.ss(G.A, np.hstack([G.B, G.B]), G.C, np.zeros((2, 2)),
                       outputs=["hub_angle", "hub_rate"])
    with pytest.raises(ValueError, match=r"linear_response.plant must have one input"):
        linear_response(two_inputs, BangBang(), 1.0)
    # the continuous plant: after the bang-bang (0.3 N m for 0.3 s each way, zero net
    # impulse) the hub rests at the rigid body's G u t_a² / J, give or take the vibration
    # left (measured ±0.6 % of it over the last 0.2 s)
    t, y, _ = linear_response(G, BangBang(), 1.0)
    rigid = table1.gear_ratio * 0.3 * 0.3**2 / table1.rigid_inertia
    assert abs(y["hub_angle"][-1] - rigid) < 0.01 * rigid


def _all_sensors(params):
    return linearize("amm", params, outputs=("hub_angle", "hub_rate", "tip_deflection",
                                             "endpoint", "root_strain"))


@pytest.mark.parametrize("measured", [["hub_rate"], ["tip_deflection", "root_strain"],
                                      ["hub_rate", "tip_deflection", "root_strain"]])
def test_lqg_refuses_measurements_blind_to_the_rigid_angle(table1, measured):
    from flm_exu.control import lqg_controller

    # turning the whole link changes none of rate, deflection (hub frame) and strain: the
    # rigid angle (a pole at z = 1) is undetectable and the Kalman predictor does not exist
    # (python-control raised a bare LinAlgError "Failed to find a finite solution")
    with pytest.raises(ValueError, match=r"lqg_controller.measured = .*rigid-body \(hub\) "
                                         r"angle cannot be observed.*hub_angle or endpoint"):
        lqg_controller(_all_sensors(table1), measured, 1e-3, {"hub_angle": 1.0})


@pytest.mark.parametrize("measured", [["hub_angle"], ["endpoint"], ["hub_rate", "endpoint"]])
@pytest.mark.parametrize("T", [1e-5, 1e-3, 1e-1])
def test_lqg_accepts_measurements_that_see_the_rigid_angle(table1, measured, T):
    from flm_exu.control import lqg_controller

    # the check must not refuse a detectable pair, at any sample time: the predictor then
    # converges (every error pole inside the unit circle)
    law = lqg_controller(_all_sensors(table1), measured, T, {"endpoint": 1.0})
    assert np.all(np.abs(law.poles[1]) < 1)


def test_lqg_with_a_joint_spring_sees_the_rigid_angle_through_the_hub():
    from flm_exu.control import lqg_controller

    # rotor, spring and link turning together: hub_angle sees it, hub_rate does not
    p = LinkParams.from_preset("paper_table1_full")
    G = _all_sensors(p)
    law = lqg_controller(G, ["hub_angle"], 1e-3, {"hub_angle": 1.0})
    assert np.all(np.abs(law.poles[1]) < 1)
    with pytest.raises(ValueError, match="cannot be observed"):
        lqg_controller(G, ["hub_rate"], 1e-3, {"hub_angle": 1.0})


@pytest.mark.parametrize("weights", [{}, {"hub_angle": 0.0}, {"hub_angle": 0, "endpoint": 0}])
def test_lqg_refuses_weights_that_cost_nothing(table1, weights):
    from flm_exu.control import lqg_controller

    # no cost: dlqr returns K = 0, a controller that does nothing
    with pytest.raises(ValueError, match=r"lqg_controller.weights must put a weight > 0"):
        lqg_controller(_all_sensors(table1), ["hub_angle"], 1e-3, weights)
    with pytest.raises(TypeError, match=r"lqg_controller.weights must be a dict"):
        lqg_controller(_all_sensors(table1), ["hub_angle"], 1e-3, [("hub_angle", 1.0)])
    with pytest.raises(ValueError, match=r"lqg_controller.measured\[0\] = 'hub_angel'"):
        lqg_controller(_all_sensors(table1), ["hub_angel"], 1e-3, {"hub_angle": 1.0})


def test_lqg_explains_an_undamped_mode_that_is_not_seen():
    from flm_exu.control import lqg_controller

    # a rigid hub beside an undamped 10 Hz oscillator that the torque drives but hub_angle
    # does not see: (Φ, C_m) and (Φ, Q) are not detectable at |z| = 1, so neither Riccati
    # equation has a stabilising solution; the messages name what to change, whichever the
    # installed scipy's solvers would have failed on first (1.17's dlqr returned a gain)
    w = 2 * np.pi * 10.0
    A = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, -w * w, 0.0]])
    G = ct.ss(A, [[0], [1], [0], [1.0]], [[1, 0, 0, 0], [0, 0, 1, 0.0]], np.zeros((2, 1)),
              inputs=["torque"], outputs=["hub_angle", "tip_deflection"])
    with pytest.raises(ValueError, match=r"lqg_controller.weights = .*no cost"):
        lqg_controller(G, ["hub_angle"], 1e-3, {"hub_angle": 1.0})
    with pytest.raises(ValueError, match=r"lqg_controller.measured = \['hub_angle'\].*not seen"):
        lqg_controller(G, ["hub_angle"], 1e-3, {"hub_angle": 1.0, "tip_deflection": 1.0})
    # no weight on the rigid angle: the regulator cannot be stabilising either (its
    # double pole at z = 1 is tested at z = 1 itself, not where eigvals splits it)
    with pytest.raises(ValueError, match=r"weights = .*the rigid angle.*hub_angle or endpoint"):
        lqg_controller(G, ["hub_angle", "tip_deflection"], 1e-3, {"tip_deflection": 1.0})
    law = lqg_controller(G, ["hub_angle", "tip_deflection"], 1e-3,
                         {"hub_angle": 1.0, "tip_deflection": 1.0})
    assert np.all(np.abs(np.concatenate(law.poles)) < 1)


def test_feedback_hands_a_linear_controller_every_output_it_reads():
    from flm_exu.control import LinearController

    # the controller reads hub_angle, the Feedback would hand over hub_rate only: refused
    # when built (it used to fail at the first sample with a bare KeyError 'hub_angle')
    T = 2e-3
    law = LinearController(ct.ss([], [], [], [[-1.6]], inputs=["hub_angle"]), T)
    with pytest.raises(ValueError, match=r"Feedback.outputs = \('hub_rate',\) lacks "
                                         r"\['hub_angle'\].*\('hub_angle',\)"):
        Feedback(law, outputs=("hub_rate",), sample_time=T)
    # more than it reads is fine (it takes its own); so are plain callables, which declare
    # nothing, and an ``outputs`` attribute that is not a list of names
    d = Feedback(law, outputs=("hub_rate", "hub_angle"), sample_time=T)
    assert d.evaluate(0.0, {"hub_angle": 0.5, "hub_rate": 3.0}) == pytest.approx(-0.8)
    Feedback(lambda t, y: 0.0, outputs=("hub_rate",), sample_time=T)

    class Odd:
        outputs = 3

        def __call__(self, t, y):
            return 0.0

    Feedback(Odd(), outputs=("hub_rate",), sample_time=T)


def test_ancf_plant_rigid_poles_are_exactly_at_rest():
    """The ANCF plant's rigid rotation: its zero stiffness is exact only to the assembled K's
    round-off, and the defective double eigenvalue at 0 had split into a real pair ±8e-5
    1/s (±9e-3 with a 0.2 kg payload): the plant looked unstable. In its rigid-mode
    coordinate the poles are exactly 0, as the AMM's; with bearing damping one moves to the
    AMM's −G² c_b / J, and the flexible poles stay those of natural_frequencies."""
    p = LinkParams.from_preset("paper_table1")
    for q in (p, p.replace(payload_mass=0.2, payload_inertia=1e-4)):
        poles = linearize("ancf", q).poles()
        assert np.sum(np.abs(poles) < 1e-9) == 2 and poles.real.max() <= 1e-9
        flexible = np.sort(np.abs(poles[np.abs(poles) > 1e-3]))[::2][:4] / (2 * np.pi)
        # (the first-order eigensolve's round-off: |A| ~ 1e12 with the axial modes)
        np.testing.assert_allclose(flexible, natural_frequencies("ancf", q, 4), rtol=1e-8)
    damped = LinkParams.from_preset("paper_table1_full").replace(friction_torque=0.0)
    slow = lambda G: np.sort(G.poles()[np.abs(G.poles()) < 1.0].real)  # noqa: E731
    ancf, amm = slow(linearize("ancf", damped)), slow(linearize("amm", damped))
    assert ancf[1] == 0.0 and abs(amm[1]) < 1e-8         # (the AMM's own: -1.6e-9)
    assert ancf[0] == pytest.approx(amm[0], rel=1e-3)     # the bearing's -G² c_b / J


@pytest.mark.parametrize("system", [
    ct.ss([], [], [], [[np.nan]], inputs=["hub_angle"]),                    # a NaN gain
    ct.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]], inputs=["hub_angle"]),      # continuous
    ct.ss([[1.0]], [[np.inf]], [[1.0]], [[0.0]], inputs=["hub_angle"], dt=1e-3),
])
def test_a_controller_with_non_finite_matrices_is_refused_when_built(system):
    """A NaN gain used to run, and the compiled AMM loop then blamed the plant ('integration
    failed (non-finite state) ... try a smaller step_safety')."""
    from flm_exu.control import LinearController

    with pytest.raises(ValueError, match=r"LinearController.system: its [ABCD] matrix has "
                                         r"non-finite entries"):
        LinearController(system, 1e-3)


def test_the_compiled_amm_loop_names_a_non_finite_controller_torque(table1):
    """Every path says what the Python path says when the controller's torque is not finite
    (the compiled AMM loop used to report a diverging plant with advice on step_safety)."""
    from flm_exu.control import LinearController

    law = LinearController(ct.ss([], [], [], [[-1.0]], inputs=["hub_angle"]), 1e-3,
                           setpoint={"hub_angle": 0.5})
    law._D[:] = np.nan          # corrupted after it was built (the constructor refuses NaN)
    for drive in (law.feedback(), Feedback(lambda t, y: law(t, y), ("hub_angle",), 1e-3)):
        with pytest.raises(ValueError, match=r"Feedback controller returned torque nan at "
                                             r"t = 0 s"):
            simulate("amm", table1, drive, 0.05)


def test_a_plant_derives_the_declared_outputs_from_its_rows(table1, monkeypatch):
    """With ``params`` a SecondOrderPlant adds the derived outputs of flm_exu.outputs
    (endpoint = L θ + v(L), and one patched in there only, made of a derived one); a row the
    model gives itself is kept; from_constrained derives on q, before the projection."""
    from scipy.linalg import null_space

    from flm_exu import outputs
    from flm_exu.control import SecondOrderPlant

    monkeypatch.setitem(outputs.OUTPUT_INFO, "twice_endpoint", outputs.Output(
        "twice_endpoint", "m", "2 x endpoint", combination=lambda params: {"endpoint": 2.0}))
    eye, zero = np.eye(3), np.zeros(3)
    hub, tip = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.3, -0.7])
    rows = {"hub_angle": (hub, zero, zero), "tip_deflection": (tip, zero, hub)}
    common = dict(mass=eye, damping=0 * eye, stiffness=eye, input=hub, coordinates=("a", "b", "c"),
                  model="x")
    plain = SecondOrderPlant(outputs=rows, **common)
    assert set(plain.outputs) == {"hub_angle", "tip_deflection"}     # no params: no derived
    plant = SecondOrderPlant(outputs=rows, params=table1, **common)
    L = table1.length
    for k, want in enumerate((L * hub + tip, zero, hub)):
        assert np.array_equal(plant.outputs["endpoint"][k], want)
        assert np.array_equal(plant.outputs["twice_endpoint"][k], 2.0 * want)
    A, B, C, D = plant.state_space_matrices(["endpoint", "twice_endpoint"])
    assert np.array_equal(C[1], 2.0 * C[0]) and D[0, 0] != 0.0
    own = SecondOrderPlant(outputs={**rows, "endpoint": (hub, zero, zero)}, params=table1,
                           **common)
    assert np.array_equal(own.outputs["endpoint"][0], hub)
    # on q = [a, b, c, a'] with a' = a: rows given on q, the derived one made there
    grow = lambda a: np.pad(a, ((0, 1), (0, 1)))  # noqa: E731
    M = grow(eye)
    M[3, 3] = 1.0
    G = np.array([[1.0, 0.0, 0.0, -1.0]])
    rows4 = {"hub_angle": tuple(np.append(c, 0.0) for c in rows["hub_angle"]),
             "tip_deflection": (np.append(tip, 0.0) - L * np.array([0.0, 0, 0, 1]),
                                np.zeros(4), np.zeros(4))}
    reduced = SecondOrderPlant.from_constrained(M, grow(0 * eye), grow(eye), G,
                                                np.append(hub, 0.0), rows4, model="x",
                                                params=table1)
    assert reduced.params is table1
    T = null_space(G, rcond=1e-10)
    expected = (L * rows4["hub_angle"][0] + rows4["tip_deflection"][0]) @ T
    assert np.array_equal(reduced.outputs["endpoint"][0], expected)
