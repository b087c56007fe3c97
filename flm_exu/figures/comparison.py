"""Several results overlaid (:func:`plot_comparison`, :meth:`flm_exu.Comparison.plot`)."""

from __future__ import annotations

import os

import numpy as np

from .style import _figure, _save_png, style

__all__ = ["plot_comparison"]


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
