"""Every output a result returns is vouched for by a check, or says it is not.

The hub, the rotor, the tip and the link's shape are what every check of a run looks at
(``SimulationResult.VOUCHED_WITH_RUN``). The outputs beside them (``root_strain``,
``tip_acceleration``, ``hub_torque``: ``VOUCHED_BY_CHECKS``) are vouched for only where a
companion check estimated their own error within its bound, and ``r.check(name)`` refuses
one that is not, with the reason and what to do. The estimates are held to the true error
against converged references of the same model (the quantity each check bounds): the
estimate must not fall below it.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from flm_exu import (BangBang, LinkParams, OutputNotVouched, SimulationError,
                     SimulationResult, ValidityWarning, simulate)

P = LinkParams.from_preset("paper_table1")
#: the paper's drive train without friction: K_s = 100 N m/rad, rotor 1e-4 kg m² (the
#: rotor/spring mode near 172 Hz), where the hub torque rides that mode
SPRING = dataclasses.replace(LinkParams.from_preset("paper_table1_full"), friction_torque=0.0)
#: the independent tester's drive on the paper link: ±0.01 N m (hub and tip right with the
#: paper's 2 modes, the sensors 37 % and 60 % off)
GENTLE = BangBang(0.01, 0.1, 0.4, 0.7)


def _relative(values, reference) -> float:
    return float(np.max(np.abs(values - reference)) / np.max(np.abs(reference)))


@pytest.fixture(scope="module")
def amm_reference():
    """The paper link under the gentle drive, converged in the modes (16, the AMM's error
    there below 1e-3 of each output's peak: the 8-mode run's change against it)."""
    return simulate("amm", P, GENTLE, 1.5, settings={"n_modes": 16,
                                                      "max_truncation_error": None})


def test_the_paper_modes_do_not_vouch_for_the_sensors(amm_reference):
    # the companion estimates the sensors (where the a-posteriori bound decides the tip, by
    # default, it does not run: tests/test_truncation_bound.py)
    r = simulate("amm", P, GENTLE, 1.5, settings={"truncation_bound": False})
    assert r.success
    cov = r.coverage
    for name in SimulationResult.VOUCHED_WITH_RUN:
        assert cov[name].vouched, name
    r.check("hub_angle", "tip_deflection", "endpoint")
    for name in ("root_strain", "tip_acceleration"):
        assert not cov[name].vouched
        assert "n_modes" in cov[name].note and "truncation" in cov[name].by
        true = _relative(getattr(r, name), getattr(amm_reference, name))
        assert true > 0.3                      # the tester's 37 % and 60 %
        assert cov[name].estimate >= true      # the estimate bounds the error
    with pytest.raises(OutputNotVouched, match="root_strain.*n_modes"):
        r.check("root_strain")
    # a derived output is vouched for with what it is made of
    with pytest.raises(OutputNotVouched, match=r"deflection_angle \(through root_strain\)"):
        r.check("deflection_angle")
    assert "not vouched: root_strain, tip_acceleration" in repr(r)


@pytest.mark.parametrize("n_modes", [4, 8])
def test_truncation_estimates_bound_the_sensors(amm_reference, n_modes):
    r = simulate("amm", P, GENTLE, 1.5, settings={"n_modes": n_modes,
                                                  "truncation_bound": False})
    for name in ("root_strain", "tip_acceleration"):
        true = _relative(getattr(r, name), getattr(amm_reference, name))
        entry = r.coverage[name]
        assert entry.estimate >= true, (name, entry, true)
        # vouched exactly when the estimate is within the bound
        assert entry.vouched == (entry.estimate <= 0.1)
    # 4 modes: the root strain 3.6 % off, the tip acceleration 10 % (so its estimate is
    # beyond the bound); 8 modes: both within 0.3 %
    assert r.coverage["root_strain"].vouched
    assert r.coverage["tip_acceleration"].vouched == (n_modes == 8)


def test_unchecked_truncation_vouches_for_no_sensor():
    r = simulate("amm", P, GENTLE, 1.5, settings={"n_modes": 8,
                                                   "max_truncation_error": None})
    for name in SimulationResult.VOUCHED_BY_CHECKS:
        assert not r.coverage[name].vouched
        assert "max_truncation_error" in r.coverage[name].note


def test_joint_spring_hub_torque():
    """The tester's case: with a joint spring every model said success while the hub torque
    was 44-73 % off at its defaults (the tip within 1-5 %)."""
    reference = simulate("amm", SPRING, BangBang(), 0.6,
                         settings={"n_modes": 12, "max_truncation_error": None})
    coarse = simulate("amm", SPRING, BangBang(), 0.6)
    assert not coarse.coverage["hub_torque"].vouched
    assert _relative(coarse.hub_torque, reference.hub_torque) > 0.3
    with pytest.raises(OutputNotVouched, match="hub_torque"):
        coarse.check("hub_torque")
    fine = simulate("amm", SPRING, BangBang(), 0.6, settings={"n_modes": 6})
    entry = fine.coverage["hub_torque"]
    assert entry.vouched
    assert _relative(fine.hub_torque, reference.hub_torque) <= entry.estimate <= 0.1
    for model in ("ancf", "cms"):
        # the step companion compares the hub torque: at the default step the rotor/spring
        # mode is not resolved (the tester: 44-47 % off)
        r = simulate(model, SPRING, BangBang(), 0.3)
        assert not r.coverage["hub_torque"].vouched
        assert "step check" in r.coverage["hub_torque"].note
        assert r.coverage["hub_torque"].estimate > 0.1


def test_ancf_mesh_estimate_bounds_the_root_strain():
    """The mesh companion (half the elements) estimates the root strain as it does the tip
    (its change / 2): the change is 4.8-6.7 times the error against 32 elements on the
    paper link (a convergence order near 2.5), so the estimate is above the error."""
    drive = BangBang(0.05, 0.1, 0.4, 0.7)
    reference = simulate("ancf", P, drive, 1.0, settings={"n_elements": 32,
                                                           "max_mesh_error": None,
                                                           "max_step_error": None})
    for n in (4, 8):
        r = simulate("ancf", P, drive, 1.0, settings={"n_elements": n})
        entry = r.coverage["root_strain"]
        true = _relative(r.root_strain, reference.root_strain)
        assert entry.by == "mesh, step" and entry.estimate >= true, (n, entry, true)
        assert entry.vouched == (entry.estimate <= 0.1)
    assert r.coverage["root_strain"].vouched            # 8 elements
    r.check("root_strain", "deflection_angle", "hub_torque")
    # the tip acceleration: the step companion estimates its time-step error, the mesh
    # companion its mesh error (measured against 32 elements at dt = 6.25e-5 s: true 2.2 %,
    # estimate 4.9 %)
    entry = r.coverage["tip_acceleration"]
    assert entry.vouched and entry.by == "mesh, step" and 0.022 <= entry.estimate <= 0.1


def test_cms_does_not_vouch_for_its_clamp_strain():
    r = simulate("cms", P, BangBang(), 0.3)
    assert r.success
    assert not r.coverage["root_strain"].vouched
    assert "clamp" in r.coverage["root_strain"].note
    # the hub torque: the step companion's estimate (the drive's breakpoints on both grids)
    assert r.coverage["hub_torque"].vouched and "step" in r.coverage["hub_torque"].by
    # with the step check off, nothing estimates it (a torque sampled on the step grid
    # differs from the drive's within a step)
    off = simulate("cms", P, BangBang(), 0.3, {"max_step_error": None})
    assert not off.coverage["hub_torque"].vouched
    with pytest.raises(OutputNotVouched, match="deflection_angle.*clamp"):
        r.check("deflection_angle")


def test_failed_run_raises_for_the_run_first():
    q = P.replace(payload_mass=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        r = simulate("amm", q, BangBang(), 1.0)
    assert not r.success
    with pytest.raises(SimulationError) as caught:
        r.check("hub_angle")
    assert not isinstance(caught.value, OutputNotVouched)
    assert r.coverage["hub_angle"].vouched          # over the returned part


def test_near_rigid_link_vouches_for_no_sensor():
    stiff = P.replace(youngs_modulus=P.youngs_modulus * 1e8)
    r = simulate("amm", stiff, BangBang(), 0.5)
    assert r.success and r.stats.get("companion_note", "").startswith("skipped")
    for name in ("root_strain", "tip_acceleration"):
        assert not r.coverage[name].vouched and "tip this small" in r.coverage[name].note


def test_coverage_survives_a_round_trip(tmp_path):
    r = simulate("amm", P, GENTLE, 0.5)
    path = r.save(tmp_path / "run")
    loaded = SimulationResult.load(path)
    assert loaded.coverage == r.coverage
    # a result recorded before coverage vouches for nothing
    loaded.stats.pop("coverage")
    assert not any(entry.vouched for entry in loaded.coverage.values())
    with pytest.raises(OutputNotVouched, match="not recorded"):
        loaded.check("hub_angle")


def test_unknown_output_is_refused():
    r = simulate("amm", P, GENTLE, 0.2)
    with pytest.raises(ValueError, match="not an output of this result"):
        r.check("tip_temperature")


def test_an_unknown_output_name_is_bad_input_listing_the_outputs():
    # the newcomer's r.check("hub_angle") on an arm raised OutputNotVouched ("not an
    # output"): a typo is not an unvouched output
    from flm_exu import BangBang, LinkParams, simulate
    from flm_exu.arm import ArmParams

    p = LinkParams.from_preset("paper_table1")
    r = simulate("amm", p, BangBang(), 0.2)
    with pytest.raises(ValueError, match="'hub_angel' is not an output.*hub_angle"):
        r.check("hub_angel")
    arm = ArmParams(segments=(p.replace(length=0.5), p.replace(length=0.4)))
    a = simulate("amm", arm, (BangBang(0.02), BangBang(0.002)), 0.2,
                 {"max_truncation_error": None})
    with pytest.raises(ValueError, match="'hub_angle' is not an output.*joint_angle"):
        a.check("hub_angle")
    assert "not vouched: " in repr(a) and "root_strain" in repr(a)
    # a single link's members the arm's result has not say what to use instead
    with pytest.raises(AttributeError, match="r.joint_angle"):
        a.hub_angle
    with pytest.raises(AttributeError, match="animate"):
        a.plot()
