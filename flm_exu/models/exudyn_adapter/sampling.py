r"""How the adapter samples a motor torque on the step grid.

Motor torque, sampled on the step grid
--------------------------------------
The torque is a ``LoadCoordinate`` whose value a ``preStepUserFunction`` sets once per step.
Exudyn 1.13.6 calls it with the step's *end* time t_{k+1} (measured: a load user function is
also only ever evaluated at t_{k+1}, 7.6 calls per step, with bit-identical results), so the
implicit integrators see the sample u_k at every grid point t_k — the trapezoidal rule thus
integrates the piecewise-linear interpolant of the samples. The time is rounded to the grid
(k = round(t/dt)) because accumulated time drifts by 1e-16 per step, and at a jump of the drive
the sample is the mean ½(u(t_k⁻) + u(t_k⁺)): the interpolant is then a ramp centred on the jump,
with the exact impulse and the exact first moment (no dt/2 delay). A breakpoint *off* the grid
(a shaped input's impulse times fall anywhere) makes the two samples around it the hat-weighted
means u_k = (1/dt) ∫ φ_k u dt (:func:`projected_sample`, φ_k the hat of t_k): the interpolant
then has the drive's exact impulse and first moment again (Σ φ_k = 1, Σ t_k φ_k = t; exact for
a piecewise-linear drive; test: a bang-bang with its switches off the grid is as accurate as
the on-grid one against a fine run). The mean at a jump is that rule's special case. Only a
prescribed motion's breakpoints must lie on the grid (:func:`check_time_step`).

A :class:`~flm_exu.drives.Feedback` drive is sampled by the same pre-step function: at each
sample instant it reads the outputs from the current state and holds the controller's torque
(:func:`_add_feedback_torque`: ZOH with each sample's impulse exact, second order in dt;
input work as for any torque). One Python call per step, with
Python kept out of the Newton loop; it works for any ``TorqueDrive``. The samples are tabulated
in blocks by one vectorised ``drive.torque`` call (bit-identical to :func:`sampled_torque`) and
the load is only re-set when its value changes (measured: the per-step call with two scalar
``torque`` evaluations and ``SetLoadParameter`` was 19 % of the ANCF paper case's solve time,
the table look-up is 1 %).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ...drives import TorqueDrive

__all__ = ["sampled_torque", "grid_torque_samples", "projected_sample", "last_step_sample"]

def sampled_torque(drive: TorqueDrive, t_k: float, dt: float) -> float:
    """The grid sample u_k of a torque drive at t_k [N m]: ½(u(t_k⁻) + u(t_k⁺)).

    Equal to u(t_k) where u is continuous, the mean of both sides at a jump.
    """
    eps = 1e-6 * dt
    return 0.5 * (float(drive.torque(t_k - eps)) + float(drive.torque(t_k + eps)))


def _on_grid(fn: Callable, t: np.ndarray) -> np.ndarray:
    """fn at the times t, vectorised where fn takes arrays, point by point otherwise."""
    try:
        values = np.asarray(fn(t), dtype=float)
        if values.shape == t.shape:
            return values
    except (TypeError, ValueError):
        pass
    return np.array([float(fn(float(x))) for x in t])


def grid_torque_samples(drive: TorqueDrive, dt: float, k0: int, k1: int) -> np.ndarray:
    """The grid samples u_k the integrator sees for k = k0 … k1 − 1 [N m], in one call.

    Where no breakpoint of the drive lies off the step grid within (t_{k−1}, t_{k+1}), u_k is
    :func:`sampled_torque` (bit-identical: the same k·dt ± 1e-6 dt floats go in). Where one
    does, u_k is the hat-weighted mean of u over the step pair, :func:`projected_sample`:
    the trapezoidal rule then integrates an input whose impulse and first moment equal the
    drive's exactly (see the module docstring). A drive whose ``torque`` does not take arrays
    is sampled point by point.
    """
    t = np.arange(k0, k1, dtype=float) * dt
    eps = 1e-6 * dt
    u = 0.5 * (_on_grid(drive.torque, t - eps) + _on_grid(drive.torque, t + eps))
    if k1 <= k0:
        return u
    points = np.asarray(drive.breakpoints((k1 + 1) * dt), dtype=float)
    off = points[np.abs(np.round(points / dt) * dt - points) > _OFF_GRID * dt]
    if off.size:
        below = np.floor(off / dt).astype(np.int64)
        for k in np.unique(np.concatenate([below, below + 1])):
            if k0 <= k < k1:
                u[k - k0] = projected_sample(drive, dt, int(k), points)
    if k0 == 0 and _jumps_at_zero(drive, eps):
        # a jump at t = 0 (e.g. BangBang(t_on=0)): the run starts there, so the mean of both
        # sides would lose a quarter step of the impulse; the half hat on [0, dt] keeps it
        u[0] = projected_sample(drive, dt, 0, points)
    return u


def _jumps_at_zero(drive: TorqueDrive, eps: float) -> bool:
    """Whether the torque jumps at t = 0: its change across 0 (over 2 eps) is far larger than
    over the next 2 eps (a continuous torque changes by about as much in both)."""
    left, right, further = (float(drive.torque(x)) for x in (-eps, eps, 3 * eps))
    return abs(right - left) > 10.0 * abs(further - right) + 1e-300


#: a breakpoint farther than this fraction of dt from the nearest grid point is "off the grid"
_OFF_GRID = 1e-6

# 3-point Gauss-Legendre on [0, 1]: exact for polynomials of degree 5, i.e. for the hat
# function times any piecewise-quartic torque between the breakpoints
_GAUSS_X = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0


def projected_sample(drive: TorqueDrive, dt: float, k: int,
                     breakpoints: np.ndarray | None = None) -> float:
    """The grid value u_k = (1/dt) ∫ φ_k(t) u(t) dt of a torque drive [N m].

    φ_k is the hat function of t_k = k dt (1 at t_k, 0 at t_{k±1}); for k = 0 the run starts
    at t = 0 and the half hat on [0, dt] is weighted 2/dt. These are the values whose
    piecewise-linear interpolant, which the trapezoidal rule integrates, has the drive's own
    impulse ∫u dt and first moment ∫u t dt (Σ φ_k = 1 and Σ t_k φ_k = t). The integral is
    split at the drive's breakpoints and taken by 3-point Gauss on each piece: exact for a
    piecewise-linear drive (``drive.piecewise_linear``), and to the quadrature's order for
    any other. On a linear stretch it equals u(t_k); at a jump on the grid it is the mean of
    both sides (:func:`sampled_torque`).
    """
    t_k = k * dt
    lo = max(t_k - dt, 0.0)
    hi = t_k + dt
    if breakpoints is None:
        breakpoints = np.asarray(drive.breakpoints(hi + dt), dtype=float)
    inner = breakpoints[(breakpoints > lo) & (breakpoints < hi)]
    nodes = np.unique(np.concatenate([[lo, hi], inner, [t_k] if t_k > lo else []]))
    a, b = nodes[:-1], nodes[1:]
    x = (a[:, None] + (b - a)[:, None] * _GAUSS_X[None, :]).ravel()
    w = ((b - a)[:, None] * _GAUSS_W[None, :]).ravel()
    hat = 1.0 - np.abs(x - t_k) / dt
    value = float(np.sum(w * hat * _on_grid(drive.torque, x))) / dt
    return 2.0 * value if k == 0 else value


def last_step_sample(drive: TorqueDrive, t_n: float, t_end: float, u_n: float,
                     dt: float) -> float:
    """The load value u_e [N m] at t_end of a last, shorter step from t_n (load u_n there).

    The drive's sample at t_end (:func:`sampled_torque`), with which the trapezoidal impulse
    ½ h (u_n + u_e) is exact for a torque linear over the step. With a breakpoint inside
    (t_n, t_end) the value that makes the impulse exact, 2/h ∫ u dt − u_n (∫ by 3-point Gauss
    between the breakpoints, exact for a piecewise-linear drive), clipped to the range of the
    torque over the step: never farther from it than the sample at t_end, and never a torque
    the drive does not reach there (measured, paper case, a switch of ±0.3 N m 0.28 ms into a
    0.3 ms last step: the hub rate at t_end 5.5 % of its peak off a dt/5 run with the point
    sample, 0.02 % (ancf) and 0.09 % (cms) with this value; 0.6 % at the steps before)."""
    h = t_end - t_n
    inner = np.asarray(drive.breakpoints(t_end), dtype=float)
    inner = inner[(inner > t_n + _OFF_GRID * dt) & (inner < t_end - _OFF_GRID * dt)]
    if not inner.size:
        return sampled_torque(drive, t_end, dt)
    nodes = np.concatenate([[t_n], inner, [t_end]])
    a, b = nodes[:-1], nodes[1:]
    x = (a[:, None] + (b - a)[:, None] * _GAUSS_X[None, :]).ravel()
    w = ((b - a)[:, None] * _GAUSS_W[None, :]).ravel()
    eps = 1e-6 * dt
    reach = _on_grid(drive.torque, np.concatenate([x, a + eps, b - eps]))
    value = 2.0 / h * float(np.sum(w * _on_grid(drive.torque, x))) - u_n
    return float(np.clip(value, np.min(reach), np.max(reach)))


class _TorqueSamples:
    """The grid samples G u_k = G :func:`sampled_torque` (drive, k dt, dt), tabulated in blocks.

    A block of samples (from the first k asked for that lies outside the current block) is
    computed with one vectorised call of ``drive.torque``, bit-identical to the scalar
    :func:`sampled_torque` (the same k·dt ± 1e-6 dt floats go in); a drive whose ``torque``
    does not take arrays is sampled point by point. Only one block is kept (the solver asks
    for k in increasing order), so memory does not grow with the run length.
    """

    _BLOCK = 4096

    def __init__(self, drive: TorqueDrive, dt: float, gain: float):
        self.drive, self.dt, self.gain = drive, float(dt), float(gain)
        self.start = 0
        self.block: list[float] = []

    def _fill(self, k0: int) -> None:
        u = grid_torque_samples(self.drive, self.dt, k0, k0 + self._BLOCK)
        self.start, self.block = k0, (self.gain * u).tolist()

    def value(self, k: int) -> float:
        """G u_k."""
        i = k - self.start
        if not 0 <= i < len(self.block):
            self._fill(k)
            i = 0
        return self.block[i]
