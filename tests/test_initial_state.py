"""Runs that start from a state other than rest (:class:`flm_exu.InitialState`), in every model.

References: the exact first clamped mode (beam_modes' boundary-value problem, itself checked
against an FE in tests/test_beam_modes.py), its strain energy ½ EI ∫ (a w'')² dx and its
free vibration a cos(ω₁ t); conservation of angular momentum of a free spin; the rigid-body
deceleration of a spin against Coulomb friction; the rotational invariance of a link moving in
a horizontal plane.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from flm_exu import BangBang, Feedback, InitialState, LinkParams, SpinUp, TabulatedTorque, simulate
from flm_exu.initial import first_clamped_mode

P = LinkParams.from_preset("paper_table1").replace(damping_ratio=0.0)
#: a hub 1e5 times the link's inertia: clamped to 1e-5 in frequency
CLAMPED = P.replace(hub_inertia=1e4)
FREE = TabulatedTorque(times=(0.0, 1.0), torques=(0.0, 0.0))
SETTINGS = {"amm": {"n_modes": 4, "shapes": "clamped"}, "ancf": {"n_elements": 8},
            "cms": None}


def strain_energy(p, a):
    """½ EI ∫ (a w'')² dx of the exact first clamped mode at tip deflection a [J]."""
    shape = first_clamped_mode(p)
    value, _ = quad(lambda x: float(shape(x, 2)[0]) ** 2, 0.0, p.length, limit=200)
    return 0.5 * p.bending_stiffness * a * a * value


def test_bad_initial_states_are_refused_before_any_solver():
    with pytest.raises(ValueError, match="InitialState.hub_rate"):
        InitialState(hub_rate=math.inf)
    with pytest.raises(TypeError, match="InitialState.tip_deflection"):
        InitialState(tip_deflection="1 mm")
    with pytest.raises(TypeError, match="initial must be an flm_exu.InitialState"):
        simulate("amm", P, FREE, 0.1, initial={"hub_angle": 1.0})
    with pytest.raises(ValueError, match="prescribed hub motion"):
        simulate("amm", P, SpinUp(), 0.1, initial=InitialState(tip_deflection=0.01))
    with pytest.raises(ValueError, match=r"InitialState.tip_deflection .* max_deflection"):
        simulate("amm", P, FREE, 0.1, initial=InitialState(tip_deflection=0.5 * P.length))
    # the ANCF has no max_deflection, but the shape is a small-deflection one: 0.15 L
    with pytest.raises(ValueError, match=r"InitialState.tip_deflection .* 0.15 x L"):
        simulate("ancf", P, FREE, 0.1, initial=InitialState(tip_deflection=0.2 * P.length))


def test_a_rest_state_is_no_state():
    """InitialState() is the default: bitwise the run from rest."""
    a = simulate("amm", P, BangBang(), 0.5)
    b = simulate("amm", P, BangBang(), 0.5, initial=InitialState())
    assert np.array_equal(a.tip_deflection, b.tip_deflection)
    assert "initial" not in b.stats


@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_the_link_starts_in_its_first_clamped_mode(model):
    """At t = 0 the tip is at a and the link holds the mode's strain energy: AMM (the
    clamped basis' own first mode) to round-off; the 8-element ANCF to its interpolation of
    the shape (measured 4.9e-5); the 3D solid to its own first mode's stiffness (measured
    +0.25 %: the clamped root face, as its frequency)."""
    a = 0.01
    r = simulate(model, CLAMPED, FREE, 0.05, SETTINGS[model],
                 initial=InitialState(tip_deflection=a))
    assert r.success
    assert r.tip_deflection[0] == pytest.approx(a, rel=1e-9)
    tol = {"amm": 1e-9, "ancf": 1e-4, "cms": 5e-3}[model]
    assert r.energy.strain[0] == pytest.approx(strain_energy(CLAMPED, a), rel=tol)
    assert r.energy.kinetic[0] == pytest.approx(0.0, abs=1e-12 * r.energy.strain[0])
    assert r.stats["initial"]["tip_deflection"] == a


@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_free_vibration_in_the_first_mode(model):
    """Released from a·w₁ with the hub (nearly) clamped and no damping, the tip follows
    a cos(ω t) over 3.3 periods, ω the model's own first clamped frequency (measured: AMM
    3e-8 of a, ANCF 1e-5, CMS 3e-8: the mode is its own). ω is the exact one to the models'
    discretisation (measured: AMM +1.9e-6, the hub's finite 1e4 kg m² and RK4; ANCF with 8
    elements −8e-7; CMS +0.17 %, its clamped root face, as its strain energy)."""
    a = 0.01
    r = simulate(model, CLAMPED, FREE, 1.0, SETTINGS[model],
                 initial=InitialState(tip_deflection=a))
    assert r.success and r.relative_energy_residual < 1e-5
    exact = first_clamped_mode(CLAMPED).frequency
    fitted = _fit_frequency(r.t, r.tip_deflection, exact)
    assert fitted == pytest.approx(exact, rel={"amm": 2e-5, "ancf": 2e-5, "cms": 4e-3}[model])
    expected = a * np.cos(2 * math.pi * fitted * r.t)
    assert np.max(np.abs(r.tip_deflection - expected)) < 1e-4 * a


def _fit_frequency(t, x, guess):
    from scipy.optimize import curve_fit

    (f, amp), _ = curve_fit(lambda t, f, amp: amp * np.cos(2 * math.pi * f * t), t, x,
                            p0=(guess, x[0]))
    return f


@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_a_free_spin_keeps_its_angular_momentum(model):
    """No torque, no friction: a link turning at ω₀ keeps turning, θ = θ₀ + ω₀ t, and stays
    straight (a steady spin only stretches it: the ANCF's axial strain, 1e-9 of L)."""
    omega = 2.0
    r = simulate(model, P, FREE, 0.5, SETTINGS[model],
                 initial=InitialState(hub_angle=0.3, hub_rate=omega))
    assert r.success
    # to the Exudyn models' Newton tolerance (measured 4e-7 rad after 0.5 s)
    np.testing.assert_allclose(r.hub_angle, 0.3 + omega * r.t, rtol=0, atol=2e-6)
    assert np.max(np.abs(r.tip_deflection)) < 1e-7 * P.length


@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_a_spin_stops_against_coulomb_friction(model):
    """Rigid-body limit: a hub turning at ω₀ against the rotor friction T_s (gear G) stops
    after J ω₀ / (G T_s) with θ = J ω₀² / (2 G T_s), and stays (no torque). The link, 10 x
    stiffer than Table I's, rings under the deceleration step: the hub angle follows the
    rigid parabola to the ringing's share (measured 5.1e-3 of the stop angle in all three
    models, and the final angle to 5e-4: they agree with each other to 5e-5)."""
    stiff = P.replace(youngs_modulus=7.1e11, friction_torque=0.05, rotor_inertia=2e-4,
                      gear_ratio=2.0)
    omega = 1.0
    J = stiff.rigid_inertia
    t_stop = J * omega / (stiff.gear_ratio * stiff.friction_torque)
    # (the undamped link rings to the end: at 2.5e-4 s its tip's step estimate reaches the
    # bound there)
    settings = {"amm": None, "ancf": {"n_elements": 8, "dt": 1.25e-4}, "cms": {"dt": 1.25e-4}}
    r = simulate(model, stiff, FREE, 1.5 * t_stop, settings[model],
                 initial=InitialState(hub_rate=omega))
    assert r.success
    stop_angle = J * omega**2 / (2 * stiff.gear_ratio * stiff.friction_torque)
    moving = r.t < t_stop
    expected = omega * r.t[moving] - 0.5 * omega / t_stop * r.t[moving] ** 2
    err = np.max(np.abs(r.hub_angle[moving] - expected)) / stop_angle
    assert err < 1e-2
    assert r.hub_angle[-1] == pytest.approx(stop_angle, rel=2e-3)


@pytest.mark.parametrize("model", ["amm", "ancf"])
def test_the_hub_angle_is_an_offset_in_a_horizontal_plane(model):
    """Rotational invariance: the same run from hub angle 0 and from 1.2 rad differs in the
    hub angle by exactly 1.2 rad, and not at all in the link's deflection (AMM: to
    round-off; ANCF: to its Newton tolerance)."""
    init = dict(hub_rate=0.5, tip_deflection=0.01, tip_rate=-0.2)
    a = simulate(model, P, BangBang(), 1.0, SETTINGS[model], initial=InitialState(**init))
    b = simulate(model, P, BangBang(), 1.0, SETTINGS[model],
                 initial=InitialState(hub_angle=1.2, **init))
    np.testing.assert_allclose(b.hub_angle - a.hub_angle, 1.2, atol=1e-9)
    np.testing.assert_allclose(b.tip_deflection, a.tip_deflection,
                               atol={"amm": 1e-12, "ancf": 1e-8}[model])


def test_feedback_reads_the_initial_state():
    """A PD law on the hub angle starts from the state: at t = 0 it sees θ₀ and returns
    −kp θ₀; the compiled LinearController path equals the Python call. (The plucked link
    on its free hub excites its higher modes: the 2-mode default fails its truncation
    check, rightly; 6 modes.)"""
    import control as ct

    from flm_exu.controllers import LinearController

    kp, kd = 2.0, 0.5
    law = LinearController(ct.ss([], [], [], [[-kp, -kd]], inputs=["hub_angle", "hub_rate"]),
                           1e-3)
    init = InitialState(hub_angle=0.2, tip_deflection=0.005)
    amm = {"n_modes": 6}
    compiled = simulate("amm", P, law.feedback(), 1.0, amm, initial=init).check()
    called = simulate("amm", P, Feedback(lambda t, y: -kp * y["hub_angle"] - kd * y["hub_rate"],
                                         outputs=("hub_angle", "hub_rate"), sample_time=1e-3),
                      1.0, amm, initial=init).check()
    assert compiled.hub_torque[1] == pytest.approx(-kp * 0.2, rel=1e-12)
    np.testing.assert_allclose(compiled.hub_angle, called.hub_angle, rtol=0, atol=1e-12)
    exudyn = simulate("ancf", P, law.feedback(), 1.0, SETTINGS["ancf"], initial=init)
    assert exudyn.success
    assert np.max(np.abs(exudyn.hub_angle - compiled.hub_angle)) < 1e-3 * 0.2
