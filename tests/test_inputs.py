"""User input of LinkParams and the drives.

The section rule (derived vs pinned A and I), the A/I-only constructor, numpy scalars, every
drive field named in its error, and values that would overflow or underflow the derived
quantities refused before anything is computed.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import flm_exu
from flm_exu import BangBang, CallableMotion, LinkParams, SpinUp, TabulatedTorque
from flm_exu.drives import drive_from_dict

# Table I of the paper (models/paper_table1.toml): E, rho, L and the hub inertia.
E, RHO, L, J_HUB = 71e9, 2710.0, 0.9, 5.8598e-4


def f1_frequency_equation(area: float, second_moment: float) -> float:
    """First flexible frequency [Hz] of the hub-beam, independent of the package.

    docs/design.md's frequency equation for a beam clamped to a free hub of inertia I_h:
    (I_h b^3/rho A)(1 + cos bL cosh bL) + (sin bL cosh bL - cos bL sinh bL) = 0,
    omega = b^2 sqrt(EI/rho A). Root bracketed on a fine grid, then brentq to 1e-14.
    """
    def g(b):
        c, ch, s, sh = np.cos(b * L), np.cosh(b * L), np.sin(b * L), np.sinh(b * L)
        return J_HUB * b**3 / (RHO * area) * (1 + c * ch) + (s * ch - c * sh)

    grid = np.linspace(0.5 / L, 6.0 / L, 4000)
    vals = g(grid)
    i = int(np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0][0])
    beta = brentq(g, grid[i], grid[i + 1], xtol=1e-14)
    return beta**2 * math.sqrt(E * second_moment / (RHO * area)) / (2 * math.pi)


@pytest.fixture(scope="module")
def table1():
    return LinkParams.from_preset("paper_table1")


# ------------------------------------------------------------------ the section rule
def test_thicker_rectangle_rederives_pinned_moment_on_request(table1):
    q = table1.replace(thickness=0.0064, second_moment=None)
    assert q.area == pytest.approx(0.019 * 0.0064, rel=1e-12)
    assert q.second_moment == pytest.approx(0.019 * 0.0064**3 / 12, rel=1e-12)
    f1 = flm_exu.natural_frequencies("amm", q, n=1)[0]
    reference = f1_frequency_equation(0.019 * 0.0064, 0.019 * 0.0064**3 / 12)
    assert reference == pytest.approx(27.6265, abs=1e-4)       # "about 27.6 Hz", a user said
    # the AMM's shapes are the exact modes of this boundary-value problem: only root-finding
    # round-off separates them (measured 1e-10 relative)
    assert f1 == pytest.approx(reference, rel=1e-7)
    # Euler-Bernoulli scaling: sqrt(EI/rho A) ~ t, so the doubled thickness at least doubles
    # f1 of the 3.2 mm rectangle (more, since the hub is relatively lighter: 2.076)
    f1_thin = f1_frequency_equation(0.019 * 0.0032, 0.019 * 0.0032**3 / 12)
    assert 2.0 < f1 / f1_thin < 2.1
    # what the stale I gave (9.83 Hz): far off
    assert f1_frequency_equation(0.019 * 0.0064, 5.253e-11) == pytest.approx(9.83, abs=0.01)


def test_changing_a_dimension_of_a_pinned_section_is_refused(table1):
    with pytest.raises(ValueError) as info:
        table1.replace(thickness=0.0064)
    text = str(info.value)
    assert "second_moment" in text and "None" in text and "area" not in text.split(";")[0]
    # a given value is kept as given (the beam models use it; the CMS solid is its rectangle)
    kept = table1.replace(thickness=0.0064, second_moment=4.2e-10)
    assert kept.second_moment == 4.2e-10 and kept.area == pytest.approx(0.019 * 0.0064)
    # unchanged dimensions are no change
    assert table1.replace(thickness=0.0032, payload_mass=0.1).second_moment == 5.253e-11
    # a pinned area is named as well
    pinned_area = LinkParams(length=L, width=0.02, thickness=0.003, youngs_modulus=E,
                             density=RHO, area=5e-5)
    with pytest.raises(ValueError, match=r"area = 5e-05 m\^2"):
        pinned_area.replace(width=0.03)
    assert pinned_area.replace(width=0.03, area=None).area == pytest.approx(0.03 * 0.003)


def test_rectangular_links_follow_their_dimensions():
    lsdyna = LinkParams.from_preset("paper_lsdyna")   # A and I derived from 32 x 3.2 mm
    q = lsdyna.replace(thickness=0.0064)
    assert q.section_rectangle == pytest.approx((0.032, 0.0064), rel=1e-12)
    assert flm_exu.natural_frequencies("amm", q, n=1)[0] == pytest.approx(
        f1_frequency_equation(0.032 * 0.0064, 0.032 * 0.0064**3 / 12), rel=1e-7)


def test_section_rectangle_of_replaced_links(table1):
    # CMS meshes section_rectangle: after the re-derivation it is the 19 x 6.4 mm rectangle,
    # not the 53 x 2.3 mm strip of the stale I
    q = table1.replace(thickness=0.0064, second_moment=None)
    assert q.section_rectangle == pytest.approx((0.019, 0.0064), rel=1e-12)
    # with A and I given, it is the rectangle that has them (one rule for every model)
    kept = table1.replace(thickness=0.0064, second_moment=4.2e-10)
    w, t = kept.section_rectangle
    assert w * t == pytest.approx(kept.area, rel=1e-12)
    assert w * t**3 / 12 == pytest.approx(4.2e-10, rel=1e-12)


def test_area_and_second_moment_without_dimensions(table1):
    p = LinkParams(length=L, youngs_modulus=E, density=RHO, area=table1.area,
                   second_moment=table1.second_moment, hub_inertia=J_HUB)
    assert (p.width, p.thickness) == pytest.approx(table1.section_rectangle, rel=1e-12)
    assert p.area == table1.area and p.second_moment == table1.second_moment and p.is_rectangle
    # the beam models see the same A and I: docs/design.md's 13.391 Hz (Table I's I)
    assert flm_exu.natural_frequencies("amm", p, n=1)[0] == pytest.approx(13.391, abs=5e-4)
    # its section is now a rectangle: a new thickness re-derives A and I
    q = p.replace(thickness=0.004)
    assert q.second_moment == pytest.approx(p.width * 0.004**3 / 12, rel=1e-12)
    assert hash(p) != hash(q) and LinkParams.from_dict(p.to_dict()) == p
    with pytest.raises(AttributeError):
        p.area = 1.0
    with pytest.raises(TypeError, match="thickness is missing"):
        LinkParams(length=L, width=0.02, youngs_modulus=E, density=RHO, area=1e-4,
                   second_moment=1e-10)
    with pytest.raises(TypeError, match="second_moment"):
        LinkParams(length=L, youngs_modulus=E, density=RHO, area=1e-4)
    with pytest.raises(TypeError, match="youngs_modulus is required"):
        LinkParams(length=L, width=0.02, thickness=0.003, density=RHO)


# ------------------------------------------------------------------ numpy scalars
@pytest.mark.parametrize("kind", [np.float32, np.float64, np.int64])
def test_numpy_scalars_are_numbers_in_link_params(kind):
    # values float32 holds exactly
    values = dict(length=2, width=1, thickness=1, youngs_modulus=2**36, density=2700,
                  hub_inertia=1, payload_mass=3, gear_ratio=2)
    p = LinkParams(**{k: kind(v) for k, v in values.items()})
    assert p == LinkParams(**values)
    assert all(type(v) in (float, type(None)) for v in p.to_dict().values())


@pytest.mark.parametrize("kind", [np.float32, np.int64])
def test_numpy_scalars_are_numbers_in_drives(kind):
    assert BangBang(kind(1), kind(0), kind(1), kind(2)) == BangBang(1.0, 0.0, 1.0, 2.0)
    assert SpinUp(kind(3), kind(1)) == SpinUp(3.0, 1.0)
    assert TabulatedTorque(times=np.array([0, 1, 2], dtype=kind),
                           torques=[kind(1), kind(2), kind(0)]).times == (0.0, 1.0, 2.0)
    motion = CallableMotion(math.sin, math.cos, math.sin, breaks=(kind(1),))
    assert motion.breaks == (1.0,) and type(motion.breaks[0]) is float


@pytest.mark.parametrize("make, name, error", [
    (lambda: BangBang(amplitude="0.3"), "BangBang.amplitude", TypeError),
    (lambda: BangBang(amplitude=True), "BangBang.amplitude", TypeError),
    (lambda: BangBang(amplitude=math.nan), "BangBang.amplitude", ValueError),
    (lambda: BangBang(amplitude=1e300), "BangBang.amplitude", ValueError),
    (lambda: BangBang(t_on=-0.1), "BangBang.t_on", ValueError),
    (lambda: BangBang(t_switch=math.inf), "BangBang.t_switch", ValueError),
    (lambda: BangBang(t_off=None), "BangBang.t_off", TypeError),
    (lambda: TabulatedTorque(times=("a", "b"), torques=(1, 2)), "TabulatedTorque.times",
     TypeError),
    (lambda: TabulatedTorque(times=(0, 1), torques=(1, math.inf)), "TabulatedTorque.torques",
     ValueError),
    (lambda: TabulatedTorque(times=(0, True), torques=(1, 2)), "TabulatedTorque.times",
     TypeError),
    (lambda: TabulatedTorque(times=0.5, torques=(1, 2)), "TabulatedTorque.times", TypeError),
    (lambda: TabulatedTorque(times=(0, 1), torques="ab"), "TabulatedTorque.torques", TypeError),
    (lambda: TabulatedTorque(times=(0, 1), torques=(1,)), "TabulatedTorque.times", ValueError),
    (lambda: TabulatedTorque(times=(1, 0), torques=(1, 2)), "TabulatedTorque.times",
     ValueError),
    (lambda: SpinUp(omega=1e300), "SpinUp.omega", ValueError),
    (lambda: SpinUp(omega="4"), "SpinUp.omega", TypeError),
    (lambda: SpinUp(t_ramp=0.0), "SpinUp.t_ramp", ValueError),
    (lambda: SpinUp(t_ramp=math.nan), "SpinUp.t_ramp", ValueError),
    (lambda: CallableMotion(math.sin, math.cos, math.sin, breaks=(math.nan,)),
     "CallableMotion.breaks", ValueError),
    (lambda: CallableMotion(math.sin, math.cos, math.sin, breaks=("x",)),
     "CallableMotion.breaks", TypeError),
    (lambda: CallableMotion(math.sin, math.cos, math.sin, breaks=0.5),
     "CallableMotion.breaks", TypeError),
    (lambda: CallableMotion(math.sin, math.cos, math.sin, label=3), "CallableMotion.label",
     TypeError),
    (lambda: CallableMotion(math.sin, 1.0, math.sin), "CallableMotion.rate_fn", TypeError),
    (lambda: drive_from_dict({"type": "SpinUp", "omgea": 1.0}), "SpinUp has no field",
     TypeError),
])
def test_every_drive_field_is_checked_and_named(make, name, error):
    with pytest.raises(error) as info:
        make()
    assert name in str(info.value)


def test_drive_bound_is_1e100():
    # finite and |value| < 1e100 (drives.py docstrings): 1e99 is still a number
    assert BangBang(amplitude=-1e99).amplitude == -1e99 and SpinUp(omega=1e99).omega == 1e99
    with pytest.raises(ValueError, match=r"\(-1e\+100, 1e\+100\)"):
        BangBang(amplitude=-1e100)


# ------------------------------------------------------------------ overflow
@pytest.mark.parametrize("preset, changes, named", [
    ("paper_table1", {"length": 1e300}, ["length"]),            # L^3 overflowed
    ("paper_table1", {"length": 1e-300}, ["length"]),           # L^4 underflows
    ("paper_lsdyna", {"thickness": 1e-300}, ["thickness"]),     # w t^3/12 underflows to 0
    ("paper_lsdyna", {"width": 1e200, "thickness": 1e200}, ["width", "thickness"]),
    ("paper_table1", {"youngs_modulus": 1e-300}, ["youngs_modulus"]),
    ("paper_table1", {"density": 1e-310}, ["density"]),           # subnormal: rho A is 0
    ("paper_table1", {"area": 1e-320}, ["area"]),               # subnormal: t = sqrt(12I/A)
    ("paper_table1", {"gear_ratio": 1e200}, ["gear_ratio"]),    # G^2 overflows, even I_r = 0
    ("paper_table1", {"payload_mass": 1e300, "length": 1e5}, ["payload_mass", "length"]),
])
def test_overflowing_parameters_are_refused_naming_the_field(preset, changes, named):
    base = LinkParams.from_preset(preset)
    # the same through the constructor, with the section derived from the dimensions
    fresh = {**base.to_dict(), "area": None, "second_moment": None, **changes}
    for build in (lambda: base.replace(**changes), lambda: LinkParams(**fresh)):
        with pytest.raises(ValueError) as info:    # never an OverflowError
            build()
        text = str(info.value)
        assert all(f"LinkParams.{name}" in text for name in named)
        assert "sane range" in text and ("overflow" in text or "underflow" in text)


_log_uniform = st.floats(-250.0, 250.0).map(lambda e: 10.0 ** e)


@settings(max_examples=200, deadline=None)
@given(length=_log_uniform, width=_log_uniform, thickness=_log_uniform,
       youngs_modulus=_log_uniform, density=_log_uniform, hub_inertia=_log_uniform,
       payload_mass=_log_uniform)
def test_accepted_parameters_have_finite_derived_quantities(**values):
    try:
        p = LinkParams(**values)
    except ValueError as exc:
        assert "LinkParams." in str(exc) and "sane range" in str(exc)
        return
    derived = [p.area, p.second_moment, *p.section_rectangle, p.mass_per_length,
               p.bending_stiffness, p.axial_stiffness, p.link_mass, p.link_inertia,
               p.rigid_inertia, math.sqrt(p.bending_stiffness
                                          / (p.mass_per_length * p.length**4))]
    assert all(math.isfinite(x) and x > 0 for x in derived)


# ------------------------------------------------------------------ files and dicts
@pytest.mark.parametrize("text, error, words", [
    ("[params]\nlength = 0.9\nwidth = \n", ValueError, "not a valid TOML"),
    ("[params]\nlength = \"0.9\"\nwidth = 0.02\nthickness = 0.003\nyoungs_modulus = 7e10\n"
     "density = 2700\n", TypeError, "LinkParams.length"),
    ("params = 3\n", ValueError, "'params' must be a table"),
    ("[params]\nlength = 0.9\nwidth = 0.02\nthickness = 0.003\nyoungs_modulus = 7e10\n"
     "density = 2700\njoint_stiffness = \"soft\"\n", ValueError, "joint_stiffness"),
    ("[params]\nlength = 0.9\nwidth = 0.02\nyoungs_modulus = 7e10\ndensity = 2700\n", TypeError,
     "LinkParams.thickness is missing"),
    ("[params]\nlength = 1e300\nwidth = 0.02\nthickness = 0.003\nyoungs_modulus = 7e10\n"
     "density = 2700\n", ValueError, "LinkParams.length"),
])
def test_preset_errors_name_the_file(tmp_path, text, error, words):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(error) as info:
        LinkParams.from_preset(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_from_dict_names_the_field(table1):
    data = {**table1.to_dict(), "density": "2710"}
    with pytest.raises(TypeError, match="LinkParams.density"):
        LinkParams.from_dict(data)
    with pytest.raises(TypeError, match="LinkParams.joint_stiffness"):
        LinkParams.from_dict({**table1.to_dict(), "joint_stiffness": "rigid"})
    with pytest.raises(TypeError, match="needs a dict"):
        LinkParams.from_dict([("length", 0.9)])
    with pytest.raises(TypeError, match="length is required"):
        LinkParams.from_dict({"width": 0.02})


# ----------------------------------------------------------------- drives of the user's own
class _Step(flm_exu.TorqueDrive):
    """A plain (not dataclass) torque step of ``amplitude`` [N m] until 0.1 s."""

    piecewise_linear = True

    def __init__(self, amplitude):
        self.amplitude = amplitude

    def torque(self, t):
        u = np.where(np.asarray(t, float) < 0.1, self.amplitude, 0.0)
        return float(u) if u.ndim == 0 else u

    def breakpoints(self, t_end):
        return np.array([0.1])


def test_a_drive_the_result_cannot_record_is_refused_before_the_run(table1, monkeypatch):
    import flm_exu.models.amm.model as amm_model

    def never(*args):
        raise AssertionError("the solver ran")

    monkeypatch.setattr(amm_model.AMM, "build", never)
    with pytest.raises(TypeError, match=r"_Step is not a dataclass: make it a "
                                        r"@dataclass\(frozen=True\).*or give it a to_dict"):
        flm_exu.simulate("amm", table1, _Step(0.2), 0.2)


def test_a_mutable_drive_changed_between_runs_is_run_as_it_is_now(table1):
    """The AMM remembers the time grid and torque table of frozen (value-hashed) drives
    only: a drive hashed by identity may change between runs."""
    class Recorded(_Step):
        def to_dict(self):
            return {"type": "Recorded", "amplitude": self.amplitude}

    drive = Recorded(0.2)
    first = flm_exu.simulate("amm", table1, drive, 0.3)
    drive.amplitude = 0.4
    second = flm_exu.simulate("amm", table1, drive, 0.3)
    fresh = flm_exu.simulate("amm", table1, Recorded(0.4), 0.3)
    assert np.max(second.hub_torque) == 0.4 and second.drive["amplitude"] == 0.4
    np.testing.assert_array_equal(second.hub_angle, fresh.hub_angle)
    # linear in the torque (the hub turns by 0.12 rad: stiffening of second order only)
    assert second.hub_angle[-1] == pytest.approx(2 * first.hub_angle[-1], rel=1e-2)
