"""The AMM's a-posteriori truncation bound (``flm_exu.models.amm.checks.truncation_bound``):
its closed forms, its decay envelope, and where it decides the truncation check without the
companion (and where it must not).

The bound: with the hub basis the run's n modes are the first n eigenmodes of the link on
its hub exactly, so the truncation error is the omitted modes' share of the tip,
Σ_{k>n} v_k(L) η_k, each η_k a damped oscillator driven by c_k u(t). The reference values
are the same sums over 40 modes (the model's most) and the 16-mode run of the same case.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, SimulationResult, simulate
from flm_exu.models.amm import checks
from flm_exu.models.amm.settings import AMMSettings
from flm_exu.models.amm.system import build_system

P = LinkParams.from_preset("paper_table1")


@pytest.mark.parametrize("params", [
    P, dataclasses.replace(P, payload_mass=0.2, payload_inertia=1e-4, payload_offset=0.03),
    dataclasses.replace(P, payload_mass=1.0, hub_inertia=0.01, length=0.5)])
def test_closed_forms_are_the_sums_over_all_modes(params):
    """A = Σ v_k(L)c_k/Ω_k², B = Σ v_k(L)²/Ω_k² = L³/3EI, C = Σ c_k²/Ω_k²: the closed
    forms against the 40-mode sums (what 40 modes leave of B, the slowest, is 6e-7 of it)."""
    a, b, c = checks._relief_statics(params)
    a40, b40, c40, _, _ = build_system(params, AMMSettings(n_modes=40), "hub").truncation_statics
    assert a40 == pytest.approx(a, rel=1e-8)
    assert b40 == pytest.approx(b, rel=1e-5) and b40 < b
    assert c40 == pytest.approx(c, rel=1e-8)


@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.3, 0.99, 1.0, 1.01, 3.0, 30.0])
def test_decay_envelope_bounds_every_free_response(zeta):
    """(1 + στ)e^(−στ) ≥ |x(τ)| for x'' + 2ζΩx' + Ω²x = 0, x(0) = 1, x'(0) = 0, σ the
    slowest decay rate (ζΩ underdamped, Ω(ζ − √(ζ² − 1)) overdamped)."""
    omega = 7.0
    tau = np.linspace(0.0, 20.0 / omega, 4001)
    roots = np.roots([1.0, 2 * zeta * omega, omega**2])
    if zeta < 1.0:
        wd = omega * np.sqrt(1 - zeta**2)
        x = np.exp(-zeta * omega * tau) * (np.cos(wd * tau) + zeta * omega / wd *
                                           np.sin(wd * tau))
        sigma = zeta * omega
    elif zeta == 1.0:
        x = (1 + omega * tau) * np.exp(-omega * tau)
        sigma = omega
    else:
        s1, s2 = sorted(-roots.real)
        x = (s2 * np.exp(-s1 * tau) - s1 * np.exp(-s2 * tau)) / (s2 - s1)
        sigma = s1
    assert np.all(np.abs(x) <= checks._decay_envelope(tau, sigma) + 1e-12)


def test_paper_case_is_decided_by_the_bound():
    """The paper case (±0.3 N m, 2 modes): the bound 0.097 decides, at least the
    companion's estimate (0.079) and the true error against 16 modes (0.060); the sensors
    are then not vouched for by the truncation check (the hub torque of the bare rigid
    joint is the drive's: exact)."""
    r = simulate("amm", P, BangBang(), 1.0, settings={"truncation_bound": True})
    assert r.success and r.stats["truncation_note"].startswith("bounded")
    bound = r.stats["truncation_error"]
    companion = simulate("amm", P, BangBang(), 1.0, settings={"truncation_bound": False})
    reference = simulate("amm", P, BangBang(), 1.0,
                         settings={"n_modes": 16, "max_truncation_error": None})
    true = float(np.max(np.abs(r.tip_deflection - reference.tip_deflection))
                 / np.max(np.abs(reference.tip_deflection)))
    assert 0.05 < true < companion.stats["truncation_error"] <= bound <= 0.1
    for name in ("root_strain", "tip_acceleration"):
        assert not r.coverage[name].vouched
    # (the tip acceleration's note is the stiffening check's: its 0.13 is beyond its bound)
    assert "truncation_bound=False" in r.coverage["root_strain"].note
    assert r.coverage["hub_torque"].vouched
    # the same tip as with the companion: the check only decides, the run is the same
    assert np.array_equal(r.tip_deflection, companion.tip_deflection)


def test_a_coarse_truncation_is_still_caught():
    """A 2 m link with the paper's 2 modes (0.21 off 24 modes, the companion 0.25): the
    bound exceeds the bound of the check, the companion runs and fails it."""
    r = simulate("amm", dataclasses.replace(P, length=2.0), BangBang(), 1.0,
                 settings={"max_stiffening_error": None, "max_form_error": None,
                           "truncation_bound": True})
    assert not r.success and r.stats["failed_check"] == "truncation"
    assert not r.stats.get("truncation_note", "").startswith("bounded")


def test_the_bound_stands_aside_where_its_argument_fails():
    """A joint spring and friction (the paper's full drive train), a feedback and a spin
    near the first clamped frequency keep the companion."""
    params, drive, t_end = P, BangBang(), 1.0
    system = build_system(params, AMMSettings(), "hub")
    full = LinkParams.from_preset("paper_table1_full")
    assert checks.truncation_bound(build_system(full, AMMSettings(), "hub"), (
        np.array([0.0, 1.0]), None, np.zeros(1), np.zeros(1)), np.array([0.0, 1.0]),
        np.ones(2), np.zeros(2))[0] == np.inf
    grid = (np.array([0.0, 1.0]), None, np.array([0.3]), np.zeros(1))
    t = np.linspace(0.0, 1.0, 11)
    # spun at the first clamped frequency (20.7 rad/s)
    bound, why = checks.truncation_bound(system, grid, t, 0.01 * np.ones(11),
                                         20.0 * np.ones(11))
    assert bound == np.inf and "spin" in why
    fed = simulate("amm", params, Feedback(lambda t, y: 0.3 - 0.1 * y["hub_rate"],
                                           sample_time=1e-3), 0.2,
                   settings={"max_stiffening_error": None, "max_form_error": None,
                             "truncation_bound": True})
    assert not fed.stats.get("truncation_note", "").startswith("bounded")
    del drive, t_end


def test_sensors_are_estimated_with_the_companion():
    """truncation_bound=False: the companion runs and estimates the outputs beside the tip."""
    r = simulate("amm", P, BangBang(), 1.0, settings={"truncation_bound": False})
    assert set(r.stats["truncation_outputs"]) == set(SimulationResult.VOUCHED_BY_CHECKS)
