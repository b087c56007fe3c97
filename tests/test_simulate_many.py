"""simulate_many: a sweep in one call gives what one simulate call per case gives.

The reference of every case is :func:`flm_exu.simulate` itself: the same physics computed
by the same code, so the results must agree bit for bit (the arrays, success, message,
valid_until, stats and coverage; only the timings may differ). For the ``amm`` the sweep's
open-loop runs are integrated together (one parallel compiled call, ``prange`` over the
cases); the tests spy on it to make sure the batched path is the one compared.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pytest

import flm_exu
from flm_exu import (BangBang, CaseFailure, TabulatedTorque, TorqueDrive,
                     ValidityWarning, simulate, simulate_many)
from flm_exu.models import beam_modes
from flm_exu.models.amm import many as amm_many
from flm_exu.models.amm.system import build_system
from flm_exu.models.beam_modes import (BeamProblem, _boundary_matrix, _point_determinant,
                                       _point_matrix, solve_modes)

ARRAYS = ("t", "hub_angle", "hub_rate", "rotor_angle", "tip_deflection", "tip_position",
          "hub_torque", "stations", "deflection", "root_strain", "tip_acceleration",
          "energy_residual")
ENERGIES = ("kinetic", "strain", "joint", "dissipated", "input_work")


def _same(a, b, where=""):
    """a and b equal bit for bit (NaN equal to NaN), timings ("*_time") apart."""
    if isinstance(a, dict):
        assert set(a) == set(b), where
        for key in a:
            if not str(key).endswith("_time"):
                _same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (np.ndarray, list, tuple)) and not isinstance(a, str):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
    else:
        assert a == b or (a != a and b != b), (where, a, b)


def assert_same_result(r, s):
    """r (from simulate_many) is s (from simulate), bit for bit but for the timings."""
    assert (r.success, r.message, r.valid_until, r.model) == (s.success, s.message,
                                                              s.valid_until, s.model)
    for name in ARRAYS:
        _same(getattr(r, name), getattr(s, name), name)
    for name in ENERGIES:
        _same(getattr(r.energy, name), getattr(s.energy, name), f"energy.{name}")
    _same(r.stats, s.stats, "stats")
    _same(r.extra, s.extra, "extra")
    assert r.coverage == s.coverage
    assert r.params == s.params and r.settings == s.settings


def _fresh():
    """Forget the mode shapes and systems: each path computes its own."""
    build_system.cache_clear()
    solve_modes.cache_clear()


@pytest.fixture
def batched(monkeypatch):
    """The cases the amm's batched integration took (a list of group sizes); every group
    batched, however little its work (the default leaves small groups to integrate on
    their own: test_small_groups_integrate_on_their_own)."""
    monkeypatch.setattr(amm_many, "_PARALLEL_WORK", 0.0)
    sizes = []
    original = amm_many._integrate_group

    def spy(plans):
        sizes.append(len(plans))
        return original(plans)

    monkeypatch.setattr(amm_many, "_integrate_group", spy)
    return sizes


def _singles(model, cases, drives, t_end, settings=None):
    _fresh()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        return [simulate(model, p, d, t_end, settings) for p, d in zip(cases, drives)]


def _many(*args, **kwargs):
    _fresh()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        return simulate_many(*args, **kwargs)


# ----------------------------------------------------------------------- the same results
def test_sweep_equals_simulate_bit_for_bit(table1, batched, monkeypatch):
    """A length x payload sweep of the paper link (its checks on: some pass, some fail
    the stiffening or truncation check) plus the features that change the kernel's
    signature (a joint spring: one more coordinate; 3 modes) is each case's simulate, bit
    for bit, and the smooth cases did go through the batched call."""
    cases = [table1.replace(length=L, payload_mass=m) for L in (0.6, 0.9)
             for m in (0.0, 0.03)]
    cases.append(table1.replace(joint_stiffness=100.0, rotor_inertia=1e-4))
    t_end = 0.6
    scans = []
    original = beam_modes._scan_roots
    monkeypatch.setattr(beam_modes, "_scan_roots", lambda *a: scans.append(a) or original(*a))
    results = _many("amm", cases, BangBang(), t_end)
    in_many, scans[:] = len(scans), []
    singles = _singles("amm", cases, [BangBang()] * len(cases), t_end)
    # the runs' and truncation companions' roots were polished together, not one by one
    assert in_many <= len(scans) - 2 * len(cases)
    assert sorted(batched) == [1, 4]        # two signatures: 2 + 1 coordinates, and + rotor
    for r, s in zip(results, singles):
        assert_same_result(r, s)
    assert {r.success for r in results} == {True, False}    # both kinds are compared
    # a group cut into chunks (the states held at once are bounded): the same results
    monkeypatch.setattr(amm_many, "_CHUNK_BYTES", 1)
    batched.clear()
    for r, s in zip(_many("amm", cases[:3], BangBang(), t_end), singles):
        assert_same_result(r, s)
    assert batched == [1, 1, 1]
    # more modes, a friction case (its own stick/slip integration, not batched)
    cases = [table1.replace(length=0.8), table1.replace(friction_torque=0.02)]
    results = _many("amm", cases, BangBang(), 0.4, {"n_modes": 3})
    for r, s in zip(results, _singles("amm", cases, [BangBang()] * 2, 0.4, {"n_modes": 3})):
        assert_same_result(r, s)


def test_mixed_drives(table1, batched):
    """One drive per case: each case runs its own drive (its own time grid: a group of its
    own), as simulate does."""
    drives = [BangBang(), BangBang(amplitude=0.1), BangBang(amplitude=0.1),
              TabulatedTorque(times=(0.0, 0.1, 0.3), torques=(0.0, 0.2, 0.0))]
    cases = [table1.replace(length=L) for L in (0.8, 0.9, 1.0, 0.9)]
    results = _many("amm", cases, drives, 0.5)
    for r, s in zip(results, _singles("amm", cases, drives, 0.5)):
        assert_same_result(r, s)
    assert sorted(batched) == [1, 1, 2]
    # the drive is each case's own: the rigid limit's final angle scales with the amplitude
    assert results[0].hub_angle[-1] != results[1].hub_angle[-1]


def test_other_drives_and_an_arm(table1, batched):
    """A prescribed hub motion, a Feedback (a stateless PD, one object for two cases) and
    a two-link arm (ArmResult) run their own paths inside the sweep: each is its simulate."""
    from flm_exu import Feedback, SpinUp
    from flm_exu.arm import ArmParams

    pd = Feedback(lambda t, y: 2.0 * (0.3 - y["hub_angle"]) - 0.3 * y["hub_rate"],
                  outputs=("hub_angle", "hub_rate"), sample_time=1e-3)
    drives = [SpinUp(omega=2.0, t_ramp=0.5), pd, pd, BangBang()]
    cases = [table1, table1, table1.replace(length=0.7), table1.replace(length=0.7)]
    for r, s in zip(_many("amm", cases, drives, 0.3), _singles("amm", cases, drives, 0.3)):
        assert_same_result(r, s)
    assert batched == [1]
    arm = ArmParams(segments=(table1.replace(length=0.5, payload_mass=0.1),
                              table1.replace(length=0.4)))
    drives = [(BangBang(amplitude=0.1), BangBang(amplitude=0.0))]
    r, s = _many("amm", [arm], drives, 0.2)[0], _singles("amm", [arm], drives, 0.2)[0]
    assert type(r).__name__ == "ArmResult" and r.success == s.success
    for name in ("t", "joint_angle", "joint_rate", "applied_torque", "tip_deflection",
                 "root_strain", "end_effector"):
        _same(getattr(r, name), getattr(s, name), name)
    assert r.message == s.message
    _same(r.stats, s.stats, "stats")


def test_small_groups_integrate_on_their_own(table1, monkeypatch):
    """Below _PARALLEL_WORK a group is not sent to the threads (their cost exceeds its
    kernel's): each case integrates as simulate does, with the same results."""
    sizes = []
    monkeypatch.setattr(amm_many, "_integrate_group", lambda plans: sizes.append(plans))
    cases = [table1.replace(length=L) for L in (0.8, 0.9)]
    for r, s in zip(_many("amm", cases, BangBang(), 0.3),
                    _singles("amm", cases, [BangBang()] * 2, 0.3)):
        assert_same_result(r, s)
    assert sizes == []


@dataclass(frozen=True)
class _Smooth(TorqueDrive):
    """A torque the amm refuses (not piecewise linear): its build raises ValueError."""

    def torque(self, t):
        return 0.1 * np.sin(np.asarray(t, dtype=float))

    def breakpoints(self, t_end):
        return np.zeros(0)

    def to_dict(self):
        return {"type": "_Smooth"}


def test_a_failing_case_in_the_middle(table1):
    """A case that fails its checks returns its failed result (as simulate); a case that
    raises stands as a CaseFailure holding simulate's exception, and the others still run;
    with errors="raise" it is raised."""
    stiffening = table1.replace(payload_mass=0.05)     # README: valid until 0.685 s
    cases = [table1, stiffening, table1.replace(length=0.8), table1]
    drives = [BangBang(), BangBang(), _Smooth(), BangBang()]
    with pytest.warns(ValidityWarning, match=r"2 of 4 amm cases failed \(cases 1, 2; 1 of"):
        results = simulate_many("amm", cases, drives, 1.0)
    with pytest.warns(ValidityWarning):
        expected = simulate("amm", stiffening, BangBang(), 1.0)
    assert not results[1].success and results[1].valid_until == pytest.approx(0.685)
    assert_same_result(results[1], expected)
    failure = results[2]
    assert isinstance(failure, CaseFailure) and not failure.success and failure.index == 2
    with pytest.raises(ValueError, match="piecewise-linear") as raised:
        simulate("amm", cases[2], _Smooth(), 1.0)
    assert failure.message == f"ValueError: {raised.value}"
    with pytest.raises(ValueError, match="piecewise-linear"):
        failure.check()
    assert results[0].success and results[3].success
    assert_same_result(results[3], results[0])
    with pytest.raises(ValueError, match="piecewise-linear"):
        simulate_many("amm", cases, drives, 1.0, errors="raise")


# ------------------------------------------------------------------------------- bad input
def test_bad_input_is_refused_before_any_run(table1, batched):
    drive = BangBang()
    with pytest.raises(ValueError, match="params_list is empty"):
        simulate_many("amm", [], drive, 1.0)
    with pytest.raises(TypeError, match="params_list must be a list"):
        simulate_many("amm", table1, drive, 1.0)
    with pytest.raises(ValueError, match=r"drive_or_drives has 1 drives for 2 cases"):
        simulate_many("amm", [table1, table1], [drive], 1.0)
    with pytest.raises(ValueError, match="unknown model 'fem'; valid models: amm, cms, ancf"):
        simulate_many("fem", [table1], drive, 1.0)
    with pytest.raises(TypeError, match=r"params_list\[1\]: params must be a LinkParams"):
        simulate_many("amm", [table1, {"length": 0.9}], drive, 1.0)
    with pytest.raises(TypeError, match=r"drive_or_drives\[1\] \(case 1\): drive must be"):
        simulate_many("amm", [table1, table1], [drive, "bang"], 1.0)
    with pytest.raises(ValueError, match="t_end"):
        simulate_many("amm", [table1], drive, -1.0)
    with pytest.raises(ValueError, match="errors must be one of"):
        simulate_many("amm", [table1], drive, 1.0, errors="ignore")
    with pytest.raises(TypeError, match="AMMSettings has no field"):
        simulate_many("amm", [table1], drive, 1.0, settings={"n_mode": 3})
    assert batched == []          # nothing was integrated


def test_exported():
    assert flm_exu.simulate_many is simulate_many and "simulate_many" in flm_exu.__all__
    assert "CaseFailure" in flm_exu.__all__


def test_exudyn_models_loop(table1):
    """The Exudyn models run the cases one after another: the same results."""
    cases = [table1.replace(length=0.8), table1]
    settings = {"n_elements": 4}
    results = _many("ancf", cases, BangBang(), 0.05, settings)
    for r, s in zip(results, _singles("ancf", cases, [BangBang()] * 2, 0.05, settings)):
        assert_same_result(r, s)


# ------------------------------------------------------- the mode solve's one-point polish
def _random_problem(rng, i: int) -> BeamProblem:
    """A random beam with a tip body, by turns clamped, on a free hub, on a sprung joint."""
    common = dict(length=rng.uniform(0.3, 2.0), bending_stiffness=rng.uniform(0.5, 5.0),
                  mass_per_length=rng.uniform(0.05, 0.5), tip_mass=rng.uniform(0, 1),
                  tip_inertia=rng.uniform(0, 1e-3), tip_offset=rng.uniform(0, 0.1))
    if i % 3 == 0:
        return BeamProblem(root="clamped", **common)
    if i % 3 == 1:
        return BeamProblem(hub_inertia=rng.uniform(1e-4, 0.1), **common)
    return BeamProblem(hub_inertia=rng.uniform(1e-4, 0.1), joint_stiffness=rng.uniform(1, 500),
                       rotor_inertia=rng.uniform(1e-5, 1e-2), **common)


def test_point_determinant_is_the_array_one():
    """Brent's polish evaluates the frequency determinant at one point with
    beam_modes._point_determinant (and the mode's coefficients come from _point_matrix),
    which must be det(_boundary_matrix) (and the matrix) there bit for bit
    (the roots, and so every model's modes, are then unchanged): every root condition
    (clamped, free hub, joint spring), offset payloads, lam from 0.01 to 40."""
    rng = np.random.default_rng(7)
    for i in range(30):
        problem = _random_problem(rng, i)
        for lam in np.concatenate([rng.uniform(0.01, 3, 20), rng.uniform(3, 40, 40)]):
            matrix = _boundary_matrix(problem, np.float64(lam))
            assert np.array_equal(_point_matrix(problem, np.float64(lam)), matrix)
            full = float(np.linalg.det(matrix))
            assert _point_determinant(problem, float(lam)) == full, (problem, lam)


def test_presolved_roots_are_the_solved_ones():
    """beam_modes.presolve_roots (every bracket's polish in one lock-step Brent) leaves the
    roots each problem's own solve finds (scipy's brentq one bracket at a time), bit for
    bit: every root condition, 1 to 8 modes; and the solve uses them (nothing left)."""
    rng = np.random.default_rng(3)
    pairs = []
    for i in range(24):
        problem = _random_problem(rng, i)
        pairs.append((problem, 1 + i % 8))
    alone = [beam_modes._roots(problem, n) for problem, n in pairs]
    added = beam_modes.presolve_roots(pairs)
    assert sorted(map(id, added)) and len(added) == len(pairs)
    together = [beam_modes._roots(problem, n) for problem, n in pairs]
    assert beam_modes._PRESOLVED == {}
    for a, b in zip(alone, together):
        assert np.array_equal(a, b)
