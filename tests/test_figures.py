"""The link's shape and the sensors in the result; animation and shape figures.

The models fill ``stations``/``deflection``/``root_strain``/``tip_acceleration`` themselves
(later); here a 2-mode AMM result gets its shape from its own modal coordinates and mode
shapes, v(x, t) = sum_i q_i(t) v_i(x) in the hub frame, which is what the AMM will report.
"""

import dataclasses

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, SimulationResult, default_stations, simulate
from flm_exu.models.beam_modes import BeamProblem, solve_modes
from flm_exu.results import ResultFileError
from flm_exu.checks.validity import ValidityLimits, finalize

P = LinkParams.from_preset("paper_table1").replace(payload_mass=0.05)
#: these tests are about the figures, not the linear models' validity: with the 0.05 kg payload
#: the AMM's estimated stiffening error (0.10 of the tip peak) is at its default bound
UNCHECKED = {"max_stiffening_error": None}


def _with_shape(result, n_x=21):
    """The result with the AMM's shape, and made-up sensors (distinct, finite histories)."""
    x = default_stations(result.params.length, n_x)
    modes = solve_modes(BeamProblem.from_params(result.params, root="hub"), 2)
    v = result.extra["modal_coordinates"] @ modes.frame_shape(x)
    t = result.t
    return dataclasses.replace(result, stations=x, deflection=v, root_strain=1e-4 * np.sin(t),
                               tip_acceleration=np.cos(t))


@pytest.fixture(scope="module")
def shaped():
    r = simulate("amm", P, BangBang(), 1.0, {"n_modes": 2, "shapes": "hub",
                                              **UNCHECKED}).check()
    return _with_shape(r)


# ------------------------------------------------------------------ the fields themselves
def test_default_stations():
    x = default_stations(0.9)
    assert x.shape == (21,) and x[0] == 0.0 and x[-1] == 0.9
    assert np.allclose(np.diff(x), 0.045)
    assert default_stations(2.0, n=5).tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    with pytest.raises(ValueError, match="default_stations.n"):
        default_stations(1.0, 1)
    with pytest.raises(TypeError, match="default_stations.n"):
        default_stations(1.0, True)
    with pytest.raises(ValueError, match="default_stations.length"):
        default_stations(0.0)


def test_amm_shape_helper_is_consistent(shaped):
    """The test's shape: clamp at rest, last station = the model's own tip deflection."""
    assert np.max(np.abs(shaped.deflection[:, 0])) < 1e-12 * P.length   # round-off
    np.testing.assert_allclose(shaped.deflection[:, -1], shaped.tip_deflection,
                               atol=1e-12 * P.length)


def test_fields_are_optional_and_not_in_extra():
    r = simulate("amm", P, BangBang(), 0.05, UNCHECKED)
    assert "stations" not in r.extra and "deflection" not in r.extra
    plain = dataclasses.replace(r, stations=None, deflection=None, root_strain=None,
                                tip_acceleration=None)
    assert plain.stations is None and plain.deflection is None


def test_round_trip_of_shape_and_sensors(shaped, tmp_path):
    back = SimulationResult.load(shaped.save(tmp_path / "shaped.npz"))
    for name in SimulationResult.OPTIONAL:
        np.testing.assert_array_equal(getattr(back, name), getattr(shaped, name))
    plain = dataclasses.replace(shaped, stations=None, deflection=None, root_strain=None,
                                tip_acceleration=None)
    again = SimulationResult.load(plain.save(tmp_path / "plain.npz"))
    assert all(getattr(again, name) is None for name in SimulationResult.OPTIONAL)


def test_dataframe_has_the_sensors_not_the_shape(shaped):
    frame = shaped.to_dataframe()
    np.testing.assert_array_equal(frame["root_strain"], shaped.root_strain)
    np.testing.assert_array_equal(frame["tip_acceleration"], shaped.tip_acceleration)
    assert not any(c.startswith(("deflection", "stations")) for c in frame.columns)
    plain = dataclasses.replace(shaped, root_strain=None, tip_acceleration=None)
    assert "root_strain" not in plain.to_dataframe().columns


@pytest.mark.parametrize("change, words", [
    (dict(deflection=lambda r: r.deflection[:, :-1]), "'deflection' has shape"),
    (dict(deflection=lambda r: r.deflection[:-1]), "'deflection' has shape"),
    (dict(stations=lambda r: r.stations[::-1].copy()), "strictly increasing"),
    (dict(root_strain=lambda r: r.root_strain[:-1]), "'root_strain' has shape"),
    (dict(tip_acceleration=lambda r: np.zeros((len(r.t), 2))), "'tip_acceleration' has shape"),
])
def test_inconsistent_shapes_are_refused(shaped, tmp_path, change, words):
    """At construction (ValueError) and in a file (ResultFileError naming the file)."""
    (name, make), = change.items()
    with pytest.raises(ValueError, match=words):
        dataclasses.replace(shaped, **{name: make(shaped)})
    path = shaped.save(tmp_path / "good.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[name] = make(shaped)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ResultFileError, match=words) as info:
        SimulationResult.load(tmp_path / "bad.npz")
    assert "bad.npz" in str(info.value)


def test_shape_without_stations_is_refused(shaped, tmp_path):
    with pytest.raises(ValueError, match="given together"):
        dataclasses.replace(shaped, stations=None)
    path = shaped.save(tmp_path / "good.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "stations"}
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ResultFileError, match="given together"):
        SimulationResult.load(tmp_path / "bad.npz")


def _limits(max_deflection):
    return ValidityLimits(max_deflection=max_deflection, max_energy_residual=0.01,
                          owner="Test", range_advice="-", residual_advice="-",
                          divergence_advice="-")


def test_truncation_cuts_shape_and_sensors(shaped):
    """A run cut at the first sample beyond the range keeps shape and sensors in step with t;
    the stations (positions, not a history) stay."""
    r = dataclasses.replace(shaped)
    finalize(r, _limits(0.02))      # peak tip 0.045 m > 0.02 * 0.9 m: cut
    n = len(r.t)
    assert not r.success and 0 < n < len(shaped.t)
    assert r.deflection.shape == (n, 21) and r.stations.shape == (21,)
    assert r.root_strain.shape == r.tip_acceleration.shape == (n,)
    np.testing.assert_array_equal(r.deflection, shaped.deflection[:n])


def test_a_nan_in_a_sensor_cuts_the_result(shaped):
    r = dataclasses.replace(shaped, root_strain=shaped.root_strain.copy())
    r.root_strain[300] = np.nan
    finalize(r, _limits(None))
    assert not r.success and len(r.t) == 300 and "not finite" in r.message
    assert r.deflection.shape == (300, 21)


# ------------------------------------------------------------------ animation and figures
def test_animate_writes_a_gif(shaped, tmp_path):
    from PIL import Image

    path = shaped.animate(tmp_path / "link.gif", max_frames=20, dpi=40, figsize=(4, 4))
    with Image.open(path) as image:
        assert image.format == "GIF" and image.n_frames == 20
        assert image.size == (160, 160)
        frames = []
        for k in (0, 19):
            image.seek(k)
            frames.append(np.asarray(image.convert("RGB"), float))
    assert np.abs(frames[0] - frames[1]).mean() > 0.5    # the link moved


def test_animate_html_and_notebook_object(shaped, tmp_path):
    path = shaped.animate(tmp_path / "link.html", max_frames=20, dpi=40, figsize=(4, 4))
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") and "<script>" in text
    assert text.count("iVBORw0KGgo") == 20 + 1    # PNG signature: 20 frames + the first shown
    anim = shaped.animate(max_frames=10, dpi=30, figsize=(3, 3))
    html = anim._repr_html_()
    assert "<script>" in html and html.count("iVBORw0KGgo") == 10 + 1
    assert anim.n_frames == 10 and anim.times[0] == 0.0 and anim.times[-1] == shaped.t[-1]


def test_default_scale_shows_the_peak_as_a_tenth_of_the_length(shaped):
    from flm_exu.figures import default_scale

    peak = np.max(np.abs(shaped.deflection))          # 0.045 m of L = 0.9 m
    scale = default_scale(shaped)
    assert 0.04 * P.length <= scale * peak <= 0.1 * P.length   # 1-2-5 rounding, downwards
    assert scale >= 1.0
    assert shaped.animate(max_frames=2, dpi=20).scale == scale
    assert shaped.animate(max_frames=2, dpi=20, scale=7).scale == 7.0


def test_animate_draws_the_link_where_it_is(shaped):
    """The drawn link at the last frame is R(θ) (x, scale v(x)) of the last sample."""
    anim = shaped.animate(max_frames=5, dpi=20, scale=3.0)
    for _ in anim.frames():
        pass
    link = anim._artists[0]
    theta, v = shaped.hub_angle[-1], 3.0 * shaped.deflection[-1]
    x = shaped.stations
    np.testing.assert_allclose(link.get_xdata(), np.cos(theta) * x - np.sin(theta) * v)
    np.testing.assert_allclose(link.get_ydata(), np.sin(theta) * x + np.cos(theta) * v)


def test_animate_without_a_shape_draws_the_chord(shaped, tmp_path):
    plain = dataclasses.replace(shaped, stations=None, deflection=None)
    anim = plain.animate(max_frames=3, dpi=20)
    assert "straight chord" in anim.figure.axes[0].get_title()
    assert len(anim._artists[0].get_xdata()) == 2


def test_animate_refuses_unknown_suffix_and_missing_ffmpeg(shaped, tmp_path, monkeypatch):
    import shutil
    import sys

    with pytest.raises(ValueError, match=r"\.gif.*\.mp4.*\.html"):
        shaped.animate(tmp_path / "link.avi", max_frames=2, dpi=20)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)      # import fails
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="pip install imageio-ffmpeg"):
        shaped.animate(tmp_path / "link.mp4", max_frames=2, dpi=20)
    assert not (tmp_path / "link.mp4").exists()


def test_animate_mp4_where_ffmpeg_exists(shaped, tmp_path):
    from flm_exu.figures.animation import _ffmpeg_executable

    try:
        _ffmpeg_executable()
    except RuntimeError:
        pytest.skip("no ffmpeg here (pip install imageio-ffmpeg)")
    path = shaped.animate(tmp_path / "link.mp4", max_frames=10, dpi=40, figsize=(4, 4))
    assert path.stat().st_size > 1000 and b"ftyp" in path.read_bytes()[:64]


def test_plot_shapes_writes_a_png(shaped, tmp_path):
    fig = shaped.plot_shapes([0.25, 0.55, 1.0], tmp_path / "shapes.png")
    assert (tmp_path / "shapes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "t = 0.25 s", "t = 0.55 s", "t = 1 s"]
    assert "[mm]" in ax.get_ylabel() and "[m]" in ax.get_xlabel()
    last = ax.get_lines()[2].get_ydata()
    np.testing.assert_allclose(last, 1e3 * shaped.deflection[-1])   # mm at t = 1 s
    with pytest.raises(ValueError, match="within the result's span"):
        shaped.plot_shapes([2.0])
    with pytest.raises(ValueError, match="no link shape"):
        dataclasses.replace(shaped, stations=None, deflection=None).plot_shapes([0.5])


def test_mode_shapes_of_the_amm(tmp_path):
    """Table I hub, no payload: first modes 13.391 and 35.316 Hz (docs/design.md reference); in the
    hub frame the clamp does not move, and each shape peaks at 1 with the tip >= 0."""
    from flm_exu.shapes import mode_shapes, plot_mode_shapes

    p = LinkParams.from_preset("paper_table1")
    f, x, v = mode_shapes("amm", p, 2, frame="hub")
    np.testing.assert_allclose(f, [13.391, 35.316], rtol=1e-4)
    assert np.all(v[:, 0] == pytest.approx(0.0, abs=1e-12))
    np.testing.assert_allclose(np.max(np.abs(v), axis=1), 1.0)
    assert np.all(v[:, -1] >= 0)
    # in the inertial frame the free hub turns against the tip: mode i has i nodes
    # (sign changes) along the link, the clamp still at 0 (it is on the pivot)
    _, _, w = mode_shapes("amm", p, 3)
    assert np.all(np.abs(w[:, 0]) < 1e-12)
    nodes = [int(np.sum(np.diff(np.sign(shape[1:])) != 0)) for shape in w]
    assert nodes == [1, 2, 3]
    fig = plot_mode_shapes("amm", p, n=3, path=tmp_path / "modes.png")
    assert (tmp_path / "modes.png").read_bytes()[:4] == b"\x89PNG"
    assert len(fig.axes[0].get_legend().get_texts()) == 3


def test_figures_import_no_model():
    """flm_exu.figures draws the data it is given: its modules import (also inside functions)
    only each other and the file/check helpers, never a model, the registry or results, which
    import it back (SimulationResult.plot, flm_exu.shapes.plot_mode_shapes)."""
    import ast
    from pathlib import Path

    import flm_exu.figures

    allowed = {"flm_exu._files", "flm_exu._checks", "flm_exu.figures"}
    for path in sorted(Path(flm_exu.figures.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = ("flm_exu" if node.level == 2 else "flm_exu.figures") + \
                    (f".{node.module}" if node.module else "")
                names = [base] if node.module else [f"{base}.{a.name}" for a in node.names]
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) \
                    else [node.module]
            else:
                continue
            for name in names:
                if name.startswith("flm_exu"):
                    assert any(name == a or name.startswith(a + ".") for a in allowed), \
                        f"{path.name} imports {name}"


def test_figures_leave_no_global_state(shaped, tmp_path):
    import matplotlib
    import matplotlib.pyplot as plt

    before = dict(matplotlib.rcParams)
    shaped.animate(max_frames=2, dpi=20)._repr_html_()
    shaped.plot_shapes([0.5])
    assert plt.get_fignums() == []
    assert dict(matplotlib.rcParams) == before


# ------------------------------------------------------------------ what every model must give
@pytest.mark.parametrize("model", ["amm", "cms", "ancf"])
def test_model_shape_and_sensor_contract(model, tmp_path_factory):
    """The fields' contract for each model (skipped while the model does not give them):
    ~21 stations from the clamp (0) to the tip (L), settable (``n_stations``); the clamp does not
    move; the last station is the tip deflection; sensors (n_t,) and finite; all survive save/load.
    Tolerances: round-off of the models' own evaluation (1e-9 of the peak deflection)."""
    settings = {"cache_dir": str(tmp_path_factory.mktemp("cms"))} if model == "cms" else None
    r = simulate(model, P, BangBang(), 0.3, settings).check()
    if r.deflection is None and r.root_strain is None and r.tip_acceleration is None:
        pytest.skip(f"{model} does not give the link's shape and the sensors yet")
    n = len(r.t)
    peak = np.max(np.abs(r.tip_deflection))
    assert r.stations is not None and r.deflection is not None
    assert r.stations[0] == 0.0 and r.stations[-1] == pytest.approx(P.length, rel=1e-12)
    assert 15 <= len(r.stations) <= 30 and r.deflection.shape == (n, len(r.stations))
    assert np.max(np.abs(r.deflection[:, 0])) <= 1e-9 * peak
    np.testing.assert_allclose(r.deflection[:, -1], r.tip_deflection, atol=1e-9 * peak)
    for name in SimulationResult.SENSORS:
        values = getattr(r, name)
        assert values is not None and values.shape == (n,) and np.all(np.isfinite(values))
    back = SimulationResult.load(r.save(tmp_path_factory.mktemp("saved") / "r.npz"))
    for name in SimulationResult.OPTIONAL:
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name))
    # the number of stations is a setting, ``n_stations``, of every model
    fewer = simulate(model, P, BangBang(), 0.05, dict(settings or {}, n_stations=5)).check()
    np.testing.assert_allclose(fewer.stations, np.linspace(0.0, P.length, 5), rtol=1e-12)


def test_a_failed_run_animates_with_its_reason(shaped):
    failed = dataclasses.replace(shaped, success=False, message="Newton diverged; reduce dt")
    anim = failed.animate(max_frames=2, dpi=20)
    texts = [t.get_text() for t in anim.figure.texts]
    assert any(t.startswith("FAILED: Newton diverged") for t in texts)
