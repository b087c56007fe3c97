"""Property-based tests: every model, over random valid parameters and drives.

Whatever valid system and drive it is given, a model returns one of two things:

- ``success=True`` with finite arrays over the whole run, an energy residual within the
  model's own bound (``settings.max_energy_residual`` of the peak input work) and, for the
  linear-in-deformation models ``amm`` and ``cms``, a tip deflection within
  ``settings.max_deflection`` × L;
- ``success=False`` with a message saying why, and the finite valid part before the failure.

Never NaN, inf or an out-of-range answer marked success, and never an exception for valid
input. The ranges cover what a user might try: links 0.2-10 m of any slenderness 20-1000,
E from polymers to steel, payloads up to 100 kg, torques 1e-3-100 N m, spin-ups to 50 rad/s.

CI time is bounded by few examples, short runs (0.3-1 s) and coarse settings (ANCF: 4
elements, a step on the 1 ms output grid that resolves the first mode; CMS: a few fixed
solids, so that the mode bases come from the cache after the first build). The ``slow``
versions draw more examples over longer runs.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings, strategies as st

from flm_exu import BangBang, LinkParams, SpinUp, simulate
from flm_exu.results import EnergyRecord, SimulationResult
from flm_exu.checks.validity import roundoff_energy

#: bounds when a model's settings do not carry them (the 1 % rule; CMS's default range)
DEFAULT_RESIDUAL = 0.01
DEFAULT_DEFLECTION = 0.15
OUTPUT_STEP = 1e-3          # s, the models' common output grid


# ------------------------------------------------------------------------------ strategies
def log_uniform(low: float, high: float):
    """Floats spread evenly in log10 between low and high (the scales span decades)."""
    return st.floats(math.log10(low), math.log10(high)).map(lambda x: 10.0 ** x)


@st.composite
def link_params(draw, geometry=None):
    """A valid LinkParams: geometry (or one given), material, hub, payload, joint, losses."""
    if geometry is None:
        length = draw(st.floats(0.2, 10.0))
        thickness = length / draw(log_uniform(20.0, 1000.0))      # slenderness L/t
        width = thickness * draw(log_uniform(1.0, 20.0))
        youngs_modulus = draw(log_uniform(1e9, 4e11))            # Pa: polymers to steel
        density = draw(st.floats(1000.0, 8000.0))                 # kg/m^3
        payload_mass = draw(st.one_of(st.just(0.0), st.floats(0.0, 100.0)))
    else:
        length, width, thickness, youngs_modulus, density, payload_mass = geometry
    spring = draw(st.booleans())
    hub_inertia = draw(st.one_of(st.just(0.0), log_uniform(1e-5, 0.1)))
    rotor_inertia = draw(log_uniform(1e-6, 1e-2)) if spring else draw(
        st.one_of(st.just(0.0), log_uniform(1e-6, 1e-2)))
    if spring:
        hub_inertia = max(hub_inertia, 1e-5)                        # > 0 with a spring
    friction = draw(st.one_of(st.just(0.0), log_uniform(1e-4, 0.5)))
    gear_ratio = draw(st.one_of(st.just(1.0), log_uniform(1.0, 100.0)))
    # a payload's own rotary inertia: up to that of a 5 cm radius solid disc (none on the
    # fixed CMS solids: it is part of their mode basis)
    payload_inertia = 0.0 if geometry else draw(st.floats(0.0, 1.25e-3)) * payload_mass
    return LinkParams(
        length=length, width=width, thickness=thickness, youngs_modulus=youngs_modulus,
        density=density, hub_inertia=hub_inertia, rotor_inertia=rotor_inertia,
        joint_stiffness=draw(log_uniform(10.0, 1e4)) if spring else None,
        gear_ratio=gear_ratio, payload_mass=payload_mass, payload_inertia=payload_inertia,
        friction_torque=friction,
        bearing_damping=draw(st.one_of(st.just(0.0), log_uniform(1e-5, 1e-2))),
        damping_ratio=draw(st.floats(0.0, 0.2)))


def _time(draw, low: float, high: float, grid: bool) -> float:
    """A time in [low, high] s; on the 1 ms output grid if ``grid`` (the Exudyn models'
    fixed steps must divide a prescribed motion's breakpoints; t_end may be any:
    a run off the step grid ends with one shorter step)."""
    if grid:
        return draw(st.integers(round(low / OUTPUT_STEP), round(high / OUTPUT_STEP))) \
            * OUTPUT_STEP
    return draw(st.floats(low, high))


@st.composite
def end_times(draw, low: float, high: float, grid: bool = False):
    return _time(draw, low, high, grid)


@st.composite
def drives(draw, t_end: float, grid: bool = False):
    """A bang-bang torque (1e-3-100 N m, either sign, random times) or a spin-up
    (0-50 rad/s, ramp 0.1-5 s)."""
    if draw(st.booleans()):
        times = sorted(_time(draw, 0.0, t_end, grid) for _ in range(3))
        amplitude = draw(log_uniform(1e-3, 100.0)) * draw(st.sampled_from([1.0, -1.0]))
        return BangBang(amplitude=amplitude, t_on=times[0], t_switch=times[1], t_off=times[2])
    return SpinUp(omega=draw(st.floats(0.0, 50.0)), t_ramp=_time(draw, 0.1, 5.0, grid))


# ------------------------------------------------------------------------------ the property
def _histories(result: SimulationResult) -> dict[str, np.ndarray]:
    arrays = {name: np.asarray(getattr(result, name)) for name in SimulationResult.SERIES}
    arrays["tip_position"] = np.asarray(result.tip_position)
    arrays.update({f"energy.{n}": np.asarray(getattr(result.energy, n))
                   for n in EnergyRecord.FIELDS})
    arrays.update({f"extra.{k}": np.asarray(v) for k, v in result.extra.items()
                   if np.ndim(v) and np.asarray(v).dtype.kind == "f"})
    # the link's shape and the sensors, where the model gives them
    for name in ("deflection", "root_strain", "tip_acceleration"):
        if getattr(result, name, None) is not None:
            arrays[name] = np.asarray(getattr(result, name))
    return arrays


def check_result(model: str, result: SimulationResult, t_end: float) -> None:
    """The two allowed outcomes (module docstring); an AssertionError says which rule broke."""
    assert isinstance(result, SimulationResult)
    n = len(result.t)
    arrays = _histories(result)
    for name, values in arrays.items():
        assert values.shape[:1] == (n,), f"{name}: {values.shape[:1]} samples, t has {n}"
        assert np.isfinite(values).all(), \
            f"{name} not finite (success={result.success}, message={result.message!r})"
    stations = getattr(result, "stations", None)
    if stations is not None:
        stations = np.asarray(stations)
        assert np.isfinite(stations).all() and stations.ndim == 1
        if result.deflection is not None and n:
            shape = np.asarray(result.deflection)
            assert shape.shape == (n, stations.size), \
                f"deflection {shape.shape}, expected {(n, stations.size)}"
            # the shape is clamped at the hub and ends at the tip deflection (round-off)
            scale = 1e-9 * (result.params.length + float(np.max(np.abs(shape))))
            assert np.max(np.abs(shape[:, 0])) <= scale, "the shape is not clamped at x = 0"
            if abs(stations[-1] - result.params.length) <= 1e-12 * result.params.length:
                assert np.max(np.abs(shape[:, -1] - result.tip_deflection)) <= scale, \
                    "the shape's last station is not the tip deflection"
    if not result.success:
        assert isinstance(result.message, str) and result.message.strip(), \
            "success=False without a message"
        return
    assert n >= 2, f"success with {n} samples"
    assert abs(result.t[-1] - t_end) <= OUTPUT_STEP + 1e-9 * t_end, \
        f"success but the run ends at t = {result.t[-1]:.6g} s, not t_end = {t_end:g} s"
    bound = getattr(result.settings, "max_energy_residual", DEFAULT_RESIDUAL)
    bound = DEFAULT_RESIDUAL if bound is None else bound
    scale = float(np.max(np.abs(result.energy.input_work), initial=0.0))
    residual = float(np.max(np.abs(result.energy_residual), initial=0.0))
    # the validity contract: the bound of the peak input work, or round-off's floor where
    # the input work is itself round-off (flm_exu.checks.validity.roundoff_energy; e.g. a SpinUp of
    # 1e-15 rad/s puts in 6e-32 J)
    allowed = max(bound * scale, roundoff_energy(result.params, len(result.t)))
    if scale > 0:
        assert residual <= allowed * (1 + 1e-9), (
            f"success with energy residual {residual / scale:.3g} of the peak input work "
            f"> {bound:g} (round-off floor {allowed:.3g} J)")
    if model in ("amm", "cms"):
        limit = getattr(result.settings, "max_deflection", DEFAULT_DEFLECTION)
        limit = DEFAULT_DEFLECTION if limit is None else limit
        peak = float(np.max(np.abs(result.tip_deflection)))
        assert peak <= limit * result.params.length * (1 + 1e-9), (
            f"success with tip deflection {peak:.3g} m > {limit:g} L = "
            f"{limit * result.params.length:.3g} m")


def first_frequency(params: LinkParams) -> float:
    """First flexible frequency [Hz] of the beam on the hub: what ANCF's step check uses."""
    from flm_exu.models.beam_modes import BeamProblem, solve_modes

    return float(solve_modes(BeamProblem.from_params(params, "hub"), 1).frequency_hz[0])


def ancf_settings(params: LinkParams) -> dict:
    """4 elements; dt on the output grid and below 1/25 of the first period (the model asks
    for at most 1/20 by default)."""
    period = 1.0 / first_frequency(params)
    k = max(1, math.ceil(OUTPUT_STEP / (period / 25)))
    return {"n_elements": 4, "dt": OUTPUT_STEP / k}


def run_and_check(model: str, params: LinkParams, drive, t_end: float, options=None):
    try:
        result = simulate(model, params, drive, t_end, options)
    except ValueError as refusal:
        # a fixed step too coarse for the link is refused before solving, with a dt the
        # model takes: the advice must work (and the run stay affordable to test)
        text = str(refusal)
        if "max_phase_error" not in text or model not in ("cms", "ancf"):
            raise
        dt = float(re.search(r"\(e\.g\. ([0-9.e+-]+) s", text).group(1))
        assume(t_end / dt <= 20_000)
        result = simulate(model, params, drive, t_end, dict(options or {}, dt=dt))
    check_result(model, result, t_end)
    return result


class _Fixed:
    """Stands in for ``st.data()`` in an explicit ``@example``: draws return given values."""

    def __init__(self, *values):
        self.values = list(values)

    def draw(self, strategy, label=None):
        return self.values.pop(0)


PROPERTY = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                      HealthCheck.filter_too_much],
                derandomize=True, database=None, print_blob=True)


# ------------------------------------------------------------------------------ AMM
@settings(max_examples=40, **PROPERTY)
@given(data=st.data(), t_end=end_times(0.3, 1.0))
def test_amm_success_is_valid_or_failure_says_why(data, t_end):
    params = data.draw(link_params(), label="params")
    drive = data.draw(drives(t_end), label="drive")
    run_and_check("amm", params, drive, t_end)


@pytest.mark.slow
@settings(max_examples=300, **PROPERTY)
@given(data=st.data(), t_end=end_times(0.3, 3.0))
def test_amm_property_slow(data, t_end):
    params = data.draw(link_params(), label="params")
    drive = data.draw(drives(t_end), label="drive")
    run_and_check("amm", params, drive, t_end)


# ------------------------------------------------------------------------------ ANCF
def _ancf_case(data, t_end):
    params = data.draw(link_params(), label="params")
    # keep the run affordable: at most ~20k steps of the 4-element cable
    options = ancf_settings(params)
    assume(t_end / options["dt"] <= 20_000)
    drive = data.draw(drives(t_end, grid=True), label="drive")
    run_and_check("ancf", params, drive, t_end, options)


@settings(max_examples=12, **PROPERTY)
@given(data=st.data(), t_end=end_times(0.3, 0.5))
def test_ancf_success_is_valid_or_failure_says_why(data, t_end):
    _ancf_case(data, t_end)


@pytest.mark.slow
@settings(max_examples=60, **PROPERTY)
@given(data=st.data(), t_end=end_times(0.3, 1.0))
def test_ancf_property_slow(data, t_end):
    _ancf_case(data, t_end)


# ------------------------------------------------------------------------------ CMS
#: solids whose mode bases are built once and then cached (each new one meshes for ~1 s):
#: (length, width, thickness, E, rho, payload mass)
CMS_GEOMETRIES = [
    (0.9, 0.019, 0.0032, 71e9, 2710.0, 0.0),       # the paper's link
    (0.9, 0.019, 0.0032, 71e9, 2710.0, 0.5),       # ... with a payload
    (0.3, 0.010, 0.0030, 210e9, 7850.0, 0.0),      # short steel strip
    (2.0, 0.040, 0.0080, 71e9, 2710.0, 2.0),       # long aluminium link with a payload
]


def _cms_case(data, t_end, random_solid=False):
    if random_solid:            # every example meshes and reduces a new solid (1-15 s each)
        params = data.draw(link_params(), label="params")
    else:
        geometry = data.draw(st.sampled_from(CMS_GEOMETRIES), label="geometry")
        params = data.draw(link_params(geometry), label="params")
    drive = data.draw(drives(t_end, grid=True), label="drive")
    run_and_check("cms", params, drive, t_end)


@settings(max_examples=8, **PROPERTY)
@example(data=_Fixed((0.5, 0.002, 0.002, 71e9, 2710.0, 0.0),
                     LinkParams(length=0.5, width=0.002, thickness=0.002, youngs_modulus=71e9,
                                density=2710.0), BangBang()), t_end=0.3)
@given(data=st.data(), t_end=end_times(0.3, 0.5))
def test_cms_success_is_valid_or_failure_says_why(data, t_end):
    """The explicit example: a square section, 0.5 m x 2 x 2 mm (found by the random-solid
    test: RuntimeError "only 3 in-plane modes among 240 clamped modes"; its degenerate
    bending pairs are now separated, tests/test_cms.py::test_square_sections_*)."""
    _cms_case(data, t_end)


@pytest.mark.slow
@settings(max_examples=40, **PROPERTY)
@given(data=st.data(), t_end=end_times(0.3, 1.0))
def test_cms_property_slow(data, t_end):
    _cms_case(data, t_end)


@pytest.mark.slow
@settings(max_examples=20, **PROPERTY)
@example(data=_Fixed(LinkParams(length=9.0, width=0.1, thickness=0.1, youngs_modulus=71e9,
                                density=2710.0), BangBang()), t_end=0.3)
@given(data=st.data(), t_end=end_times(0.3, 0.5))
def test_cms_property_random_solids_slow(data, t_end):
    """Random solids too. The explicit example: a 9 m link of 0.1 x 0.1 m section, whose
    default mesh size L/90 equals the section (found by this test: RuntimeError "only 0
    in-plane modes among 240 clamped modes": its square section's bending pairs are
    degenerate; a coarse CI version is tests/test_cms.py::test_square_sections_*)."""
    _cms_case(data, t_end, random_solid=True)


# ------------------------------------------------------------------------------ rest stays rest
def _at_rest(model, params, drive, t_end, options=None):
    """No input: the link stays at rest, and the run succeeds (there is nothing to fail)."""
    result = run_and_check(model, params, drive, t_end, options)
    assert result.success, f"{model} at rest without input failed: {result.message}"
    length = params.length
    assert float(np.max(np.abs(result.hub_angle))) <= 1e-9, "the hub moved without input"
    assert float(np.max(np.abs(result.tip_deflection))) <= 1e-9 * length, \
        "the tip moved without input"


ZERO_DRIVES = st.sampled_from([BangBang(amplitude=0.0), SpinUp(omega=0.0, t_ramp=0.1)])


@settings(max_examples=10, **PROPERTY)
@given(data=st.data(), model=st.sampled_from(["amm", "ancf", "cms"]))
def test_no_input_stays_at_rest(data, model):
    t_end = 0.2
    if model == "cms":
        params = data.draw(link_params(data.draw(st.sampled_from(CMS_GEOMETRIES))))
    else:
        params = data.draw(link_params(), label="params")
    options = ancf_settings(params) if model == "ancf" else None
    assume(options is None or t_end / options["dt"] <= 20_000)
    _at_rest(model, params, data.draw(ZERO_DRIVES, label="drive"), t_end, options)


@pytest.mark.parametrize("model", ["amm", "ancf"])
def test_long_heavy_link_at_rest(model):
    """Found exploring the property above: ANCF's Newton failed in its first step on a 9 m
    aluminium link of 0.1 x 0.1 m section (244 kg) with no input at all, at its default
    settings (its tolerance floor was below the residual's round-off; fixed, ~1 s: in CI)."""
    params = LinkParams(length=9.0, width=0.1, thickness=0.1, youngs_modulus=71e9,
                        density=2710.0)
    _at_rest(model, params, BangBang(amplitude=0.0), 1.0)
