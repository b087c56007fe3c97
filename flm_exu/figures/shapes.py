"""The link's shape: its deflection at chosen times (:func:`plot_shapes`) and a model's mode
shapes (:func:`draw_mode_shapes`, from the numbers :func:`flm_exu.shapes.mode_shapes` gives;
:func:`flm_exu.shapes.plot_mode_shapes` does both).
"""

from __future__ import annotations

import os

import matplotlib
import numpy as np

from .style import _figure, _save_png, style

__all__ = ["plot_shapes", "draw_mode_shapes"]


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


def draw_mode_shapes(frequencies, stations, shapes, model: str, frame: str = "inertial",
                     path: str | os.PathLike | None = None, ax=None):
    """Draw mode shapes given as numbers (what :func:`flm_exu.shapes.mode_shapes` returns).

    Parameters
    ----------
    frequencies : array_like (n,)
        [Hz], one per shape (in the legend).
    stations : array_like (n_x,)
        Positions along the link [m].
    shapes : array_like (n, n_x)
        The shapes, peak 1 [-].
    model : str
        The model's name (its style's label in the title).
    frame : {"inertial", "hub"}
        The frame the shapes are in (axis label and title only).
    path : path-like, optional
        Where to save the figure (PNG unless the suffix says otherwise).
    ax : matplotlib Axes, optional
        Draw into it instead of a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    freqs, x = frequencies, stations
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


