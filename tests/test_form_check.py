"""The AMM's model-form check (``AMMSettings.max_form_error``): its equations are linear in
the deformation (to second order with the stiffening), and where the dropped terms matter the
geometrically exact ANCF says so.

References (measured by the lead, session 11; the calibration set in docs/calibration.md):

- the 0.6 m Table I link carrying 0.2 kg (twice its own mass) on the paper's light hub,
  ``BangBang(0.3, 0.1, 0.4, 0.7)``, 1 s, stiffened AMM: 16.8 % off the ANCF at 32 elements
  and dt 1e-4 s in the tip (that reference moves by 3e-4 of the peak at 64 elements and
  dt 5e-5 s); the tip reaches 5.2 % of L, and 4 or 8 modes give the same 16.8 % (no
  truncation error). Before this check it came back as a success;
- the paper case itself: the stiffened and linear AMM are within 1 % of the ANCF, and the
  a-priori bound (0.05) decides without a companion;
- the three-link arm of tests/test_arm_amm.py under gravity at the full torques: tips 20 %,
  21 % and 8.9 % off the ANCF arm at 16 elements and dt 1e-4 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, SpinUp, simulate
from flm_exu.arm import ArmParams

P = LinkParams.from_preset("paper_table1")
HEAVY = P.replace(length=0.6, payload_mass=0.2)
HEAVY_DRIVE = BangBang(0.3, 0.1, 0.4, 0.7)


def test_heavy_payload_on_a_light_hub_fails_the_form_check():
    r = simulate("amm", HEAVY, HEAVY_DRIVE, 1.0, {"geometric_stiffening": True})
    assert not r.success and "AMMSettings.max_form_error = 0.1" in r.message
    assert "'ancf' model" in r.message
    # the estimate is the difference from the 8-element ANCF companion: 0.177 against the
    # true 0.168 (the companion's own error, about 1 %, adds to it)
    assert 0.15 < r.stats["form_error"] < 0.2
    assert 0.5 < r.t[-1] < 0.65                   # cut where the estimate leaves the bound
    # half the torque: a quarter of the dropped terms (they grow as the deflection squared);
    # the bound (its payload factor: twice the link's mass) still asks, the companion passes
    half = simulate("amm", HEAVY, BangBang(0.15, 0.1, 0.4, 0.7), 1.0,
                    {"geometric_stiffening": True}).check()
    assert half.stats["form_error"] < 0.1
    accepted = simulate("amm", HEAVY, HEAVY_DRIVE, 1.0, {"geometric_stiffening": True,
                                                         "max_form_error": None}).check()
    assert "form_error" not in accepted.stats


@pytest.mark.parametrize("payload, torque, true", [(1.0, 0.2, 0.236), (0.5, 0.25, 0.192)])
def test_a_heavy_payload_on_the_paper_hub_is_caught(payload, torque, true):
    # an independent tester's cases (the paper's hub, 4 modes, stiffened): true tip errors
    # 23.6 % and 19.2 % against the ANCF at 48 elements and dt 5e-5 s (24 elements and 1e-4 s
    # agree to 1e-4). Without the bound's payload factor (the payload 6.7 and 3.4 times the
    # link's mass) the bound said 0.071 and 0.097 and skipped: a success 23.6 % off
    r = simulate("amm", P.replace(payload_mass=payload), BangBang(torque), 1.0,
                 {"geometric_stiffening": True, "n_modes": 4})
    assert not r.success and "max_form_error" in r.message
    assert r.stats["form_error"] == pytest.approx(true, abs=0.02)


def test_a_heavy_tip_ringing_long_always_runs_the_companion():
    # a second tester's case: the undamped Table I link carrying 0.3 kg (twice its mass),
    # plucked to a 5 mm tip and left ringing for 4 s (60 cycles), stiffened, 4 modes: 12.4 %
    # off the ANCF (48 elements, dt 5e-5 s) at a bound of 0.078, the error growing with the
    # run's length (2 s: 7.1 %). Such a run now always runs the companion (estimate 0.155)
    from flm_exu import InitialState

    p = P.replace(damping_ratio=0.0, payload_mass=0.3)
    r = simulate("amm", p, BangBang(0.0, 0.1, 0.2, 0.3), 4.0,
                 {"n_modes": 4, "geometric_stiffening": True},
                 initial=InitialState(tip_deflection=0.005))
    assert not r.success and "max_form_error" in r.message
    assert r.stats["form_error"] > 0.124


@pytest.mark.slow
def test_heavy_payload_estimate_against_the_converged_beam():
    reference = simulate("ancf", HEAVY, HEAVY_DRIVE, 1.0, {
        "n_elements": 32, "dt": 1e-4, "max_mesh_error": None, "max_step_error": None})
    amm = simulate("amm", HEAVY, HEAVY_DRIVE, 1.0, {"geometric_stiffening": True,
                                                    "n_modes": 4, "max_form_error": None})
    peak = np.max(np.abs(reference.tip_deflection))
    true = np.max(np.abs(np.interp(reference.t, amm.t, amm.tip_deflection)
                         - reference.tip_deflection)) / peak
    assert 0.16 < true < 0.18
    checked = simulate("amm", HEAVY, HEAVY_DRIVE, 1.0, {"geometric_stiffening": True})
    assert checked.stats["form_error"] >= true


@pytest.mark.parametrize("stiffening", [False, True])
def test_paper_case_is_decided_by_the_bound_at_no_cost(stiffening, monkeypatch):
    from flm_exu.models import registry

    original = registry.ModelEntry.simulate

    def no_companion(entry, *args, **kwargs):
        assert entry.name != "ancf", "the form check ran its ancf companion"
        return original(entry, *args, **kwargs)
    # the companion is the registry's ancf model: a call of it fails the test (not timed)
    monkeypatch.setattr(registry.ModelEntry, "simulate", no_companion)
    r = simulate("amm", P, BangBang(), 1.0, {"geometric_stiffening": stiffening}).check()
    note = r.stats["form_note"]
    assert note.startswith("skipped: the a-priori bound")
    assert float(note.split("bound ")[1].split(" ")[0]) < 0.06     # 0.051 / 0.050


def test_a_quasi_static_spin_up_needs_no_companion():
    # a slow spin-up bends the link without ringing: the bound's static term alone (the
    # ringing term is the tip's velocity over ω₁)
    r = simulate("amm", P, SpinUp(omega=3.0, t_ramp=2.0), 3.0,
                 {"geometric_stiffening": True}).check()
    assert r.stats["form_note"].startswith("skipped")


def _pd(t, y):
    return 8.0 * (0.8 - y["hub_angle"]) - 0.05 * y["hub_rate"]


def test_the_companion_closes_the_same_loop_or_replays_the_torque():
    # a PD on the heavy link that swings it to 10 % of L: the form check's ANCF companion
    # runs the same controller anew (a function that keeps no state is called again), and
    # finds the AMM 24 % off
    closed = Feedback(_pd, sample_time=1e-3, saturation=1.0)
    assert closed.fresh() is closed
    r = simulate("amm", HEAVY, closed, 1.0, {"geometric_stiffening": True})
    assert not r.success and "max_form_error" in r.message
    assert 0.15 < r.stats["form_error"] < 0.35
    # a controller that logs its samples may keep state: called by the run alone (1000
    # samples), the companions replay the torque it held, and the replay sees the same error
    calls = []

    def pd(t, y):
        calls.append(t)
        return _pd(t, y)

    replayed = simulate("amm", HEAVY, Feedback(pd, sample_time=1e-3, saturation=1.0), 1.0,
                        {"geometric_stiffening": True})
    assert len(calls) == 1000
    assert not replayed.success
    assert replayed.stats["form_error"] == pytest.approx(r.stats["form_error"], rel=0.1)


def test_bad_max_form_error_is_refused():
    for bad in (0.0, -1.0, 11.0, float("nan")):
        with pytest.raises(ValueError, match="max_form_error"):
            simulate("amm", P, BangBang(), 1.0, {"max_form_error": bad})


LINK = LinkParams.from_preset("paper_table1")
ARM = ArmParams(segments=(
    LINK.replace(length=0.5, payload_mass=0.15, payload_inertia=5e-5, payload_offset=0.02),
    LINK.replace(length=0.4, payload_mass=0.08, rotor_inertia=2e-6, gear_ratio=8.0,
                 hub_inertia=5e-5, payload_inertia=2e-5),
    LINK.replace(length=0.3, payload_mass=0.03, rotor_inertia=1e-6, gear_ratio=5.0,
                 hub_inertia=2e-5)), joint_angles=(0.4, -0.6, 0.5), gravity=9.81)
ARM_DRIVES = (BangBang(0.5, 0.0, 0.15, 0.3), BangBang(0.05, 0.05, 0.15, 0.25),
              BangBang(-0.01, 0.0, 0.1, 0.2))


def test_an_arm_with_a_heavy_first_tip_is_caught_in_both_links():
    # an independent tester's arm: link 1 carries 0.4 kg and the 0.3 m link 2; stiffened,
    # 4 modes. Against the ANCF arm (32 elements, dt 5e-5 s): joints 14.7 % / 22.9 %, tips
    # 17.0 % / 9.7 % off; link 1's bound now carries the arm beyond it (0.41), and the ANCF
    # companion arm compares every link
    pytest.importorskip("exudyn")
    arm = ArmParams(segments=(LINK.replace(payload_mass=0.4),
                              LINK.replace(length=0.3, payload_mass=0.1, hub_inertia=1e-4)))
    r = simulate("amm", arm, (BangBang(0.25), BangBang(0.02)), 1.0,
                 settings={"geometric_stiffening": True, "n_modes": 4})
    # the truncation check, comparing the joints too, fails it first (joint_rate_2 0.12 off
    # the 8-mode companion); the form check judges the whole run without it
    assert not r.success and "link 2: joint_rate_2" in r.message
    r = simulate("amm", arm, (BangBang(0.25), BangBang(0.02)), 1.0,
                 settings={"geometric_stiffening": True, "n_modes": 4,
                           "max_truncation_error": None})
    assert not r.success and r.message.startswith("link 1") and "max_form_error" in r.message
    assert r.stats["form_bounds"][0] > 0.1 and r.stats["form_errors"][0] > 0.15


@pytest.mark.slow        # (4 s; the arm with a heavy first tip stays in the default run)
def test_an_arm_at_large_motion_fails_the_form_check_naming_the_link():
    pytest.importorskip("exudyn")
    r = simulate("amm", ARM, ARM_DRIVES, 0.2, settings=dict(n_modes=4,
                                                            geometric_stiffening=True))
    assert not r.success and "max_form_error" in r.message and r.message.startswith("link ")
    # each link's estimate against the 8-element ANCF arm (true 20 %, 21 %, 8.9 % over 0.4 s)
    assert max(e for e in r.stats["form_errors"] if e is not None) > 0.1
    calm = simulate("amm", ARM.replace(gravity=None),
                    tuple(BangBang(d.amplitude / 10, d.t_on, d.t_switch, d.t_off)
                          for d in ARM_DRIVES), 0.2,
                    settings=dict(n_modes=4, geometric_stiffening=True)).check()
    assert max(calm.stats["form_bounds"]) < 0.01
