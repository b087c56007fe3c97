"""The Quanser 2-DOF Serial Flexible Link recordings shipped with the package, as data.

Reference values are the data's own README (``flm_exu/rig/data/quanser_2dsfl/README.md``,
from the maker's configuration files and the recording's publication): 500 Hz, 4 s runs,
encoder resolution 2π/4096/100 rad at joint 1, the LQG block's Ts = 0.01 s and 0.6 A, the
rig ringing "near 1.8 Hz" in closed loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.io import savemat

from flm_exu import rig

STEPS = rig.QUANSER_2DSFL / "stage1_lqg_steps"
#: the order of the recording (README: 0deg_run01 is at rest, 0deg_run02 steps from −30° to
#: 0; each file's sign and size in its name)
RECORDED = ["0deg_run01", "5deg_run01", "neg_5deg_run01", "10deg_run01", "neg_10deg_run01",
            "20deg_run01", "neg_20deg_run01", "30deg_run01", "neg_30deg_run01", "0deg_run02"]


@pytest.fixture(scope="module")
def runs():
    return rig.load_runs(STEPS)


def test_the_shipped_runs_load_as_documented(runs):
    assert len(runs) == 10
    for run in runs:
        assert run.kind == "stage1_step" and len(run.t) == 2000
        assert run.sample_time == pytest.approx(1 / 500, rel=1e-12)
        assert run.t[-1] == pytest.approx(4.0 - 1 / 500, abs=1e-12)
        # the logged joint angle is the encoder's count itself, unfiltered
        counts = run.hub_angle / (2 * math.pi / 4096 / 100)
        assert np.max(np.abs(counts - np.round(counts))) < 1e-6
    (arm,) = rig.load_runs(rig.QUANSER_2DSFL / "arm_full_state_feedback")
    assert arm.kind == "arm" and len(arm.t) == 9719 and arm.t[-1] == pytest.approx(19.436)
    assert set(arm.extra) >= {"th21", "th22", "Im1", "Im2", "Im1_ref", "th21_ref"}
    # ±25° square wave on joint 1 (README)
    assert np.max(np.abs(arm.reference)) == pytest.approx(math.radians(25), rel=1e-9)


def test_the_runs_are_one_recording_in_the_order_of_their_names(runs):
    order = rig.chain_order(runs)
    assert [runs[i].name.removeprefix("lqg_step_") for i in order] == RECORDED
    # each starts at the encoder count where the one before ended: one recording
    for a, b in zip(order, order[1:]):
        assert runs[a].hub_angle[-1] == runs[b].hub_angle[0]
    shuffled = [runs[i] for i in (3, 7, 0, 9, 1, 5, 2, 8, 4, 6)]
    assert [shuffled[i].name for i in rig.chain_order(shuffled)] == \
        [runs[i].name for i in order]
    with pytest.raises(ValueError, match="do not form one chain"):
        rig.chain_order([runs[i] for i in order[:3] + order[4:]])


def test_the_tip_lags_a_positive_hub_acceleration(runs):
    """The rig's sign of θ12 (positive in the sense of θ11): while the hub starts turning
    toward a positive step the tip lags, and the deflection angle's largest excursion in
    the first 0.3 s of hub motion is negative (positive for a negative step). Over 50 ms
    only, the ringing left from the run before decides in 3 of the 9 runs."""
    for run in runs:
        step = run.reference[-1] - run.reference[0]
        if step == 0.0:
            continue
        moving = np.flatnonzero(run.hub_angle != run.hub_angle[0])[0]
        swing = run.deflection_angle[moving:moving + 150] - run.deflection_angle[moving]
        assert np.sign(swing[np.argmax(np.abs(swing))]) == -np.sign(step), run.name


def test_the_rig_rings_near_1_8_hz_in_every_run(runs):
    """The data README's "near 1.8 Hz" (the maker's lumped model: 2.69 Hz). Each run's own
    fit has a standard error of 1-4 mHz; the runs scatter by 1 % (measured 1.836 Hz mean,
    0.020 Hz standard deviation): every run within 4 % of the mean."""
    found = np.array([rig.measured_ringing(run)[:2] for run in runs])
    frequency, error = found[:, 0], found[:, 1]
    assert np.all(error < 0.01)
    mean = float(np.mean(frequency))
    assert 1.75 < mean < 1.9
    assert np.all(np.abs(frequency / mean - 1) < 0.04)
    assert np.std(frequency) / mean < 0.02


def test_ringing_frequency_of_a_known_signal():
    t = np.arange(0, 4, 0.002)
    rng = np.random.default_rng(1)
    signal = (0.3 * np.exp(-0.4 * t) * np.sin(2 * np.pi * 1.83 * t + 0.7) + 0.1 + 0.02 * t
              + 1e-3 * rng.standard_normal(t.size))
    found = rig.ringing_frequency(t, signal, since=0.0)
    assert abs(found.frequency - 1.83) < 5 * found.frequency_error
    assert found.frequency_error < 1e-3
    assert found.decay_rate == pytest.approx(0.4, abs=0.01)
    assert found.amplitude == pytest.approx(0.3, rel=0.01)
    assert all(math.isnan(v) for v in rig.ringing_frequency(t, signal, since=3.5))


def test_the_lqg_block_is_the_documented_one():
    c = rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat", "lqg_ss")
    assert c.A.shape == (4, 4) and c.B.shape == (4, 8) and c.C.shape == (1, 4)
    assert c.D.shape == (1, 8) and c.sample_time == 0.01 and c.umax == 0.6
    # v = [θ11, θ12, θ̇11, θ̇12, r, r, 0, 0]: only the θ11, θ12 and r columns act
    used = np.flatnonzero(np.any(np.vstack([c.B, c.D]) != 0, axis=0))
    assert set(used) <= {0, 1, 4, 5} and {0, 1} <= set(used)
    assert np.max(np.abs(np.linalg.eigvals(c.A))) < 1          # a stable observer
    with pytest.raises(ValueError, match="no controller struct 'lqr'"):
        rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat", "lqr")


def test_bad_rig_files_are_refused_naming_the_file(tmp_path, monkeypatch):
    good = {"time": np.arange(4.0)[:, None] * 0.002, "X1_meas": np.zeros((4, 4)),
            "X1_ref": np.zeros((4, 4))}
    cases = {
        "no_ref.mat": ({k: v for k, v in good.items() if k != "X1_ref"}, "no field 'X1_ref'"),
        "nan.mat": ({**good, "X1_meas": np.full((4, 4), np.nan)}, "non-finite"),
        "columns.mat": ({**good, "X1_meas": np.zeros((4, 3))}, "4 columns"),
        "time.mat": ({**good, "time": np.array([[0.0], [0.002], [0.002], [0.004]])},
                     "strictly increase"),
        "text.mat": ({**good, "X1_meas": np.array(["abcd"] * 4)}, "real 2-D array"),
    }
    for name, (content, words) in cases.items():
        savemat(tmp_path / name, content)
        with pytest.raises(ValueError, match=rf"{name}.*{words}|{words}"):
            rig.load_run(tmp_path / name)
    (tmp_path / "junk.mat").write_bytes(b"not a MAT file at all" * 10)
    with pytest.raises(ValueError, match="junk.mat' is not a readable MAT file"):
        rig.load_run(tmp_path / "junk.mat")
    savemat(tmp_path / "big.mat", good)
    monkeypatch.setattr(rig.runs, "MAX_FILE_BYTES", 100)
    with pytest.raises(ValueError, match="more than a rig recording's 100 bytes"):
        rig.load_run(tmp_path / "big.mat")
    with pytest.raises(ValueError, match="is not a folder"):
        rig.load_runs(tmp_path / "missing")


def _filtered_derivative(x, cutoff, damping, rate=500.0):
    """ω² s / (s² + 2ζω s + ω²) at ``cutoff`` [Hz] (Tustin at the log's rate), from rest."""
    from scipy import signal

    w = 2 * math.pi * cutoff
    b, a = signal.bilinear([w * w, 0.0], [1.0, 2 * damping * w, w * w], rate)
    return signal.lfilter(b, a, x - x[0])


def test_which_filters_the_logged_rates_went_through(runs):
    """The README lists second-order filters, 40 Hz on the encoders and 2 Hz on the strain,
    damping 0.9. Against the logged rates: θ̇11 is the 40 Hz filter's derivative of θ11
    (0.55-1.6 % RMS, measured; the plain derivative is 3.4 % off), but θ̇12 is the plain
    (central-difference) derivative of the logged θ12 (1.0-1.4 %; the 2 Hz filter's is
    90-114 % off). The LQG reads neither rate (its B and D columns for them are zero)."""
    moving = [r for r in runs if np.max(np.abs(r.hub_rate)) > 0]
    assert len(moving) == 9
    for r in moving:
        scale_hub = np.sqrt(np.mean(r.hub_rate ** 2))
        scale_tip = np.sqrt(np.mean(r.deflection_rate ** 2))

        def off(estimate, logged, scale):
            return np.sqrt(np.mean((estimate - logged) ** 2)) / scale

        assert off(_filtered_derivative(r.hub_angle, 40, 0.9), r.hub_rate, scale_hub) < 0.02
        assert off(np.gradient(r.deflection_angle, r.t), r.deflection_rate, scale_tip) < 0.02
        assert off(_filtered_derivative(r.deflection_angle, 2, 0.9), r.deflection_rate,
                   scale_tip) > 0.5
