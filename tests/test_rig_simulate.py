"""The rig's runs simulated under its own controller (flm_exu.rig.simulate_runs), compared and
identified, held to the measurements that ship with the package and to their own definitions.

Reference values: the measured runs (flm_exu/rig/data/quanser_2dsfl, MIT licence) and the
maker's published numbers (its README); the second-order low-pass's step response; the block's
own recursion.
"""

import math
import random

import numpy as np
import pytest

from flm_exu import InitialState, LinkParams, simulate
from flm_exu import rig
from flm_exu.rig import RigSetup
from flm_exu.rig.identification import identify
from flm_exu.rig.simulate import _RigSignals, replay_states

RUNS = rig.load_runs(rig.QUANSER_2DSFL / "stage1_lqg_steps")
CTRL = rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat", "lqg_ss")
BY_NAME = {r.name: r for r in RUNS}


def test_rig_setup_reads_the_preset_and_refuses_bad_values(tmp_path):
    s = RigSetup.from_preset("quanser_2dsfl_stage1")
    assert s == RigSetup(torque_per_ampere=8.925, current_limit=0.6, encoder_counts=4096,
                         deflection_filter=(2.0, 0.9))
    assert s.encoder_step(100.0) == pytest.approx(2 * math.pi / 409600)
    with pytest.raises(ValueError, match="RigSetup.current_limit"):
        RigSetup(current_limit=-1.0)
    with pytest.raises(TypeError, match="RigSetup.deflection_filter"):
        RigSetup(deflection_filter=2.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nlength = 1.0\n[rig]\nvoltage = 3\n")
    with pytest.raises(ValueError, match=r"bad.toml: \[rig\] has unknown field"):
        RigSetup.from_preset(bad)
    # a rig's own file states its chain: nothing of the Quanser's is filled in
    text = open(rig.QUANSER_2DSFL.parent.parent.parent / "presets"
                / "quanser_2dsfl_stage1.toml").read()
    short = tmp_path / "mine.toml"
    short.write_text(text.replace("deflection_filter = [2.0, 0.9]", ""))
    with pytest.raises(ValueError, match=r"mine.toml: \[rig\] lacks deflection_filter"):
        RigSetup.from_preset(short)
    with pytest.raises(ValueError, match=r"mine.toml: \[rig\] lacks"):
        rig.simulate_runs("maker", RUNS, CTRL, params=short)
    unfiltered = tmp_path / "raw.toml"
    unfiltered.write_text(text.replace("deflection_filter = [2.0, 0.9]",
                                       'deflection_filter = "none"'))
    assert RigSetup.from_preset(unfiltered).deflection_filter is None
    with pytest.raises(TypeError, match="give setup= too"):
        rig.simulate_runs("maker", RUNS, CTRL, params=LinkParams.from_preset(unfiltered))


def test_the_preset_states_the_published_numbers():
    """The preset reproduces the maker's derived numbers (its README): J11 = 100² · 6.28e-6 +
    7.3616e-4 = 0.06354 kg m², Ks = 3EI/L = 39.96 N m/rad, the gauge's (2/3)(L/t) = 106.04."""
    p = LinkParams.from_preset("quanser_2dsfl_stage1")
    assert p.hub_inertia + p.reflected_rotor_inertia == pytest.approx(0.06354, abs=5e-6)
    assert 3 * p.bending_stiffness / p.length == pytest.approx(39.96, abs=0.02)
    assert 2 * p.length / (3 * p.thickness) == pytest.approx(106.04, abs=0.01)
    assert p.gear_ratio**2 * p.bearing_damping == pytest.approx(4.0)
    # the CAD inertia 0.18028 kg m² about joint 1, the centre 0.079 m beyond the strip's end
    assert p.payload_inertia + p.payload_mass * p.payload_radius**2 == pytest.approx(0.18028,
                                                                                    abs=1e-5)


def test_the_strain_filter_steps_as_a_second_order_low_pass():
    """The sensor chain's filter (held over the sample) against the analytic step response
    of ωₙ²/(s² + 2ζωₙ s + ωₙ²), ζ = 0.9 < 1, at the sample instants: exact for a held step."""
    setup = RigSetup(deflection_filter=(2.0, 0.9), encoder_counts=None)
    signals = _RigSignals(CTRL, np.zeros(CTRL.A.shape[0]), rig.LQG_INPUTS, lambda t: 0.0,
                          setup, 100.0, 0.002)
    t = np.arange(500) * 0.002
    for k, tk in enumerate(t):
        signals.read(tk, 0.0, 1.0)
    logged = np.array(signals.log)[:, 2]
    wn, z = 2 * math.pi * 2.0, 0.9
    wd = wn * math.sqrt(1 - z * z)
    exact = 1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t))
    np.testing.assert_allclose(logged, exact, atol=1e-12)


def test_the_controller_state_is_replayed_along_the_chain():
    """replay_states: the block run once over the whole recording (in its order) passes, at
    each run's start, the state given for that run; the first run, at rest, starts at 0."""
    chain = [RUNS[i] for i in rig.chain_order(RUNS)]
    states = replay_states(CTRL, chain)
    assert np.allclose(states[0], 0.0)
    x = states[0].copy()
    for run, expected in zip(chain, states):
        np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)
        for j in range(400):                       # 4 s at 10 ms, every fifth logged sample
            k = 5 * j
            v = np.array([run.hub_angle[k], run.deflection_angle[k], 0, 0, run.reference[k],
                          run.reference[k], 0, 0])
            x = CTRL.A @ x + CTRL.B @ v


def test_simulate_runs_keeps_the_order_and_the_grid_of_the_runs():
    shuffled = RUNS[:]
    random.Random(3).shuffle(shuffled)
    out = rig.simulate_runs("maker", shuffled, CTRL, params="quanser_2dsfl_stage1")
    assert [r.name for r in out] == [r.name for r in shuffled]
    for result, run in zip(out, shuffled):
        np.testing.assert_array_equal(result.t, run.t)
        # from the measured state: the first sample is the logged one
        assert result.hub_angle[0] == run.hub_angle[0]
        assert result.deflection_angle[0] == pytest.approx(run.deflection_angle[0], abs=2e-4)
        assert np.max(np.abs(result.current)) <= 0.6
    with pytest.raises(ValueError, match="not one chain|do not form one chain"):
        rig.simulate_runs("maker", [BY_NAME["lqg_step_5deg_run01"],
                                    BY_NAME["lqg_step_30deg_run01"]], CTRL)
    with pytest.raises(ValueError, match="unknown model"):
        rig.simulate_runs("fem", RUNS, CTRL)
    with pytest.raises(TypeError, match=r"for one run give \[run\]"):
        rig.simulate_runs("maker", RUNS[0], CTRL)
    with pytest.raises(ValueError, match="inputs names 3 signals"):
        rig.simulate_runs("maker", RUNS, CTRL, inputs=("hub_angle", "deflection_angle",
                                                      "reference"))
    with pytest.warns(UserWarning, match="current_limit = 0.5 A differs"):
        rig.simulate_runs("maker", RUNS[:1], CTRL, recording=RUNS,
                          setup=RigSetup(current_limit=0.5))


def test_a_measured_run_compared_with_itself_has_no_error():
    run = BY_NAME["lqg_step_20deg_run01"]
    same = rig.RigResult(run.name, "measured", run.t, run.hub_angle, run.deflection_angle,
                         np.zeros_like(run.t))
    c = rig.compare_run(same, run)
    assert c.rms_hub == c.rms_deflection == c.peak_hub == c.peak_deflection == 0.0
    other = BY_NAME["lqg_step_10deg_run01"]
    wrong = rig.RigResult(other.name, "amm", other.t, other.hub_angle, other.deflection_angle,
                          np.zeros_like(other.t))
    with pytest.raises(ValueError, match="is of run 'lqg_step_10deg_run01'"):
        rig.compare_run(wrong, run)
    with pytest.raises(TypeError, match="compare_run"):
        rig.compare_run(run, same)
    empty = rig.RigResult(run.name, "amm", run.t[:0], run.t[:0], run.t[:0], run.t[:0])
    with pytest.raises(ValueError, match="nothing to compare"):
        rig.compare_run(empty, run)
    assert c.ringing_model == c.ringing_measured
    assert c.ringing_measured == pytest.approx(1.82, abs=0.03)     # tests/test_rig_data.py


def test_the_logged_strain_signal_is_filtered():
    """What the data show: the maker's lumped model (its published numbers, its own LQG) fits
    the logged θ12 twice as well when its deflection passes the README's 2 Hz, ζ = 0.9 strain
    filter before it is compared (mean RMS over the ten runs measured 0.41° raw, 0.19°
    filtered): the logged θ12 lags the strip by that filter's 0.14 s."""
    raw = rig.simulate_runs("maker", RUNS, CTRL, setup=RigSetup(deflection_filter=None),
                            params="quanser_2dsfl_stage1")
    logged = rig.simulate_runs("maker", RUNS, CTRL, setup=RigSetup(controller_reads="raw"),
                               params="quanser_2dsfl_stage1")
    rms = [np.mean([rig.compare_run(r, run).rms_deflection for r, run in zip(out, RUNS)])
           for out in (raw, logged)]
    assert rms[1] < 0.6 * rms[0]


def test_initial_state_from_the_rig_outputs_is_the_measured_one():
    """InitialState.from_outputs: the model starts with the deflection angle asked for (the
    AMM's clamped basis holds the shape exactly)."""
    p = LinkParams.from_preset("quanser_2dsfl_stage1")
    init = InitialState.from_outputs(p, hub_angle=0.1, deflection_angle=2e-3,
                                     deflection_rate=-0.01)
    from flm_exu import TabulatedTorque

    r = simulate("amm", p, TabulatedTorque(times=(0.0, 0.1), torques=(0.0, 0.0)), 0.1,
                 {"shapes": "clamped", "n_modes": 4}, initial=init)
    angle = 2 * p.length / (3 * p.thickness) * r.root_strain
    assert angle[0] == pytest.approx(2e-3, rel=1e-9)
    assert r.hub_angle[0] == 0.1


def test_identify_finds_the_tip_inertia_from_the_ringing():
    """One run, one parameter, a start 60 % off: the fit lands where the model rings at the
    measured 1.83-1.86 Hz, and says the data pin it down."""
    p = LinkParams.from_preset("quanser_2dsfl_stage1").replace(
        friction_torque=0.0103, bearing_damping=2.54e-4, damping_ratio=0.114,
        payload_inertia=0.08)
    run = BY_NAME["lqg_step_10deg_run01"]
    found = identify("amm", [run], CTRL, parameters="payload_inertia", params=p,
                     setup=RigSetup.from_preset("quanser_2dsfl_stage1"), recording=RUNS,
                     starts=2, max_evaluations=12)
    value = found.values["payload_inertia"]
    assert 0.035 < value < 0.06
    assert found.pinned["payload_inertia"] is True, found.pinned
    c = found.comparisons[0]
    assert c.ringing_model == pytest.approx(c.ringing_measured, rel=0.03)
    with pytest.raises(ValueError, match="not identifiable"):
        identify("amm", [run], CTRL, parameters=("length",), recording=RUNS)
    with pytest.raises(TypeError, match="give setup= too"):
        identify("amm", [run], CTRL, parameters=("friction_torque",), params=p,
                 recording=RUNS)
    # one start: its minimum's uniqueness is untested, and the verdict says so
    single = identify("amm", [run], CTRL, parameters="payload_inertia", params=p,
                      setup=RigSetup.from_preset("quanser_2dsfl_stage1"), recording=RUNS,
                      starts=1, max_evaluations=12)
    assert single.pinned["payload_inertia"].startswith("unchecked")


def test_the_amm_runs_the_rig_chain_compiled_as_the_python_calls_do(monkeypatch):
    """The AMM runs the rig's sensor chain and block in its compiled loop
    (``_RigSignals.compiled_chain``): the same histories as the Python call at every sample
    (round-off: measured 8e-15 rad, 6e-14 A), the same per-sample log."""
    from flm_exu.rig.simulate import _RigSignals

    p = LinkParams.from_preset("quanser_2dsfl_stage1_identified")
    setup = RigSetup.from_preset("quanser_2dsfl_stage1_identified")
    sel = [BY_NAME["lqg_step_30deg_run01"], BY_NAME["lqg_step_neg_5deg_run01"]]
    fast = rig.simulate_runs("amm", sel, CTRL, p, None, setup, recording=RUNS)
    monkeypatch.setattr(_RigSignals, "compiled_chain", lambda self: None)
    slow = rig.simulate_runs("amm", sel, CTRL, p, None, setup, recording=RUNS)
    for a, b in zip(fast, slow):
        assert a.success and b.success
        np.testing.assert_allclose(a.hub_angle, b.hub_angle, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.deflection_angle, b.deflection_angle, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.current, b.current, rtol=0, atol=1e-11)
