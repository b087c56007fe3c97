"""The package's look and its reproducible files: one colour and line style per model
(:data:`MODEL_STYLE`), figures outside pyplot (:func:`new_figure`), fixed margins
(:func:`fixed_layout`), saves that give the same bytes for the same figure
(:func:`savefig_reproducible`, :func:`save_figure`), text wrapped to a width
(:func:`wrap_to_width`).

The first module of :mod:`flm_exu.figures` to be imported: it selects the headless Agg backend
before anything else touches matplotlib.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Iterable

import matplotlib

from .._files import write_bytes

if not os.environ.get("DISPLAY") and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")  # headless: study scripts and CI write files, never open windows

__all__ = ["MODEL_STYLE", "style", "save_figure", "savefig_reproducible", "new_figure",
           "fixed_layout", "wrap_to_width"]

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
