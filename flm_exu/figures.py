"""Plotting. The only module that imports matplotlib; the numerical code never does.

One colour and line style per model, used in every figure of the package.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Iterable

import matplotlib

from ._files import write_bytes

if not os.environ.get("DISPLAY") and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")  # headless: study scripts and CI write files, never open windows

__all__ = ["MODEL_STYLE", "style", "plot_result", "save_figure", "savefig_reproducible",
           "new_figure", "fixed_layout", "RESULT_FIGSIZE"]

MODEL_STYLE = {
    "amm": {"color": "#1f77b4", "linestyle": "-", "label": "AMM (assumed modes)"},
    "cms": {"color": "#2ca02c", "linestyle": "--", "label": "CMS (Craig-Bampton, Exudyn)"},
    "ancf": {"color": "#d62728", "linestyle": "-.", "label": "ANCF (nonlinear FE, Exudyn)"},
    "rigid": {"color": "#7f7f7f", "linestyle": ":", "label": "rigid body"},
}


def style(model: str) -> dict:
    """Line style of a model (colour, linestyle, label); grey dashes for unknown names."""
    return dict(MODEL_STYLE.get(model, {"color": "0.3", "linestyle": "--", "label": model}))


#: Metadata that would make two saves of the same figure differ (PDF: the creation date;
#: all: the writer's name and version), left out so that a figure drawn again from the same
#: data is the same file byte for byte (a re-run of a study leaves unchanged figures alone)
_REPRODUCIBLE_METADATA = {
    "png": {"Software": None},
    "pdf": {"Creator": None, "Producer": None, "CreationDate": None},
    "svg": {"Creator": None, "Date": None},
    "ps": {"Creator": "flm_exu"},
    "eps": {"Creator": "flm_exu"},
}


def savefig_reproducible(fig, target: str | os.PathLike, *, dpi: float = 150,
                         **kwargs) -> Path:
    """``fig.savefig(target)``, the same bytes every time for the same figure.

    The format comes from the suffix (``format=`` overrides it). PNG, PDF, SVG and PS/EPS
    are written without a creation date or writer name; SVG with a fixed ``svg.hashsalt``
    (its element ids are otherwise random); PNG at zlib level 1 (Pillow's default 6 was
    0.65 s of the paper report's 5.6 s of drawing; level 1 takes about a quarter of that,
    for files 10 % larger, same pixels). Returns the path written.
    """
    import matplotlib as mpl

    target = Path(target)
    fmt = (kwargs.pop("format", None) or target.suffix.lstrip(".") or "png").lower()
    metadata = {**_REPRODUCIBLE_METADATA.get(fmt, {}), **kwargs.pop("metadata", {})}
    if metadata:
        kwargs["metadata"] = metadata
    if fmt == "png":
        kwargs.setdefault("pil_kwargs", {"compress_level": 1})
    # PS takes its date from SOURCE_DATE_EPOCH only
    env = {"SOURCE_DATE_EPOCH": "0"} if fmt in ("ps", "eps") else {}
    saved = {k: os.environ.get(k) for k in env}
    buffer = io.BytesIO()
    try:
        os.environ.update(env)
        with mpl.rc_context({"svg.hashsalt": "flm_exu"}):
            # drawn in memory, then written whole: a full disk or a kill leaves no 0-byte
            # PDF, and the error is the disk's (matplotlib's own file writer raised zlib's
            # "Error -2 while flushing" over it)
            fig.savefig(buffer, dpi=dpi, format=fmt, **kwargs)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return write_bytes(target, buffer.getvalue())


def save_figure(fig, path: str | os.PathLike, formats: Iterable[str] = ("png", "pdf")) -> list[Path]:
    """Save ``fig`` as ``path`` + ``.png``, ``.pdf``, …; returns the written paths.

    Reproducible (:func:`savefig_reproducible`): the same figure gives the same bytes. The
    layout is the caller's (:func:`fixed_layout`): no second drawing pass."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = path.with_name(f"{path.name}.{fmt}")   # names may contain dots
        written.append(savefig_reproducible(fig, target, dpi=150, format=fmt))
    return written


def new_figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """A figure for writing to files, and its axes, as ``plt.subplots`` gives them.

    Not through pyplot: no GUI backend is started (the formats' own Agg and PDF canvases
    draw it), and nothing is kept in pyplot's list of open figures, so nothing needs closing.
    ``kwargs`` go to ``Figure`` (``figsize``) or ``Figure.subplots`` (``sharex``, ``sharey``,
    ``squeeze``).
    """
    from matplotlib.figure import Figure

    fig_keys = {"figsize", "dpi", "facecolor", "layout"}
    fig = Figure(**{k: v for k, v in kwargs.items() if k in fig_keys})
    axes = fig.subplots(nrows, ncols, **{k: v for k, v in kwargs.items() if k not in fig_keys})
    return fig, axes


def fixed_layout(fig, *, left: float = 0.75, right: float = 0.15, bottom: float = 0.5,
                 top: float = 0.3, wspace: float = 0.3, hspace: float = 0.75,
                 suptitle: bool = False) -> None:
    """Place the subplot grid with fixed margins, given in inches.

    What ``tight_layout`` finds by drawing the figure's text once more (0.05-0.2 s a figure,
    a fifth of a study report's time), for figures whose labels are of known size: one tick
    label column and a label on the left, tick labels and a label below, a title above.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    left, right, bottom, top : float
        Margins [in]. ``top`` is for an axes title; ``suptitle`` adds 0.3 in above it.
    wspace, hspace : float
        Gaps between panels [in].
    suptitle : bool
        The figure has a ``suptitle`` above the panels' titles.
    """
    width, height = fig.get_size_inches()
    grid = fig.axes[0].get_subplotspec().get_gridspec() if fig.axes else None
    rows, cols = grid.get_geometry() if grid is not None else (1, 1)
    top = top + (0.3 if suptitle else 0.0)
    panel_w = (width - left - right - (cols - 1) * wspace) / cols
    panel_h = (height - top - bottom - (rows - 1) * hspace) / rows
    fig.subplots_adjust(left=left / width, right=1.0 - right / width,
                        bottom=bottom / height, top=1.0 - top / height,
                        wspace=wspace / panel_w, hspace=hspace / panel_h)


#: size of :func:`plot_result`'s figure [in]; a failed run's is the same (its reason wrapped
#: inside, never growing the canvas)
RESULT_FIGSIZE = (7.0, 8.0)


def first_sentence(message: str) -> str:
    """The first clause of a result's message: up to its first "; " or ". " (the event
    and its limit; advice follows them)."""
    text = " ".join(str(message).split())
    cuts = [k for k in (text.find("; "), text.find(". ")) if k > 0]
    return text[:min(cuts)] if cuts else text


def wrap_to_width(text: str, width_in: float, fontsize: float, max_lines: int | None = None,
                  bold: bool = False) -> str:
    """``text`` wrapped (textwrap) to lines that fit ``width_in`` inches at ``fontsize``
    points (an average glyph of 0.55 em in DejaVu Sans, 0.62 em bold), at most ``max_lines``
    lines (the last then ends in "…")."""
    import textwrap

    chars = max(20, int(width_in * 72.0 / ((0.62 if bold else 0.55) * fontsize)))
    lines = textwrap.wrap(" ".join(str(text).split()), chars) or [""]
    if max_lines is not None and len(lines) > max_lines:
        lines = lines[:max_lines]
        lines[-1] = textwrap.shorten(lines[-1] + " …", chars, placeholder=" …")
        if not lines[-1].endswith("…"):
            lines[-1] += " …"
    return "\n".join(lines)


def plot_result(result, path: str | os.PathLike | None = None, axes=None):
    """Hub angle, tip deflection and energies of one result in three stacked panels.

    A failed run (``success`` False) is drawn as what it is: a red title "FAILED: " and the
    message's first clause, the whole message wrapped below the panels, and a red line where
    the valid part ends (the arrays hold the run up to the event). The figure keeps its size
    (7 × 8 in, 1050 × 1200 px saved) whatever the message's length.

    Parameters
    ----------
    result : SimulationResult
    path : path-like, optional
        Where to save the figure (the format by its suffix, PNG without one), reproducibly
        (:func:`savefig_reproducible`).
    axes : sequence of 3 matplotlib Axes, optional
        Draw into these instead of a new figure (to overlay several results); their figure's
        layout is then left as it is.

    Returns
    -------
    matplotlib.figure.Figure
    """
    own = axes is None
    if own:   # outside pyplot: nothing left open, shown once in a notebook
        fig = _figure(RESULT_FIGSIZE)
        axes = fig.subplots(3, 1, sharex=True)
    else:
        fig = axes[0].figure
    st = style(result.model)
    axes[0].plot(result.t, result.hub_angle, **st)
    axes[0].set_ylabel("hub angle θ [rad]")
    axes[1].plot(result.t, 1e3 * result.tip_deflection, **st)
    axes[1].set_ylabel("tip deflection [mm]")
    e = result.energy
    axes[2].plot(result.t, 1e3 * e.kinetic, color=st["color"], linestyle="-", label="kinetic")
    axes[2].plot(result.t, 1e3 * e.strain, color=st["color"], linestyle="--", label="strain")
    axes[2].plot(result.t, 1e3 * e.dissipated, color=st["color"], linestyle=":",
                 label="dissipated")
    axes[2].set_ylabel("energy [mJ]")
    axes[2].set_xlabel("time t [s]")
    width = fig.get_size_inches()[0]
    failed = not result.success
    if failed:
        t = np.asarray(result.t, float)
        if t.size:    # where the valid part ends
            for k, ax in enumerate(axes):
                ax.axvline(t[-1], color="red", linewidth=1.2, linestyle="-",
                           label=f"failed: valid to t = {t[-1]:.4g} s" if k == 0 else None)
        head = wrap_to_width(f"FAILED: {first_sentence(result.message)}", width - 0.4, 10,
                             max_lines=3, bold=True)
        fig.suptitle(head, color="red", fontsize=10, fontweight="bold", y=0.995, va="top")
        body = wrap_to_width(result.message, width - 0.4, 7, max_lines=6)
        fig.text(0.5, 0.005, body, color="red", fontsize=7, ha="center", va="bottom")
    axes[0].legend(loc="best", fontsize=8)
    axes[2].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if own:       # fixed margins [in]: a failure's title (3 lines) and text (6) fit inside
        fixed_layout(fig, left=0.85, right=0.2, bottom=1.3 if failed else 0.55,
                     top=0.75 if failed else 0.2, hspace=0.15)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        savefig_reproducible(fig, path if path.suffix else path.with_suffix(".png"), dpi=150)
    return fig


# ----------------------------------------------------------------------- the link's shape
# (animation, shapes, mode shapes, comparison). Built on matplotlib's object API
# (Figure, not pyplot), so nothing is left in pyplot's list of figures and no rcParams change.
import numpy as np  # noqa: E402

def _figure(figsize, dpi=100):
    """A Figure with its own Agg canvas, outside pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig, path, dpi=150) -> Path:
    """Save as ``path`` (PNG unless its suffix names another format)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    target = path if path.suffix else path.with_suffix(".png")
    return savefig_reproducible(fig, target, dpi=dpi)


def _shape_of(result):
    """(stations [m], deflection [m] (n_t, n_x), straight) of a result; without a model shape
    the straight chord from the clamp to the deflected tip (``straight`` True)."""
    tip = np.asarray(result.tip_deflection, float)
    if result.deflection is not None:
        return np.asarray(result.stations, float), np.asarray(result.deflection, float), False
    length = result.params.length if result.params is not None else 1.0
    return np.array([0.0, length]), np.column_stack([np.zeros_like(tip), tip]), True


def _nice_factor(value: float) -> float:
    """The largest 1-2-5 number ≤ value, but at least 1 (never shrink a deflection)."""
    if not np.isfinite(value) or value <= 1.0:
        return 1.0
    exponent = np.floor(np.log10(value))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10**exponent <= value:
            return float(mantissa * 10**exponent)
    return float(10**exponent)   # pragma: no cover - mantissa 1 always fits


def default_scale(result) -> float:
    """Exaggeration factor of the deflection in :func:`animate_result`: a 1-2-5 number that
    shows the run's peak deflection as about 10 % of L (at most that), never below 1."""
    _, v, _ = _shape_of(result)
    length = result.params.length if result.params is not None else 1.0
    peak = float(np.max(np.abs(v), initial=0.0)) if v.size else 0.0
    return _nice_factor(0.1 * length / peak) if peak > 0 else 1.0


class LinkAnimation:
    """An animation of a run: its frames, drawn on one figure; a notebook shows it as an
    HTML player (:meth:`to_jshtml`), :meth:`save` writes it as GIF, MP4 or HTML.

    Frames are drawn by restoring the static background (axes, hub, legend) and drawing only
    the moving artists on it (~1 ms a frame instead of ~50 ms for a full redraw).

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure (showing the last frame drawn).
    scale : float
        Exaggeration factor of the deflection.
    fps : float
        Frames per second of the playback.
    n_frames : int
        Number of frames.
    times : ndarray
        Simulation time of each frame [s].
    """

    def __init__(self, figure, draw, artists, scale, fps, times):
        self.figure, self.scale, self.fps = figure, scale, fps
        self.times = times
        self.n_frames = len(times)
        self._draw, self._artists, self._html = draw, artists, None

    def frames(self):
        """Iterate over the frames as (height, width, 4) uint8 RGBA arrays."""
        canvas = self.figure.canvas
        for artist in self._artists:
            artist.set_animated(True)     # left out of the background
        canvas.draw()
        background = canvas.copy_from_bbox(self.figure.bbox)
        try:
            for k in range(self.n_frames):
                canvas.restore_region(background)
                for artist in self._draw(k):
                    artist.axes.draw_artist(artist)
                yield np.asarray(canvas.buffer_rgba()).copy()
        finally:
            for artist in self._artists:
                artist.set_animated(False)

    def _images(self):
        """The frames as palette images sharing the first frame's palette (GIF, HTML)."""
        from PIL import Image

        palette = None
        for rgba in self.frames():
            image = Image.fromarray(rgba[..., :3])
            if palette is None:
                palette = image.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
                yield palette
            else:
                yield image.quantize(palette=palette, dither=Image.Dither.NONE)

    def to_jshtml(self) -> str:
        """The animation as a self-contained HTML/JavaScript player: PNG frames, a play/pause
        button and a slider (computed once)."""
        if self._html is None:
            self._html = _html_player(self._images(), self.fps, self.times)
        return self._html

    def _repr_html_(self) -> str:
        return self.to_jshtml()

    def save(self, path: str | os.PathLike) -> Path:
        """Write the animation to ``path``: ``.gif`` (pillow), ``.mp4`` (ffmpeg) or ``.html``
        by its suffix; returns the path."""
        return _write_animation(self, Path(path))

    def __repr__(self) -> str:
        return (f"LinkAnimation({self.n_frames} frames, {self.fps:g} fps, "
                f"deflection x {self.scale:g})")


def _html_player(images, fps: float, times) -> str:
    import base64
    import io
    import json
    import uuid

    frames = []
    for image in images:
        buf = io.BytesIO()
        image.save(buf, format="PNG", optimize=False)
        frames.append(base64.b64encode(buf.getvalue()).decode("ascii"))
    uid = "flm" + uuid.uuid4().hex[:12]
    stamps = json.dumps([f"t = {t:.3f} s" for t in times])
    return f"""<div id="{uid}" style="display:inline-block">
<img id="{uid}_img" src="data:image/png;base64,{frames[0]}" alt="animation of the link"><br>
<button id="{uid}_btn" type="button">play</button>
<input id="{uid}_slider" type="range" min="0" max="{len(frames) - 1}" value="0"
 style="width:60%;vertical-align:middle">
<span id="{uid}_time"></span>
</div>
<script>
(function() {{
  var frames = {json.dumps(frames)};
  var stamps = {stamps};
  var img = document.getElementById("{uid}_img");
  var slider = document.getElementById("{uid}_slider");
  var label = document.getElementById("{uid}_time");
  var button = document.getElementById("{uid}_btn");
  var k = 0, timer = null;
  function show(i) {{
    k = i; img.src = "data:image/png;base64," + frames[i]; slider.value = i;
    label.textContent = stamps[i];
  }}
  slider.oninput = function() {{ show(parseInt(slider.value)); }};
  button.onclick = function() {{
    if (timer) {{ clearInterval(timer); timer = null; button.textContent = "play"; }}
    else {{
      timer = setInterval(function() {{ show((k + 1) % frames.length); }}, {1000.0 / fps:.6g});
      button.textContent = "pause";
    }}
  }};
  show(0);
}})();
</script>"""


def _ffmpeg_executable() -> str:
    """imageio-ffmpeg's ffmpeg if installed, else one on the PATH (or matplotlib's
    ``animation.ffmpeg_path``); a RuntimeError saying what to install if none."""
    import shutil

    from matplotlib import rcParams

    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        pass
    exe = shutil.which(str(rcParams["animation.ffmpeg_path"])) or shutil.which("ffmpeg")
    if not exe:
        raise RuntimeError("writing .mp4 needs an ffmpeg executable and none was found (no "
                           "imageio-ffmpeg, no ffmpeg on the PATH): `pip install "
                           "imageio-ffmpeg`, or write a .gif or .html instead")
    return exe


def _write_mp4(anim: LinkAnimation, path: Path) -> None:
    import subprocess

    exe = _ffmpeg_executable()
    width, height = (int(round(v)) for v in anim.figure.canvas.get_width_height())
    command = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba",
               "-s", f"{width}x{height}", "-r", f"{anim.fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",   # yuv420p needs even sizes
               "-vcodec", "libx264", "-pix_fmt", "yuv420p", "-f", "mp4", str(path)]
    with subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        try:
            for rgba in anim.frames():
                proc.stdin.write(rgba.tobytes())
        except BrokenPipeError:
            pass
        finally:
            proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
    if proc.returncode:
        path.unlink(missing_ok=True)
        raise RuntimeError(f"ffmpeg ({exe}) failed writing {path}: {err.strip()[:400]}")


ANIMATION_SUFFIXES = (".gif", ".mp4", ".html", ".htm")


def check_output_path(path: str | os.PathLike, owner: str,
                      suffixes: tuple | None = None) -> Path:
    """``path`` as a Path if a file can be written there, else the error a user needs, raised
    before any work is spent on it (an animation took 7-11 s to render before PIL's OSError).

    The folder must exist and be writable (no folder the user did not ask for is created),
    the path must not be a folder, and its suffix one of ``suffixes`` (when given).
    """
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ValueError(f"{owner}: unknown format {path.suffix!r} of {str(path)!r}; valid "
                         f"suffixes: {', '.join(suffixes)}")
    folder = path.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise FileNotFoundError(2, f"{owner}: the folder {str(folder)!r} of {str(path)!r} "
                                   f"{what}; make it first")
    if path.is_dir():
        raise IsADirectoryError(21, f"{owner}: {str(path)!r} is a folder; give a file name")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(13, f"{owner}: the folder {str(folder)!r} cannot be written")
    return path


def _write_animation(anim: LinkAnimation, path: Path) -> Path:
    from ._files import atomic_file, atomic_path

    path = check_output_path(path, "animate", ANIMATION_SUFFIXES)
    suffix = path.suffix.lower()
    # written whole, through the descriptor that made the temporary file (a full disk or an
    # interrupt leaves no truncated file, a link swapped in under its name is not followed)
    if suffix in (".html", ".htm"):
        page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
                "<title>flm_exu animation</title></head><body>\n"
                + anim.to_jshtml() + "\n</body></html>\n")
        with atomic_file(path) as fh:
            fh.write(page.encode("utf-8"))
    elif suffix == ".gif":
        first, *rest = anim._images()
        with atomic_file(path) as fh:
            # GIF delays are in 1/100 s: fps is rounded to that
            first.save(fh, format="GIF", save_all=True, append_images=rest, loop=0,
                       duration=max(2, round(100.0 / anim.fps)) * 10, disposal=1)
    else:
        with atomic_path(path) as private:      # ffmpeg needs a name: a private folder's
            _write_mp4(anim, private)
    return path


def animate_result(result, path: str | os.PathLike | None = None, *, scale: float | None = None,
                   fps: float = 20.0, trace: bool = True, max_frames: int = 200,
                   dpi: float = 100, figsize: tuple = (6.0, 6.0)):
    """Animate the link moving in the plane: hub, deflected link, payload, time, tip trace.

    Parameters
    ----------
    result : SimulationResult
    path : path-like, optional
        Write the animation there; the suffix chooses the format: ``.gif`` (pillow),
        ``.mp4`` (ffmpeg: from imageio-ffmpeg if installed, else one on the PATH) or
        ``.html`` (a self-contained JavaScript player). None: return a
        :class:`LinkAnimation`, which a notebook shows as an HTML player.
    scale : float, optional
        Exaggeration factor of the deflection (the hub frame's transverse displacement is
        multiplied by it; the rigid rotation is not). Default (:func:`default_scale`): a 1-2-5
        number that draws the run's peak deflection as ~10 % of L, never below 1. The factor
        is in the title.
    fps : float
        Frames per second of the playback (default 20). The frames are the result's samples,
        subsampled evenly to at most ``max_frames``: a 1 s run of 1001 samples plays as 200
        frames in 10 s, slowed down 10 times (each frame shows its time).
    trace : bool
        Draw the path of the tip (with the same exaggeration) up to the current frame.
    max_frames : int
        Most frames (≥ 2); bounds the file size and the time to write it.
    dpi : float
        Resolution of the frames [dots per inch].
    figsize : (float, float)
        Figure size [in].

    Returns
    -------
    pathlib.Path or LinkAnimation
        The written file, or (``path`` None) the animation object.

    Notes
    -----
    When the result gives no link shape (``result.deflection`` is None: a model that does not
    give it yet), the link is drawn as the straight chord from the clamp to the deflected tip,
    and the title says so. The point at x along the link is drawn at R(θ) (x, scale · v(x)),
    R(θ) the hub's rotation.
    """
    from matplotlib.patches import Circle

    from . import _checks

    if path is not None:        # before the frames are drawn, not after
        path = check_output_path(path, "animate", ANIMATION_SUFFIXES)
    fps = _checks.real("animate", "fps", fps, low=0.0, low_open=True, high=1000.0)
    max_frames = _checks.integer("animate", "max_frames", max_frames, low=2)
    trace = _checks.boolean("animate", "trace", trace)
    dpi = _checks.real("animate", "dpi", dpi, low=0.0, low_open=True, high=1000.0)
    t = np.asarray(result.t, float)
    if t.size == 0:
        raise ValueError(f"animate: the {result.model} result has no samples"
                         + (f" (it failed: {result.message})" if not result.success else ""))
    x, v, straight = _shape_of(result)
    scale = default_scale(result) if scale is None else _checks.real(
        "animate", "scale", scale, low=0.0, low_open=True)
    length = float(x[-1]) if result.params is None else result.params.length
    frames = np.unique(np.linspace(0, t.size - 1, min(t.size, max_frames)).round().astype(int))
    theta = np.asarray(result.hub_angle, float)[frames]
    c, s = np.cos(theta), np.sin(theta)
    xs = c[:, None] * x[None, :] - s[:, None] * scale * v[frames]   # inertial positions [m]
    ys = s[:, None] * x[None, :] + c[:, None] * scale * v[frames]

    fig = _figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    hub_radius = 0.06 * length
    pad = 0.12 * length     # the box the link sweeps, with room for the legend and clock
    lows = np.array([min(float(xs.min()), -hub_radius) - pad,
                     min(float(ys.min()), -hub_radius) - 2 * pad])
    highs = np.array([max(float(xs.max()), hub_radius) + pad,
                      max(float(ys.max()), hub_radius) + 2 * pad])
    half = 0.5 * float(np.max(highs - lows))   # equal spans: true shape on a square figure
    middle = 0.5 * (lows + highs)
    ax.set_xlim(middle[0] - half, middle[0] + half)
    ax.set_ylim(middle[1] - half, middle[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    st = style(result.model)
    how = "straight chord to the tip (no shape from this model)" if straight else \
        "deflected link"
    ax.set_title(f"{st['label']}\n{how}, deflection × {scale:g}", fontsize=9)
    if not result.success:   # the reason, wrapped, below the axes
        import textwrap

        lines = textwrap.wrap(f"FAILED: {result.message}", int(16 * figsize[0]))
        fig.subplots_adjust(bottom=0.2)
        fig.text(0.5, 0.005, "\n".join(lines[:3]) + (" …" if len(lines) > 3 else ""),
                 color="red", fontsize=6, ha="center", va="bottom")
    ax.add_patch(Circle((0.0, 0.0), hub_radius, facecolor="0.85", edgecolor="0.2",
                        label="hub"))
    ax.plot([0, length], [0, 0], color="0.6", linewidth=0.8, linestyle=":",
            label="link at θ = 0, undeformed")
    (hub_mark,) = ax.plot([0.0, hub_radius * c[0]], [0.0, hub_radius * s[0]], color="0.2",
                          linewidth=1.5)
    (link,) = ax.plot(xs[0], ys[0], color=st["color"], linewidth=2.5, label="link")
    payload = result.params is not None and result.params.payload_mass > 0
    (tip,) = ax.plot(xs[0, -1:], ys[0, -1:], "o", color="black" if payload else st["color"],
                     markersize=8 if payload else 4,
                     label=(f"payload {result.params.payload_mass:g} kg" if payload else "tip"))
    moving = [link, tip, hub_mark]
    if trace:
        (trail,) = ax.plot(xs[:1, -1], ys[:1, -1], color=st["color"], linewidth=0.8,
                           alpha=0.6, label="tip trace")
        moving.append(trail)
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)
    moving.append(clock)
    ax.legend(loc="lower right", fontsize=7)

    def draw(k):
        link.set_data(xs[k], ys[k])
        tip.set_data(xs[k, -1:], ys[k, -1:])
        hub_mark.set_data([0.0, hub_radius * c[k]], [0.0, hub_radius * s[k]])
        if trace:
            trail.set_data(xs[:k + 1, -1], ys[:k + 1, -1])
        clock.set_text(f"t = {t[frames[k]]:.3f} s\nθ = {theta[k]:.3f} rad")
        return moving

    out = LinkAnimation(fig, draw, moving, scale, fps, t[frames])
    if path is None:
        return out
    return out.save(path)


def plot_shapes(result, times, path: str | os.PathLike | None = None, ax=None):
    """The link's deflection along its length at chosen times.

    Parameters
    ----------
    result : SimulationResult
        With ``stations`` and ``deflection`` (a model that gives the link's shape).
    times : float or sequence of float
        Times [s] within the result's span; the shape is interpolated linearly in time
        between the two nearest samples.
    path : path-like, optional
        Where to save the figure (PNG unless the suffix says otherwise).
    ax : matplotlib Axes, optional
        Draw into it instead of a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if result.deflection is None:
        raise ValueError(f"plot_shapes: the {result.model} result has no link shape "
                         "(result.deflection is None: this model does not give it yet)")
    t = np.asarray(result.t, float)
    times = np.atleast_1d(np.asarray(times, float))
    if t.size == 0 or times.size == 0 or not np.all(np.isfinite(times)) \
            or times.min() < t[0] or times.max() > t[-1]:
        span = f"{t[0]:g}..{t[-1]:g} s" if t.size else "no samples"
        raise ValueError(f"plot_shapes: times must be finite and within the result's span "
                         f"({span}), got {times.tolist()!r}")
    x, v = np.asarray(result.stations, float), np.asarray(result.deflection, float)
    if ax is None:
        fig = _figure((7.0, 4.0))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    colors = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, times.size))
    for when, color in zip(times, colors):
        shape = np.array([np.interp(when, t, v[:, j]) for j in range(x.size)])
        ax.plot(x, 1e3 * shape, color=color, marker=".", label=f"t = {when:.3g} s")
    ax.axhline(0.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("position along the link x [m]")
    ax.set_ylabel("deflection v(x) [mm] (hub frame)")
    ax.set_title(f"{style(result.model)['label']}: shape of the link", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    if path is not None:
        _save_png(fig, path)
    return fig


def mode_shapes(model: str, params, n: int = 4, settings=None, stations=None,
                frame: str = "inertial"):
    """A model's first ``n`` flexible mode shapes about rest.

    Parameters
    ----------
    model : str
    params : LinkParams
    n : int
        Number of flexible modes.
    settings : settings or dict, optional
        The model's settings (the AMM: ``shapes`` chooses the basis, "auto" = the free hub, as
        for a torque drive).
    stations : array_like, optional
        Positions along the link [m]; default 101 from the clamp to the tip.
    frame : {"inertial", "hub"}
        ``"inertial"``: the displacement transverse to the undeformed link, x θᵢ + vᵢ(x), the
        hub's rotation θᵢ in the mode included (the textbook picture, with its nodes);
        ``"hub"``: vᵢ(x) in the frame turning with the hub (as ``SimulationResult.deflection``).

    Returns
    -------
    frequencies : ndarray (n,)
        [Hz], ascending.
    stations : ndarray (n_x,)
        [m].
    shapes : ndarray (n, n_x)
        Each scaled to a peak |value| of 1, with its tip value ≥ 0 [-].

    Notes
    -----
    The shapes come from the model's
    :meth:`~flm_exu.models.base.Model.mode_shapes` hook (the AMM's from the beam's
    boundary-value problem, :mod:`flm_exu.models.beam_modes`).

    Raises
    ------
    HookMissing
        (a NotImplementedError) The model does not give its mode shapes.
    """
    from . import _checks
    from .models.registry import get_model
    from .results import default_stations

    frame = _checks.choice("mode_shapes", "frame", frame, ("inertial", "hub"))
    entry = get_model(model)
    stations = default_stations(params.length, 101) if stations is None else \
        np.asarray(stations, float)
    freqs, hub_angles, shapes = entry.load().mode_shapes(params, n, settings, stations)
    shapes = np.asarray(shapes, float)
    if frame == "inertial":
        shapes = shapes + np.asarray(hub_angles, float)[:, None] * stations[None, :]
    peak = np.max(np.abs(shapes), axis=1, keepdims=True)
    shapes = shapes / np.where(peak > 0, peak, 1.0)
    shapes *= np.where(shapes[:, -1:] < 0, -1.0, 1.0)
    return np.asarray(freqs, float), np.asarray(stations, float), shapes


def plot_mode_shapes(model: str, params, n: int = 4, settings=None,
                     path: str | os.PathLike | None = None, ax=None, frame: str = "inertial"):
    """Plot a model's first ``n`` flexible mode shapes (peak 1, with their frequencies), in
    the inertial frame (the hub's rotation included) or the hub's; see :func:`mode_shapes`.
    Returns the Figure."""
    freqs, x, shapes = mode_shapes(model, params, n, settings, frame=frame)
    if ax is None:
        fig = _figure((7.0, 4.0))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    for i, (f, shape) in enumerate(zip(freqs, shapes)):
        ax.plot(x, shape, label=f"mode {i + 1}: {f:.2f} Hz")
    ax.axhline(0.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("position along the link x [m]")
    what = "x θ + v(x)" if frame == "inertial" else "v(x)"
    ax.set_ylabel(f"mode shape {what}, peak 1 [-]")
    where = ("transverse displacement, hub rotation included" if frame == "inertial"
             else "in the hub frame")
    ax.set_title(f"{style(model)['label']}: flexible mode shapes ({where})", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    if path is not None:
        _save_png(fig, path)
    return fig


def plot_comparison(results: dict, path: str | os.PathLike | None = None,
                    reference: str | None = None):
    """Overlaid hub angle, tip deflection and mechanical energy of several results.

    Parameters
    ----------
    results : dict of str to SimulationResult
        Label → result; a label that is a model name gets that model's style.
    path : path-like, optional
        Where to save the figure (PNG unless the suffix says otherwise).
    reference : str, optional
        The label drawn as the reference (thicker, noted in the legend).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((7.0, 8.0))
    axes = fig.subplots(3, 1, sharex=True)
    # colours for runs labelled apart from their model (several runs of one model), none of
    # them a model's own colour
    extra = ["#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#000000"]
    n_extra = 0
    for label, r in results.items():
        st = style(r.model)
        if label != r.model:
            st["color"] = extra[n_extra % len(extra)]
            n_extra += 1
        st["label"] = (label if label == r.model else f"{label} ({r.model})") \
            + (" [reference]" if label == reference else "") \
            + ("" if r.success else " FAILED")
        if label == reference:   # thick, under the others
            st.update(linewidth=2.2, zorder=1.5)
        e = r.energy
        axes[0].plot(r.t, r.hub_angle, **st)
        axes[1].plot(r.t, 1e3 * np.asarray(r.tip_deflection), **st)
        axes[2].plot(r.t, 1e3 * (e.kinetic + e.strain + e.joint), **st)
    axes[0].set_ylabel("hub angle θ [rad]")
    axes[1].set_ylabel("tip deflection [mm]")
    axes[2].set_ylabel("kinetic + strain + joint\nenergy [mJ]")
    axes[2].set_xlabel("time t [s]")
    axes[0].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.subplots_adjust(left=0.14, right=0.97, top=0.97, bottom=0.07, hspace=0.12)
    if path is not None:
        _save_png(fig, path)
    return fig


__all__ += ["animate_result", "LinkAnimation", "default_scale", "plot_shapes", "mode_shapes",
            "plot_mode_shapes", "plot_comparison"]
