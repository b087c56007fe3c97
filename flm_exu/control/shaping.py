"""Input shapers: ZV, ZVD and EI impulse sequences designed against a link's modes.

A shaper is a sequence of impulses (tᵢ, Aᵢ), ΣAᵢ = 1, convolved with the command. For a
mode of natural frequency ω and damping ratio ζ the residual vibration after the last
impulse t_N, relative to that of a single unit impulse, is (Singer & Seering 1990, eq. 3)

    V(ω, ζ) = e^{−ζω t_N} √[(Σ Aᵢ e^{ζω tᵢ} cos ω_d tᵢ)² + (Σ Aᵢ e^{ζω tᵢ} sin ω_d tᵢ)²],

ω_d = ω√(1 − ζ²) (:func:`residual_vibration`). With K = exp(−ζπ/√(1 − ζ²)):

- ZV (zero vibration): A = [1, K]/(1 + K) at t = [0, π/ω_d]; V(ω₀) = 0.
- ZVD (zero vibration and derivative): A = [1, 2K, K²]/(1 + K)² at t = [0, π/ω_d, 2π/ω_d];
  V = ∂V/∂ω = 0 at ω₀ (Singer & Seering 1990).
- EI (extra insensitive; Singhose, Seering & Singer 1994, "Residual vibration reduction using
  vector diagrams to generate shaping inputs", ASME J. Mech. Des. 116:654): three impulses
  with V(ω₀) = V_tol (default 5 %), ∂V/∂ω(ω₀) = 0 and V = 0 at one frequency below and one
  above ω₀. Undamped this is A = [(1 + V_tol)/4, (1 − V_tol)/2, (1 + V_tol)/4] at
  t = [0, T/2, T]; damped, the same five conditions are solved numerically here (instead of
  the published curve fits) from the undamped solution.

Several modes: the single-mode shapers of every given frequency are convolved (times add,
amplitudes multiply; Singer & Seering 1990), impulses at the same time merged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _checks
from ..drives import ShapedTorque, TorqueDrive

__all__ = ["SHAPERS", "residual_vibration", "shaper_impulses", "shape_input"]

#: input shaper methods of :func:`shape_input`
SHAPERS = ("ZV", "ZVD", "EI")
#: largest damping ratio an EI shaper is designed for (the conditions have no solution
#: beyond ζ ≈ 0.65 at V_tol = 5 %)
_EI_MAX_DAMPING = 0.5


def residual_vibration(times, amplitudes, frequency, damping_ratio):
    """Residual vibration V of a mode after an impulse sequence (Singer & Seering 1990).

    Parameters
    ----------
    times, amplitudes : array_like
        Impulse times [s] and amplitudes [-].
    frequency : float or array_like
        Natural frequency of the mode [Hz] (undamped).
    damping_ratio : float
        ζ of the mode, 0 ≤ ζ < 1.

    Returns
    -------
    float or ndarray
        V [-]: the amplitude of the vibration left after the last impulse, as a fraction of
        that left by one unit impulse at t = 0 (1 = no reduction). Same shape as ``frequency``.
    """
    t = np.asarray(times, float)
    a = np.asarray(amplitudes, float)
    w = 2 * np.pi * np.asarray(frequency, float)[..., None]
    z = float(damping_ratio)
    decay = np.exp(z * w * (t - t[-1]))          # e^{ζω(tᵢ − t_N)} ≤ 1: no overflow
    phase = w * math.sqrt(1 - z * z) * t
    v = np.hypot(np.sum(a * decay * np.cos(phase), -1), np.sum(a * decay * np.sin(phase), -1))
    return float(v) if v.ndim == 0 else v


def _ei_unit(zeta: float, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """EI shaper of a mode with ω₀ = 1 rad/s: (times [s], amplitudes), solved numerically.

    Unknowns A₂, A₃, t₂, t₃ (A₁ = 1 − A₂ − A₃, t₁ = 0) and the two zero-vibration frequencies
    ω_lo, ω_hi; conditions: V(1) = V_tol, ∂V²/∂ω(1) = 0, Σ Aᵢ e^{ζωtᵢ} e^{iω_d tᵢ} = 0 at ω_lo
    and ω_hi (real and imaginary parts). Continued in ζ from the undamped closed form.
    """
    from scipy.optimize import fsolve

    def sums(x, w, z):
        a2, a3, t2, t3 = x[:4]
        a = np.array([1.0 - a2 - a3, a2, a3])
        t = np.array([0.0, t2, t3])
        s = math.sqrt(1 - z * z)
        e = a * np.exp(z * w * (t - t3))
        c, sn = np.cos(w * s * t), np.sin(w * s * t)
        return e, t, c, sn, s

    def equations(x, z):
        out = []
        e, t, c, sn, s = sums(x, 1.0, z)
        sc, ss = e @ c, e @ sn
        out.append(math.hypot(sc, ss) - tolerance)
        # d/dω of e^{-2ζωt₃}(S_c² + S_s²) at ω = 1, divided by 2 e^{-2ζt₃} (the decay is in e)
        dsc = e @ (t * (z * c - s * sn))
        dss = e @ (t * (z * sn + s * c))
        out.append(-z * t[-1] * (sc * sc + ss * ss) + sc * dsc + ss * dss)
        for w in x[4:]:
            e, t, c, sn, s = sums(x, w, z)
            out.extend([e @ c, e @ sn])
        return out

    v = tolerance
    w_lo = math.acos(-(1 - v) / (1 + v)) / math.pi
    x = np.array([(1 - v) / 2, (1 + v) / 4, math.pi, 2 * math.pi, w_lo, 2 - w_lo])
    steps = max(1, int(math.ceil(zeta / 0.02)))
    for z in np.linspace(0.0, zeta, steps + 1)[1:] if zeta > 0 else [0.0]:
        x, info, ok, msg = fsolve(equations, x, args=(z,), full_output=True, xtol=1e-13)
        if np.max(np.abs(equations(x, z))) > 1e-10:     # judged by the residual itself
            raise RuntimeError(f"EI shaper design did not converge at damping ratio {z:.4g} "
                               f"(tolerance {tolerance:g}): {msg}")
    a2, a3, t2, t3 = x[:4]
    return np.array([0.0, t2, t3]), np.array([1.0 - a2 - a3, a2, a3])


def shaper_impulses(frequency: float, damping_ratio: float, method: str = "ZV",
                    tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Impulse times [s] and amplitudes [-] of a single-mode shaper (module docstring).

    Parameters
    ----------
    frequency : float
        Natural frequency of the mode [Hz], > 0 (undamped, as :func:`flm_exu.natural_frequencies`
        gives it).
    damping_ratio : float
        ζ, 0 ≤ ζ < 1.
    method : {"ZV", "ZVD", "EI"}
    tolerance : float
        EI only: the residual vibration V_tol allowed at the design frequency, 0 < V_tol ≤ 0.2.

    Notes
    -----
    EI is designed for ζ ≤ 0.5: beyond ζ ≈ 0.65 (V_tol = 5 %) no three-impulse sequence has
    two zero-vibration frequencies, and the conditions have no solution.
    """
    owner = "shaper_impulses"
    method = _checks.choice(owner, "method", method, SHAPERS)
    w = 2 * np.pi * _checks.real(owner, "frequency", frequency, low=0.0, low_open=True,
                                 high=1e12, unit="Hz")
    z = _checks.real(owner, "damping_ratio", damping_ratio, low=0.0,
                     high=_EI_MAX_DAMPING if method == "EI" else 1.0,
                     high_open=method != "EI")
    tolerance = _checks.real(owner, "tolerance", tolerance, low=0.0, low_open=True, high=0.2)
    if method == "EI":
        times, amplitudes = _ei_unit(z, tolerance)
        return times / w, amplitudes
    k = math.exp(-z * math.pi / math.sqrt(1 - z * z))
    half = math.pi / (w * math.sqrt(1 - z * z))          # half the damped period [s]
    if method == "ZV":
        return np.array([0.0, half]), np.array([1.0, k]) / (1 + k)
    return np.array([0.0, half, 2 * half]), np.array([1.0, 2 * k, k * k]) / (1 + k) ** 2


def _convolve(first, second) -> tuple[np.ndarray, np.ndarray]:
    """Convolution of two impulse sequences, impulses at (round-off) equal times merged."""
    times = np.add.outer(first[0], second[0]).ravel()
    amps = np.multiply.outer(first[1], second[1]).ravel()
    order = np.argsort(times, kind="stable")
    times, amps = times[order], amps[order]
    scale = max(float(times[-1]), 1e-300)
    new = np.concatenate([[True], np.diff(times) > 1e-12 * scale])
    groups = np.cumsum(new) - 1
    return times[new], np.bincount(groups, weights=amps)


def shape_input(drive: TorqueDrive, frequencies, damping_ratios, method: str = "ZV",
                tolerance: float = 0.05) -> ShapedTorque:
    """A torque convolved with an input shaper designed against the link's modes.

    Parameters
    ----------
    drive : TorqueDrive
        The command to shape (e.g. :class:`~flm_exu.drives.BangBang`; not a Feedback).
    frequencies : float or sequence of float
        Natural frequencies of the modes to cancel [Hz], each > 0 (e.g. from
        :func:`flm_exu.natural_frequencies`).
    damping_ratios : float or sequence of float
        Their damping ratios ζ, 0 ≤ ζ < 1 (EI: ≤ 0.5): one for each frequency, or one for
        all.
    method : {"ZV", "ZVD", "EI"}
        Zero vibration (2 impulses per mode, duration half a damped period), zero vibration
        and derivative (3 impulses, one period), extra insensitive (3 impulses, one period,
        V = ``tolerance`` at the design frequency and a wider band of low vibration).
    tolerance : float
        EI only: the vibration V_tol allowed at the design frequency, 0 < V_tol ≤ 0.2
        (Singhose's 5 %).

    Returns
    -------
    ShapedTorque
        u(t) = Σ Aᵢ drive.torque(t − tᵢ) with the impulses of the multi-mode shaper (the
        convolution of the single-mode ones), ΣAᵢ = 1: the net impulse and the final
        rigid-body motion are the drive's; the input lasts longer by the shaper's duration,
        the sum over the modes of half a damped period (ZV) or one (ZVD, EI). Rebuildable
        from ``to_dict()``, so a study case may use it.

    Examples
    --------
    >>> s = shape_input(BangBang(), frequencies=[13.39, 35.32], damping_ratios=0.01,
    ...                 method="ZVD")                                  # doctest: +SKIP
    """
    owner = "shape_input"
    method = _checks.choice(owner, "method", method, SHAPERS)
    if not isinstance(drive, TorqueDrive) or drive.feedback:
        raise TypeError(f"{owner}.drive must be a TorqueDrive that is a function of time "
                        f"(BangBang, TabulatedTorque, ShapedTorque), got {type(drive).__name__}")
    freqs = _sequence(owner, "frequencies", frequencies)
    zetas = _sequence(owner, "damping_ratios", damping_ratios)
    if len(freqs) == 0:
        raise ValueError(f"{owner}.frequencies must hold at least one frequency [Hz]")
    if len(zetas) == 1 and len(freqs) > 1:
        zetas = zetas * len(freqs)
    if len(zetas) != len(freqs):
        raise ValueError(f"{owner}.damping_ratios must have one value for each of the "
                         f"{len(freqs)} frequencies (or a single value), got {len(zetas)}")
    freqs = [_checks.real(owner, f"frequencies[{i}]", f, low=0.0, low_open=True, high=1e12,
                          unit="Hz") for i, f in enumerate(freqs)]
    top = _EI_MAX_DAMPING if method == "EI" else 1.0
    zetas = [_checks.real(owner, f"damping_ratios[{i}]", z, low=0.0, high=top,
                          high_open=method != "EI") for i, z in enumerate(zetas)]
    tolerance = _checks.real(owner, "tolerance", tolerance, low=0.0, low_open=True, high=0.2)
    impulses = (np.array([0.0]), np.array([1.0]))
    for f, z in zip(freqs, zetas):
        impulses = _convolve(impulses, shaper_impulses(f, z, method, tolerance))
    return ShapedTorque(drive, tuple(impulses[0].tolist()), tuple(impulses[1].tolist()))


def _sequence(owner: str, name: str, values: Any) -> list:
    if isinstance(values, (str, bytes)):
        raise TypeError(f"{owner}.{name} must be a number or a sequence of numbers, got "
                        f"{values!r}")
    if np.ndim(values) == 0:
        return [values]
    return list(np.asarray(values, dtype=object).ravel())
