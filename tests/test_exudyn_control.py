"""Control inputs on the Exudyn models: torque breakpoints off the step grid, the
sampled-data Feedback drive, and the ANCF model's linear plant.

Reference values carry their sources; tolerances follow from the discretisation.
"""

import math

import numpy as np
import pytest

from flm_exu import (BangBang, TabulatedTorque, linearize, natural_frequencies,
                     simulate)
from flm_exu.models import exudyn_adapter as X
from flm_exu.control import harmonic_response, linear_response
from flm_exu.drives import Feedback, ShapedTorque, TorqueDrive


def _peak_error(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


# ------------------------------------------------------------------ breakpoints off the grid
@pytest.mark.parametrize("drive", [
    BangBang(t_on=0.2003, t_switch=0.5007, t_off=0.8001),
    BangBang(t_on=0.0, t_switch=0.3003, t_off=0.6001),     # a jump at t = 0 as well
    ShapedTorque(base=BangBang(), times=(0.0, 0.03731, 0.07462),
                 amplitudes=(0.25, 0.5, 0.25)),
    ShapedTorque(base=TabulatedTorque(times=(0.0, 0.1, 0.25), torques=(0.0, 0.3, -0.1)),
                 times=(0.0, 0.03731, 0.07462), amplitudes=(0.25, 0.5, 0.25))])
def test_grid_samples_keep_impulse_and_first_moment(drive):
    """The trapezoidal rule integrates the piecewise-linear interpolant of the grid samples
    u_k, i.e. sum_k w_k u_k dt and sum_k w_k t_k u_k dt (w = 1/2 at both ends). With the samples
    of grid_torque_samples these equal the drive's own impulse and first moment (exact
    integrals of the piecewise-linear torque), also with breakpoints off the grid; point
    samples would not (the check below)."""
    dt, t_end = 1e-3, 1.5
    n = round(t_end / dt) + 1
    u = X.grid_torque_samples(drive, dt, 0, n)
    t = np.arange(n) * dt
    w = np.ones(n)
    w[0] = w[-1] = 0.5
    # exact integrals: Simpson on every piece between breakpoints (u linear there)
    knots = np.union1d([0.0, t_end], drive.breakpoints(t_end))
    a, b = knots[:-1], knots[1:]
    eps = 1e-12
    ua, ub = drive.torque(a + eps), drive.torque(b - eps)
    um = drive.torque(0.5 * (a + b))
    impulse = np.sum((b - a) * (ua + 4 * um + ub) / 6)
    moment = np.sum((b - a) * (a * ua + 4 * 0.5 * (a + b) * um + b * ub) / 6)
    assert np.sum(w * u) * dt == pytest.approx(impulse, rel=1e-9, abs=1e-12)
    # a kink ON the grid keeps its point sample: the moment is off by dt^2/6 sum(slope jump
    # x its time) there (second order; 0 for piecewise-constant torques)
    slopes = (ub - ua) / (b - a)
    on_grid = np.abs(np.round(knots[1:-1] / dt) * dt - knots[1:-1]) < 1e-6 * dt
    kinks = np.sum(np.abs(np.diff(slopes))[on_grid] * knots[1:-1][on_grid]) * dt**2 / 6
    assert abs(np.sum(w * t * u) * dt - moment) <= 1e-9 * abs(moment) + 1.01 * kinks
    # the point samples (the rule for breakpoints on the grid) lose the first moment here
    # (for the bang-bang, whose switches lie at different fractions of a step; in a shaped
    # bang-bang the three switches' errors cancel)
    point = np.array([X.sampled_torque(drive, k * dt, dt) for k in range(n)])
    if isinstance(drive, BangBang):
        assert abs(np.sum(w * t * point) * dt - moment) > 1e-6 * abs(moment)
    # where no breakpoint is near, the samples are the point samples, bit for bit
    far = np.min(np.abs(t[:, None] - drive.breakpoints(t_end)[None, :]), axis=1) > 1.5 * dt
    if drive.torque(0.0) != drive.torque(-1e-9):
        # a jump at t = 0: the half hat on [0, dt] (the mean of both sides, point sampling's
        # rule, would lose a quarter step of the impulse)
        assert u[0] == pytest.approx(drive.torque(0.0), rel=1e-12)
        assert point[0] == pytest.approx(0.5 * u[0], rel=1e-12)
        far[0] = False
    np.testing.assert_array_equal(u[far], point[far])


def test_off_grid_breakpoints_as_accurate_as_on_grid(table1):
    """ANCF at the default dt (5e-4 s) with the bang-bang's switches off
    the grid (0.2003, 0.5007, 0.8001 s; refused before) is as close to a fine run (dt 1e-4 s,
    on which they lie) as the paper's on-grid bang-bang is to its own (measured: hub 2.68e-4
    against 2.65e-4, tip 3.65e-3 against 3.71e-3 of the peaks)."""
    off = BangBang(t_on=0.2003, t_switch=0.5007, t_off=0.8001)
    errors = {}
    for name, drive in (("on", BangBang()), ("off", off)):
        coarse = simulate("ancf", table1, drive, 1.0).check()
        fine = simulate("ancf", table1, drive, 1.0, {"dt": 1e-4}).check()
        errors[name] = (_peak_error(coarse.hub_angle, fine.hub_angle),
                        _peak_error(coarse.tip_deflection, fine.tip_deflection))
    assert errors["off"][0] < 1.2 * errors["on"][0]
    assert errors["off"][1] < 1.2 * errors["on"][1]


# -------------------------------------------------------------------------------- Feedback
def _pd(sample_time=1e-3, outputs=("hub_angle", "hub_rate")):
    # docs/design.md's example: a PD on the hub angle to 0.5 rad
    return Feedback(lambda t, y: 6.4 * (0.5 - y["hub_angle"]) - 0.7 * y["hub_rate"],
                    outputs=outputs, sample_time=sample_time)


@pytest.fixture(scope="module")
def pd_run(table1):
    return simulate("ancf", table1, _pd(), 3.0).check()


def test_pd_feedback_settles_with_energy_balance(pd_run, table1):
    """The closed loop of a free hub under the PD has its only equilibrium at theta = 0.5
    rad; by 3 s it is within 1e-6 rad of it (measured 3.3e-7 after 2.5 s). The input work is
    the trapezoidal work of the applied (held) torque: the balance holds to 1e-6 of it
    (bound 1e-2)."""
    r = pd_run
    late = r.t > 2.5
    assert np.max(np.abs(r.hub_angle[late] - 0.5)) < 1e-6
    assert r.relative_energy_residual < 1e-5
    # the torque is held between samples: on the 1 ms output grid each value is a sample
    u = r.extra["applied_torque"]
    assert u[1] == pytest.approx(6.4 * 0.5)             # u_0 from the state at rest
    assert np.max(np.abs(u)) == pytest.approx(3.2)


def test_pd_feedback_agrees_with_the_linear_closed_loop(pd_run, table1):
    """Against the AMM's linear plant (4 hub modes) under the same Feedback, run exactly by
    linear_response. The ANCF model's ZOH is exact in impulse per sample (see
    exudyn_adapter.drives._add_feedback_torque), so its own error is second order in dt
    (next test) and the hub agrees to the models' own difference: measured 4.7e-4 of the
    peak at dt 5e-4 s, 2.5e-4 at 2.5e-4 s and 2.4e-4 at 1e-4 s (with the old dt/2
    computation delay: 1.64e-3, 0.89e-3). The tip (0.1 m, 11 % of L: the ANCF's stiffening is in it) agrees within
    0.8 % (measured 0.35 %, 0.31 %, 0.30 %)."""
    plant = linearize("amm", table1, outputs=("hub_angle", "hub_rate", "tip_deflection"),
                      settings={"n_modes": 4})
    t, y, _ = linear_response(plant, _pd(), 3.0)
    np.testing.assert_allclose(pd_run.t, t, atol=1e-12)
    assert _peak_error(pd_run.hub_angle, y["hub_angle"]) < 1e-3
    assert _peak_error(pd_run.tip_deflection, y["tip_deflection"]) < 8e-3


@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_feedback_closed_loop_converges_at_second_order(table1, model):
    """The sampled loop (PD, T = 1 ms) in the Exudyn models against the same model at
    dt = T/16: halving dt from 5e-4 s cuts the hub error by about 4 (generalized-alpha,
    second order; measured 4.16 ANCF, 4.15 CMS over 1 s). The earlier dt/2 computation
    delay made it first order (measured ratio 1.85)."""
    settings = {"output_step": 1e-3}
    ref = simulate(model, table1, _pd(), 1.0, dict(settings, dt=1e-3 / 16)).check()
    errors = [_peak_error(simulate(model, table1, _pd(), 1.0, dict(settings, dt=dt))
                          .check().hub_angle, ref.hub_angle) for dt in (5e-4, 2.5e-4)]
    assert errors[0] / errors[1] > 3.4          # order > 1.77
    assert errors[0] < 1e-3                     # measured 6.0e-4


def test_pd_feedback_agrees_with_the_nonlinear_amm(pd_run, table1):
    """The AMM (4 hub modes, with geometric stiffening; its range checks off, the tip reaches
    11 % of L) under the same Feedback, exact ZOH: measured hub 4.7e-4, tip 4.2e-3 of the
    peaks at the ANCF's default dt (3.3e-4 and 3.4e-3 at dt 1e-4 s: the models' own
    difference), as against the linear plant above."""
    amm = simulate("amm", table1, _pd(), 3.0, {"n_modes": 4, "geometric_stiffening": True,
                                               "max_deflection": None,
                                               "max_stiffening_error": None}).check()
    assert _peak_error(pd_run.hub_angle, amm.hub_angle) < 1e-3
    assert _peak_error(pd_run.tip_deflection, amm.tip_deflection) < 9e-3


def test_feedback_reads_the_state_at_the_sample_instant(table1):
    """y handed to the controller is the model's output at t_k (the recorded history), each
    sample exactly once, in order, and the torque it returns is what the model applies."""
    seen = []

    def law(t, y):
        seen.append((t, dict(y)))
        return 0.05 * math.sin(20 * t)

    outputs = ("hub_angle", "hub_rate", "tip_deflection", "endpoint", "tip_acceleration",
               "root_strain")
    r = simulate("ancf", table1, Feedback(law, outputs=outputs, sample_time=2e-3), 0.3).check()
    times = np.array([s[0] for s in seen])
    np.testing.assert_allclose(times, np.arange(150) * 2e-3, rtol=0, atol=1e-15)
    rows = np.round(times / 1e-3).astype(int)
    for name in ("hub_angle", "hub_rate", "tip_deflection", "tip_acceleration", "root_strain"):
        got = np.array([s[1][name] for s in seen])
        np.testing.assert_allclose(got, getattr(r, name)[rows], rtol=1e-9, atol=1e-15)
    endpoint = np.array([s[1]["endpoint"] for s in seen])
    np.testing.assert_allclose(endpoint, table1.length * r.hub_angle[rows]
                               + r.tip_deflection[rows], rtol=1e-9, atol=1e-15)
    # the torque reported is the held one, on every output after the sample instant (the
    # load's impulse-correcting grid values are not torques; dt 5e-4, output step 1e-3)
    u = r.extra["applied_torque"]
    held = 0.05 * np.sin(20 * times)
    np.testing.assert_allclose(u[1:], np.repeat(held, 2)[:len(u) - 1], rtol=0, atol=1e-15)


def test_feedback_errors_are_clear(table1):
    with pytest.raises(ValueError, match=r"Feedback.sample_time = 0.0007 s is off the time "
                                         r"step of ANCFSettings.dt"):
        simulate("ancf", table1, _pd(sample_time=7e-4), 1.0)
    bad = Feedback(lambda t, y: float("nan") if t > 0.1 else 0.0, sample_time=1e-3)
    with pytest.raises(ValueError, match=r"torque nan at t = 0.101 s"):
        simulate("ancf", table1, bad, 1.0)
    vector = Feedback(lambda t, y: np.array([0.1]), sample_time=1e-3)
    with pytest.raises(TypeError, match=r"at t = 0 s.*shape \(1,\)"):
        simulate("ancf", table1, vector, 1.0)


# ------------------------------------------------------------------------ ANCF linear plant
ct = pytest.importorskip("control")


def _real_rhp_zeros(system):
    z = ct.zeros(system)
    return np.sort(z.real[(np.abs(z.imag) < 1e-6 * np.abs(z)) & (z.real > 0)])


def test_ancf_plant_poles_are_the_natural_frequencies(table1):
    """Kelvin-Voigt damping is beta K on the cables (rigid joint, no bearing damping in Table
    I): a damped pair has |s| = omega_n exactly, so |s|/2 pi are natural_frequencies('ancf')
    to round-off; the free hub keeps its rigid-body mode, two poles at s = 0 (round-off of
    the stiff axial terms leaves |s| ~ 1e-4 rad/s)."""
    G = linearize("ancf", table1, outputs=("hub_angle", "endpoint"))
    s = G.poles()
    order = np.argsort(np.abs(s))
    assert np.all(np.abs(s[order[:2]]) < 1e-3)
    flexible = np.abs(s[order[2:10]]) / (2 * np.pi)
    np.testing.assert_allclose(flexible[::2], natural_frequencies("ancf", table1, 4), rtol=1e-8)
    np.testing.assert_allclose(flexible[1::2], flexible[::2], rtol=1e-10)   # conjugate pairs
    assert np.all(s.real[order[2:]] < 0)


def test_ancf_plant_low_frequency_gain_and_phase_properties(table1):
    """theta/u -> G/(J s^2), J = rigid_inertia, at low frequency (at 0.1 rad/s the modes'
    compliance is (0.1/84)^2 = 1.4e-6 of it, the rigid poles' round-off ~1e-6); the
    collocated hub channel is minimum phase, the endpoint has one real right-half-plane zero
    (Cannon & Schmitz 1984)."""
    G = linearize("ancf", table1, outputs=("hub_angle", "endpoint"))
    s = 0.1j
    gain = G[0, 0](s) * s**2 * table1.rigid_inertia / table1.gear_ratio
    assert abs(gain - 1) < 1e-4
    assert np.max(ct.zeros(G[0, 0]).real) < 0
    assert len(_real_rhp_zeros(G[1, 0])) >= 1


def test_ancf_endpoint_zero_against_independent_models(table1):
    """The endpoint channel's right-half-plane zero. Undamped: 65.707 rad/s from engineer A's
    independent Hermite beam FE of Table I (ANCF 8/16/32 elements: 65.707, 65.722, 65.713,
    the mesh's spread); damped (Table I, zeta_1 = 0.01): the AMM with 16 hub modes gives
    66.222 rad/s (8 modes 66.226; ANCF 66.221)."""
    undamped = linearize("ancf", table1.replace(damping_ratio=0.0), outputs=("endpoint",))
    assert _real_rhp_zeros(undamped)[0] == pytest.approx(65.707, rel=1e-3)
    damped = linearize("ancf", table1, outputs=("endpoint",))
    amm = linearize("amm", table1, outputs=("endpoint",), settings={"n_modes": 16})
    assert _real_rhp_zeros(damped)[0] == pytest.approx(_real_rhp_zeros(amm)[0], rel=1e-3)


def test_ancf_plant_matches_small_bang_bang(table1):
    """+-0.003 N m (a hundredth of the paper's): the nonlinear ANCF run against the plant's
    exact linear response differs by the time-step error (default dt: measured hub 2.9e-4,
    tip 4.2e-3 of the peaks, the dt table's 0.35 % for the tip), and by 16 times less at dt
    1e-4 s (second order: measured 1.7e-5, 2.6e-4); the nonlinear terms are ~1e-2 smaller."""
    drive = BangBang(0.003)
    names = ("hub_angle", "tip_deflection", "endpoint", "root_strain", "tip_acceleration")
    G = linearize("ancf", table1, outputs=names)
    t, y, _ = linear_response(G, drive, 1.0)
    # the sensors carry the high modes the steps ring, so their step error is larger
    # (measured strain 1.28e-2 / 8.4e-4, accelerometer 2.85e-2 / 2.7e-3 of the peaks): this
    # also holds the result's sensor signs to the plant's output rows
    for dt, hub_bound, tip_bound, strain_bound, acc_bound in (
            (5e-4, 5e-4, 6e-3, 2e-2, 4e-2), (1e-4, 4e-5, 5e-4, 1.5e-3, 5e-3)):
        r = simulate("ancf", table1, drive, 1.0, {"dt": dt}).check()
        assert _peak_error(r.hub_angle, y["hub_angle"]) < hub_bound
        assert _peak_error(r.tip_deflection, y["tip_deflection"]) < tip_bound
        assert _peak_error(table1.length * r.hub_angle + r.tip_deflection,
                           y["endpoint"]) < tip_bound
        assert _peak_error(r.root_strain, y["root_strain"]) < strain_bound
        assert _peak_error(r.tip_acceleration, y["tip_acceleration"]) < acc_bound


def test_ancf_bode_point_against_sine_run(table1):
    """One Bode point of the plant against the nonlinear ANCF under U sin(wt), U = 1e-3 N m,
    5 Hz (below the first mode), zeta_1 = 0.05 so that the start's transient has decayed by
    the fitted window (2-4 s: e^-8); harmonic_response fits the offset and drift of the free
    hub. Time-step phase error (w dt)^2/12 = 2e-5; measured 1.0e-4 (hub) and 3.3e-5 (tip)."""
    class Sine(TorqueDrive):
        def torque(self, t):
            return 1e-3 * np.sin(2 * np.pi * 5.0 * t)

        def breakpoints(self, t_end):
            return np.array([])

        def to_dict(self):
            return {"type": "Sine"}

    p = table1.replace(damping_ratio=0.05)
    G = linearize("ancf", p, outputs=("hub_angle", "tip_deflection"))
    r = simulate("ancf", p, Sine(), 4.0).check()
    for i, name in enumerate(("hub_angle", "tip_deflection")):
        measured = harmonic_response(r.t, getattr(r, name), 5.0, since=2.0) / (-1j * 1e-3)
        assert abs(measured / G[i, 0](2j * np.pi * 5.0) - 1) < 1e-3


def test_ancf_plant_with_spring_gear_bearing_and_payload_equals_the_amm(table1):
    """Joint spring 50 N m/rad, rotor 1e-4 kg m^2 through G = 3, bearing 1e-3 N m s/rad, a
    0.2 kg payload with 1e-5 kg m^2: the ANCF plant's frequency response against the AMM's
    (8 hub modes, an independent derivation) at 0.5, 30 and 150 rad/s (measured within 4e-4;
    the two models' mode shapes differ by their truncation and mesh)."""
    p = table1.replace(payload_mass=0.2, payload_inertia=1e-5, joint_stiffness=50.0,
                       rotor_inertia=1e-4, gear_ratio=3.0, bearing_damping=1e-3)
    outputs = ("hub_angle", "endpoint")
    G = linearize("ancf", p, outputs=outputs)
    A = linearize("amm", p, outputs=outputs, settings={"n_modes": 8})
    for w in (0.5, 30.0, 150.0):
        for i in range(2):
            assert abs(G[i, 0](1j * w) / A[i, 0](1j * w) - 1) < 1e-3


def test_controller_error_is_raised_by_run_dynamic_without_drive_parts(table1):
    """A model that does not pass drive_parts to run_dynamic (cms) still gets the
    controller's error, not a "solver took fewer steps" failure: add_drive keeps the errors
    in mbs.variables."""
    from flm_exu.models.ancf import ANCFSettings, build_model

    s = ANCFSettings()
    bad = Feedback(lambda t, y: float("inf") if t >= 0.01 else 0.0, sample_time=1e-3)
    model = build_model(table1, s, bad)
    sim, solver = X.solver_settings(s.dt, 0.1, spectral_radius=1.0, absolute_tolerance=1e-6)
    with pytest.raises(ValueError, match=r"torque inf at t = 0.01 s"):
        X.run_dynamic(model.mbs, sim, solver)


@pytest.mark.parametrize("method, bound", [("ZV", 0.1), ("ZVD", 0.03)])
def test_shaped_bang_bang_on_ancf(table1, method, bound):
    """shape_input's impulses (designed on the ANCF's own two first frequencies) fall off the
    step grid; the shaped bang-bang runs at the default dt and cuts the residual tip vibration
    (measured ZV 6.4 %, ZVD 1.6 % of the plain bang-bang's: the nonlinear terms ring the link
    too, cf. tests/test_control.py on the AMM), with the rigid final angle 0.664622 rad
    (docs/design.md) kept."""
    from flm_exu import shape_input
    f = natural_frequencies("ancf", table1, 2)
    shaped = shape_input(BangBang(), f, table1.damping_ratio * f / f[0], method)
    r = simulate("ancf", table1, shaped, 1.5).check()
    plain = simulate("ancf", table1, BangBang(), 1.5).check()
    late = r.t > 0.8 + shaped.times[-1]
    ratio = np.abs(r.tip_deflection[late]).max() / np.abs(plain.tip_deflection[late]).max()
    assert ratio < bound
    assert r.hub_angle[-1] == pytest.approx(0.664622, rel=2e-3)


def test_feedback_output_a_model_cannot_give_is_refused_before_running(table1, monkeypatch):
    """add_drive checks Feedback.outputs against what the model reads (here an ANCF model
    stripped of its link readers: only hub angle and rate are left) before anything runs."""
    from flm_exu.models import ancf
    monkeypatch.setattr(ancf.system, "_feedback_readers", lambda *args: {})
    drive = _pd(outputs=("hub_angle", "root_strain", "endpoint"))
    with pytest.raises(ValueError, match=r"Feedback.outputs \['root_strain', 'endpoint'\]: "
                                         r"the model \(ANCFSettings\) cannot measure them; it gives "
                                         r"hub_angle, hub_rate"):
        simulate("ancf", table1, drive, 0.1)


@pytest.mark.parametrize("model", ["cms", "ancf"])
def test_a_derived_output_declared_in_outputs_only_is_read_and_linearised(table1, model,
                                                                        monkeypatch):
    """A derived output declared only in flm_exu.outputs (``twice_tip`` = 2 v(L)) is read by
    a Feedback through the Exudyn readers and is a row of the model's linear plant."""
    from flm_exu import outputs

    monkeypatch.setitem(outputs.OUTPUT_INFO, "twice_tip", outputs.Output(
        "twice_tip", "m", "2 x tip_deflection",
        combination=lambda params: {"tip_deflection": 2.0}))
    seen = []

    def controller(t, y):
        seen.append(dict(y))
        return 0.2

    names = ("twice_tip", "tip_deflection")
    r = simulate(model, table1, Feedback(controller, outputs=names, sample_time=1e-3), 0.05)
    assert r.success
    twice, tip = (np.array([s[name] for s in seen]) for name in names)
    assert np.max(np.abs(tip)) > 1e-6                                   # it moved
    assert np.array_equal(twice, 2.0 * tip)
    plant = linearize(model, table1, outputs=names)
    C = np.asarray(plant.C)
    assert np.max(np.abs(C[1])) > 0
    assert np.allclose(C[0], 2.0 * C[1], rtol=1e-13, atol=1e-15 * np.max(np.abs(C[1])))
