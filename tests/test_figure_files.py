"""Figure files: a failed run's plot keeps the figure's size and says it failed; the same
figure saved twice is the same file byte for byte (a study re-run rewrites nothing that did
not change)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PIL import Image

from flm_exu import BangBang, LinkParams, simulate
from flm_exu.figures import (first_sentence, new_figure, save_figure, savefig_reproducible,
                             wrap_to_width)

P = LinkParams.from_preset("paper_table1")
#: a real failure message of the AMM (a 2 m link under ±3 N m: truncation, stiffening and
#: deflection all beyond their bounds), 1241 characters: drawn as one suptitle it made the
#: saved PNG 3981 × 1138 px
LONG = ("tip deflection off by up to 0.583 of its peak from the mode truncation (estimate: "
        "its change against 4 modes), beyond AMMSettings.max_truncation_error = 0.1 from "
        "t = 0.205 s on; 2 modes do not resolve this run; raise AMMSettings.n_modes (e.g. to "
        "4), or set max_truncation_error=None to accept the truncation; " * 4)


@pytest.fixture(scope="module")
def runs():
    ok = simulate("amm", P, BangBang(), 0.3, {"max_truncation_error": None,
                                              "max_stiffening_error": None}).check()
    n = len(ok.t) // 2
    cut = {name: getattr(ok, name)[:n] for name in ("t", "hub_angle", "hub_rate",
                                                     "rotor_angle", "tip_deflection",
                                                     "tip_position", "hub_torque")}
    energy = dataclasses.replace(ok.energy, **{f.name: getattr(ok.energy, f.name)[:n]
                                               for f in dataclasses.fields(ok.energy)})
    failed = dataclasses.replace(ok, **cut, energy=energy, success=False, message=LONG,
                                 stations=None, deflection=None, root_strain=None,
                                 tip_acceleration=None)
    return ok, failed


def test_failed_plot_keeps_the_figure_size(runs, tmp_path):
    ok, failed = runs
    ok.plot(tmp_path / "ok.png")
    fig = failed.plot(tmp_path / "failed.png")
    size = Image.open(tmp_path / "ok.png").size
    assert size == Image.open(tmp_path / "failed.png").size == (1050, 1200)
    # unmistakable: a red title that starts with FAILED and the event, the end of the valid
    # part marked on every panel
    title = fig._suptitle.get_text()
    assert title.startswith("FAILED: tip deflection off by up to 0.583")
    assert "raise" not in title and len(title.splitlines()) <= 3
    assert fig._suptitle.get_color() == "red"
    for ax in fig.axes:
        marks = [line for line in ax.get_lines() if line.get_color() == "red"]
        assert marks and marks[0].get_xdata()[0] == pytest.approx(failed.t[-1])
    # every drawn text fits inside the figure
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    for text in [fig._suptitle, *fig.texts]:
        extent = text.get_window_extent(renderer)
        assert extent.x0 >= box.x0 - 1 and extent.x1 <= box.x1 + 1, text.get_text()[:40]
        assert extent.y0 >= box.y0 - 1 and extent.y1 <= box.y1 + 1, text.get_text()[:40]


def test_first_sentence_and_wrapping():
    assert first_sentence("state not finite from t = 0.5 s on (it diverged); lower dt") == \
        "state not finite from t = 0.5 s on (it diverged)"
    assert first_sentence("Newton failed. Try a smaller dt") == "Newton failed"
    assert first_sentence("dt = 0.5 s too coarse") == "dt = 0.5 s too coarse"
    text = wrap_to_width(LONG, 6.6, 7, max_lines=6)
    lines = text.splitlines()
    assert len(lines) == 6 and lines[-1].endswith("…")
    assert max(len(line) for line in lines) <= int(6.6 * 72 / (0.55 * 7))


def _figure():
    fig, axes = new_figure(1, 2, figsize=(6, 3))
    t = np.linspace(0.0, 1.0, 200)
    axes[0].plot(t, np.sin(7 * t), label="θ")
    axes[1].loglog(t[1:], t[1:] ** 2, "o-")
    axes[0].set(title="a figure", xlabel="time t [s]", ylabel="hub angle θ [rad]")
    axes[0].legend()
    return fig


def test_same_figure_saves_identical_bytes(tmp_path):
    first = save_figure(_figure(), tmp_path / "a" / "fig")
    second = save_figure(_figure(), tmp_path / "b" / "fig")
    assert [p.suffix for p in first] == [".png", ".pdf"]
    for x, y in zip(first, second):
        assert x.read_bytes() == y.read_bytes(), x.name
    pdf = first[1].read_bytes()
    assert b"CreationDate" not in pdf and b"Producer" not in pdf   # dated to the second
    assert b"Software" not in first[0].read_bytes()                  # matplotlib's version
    # SVG (the command line's --plot writes it): random element ids without a fixed salt
    a = savefig_reproducible(_figure(), tmp_path / "a.svg")
    b = savefig_reproducible(_figure(), tmp_path / "b.svg")
    assert a.read_bytes() == b.read_bytes()


def test_result_plot_saves_identical_bytes(runs, tmp_path):
    _, failed = runs
    failed.plot(tmp_path / "one.pdf")       # a path of its own: the PDF's date was in it
    failed.plot(tmp_path / "two.pdf")
    assert (tmp_path / "one.pdf").read_bytes() == (tmp_path / "two.pdf").read_bytes()
