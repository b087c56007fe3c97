"""Plotting. The only module that imports matplotlib; the numerical code never does.

One colour and line style per model, used in every figure of the package.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import matplotlib

if not os.environ.get("DISPLAY") and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")  # headless: study scripts and CI write files, never open windows
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["MODEL_STYLE", "style", "plot_result", "save_figure"]

MODEL_STYLE = {
    "amm": {"color": "#1f77b4", "linestyle": "-", "label": "AMM (assumed modes)"},
    "cms": {"color": "#2ca02c", "linestyle": "--", "label": "CMS (Craig-Bampton, Exudyn)"},
    "ancf": {"color": "#d62728", "linestyle": "-.", "label": "ANCF (nonlinear FE, Exudyn)"},
    "rigid": {"color": "#7f7f7f", "linestyle": ":", "label": "rigid body"},
}


def style(model: str) -> dict:
    """Line style of a model (colour, linestyle, label); grey dashes for unknown names."""
    return dict(MODEL_STYLE.get(model, {"color": "0.3", "linestyle": "--", "label": model}))


def save_figure(fig, path: str | os.PathLike, formats: Iterable[str] = ("png", "pdf")) -> list[Path]:
    """Save ``fig`` as ``path`` + ``.png``, ``.pdf``, …; returns the written paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = path.with_name(f"{path.name}.{fmt}")   # names may contain dots
        fig.savefig(target, dpi=150)   # layout is the caller's (tight_layout): no second pass
        written.append(target)
    return written


def plot_result(result, path: str | os.PathLike | None = None, axes=None):
    """Hub angle, tip deflection and energies of one result in three stacked panels.

    Parameters
    ----------
    result : SimulationResult
    path : path-like, optional
        Where to save the figure (PNG/PDF chosen by its suffix; default PNG).
    axes : sequence of 3 matplotlib Axes, optional
        Draw into these instead of a new figure (to overlay several results).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if axes is None:
        fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    else:
        fig = axes[0].figure
    st = style(result.model)
    axes[0].plot(result.t, result.hub_angle, **st)
    axes[0].set_ylabel("hub angle θ [rad]")
    axes[0].legend(loc="best")
    axes[1].plot(result.t, 1e3 * result.tip_deflection, **st)
    axes[1].set_ylabel("tip deflection [mm]")
    e = result.energy
    axes[2].plot(result.t, 1e3 * e.kinetic, color=st["color"], linestyle="-", label="kinetic")
    axes[2].plot(result.t, 1e3 * e.strain, color=st["color"], linestyle="--", label="strain")
    axes[2].plot(result.t, 1e3 * e.dissipated, color=st["color"], linestyle=":",
                 label="dissipated")
    axes[2].set_ylabel("energy [mJ]")
    axes[2].set_xlabel("time t [s]")
    axes[2].legend(loc="best")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if not result.success:
        fig.suptitle(f"FAILED: {result.message}", color="red", fontsize=8)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path if path.suffix else path.with_suffix(".png"), dpi=150,
                    bbox_inches="tight")
    return fig
