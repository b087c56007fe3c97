"""One result's histories in three panels (:func:`plot_result`); a failed run drawn as what
it is (its reason in the title, :func:`first_sentence`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .style import _figure, fixed_layout, savefig_reproducible, style, wrap_to_width

__all__ = ["RESULT_FIGSIZE", "first_sentence", "plot_result"]

#: size of :func:`plot_result`'s figure [in]; a failed run's is the same (its reason wrapped
#: inside, never growing the canvas)
RESULT_FIGSIZE = (7.0, 8.0)


def first_sentence(message: str) -> str:
    """The first clause of a result's message: up to its first "; " or ". " (the event
    and its limit; advice follows them)."""
    text = " ".join(str(message).split())
    cuts = [k for k in (text.find("; "), text.find(". ")) if k > 0]
    return text[:min(cuts)] if cuts else text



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
