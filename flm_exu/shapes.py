"""A model's mode shapes about rest, as numbers (:func:`mode_shapes`), and their figure
(:func:`plot_mode_shapes`).

The numbers come through the registry and the contract's
:meth:`~flm_exu.models.base.Model.mode_shapes` hook; the drawing is
:func:`flm_exu.figures.draw_mode_shapes`, which is given the numbers and never imports a
model. So :mod:`flm_exu.figures` stays below :mod:`flm_exu.results` (whose ``plot`` methods
import it) and this module above both: matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import os

import numpy as np

from . import _checks
from .models.registry import get_model
from .results import default_stations

__all__ = ["mode_shapes", "plot_mode_shapes"]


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
    the inertial frame (the hub's rotation included) or the hub's; see :func:`mode_shapes`
    and :func:`flm_exu.figures.draw_mode_shapes` (``path``, ``ax``). Returns the Figure."""
    from .figures import draw_mode_shapes

    freqs, x, shapes = mode_shapes(model, params, n, settings, frame=frame)
    return draw_mode_shapes(freqs, x, shapes, model, frame=frame, path=path, ax=ax)
