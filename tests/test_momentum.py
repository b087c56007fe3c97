"""The angular momentum balance of a free hub, checked in the Exudyn models.

The hub side (hub, link, payload; the rotor too through a rigid joint) turns about a fixed
pivot, so its angular momentum changes only by the torques on it: H(t) − H(0) = ∫ τ dt, τ
the drive's torque less friction and bearing (or the joint spring's). The energy balance
cannot see a violation: a residual torque left by the Newton iterations does little work
while the hub coasts, yet it drifts the hub. An independent tester's run (0.554 m link of
49.5 × 7.01 mm, hub 8.3e-6 kg m², payload 0.373 kg, ζ₁ 0.048, BangBang(0.232, 0.1,
0.1253, 0.1507), 4.3 s) came back as success with the hub 15.8 % off: after the torque the
hub drifted at −5.2e-5 rad/s, where the exact rate, the angular momentum over the inertia,
is −1.38e-4 rad/s.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, ValidityWarning, simulate
from flm_exu.checks.validity import momentum_drift

P = LinkParams.from_preset("paper_table1")
CASE1 = P.replace(length=0.554, width=0.0495, thickness=0.00701, second_moment=None,
                  area=None, hub_inertia=8.3e-6, payload_mass=0.373, damping_ratio=0.048)
CASE1_DRIVE = BangBang(0.232, 0.1, 0.1253, 0.1507)
FULL = LinkParams.from_preset("paper_table1_full")


@pytest.mark.parametrize("model", ["ancf", "cms"])
@pytest.mark.parametrize("params, amplitude", [
    (P, 0.1),
    # a body off the tip (its own rotation and offset enter H), a geared rotor on a rigid
    # joint (its inertia rides the hub), bearing damping (a torque on the hub)
    (P.replace(payload_mass=0.1, payload_inertia=2e-4, payload_offset=0.05,
               rotor_inertia=1e-5, gear_ratio=3.0, bearing_damping=1e-3), 0.02),
    (FULL, 0.3),     # joint spring and Coulomb friction: the spring's torque on the hub
], ids=["paper", "body-rotor-bearing", "spring-friction"])
def test_balance_holds(model, params, amplitude):
    r = simulate(model, params, BangBang(amplitude, 0.1, 0.4, 0.7), 0.8)
    assert r.success, r.message
    H, impulse = r.extra["angular_momentum"], r.extra["external_impulse"]
    scale = np.max(np.abs(H)) + np.max(np.abs(impulse))
    assert scale > 0
    # the trapezoidal rule's and Newton's residual: 1e-7 ... 2e-5 of the scale measured
    assert np.max(np.abs(H - H[0] - impulse)) < 1e-4 * scale
    assert r.stats["momentum_error"] < 1e-3


@pytest.mark.slow
def test_light_hub_coasting_is_right_at_the_default_tolerance():
    """The tester's case: the Newton tolerance now also keeps the residual's impulse below
    1e-2 of the drive's (4.9e-5 N here, was 1.26e-3 N); the hub's end angle is the tight
    run's (1e-6 N) to 0.4 %, was 70 % off (5.30e-4 against 3.11e-4 rad)."""
    r = simulate("ancf", CASE1, CASE1_DRIVE, 4.3)
    tight = simulate("ancf", CASE1, CASE1_DRIVE, 4.3,
                     settings={"absolute_tolerance": 1e-6, "max_mesh_error": None})
    assert r.success and r.stats["absolute_tolerance"] < 1e-4
    travel = np.max(np.abs(tight.hub_angle))
    assert np.max(np.abs(r.hub_angle - tight.hub_angle)) < 0.01 * travel
    # the exact coasting rate, H over the inertia: -1.38e-4 rad/s (the tester's number)
    assert r.hub_rate[-1] == pytest.approx(-1.38e-4, rel=0.05)


def test_loose_newton_fails_the_momentum_check():
    """(The default tolerance on the same case: 4.9e-5 N, right to 0.4 %, under -m slow.)"""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        r = simulate("ancf", CASE1, CASE1_DRIVE, 4.3,
                     settings={"absolute_tolerance": 1.26e-3})
    assert not r.success and r.stats["failed_check"] == "momentum"
    assert "absolute_tolerance" in r.message and "energy balance cannot see" in r.message
    # the run is cut where the drift reaches 1 % of the hub's travel
    drift = momentum_drift(r)
    assert abs(drift[-1]) <= 0.011 * np.max(np.abs(r.hub_angle))


def test_prescribed_motion_has_no_momentum_check():
    from flm_exu import SpinUp

    r = simulate("ancf", P, SpinUp(omega=3.0, t_ramp=0.5), 0.5)
    assert "angular_momentum" not in r.extra and "momentum_error" not in r.stats
