r"""Control design on the models: linear plants, input shapers, feedback helpers.

- :func:`linearize` gives a model's plant about rest as a python-control ``StateSpace`` with
  one input (``torque``, the motor torque [N m]) and the outputs asked for by name
  (:data:`flm_exu.outputs.OUTPUTS`); models provide it as a :class:`SecondOrderPlant`.
- :func:`shape_input` convolves a torque with a ZV, ZVD or EI input shaper designed against
  the link's modes (:func:`shaper_impulses`, :func:`residual_vibration`).
- The closed-loop drive is :class:`flm_exu.drives.Feedback`; :class:`LinearController` turns
  a python-control system (a PD gain, a compensator) into its controller, and
  :func:`lqg_controller` designs an LQR with a Kalman predictor on a plant.
- :func:`linear_response` is a plant's exact response to a drive or a Feedback (the
  small-amplitude reference for the models' runs), :func:`harmonic_response` a Bode point
  measured on a run, :func:`tip_normal_acceleration` the accelerometer's kinematics.

python-control is imported only when a plant is built, so that ``import flm_exu`` stays light.

Input shapers
-------------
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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _checks
from ..drives import ShapedTorque, TorqueDrive
from ..controllers import LinearController
from ..outputs import OUTPUTS, check_outputs
from ..params import LinkParams

__all__ = ["shape_input", "shaper_impulses", "residual_vibration", "linearize",
           "SecondOrderPlant", "amm_plant", "LinearController", "linear_response",
           "harmonic_response", "tip_normal_acceleration", "lqg_controller", "SHAPERS"]

#: input shaper methods of :func:`shape_input`
SHAPERS = ("ZV", "ZVD", "EI")
#: largest damping ratio an EI shaper is designed for (the conditions have no solution
#: beyond ζ ≈ 0.65 at V_tol = 5 %)
_EI_MAX_DAMPING = 0.5


# ------------------------------------------------------------------------------------------
# Input shaping
# ------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------
# Linear plants
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SecondOrderPlant:
    """A model linearised about rest in second-order form (what ``linear_plant`` returns).

    M q̈ + C q̇ + K q = b u, with u the motor torque [N m], and each output
    y = c_q · q + c_v · q̇ + c_a · q̈ (q̈ eliminated by :func:`linearize`).

    Attributes
    ----------
    mass, damping, stiffness : ndarray (n, n)
        M, C, K about rest, constraints eliminated (M symmetric positive definite).
    input : ndarray (n,)
        b: generalised force per unit motor torque (G on the rotor's coordinate).
    outputs : dict
        Output name (of :data:`~flm_exu.outputs.OUTPUTS`) → (c_q, c_v, c_a), three (n,)
        arrays. A model lists the outputs it can give.
    coordinates : tuple of str
        Names of the n coordinates (the state names are these and ``<name>_dot``).
    model : str
        The model's name.
    notes : str
        What the plant leaves out or assumes (one line, for reports).
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    input: np.ndarray
    outputs: dict
    coordinates: tuple
    model: str
    notes: str = field(default="")

    def __post_init__(self) -> None:
        owner = f"SecondOrderPlant({self.model!r})"
        arrays = {}
        for name in ("mass", "damping", "stiffness"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim != 2 or a.shape[0] != a.shape[1] or not np.all(np.isfinite(a)):
                raise ValueError(f"{owner}.{name} must be a finite square matrix, got shape "
                                 f"{a.shape}")
            arrays[name] = a
        n = arrays["mass"].shape[0]
        if arrays["damping"].shape != (n, n) or arrays["stiffness"].shape != (n, n):
            raise ValueError(f"{owner}: mass, damping and stiffness must all be {n} x {n}, got "
                             f"{arrays['damping'].shape} and {arrays['stiffness'].shape}")
        b = np.asarray(self.input, dtype=float).ravel()
        if b.shape != (n,) or not np.all(np.isfinite(b)):
            raise ValueError(f"{owner}.input must be {n} finite values, got shape {b.shape}")
        if len(self.coordinates) != n:
            raise ValueError(f"{owner}.coordinates must name the {n} coordinates, got "
                             f"{len(self.coordinates)}")
        rows = {}
        for name, triple in dict(self.outputs).items():
            if name not in OUTPUTS:
                raise ValueError(f"{owner}.outputs: {name!r} is not an output; valid: "
                                 f"{', '.join(OUTPUTS)}")
            parts = tuple(np.asarray(c, dtype=float).ravel() for c in triple)
            if len(parts) != 3 or any(c.shape != (n,) or not np.all(np.isfinite(c))
                                      for c in parts):
                raise ValueError(f"{owner}.outputs[{name!r}] must be three rows (c_q, c_v, "
                                 f"c_a) of {n} finite values")
            rows[name] = parts
        for name, a in arrays.items():
            object.__setattr__(self, name, a)
        object.__setattr__(self, "input", b)
        object.__setattr__(self, "outputs", rows)
        object.__setattr__(self, "coordinates", tuple(map(str, self.coordinates)))

    @classmethod
    def from_constrained(cls, mass, damping, stiffness, constraints, input, outputs, *,
                         model: str, notes: str = "", tolerance: float = 1e-10):
        """Eliminate linear constraints G q = 0 (e.g. from Exudyn's joints) by projection.

        q = T r with T an orthonormal basis of the null space of G (``scipy.linalg.null_space``,
        singular values below ``tolerance`` × the largest count as zero, so redundant
        constraints are harmless); M, C, K → TᵀMT, TᵀCT, TᵀKT, b → Tᵀb and each output row
        c → cT. The reduced coordinates are named ``r_1`` … ``r_m``.

        Parameters
        ----------
        mass, damping, stiffness : array_like (n, n)
            Of all the coordinates q, about rest.
        constraints : array_like (n_c, n)
            Constraint Jacobian G (velocity level: G q̇ = 0); (0, n) for none.
        input : array_like (n,)
            Generalised force of a unit motor torque.
        outputs : dict
            Output name → (c_q, c_v, c_a) rows on q.
        model, notes : str
        """
        from scipy.linalg import null_space

        G = np.atleast_2d(np.asarray(constraints, dtype=float))
        n = np.asarray(mass).shape[0]
        if G.size == 0:
            T = np.eye(n)
        else:
            if G.shape[1] != n:
                raise ValueError(f"SecondOrderPlant.from_constrained: constraints must have "
                                 f"{n} columns, got shape {G.shape}")
            T = null_space(G, rcond=tolerance)
        project = lambda a: T.T @ np.asarray(a, dtype=float) @ T  # noqa: E731
        rows = {name: tuple(np.asarray(c, dtype=float) @ T for c in triple)
                for name, triple in dict(outputs).items()}
        return cls(mass=project(mass), damping=project(damping), stiffness=project(stiffness),
                   input=T.T @ np.asarray(input, dtype=float), outputs=rows,
                   coordinates=tuple(f"r_{i + 1}" for i in range(T.shape[1])), model=model,
                   notes=notes)

    def state_space_matrices(self, outputs) -> tuple[np.ndarray, ...]:
        """(A, B, C, D) of the first-order form x = [q, q̇] for the named outputs."""
        M, Cd, K = (np.asarray(a, float) for a in (self.mass, self.damping, self.stiffness))
        n = M.shape[0]
        b = np.asarray(self.input, float)
        # q̈ = M⁻¹(b u − C q̇ − K q)
        sol = np.linalg.solve(M, np.column_stack([K, Cd, b]))
        MinvK, MinvC, Minvb = sol[:, :n], sol[:, n:2 * n], sol[:, 2 * n]
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-MinvK, -MinvC]])
        B = np.concatenate([np.zeros(n), Minvb])[:, None]
        rows, feed = [], []
        for name in outputs:
            cq, cv, ca = (np.asarray(c, float) for c in self.outputs[name])
            rows.append(np.concatenate([cq - ca @ MinvK, cv - ca @ MinvC]))
            feed.append(ca @ Minvb)
        return A, B, np.array(rows), np.array(feed)[:, None]


def _check_outputs(outputs, where: str = "linearize.outputs") -> tuple:
    return check_outputs(where, outputs)


def _continuous_plant(owner: str, plant):
    """``plant`` checked to be a continuous-time StateSpace with one input (the torque).

    Both users of a plant treat its A as a generator (linear_response takes expm(A h),
    lqg_controller discretises it): a discrete plant's A would be integrated as if it were
    one, and the result be silently wrong.
    """
    import control as ct

    if not isinstance(plant, ct.StateSpace):
        raise TypeError(f"{owner}.plant must be a control.StateSpace (e.g. from "
                        f"flm_exu.linearize), got {type(plant).__name__}")
    if not plant.isctime():          # dt 0, or None (unspecified, as python-control takes it)
        raise ValueError(f"{owner}.plant must be continuous-time (dt = 0, e.g. the plant "
                         f"flm_exu.linearize returns), got a discrete one with dt = "
                         f"{plant.dt!r} s; pass the continuous plant, not its c2d")
    if plant.ninputs != 1:
        raise ValueError(f"{owner}.plant must have one input (the motor torque [N m]), got "
                         f"{plant.ninputs}: {list(plant.input_labels)}")
    return plant


def _settings(model: str, settings):
    from ..models.registry import get_model

    return get_model(model).make_settings(settings)


def linearize(model: str, params: LinkParams, outputs=("hub_angle",), settings=None):
    r"""A model's linear plant about rest, torque → outputs, as a python-control StateSpace.

    Parameters
    ----------
    model : {"amm", "cms", "ancf"}
        The model (as in :func:`flm_exu.simulate`).
    params : LinkParams
        The physical system. Rotor, gear, joint spring, payload, bearing damping and
        structural damping are in the plant; **Coulomb friction is not** (it has no
        linearisation at rest: at rest the rotor sticks for |u| below the friction torque);
        the centrifugal terms (quadratic in θ̇) vanish at rest.
    outputs : sequence of str
        Outputs by name, in order (:data:`flm_exu.outputs.OUTPUTS`):

        - ``hub_angle`` θ [rad], ``hub_rate`` θ̇ [rad/s];
        - ``tip_deflection`` v(L) [m], the tip's displacement in the frame turning with the hub;
        - ``endpoint`` L θ + v(L) [m], the tip's arc position, linearised;
        - ``tip_acceleration`` L θ̈ + v̈(L) [m/s²], what an accelerometer at the tip reads
          transverse to the link (q̈ = M⁻¹(b u − C q̇ − K q), so it has a direct
          feedthrough D). D, the tip's instant reaction to a torque step, is an artefact of
          the truncation: the continuous link has none, and the AMM's D falls as n⁻²
          (Table I: 62 with 2 modes, 4.9 with 8, 0.30 m s⁻²/(N m) with 32);
        - ``root_strain`` (thickness/2) · v''(0) [-], the bending strain at the clamp on the
          link surface that faces −v, i.e. the trailing surface when the hub turns in the
          positive sense (+ in tension); ``params.thickness`` is the distance between the
          surfaces. A positive torque, which makes the link lag (v < 0), gives a negative
          (compressive) strain there at first. The strain at the clamp converges slowly with
          the number of modes: its quasi-static part (the link bent by its own inertia) is
          46 % low with 2 hub modes, 5.5 % with 4, 0.6 % with 8 and 0.07 % with 16 (Table I
          with a 50 g payload); use ``n_modes`` ≥ 8 for a strain-gauge plant.
    settings : settings dataclass, dict or None
        The model's numerical settings (AMMSettings: n_modes, shapes; ...).

    Returns
    -------
    control.StateSpace
        Input ``torque`` [N m]; outputs named as asked; states ``<coordinate>`` and
        ``<coordinate>_dot`` (AMM: ``phi`` = rotor angle / G with a joint spring, ``theta``,
        ``delta_i`` the modal coordinates). A free hub keeps its rigid-body mode: two poles at
        s = 0 (one, and one at about −G²c_b/J, with bearing damping); at low frequency
        θ/u → G/(J s²), J = ``params.rigid_inertia``.

    Notes
    -----
    Every model gives its plant through the contract's
    :meth:`~flm_exu.models.base.Model.linear_plant` (settings checked by the registry): a
    :class:`SecondOrderPlant` on independent coordinates
    (:meth:`SecondOrderPlant.from_constrained` eliminates joint constraints), or a StateSpace
    with the input and outputs so named. A model without one raises
    :class:`~flm_exu.models.base.HookMissing` (a NotImplementedError).
    """
    import control as ct

    from ..models.registry import get_model

    entry = get_model(model)
    outputs = _check_outputs(outputs)
    plant = entry.load().linear_plant(params, entry.make_settings(settings))
    if isinstance(plant, ct.StateSpace):
        missing = [o for o in outputs if o not in plant.output_labels]
        if missing:
            raise NotImplementedError(f"linearize: the {model!r} plant has no output(s) "
                                      f"{missing}; it has {plant.output_labels}")
        return plant[[plant.output_labels.index(o) for o in outputs], 0]
    missing = [o for o in outputs if o not in plant.outputs]
    if missing:
        raise NotImplementedError(f"linearize: the {model!r} plant has no output(s) {missing}; "
                                  f"it has {sorted(plant.outputs)}")
    A, B, C, D = plant.state_space_matrices(outputs)
    states = list(plant.coordinates) + [f"{c}_dot" for c in plant.coordinates]
    return ct.ss(A, B, C, D, inputs=["torque"], outputs=list(outputs), states=states,
                 name=f"{model}_plant")


# ------------------------------------------------------------------------------------------
# Controllers from python-control systems, and the linear closed loop
# ------------------------------------------------------------------------------------------
def linear_response(plant, drive, t_end: float, output_step: float = 1e-3):
    """Response of a linear plant from rest to a drive, exact between samples.

    The reference for the models' runs at small amplitude: a piecewise-linear torque
    (BangBang, TabulatedTorque, ShapedTorque) is integrated exactly between its breakpoints
    and the output times (matrix exponential of the plant with the torque and its slope as
    extra states); a :class:`~flm_exu.drives.Feedback` is evaluated at its sample instants on
    the outputs at t_k⁻ (the state reached under the torque held before) and held.

    Parameters
    ----------
    plant : control.StateSpace
        From :func:`linearize`: continuous-time (dt 0; a discretised plant is refused), one
        input (``torque``); it must have every output the Feedback reads.
    drive : TorqueDrive or Feedback
    t_end : float
        End time [s] > 0.
    output_step : float
        Sampling interval of the result [s] > 0.

    Returns
    -------
    t : ndarray (n_t,)
        Output times [s] (0, output_step, …, t_end).
    y : dict
        Output name → (n_t,) values at t (at an instant where the torque jumps, the value just
        after the jump: the torque acts from there on).
    u : ndarray (n_t,)
        The torque at t [N m] (the value that acts from t on).
    """
    from scipy.linalg import expm

    from ..drives import TorqueDrive

    _continuous_plant("linear_response", plant)
    t_end = _checks.real("linear_response", "t_end", t_end, low=0.0, low_open=True, high=1e100,
                         unit="s")
    output_step = _checks.real("linear_response", "output_step", output_step, low=0.0,
                               low_open=True, high=1e100, unit="s")
    if not isinstance(drive, TorqueDrive):
        raise TypeError(f"linear_response.drive must be a TorqueDrive or Feedback, got "
                        f"{type(drive).__name__}")
    if not drive.feedback and not drive.piecewise_linear:
        raise TypeError(f"linear_response integrates piecewise-linear torques exactly; "
                        f"{type(drive).__name__} is not one")
    A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)[:, 0]
    C, D = np.asarray(plant.C, float), np.asarray(plant.D, float)[:, 0]
    labels = list(plant.output_labels)
    if drive.feedback:
        missing = [o for o in drive.outputs if o not in labels]
        if missing:
            raise ValueError(f"linear_response: the plant has no output(s) {missing} that the "
                             f"Feedback reads; linearize with outputs including them")
    n = A.shape[0]
    n_out = int(math.floor(t_end / output_step + 1e-9))
    times = np.arange(n_out + 1) * output_step
    if times[-1] < t_end - 1e-12 * t_end:
        times = np.append(times, t_end)
    knots = np.union1d(times, drive.breakpoints(t_end))
    knots = knots[np.concatenate([[True], np.diff(knots) > 1e-12 * t_end])]
    # augmented generator: x' = A x + B w₀, w₀' = w₁, w₁' = 0 (torque and its slope)
    big = np.zeros((n + 2, n + 2))
    big[:n, :n], big[:n, n], big[n, n + 1] = A, B, 1.0
    cache: dict = {}
    x = np.zeros(n)
    held = 0.0
    out = np.zeros((len(times), len(labels)))
    torque = np.zeros(len(times))
    samples = set(np.round(drive.sample_times(t_end) / t_end, 12)) if drive.feedback else set()
    j = 0
    for k, a in enumerate(knots[:-1]):
        b = knots[k + 1]
        if drive.feedback:
            if round(a / t_end, 12) in samples:
                y_minus = C @ x + D * held
                held = drive.evaluate(float(a), dict(zip(labels, y_minus)))
            u0, slope = held, 0.0
        else:
            q1, q3 = a + 0.25 * (b - a), a + 0.75 * (b - a)   # off the breakpoints
            u1, u3 = float(drive.torque(q1)), float(drive.torque(q3))
            slope = (u3 - u1) / (0.5 * (b - a))
            u0 = u1 - 0.25 * (b - a) * slope
        while j < len(times) and times[j] <= a + 1e-12 * t_end:
            out[j], torque[j] = C @ x + D * u0, u0
            j += 1
        h = b - a
        key = round(h / t_end, 13)
        if key not in cache:
            cache[key] = expm(big * h)[:n]
        E = cache[key]
        x = E[:, :n] @ x + E[:, n] * u0 + E[:, n + 1] * slope
        held = u0 + slope * h if not drive.feedback else held
    while j < len(times):
        out[j], torque[j] = C @ x + D * held, held
        j += 1
    return times, {name: out[:, i] for i, name in enumerate(labels)}, torque


def harmonic_response(t, signal, frequency: float, since: float = 0.0) -> complex:
    """Complex amplitude of a signal's component at one frequency (a measured Bode point).

    Least-squares fit of signal ≈ Re(Y e^{iωt}) + a + b t over t ≥ ``since`` (the offset and
    drift absorb a free hub's rigid-body motion). For a run under u = U sin ωt, the plant's
    frequency response at ω is G(iω) = Y / (−i U), since U sin ωt = Re(−i U e^{iωt}).

    Parameters
    ----------
    t, signal : array_like (n,)
        Times [s] and values of the signal (e.g. a result's tip deflection).
    frequency : float
        f = ω/2π [Hz], > 0.
    since : float
        Start of the fitted window [s]: after the transients have decayed. Fit whole periods.

    Returns
    -------
    complex
        Y, in the signal's units.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(signal, dtype=float)
    w = 2 * np.pi * _checks.real("harmonic_response", "frequency", frequency, low=0.0,
                                 low_open=True, high=1e12, unit="Hz")
    keep = t >= since
    t, y = t[keep], y[keep]
    if len(t) < 5:
        raise ValueError(f"harmonic_response: {len(t)} samples at t >= {since} s; need >= 5")
    basis = np.column_stack([np.cos(w * t), -np.sin(w * t), np.ones_like(t), t - t[0]])
    c = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(c[0], c[1])     # Re((c0 + i c1) e^{iωt}) = c0 cos ωt − c1 sin ωt


def tip_normal_acceleration(length, hub_rate, hub_acceleration, deflection, deflection_rate,
                            deflection_acceleration, tip_slope):
    """What a one-axis accelerometer on the tip reads (the ``tip_acceleration`` output).

    The tip at (L, v) in the hub frame (no foreshortening, as in the AMM) has the acceleration
    a = (−θ̈ v − 2θ̇ v̇ − θ̇² L, v̈ + θ̈ L − θ̇² v) in that frame; the sensor's axis is the normal
    (−sin ψ, cos ψ) of the deformed link at the tip, ψ = v'(L), so

        a_n = (v̈ + θ̈ L − θ̇² v) cos ψ + (θ̈ v + 2θ̇ v̇ + θ̇² L) sin ψ     [m/s²],

    L θ̈ + v̈ about rest. All arguments SI (m, rad/s, rad/s², m, m/s, m/s², rad), scalars or
    arrays of one shape.
    """
    L = length
    td, tdd = np.asarray(hub_rate, float), np.asarray(hub_acceleration, float)
    v, vd, vdd = (np.asarray(a, float) for a in (deflection, deflection_rate,
                                                 deflection_acceleration))
    psi = np.asarray(tip_slope, float)
    return ((vdd + tdd * L - td**2 * v) * np.cos(psi)
            + (tdd * v + 2 * td * vd + td**2 * L) * np.sin(psi))


def lqg_controller(plant, measured, sample_time: float, weights: dict,
                   torque_weight: float = 1.0, process_noise: float = 1.0,
                   measurement_noise: dict | None = None, setpoint: dict | None = None):
    """An LQR with a Kalman predictor (LQG), designed on a plant, as a LinearController.

    The plant is discretised with a zero-order hold at ``sample_time`` (x_{k+1} = Φx_k + Γu_k);
    the regulator u_k = −K x̂_k minimises Σ (Σᵢ wᵢ yᵢ² + R u²) (``dlqr``), the predictor
    x̂_{k+1} = Φx̂_k + Γu_k + L(y_k − C_m x̂_k) is the stationary Kalman filter for a torque
    disturbance of variance ``process_noise`` and the given measurement noises (``dlqe``).
    As a compensator from the measurements to the torque: z = x̂,
    A_c = Φ − ΓK − L C_m, B_c = L, C_c = −K, D_c = 0 (strictly proper: u_k needs only
    y up to k − 1, so the sampling at t_k⁻ of :class:`~flm_exu.drives.Feedback` fits it).

    Parameters
    ----------
    plant : control.StateSpace
        From :func:`linearize`: continuous-time (dt 0; it is discretised here), one input,
        with every output named in ``measured`` and ``weights`` (none of them with a
        feedthrough: not ``tip_acceleration``).
    measured : sequence of str
        The outputs the controller reads. With a free hub at least one must see the
        rigid-body angle (``hub_angle`` or ``endpoint``): from rates, deflections and strains
        alone the angle is unobservable and no predictor converges (ValueError).
    sample_time : float
        [s] > 0.
    weights : dict
        Output name → weight wᵢ ≥ 0 [1/unit²] of the regulator's cost; at least one > 0 (no
        weight is K = 0, a controller that does nothing).
    torque_weight : float
        R [1/(N m)²] > 0.
    process_noise : float
        Variance of the torque disturbance [(N m)²] > 0.
    measurement_noise : dict, optional
        Measured output name → noise variance [unit²] > 0 (default 1e-8: 0.1 mrad, 0.1 mm).
    setpoint : dict, optional
        The measured outputs' values at the target rest state (a free hub rests at any angle
        r: hub_angle r, endpoint L r, the others 0).

    Returns
    -------
    LinearController
        Use ``.feedback(saturation=...)`` for the drive; ``.gains`` holds (K, L), ``.poles``
        the regulator's and the estimator's discrete poles.
    """
    import control as ct

    from collections.abc import Mapping

    owner = "lqg_controller"
    _continuous_plant(owner, plant)
    T = _checks.real(owner, "sample_time", sample_time, low=0.0, low_open=True, high=1e100,
                     unit="s")
    measured = _check_outputs(measured, f"{owner}.measured")
    if not isinstance(weights, Mapping):
        raise TypeError(f"{owner}.weights must be a dict output name -> weight >= 0, got "
                        f"{type(weights).__name__}")
    labels = list(plant.output_labels)
    D = np.asarray(plant.D, float)[:, 0]
    for name in list(measured) + list(weights):
        if name not in labels:
            raise ValueError(f"{owner}: the plant has no output {name!r} (it has {labels})")
        if D[labels.index(name)] != 0.0:
            raise ValueError(f"{owner}: output {name!r} has a direct feedthrough; use outputs "
                             f"without one (not tip_acceleration)")
    R = _checks.real(owner, "torque_weight", torque_weight, low=0.0, low_open=True)
    W = _checks.real(owner, "process_noise", process_noise, low=0.0, low_open=True)
    Gd = ct.c2d(plant, T, "zoh")
    Phi, Gam, C = np.asarray(Gd.A), np.asarray(Gd.B), np.asarray(Gd.C)
    Q = np.zeros_like(Phi)
    for name, w in weights.items():
        w = _checks.real(owner, f"weights[{name!r}]", w, low=0.0)
        row = C[labels.index(name)]
        Q += w * np.outer(row, row)
    if not np.any(Q):
        raise ValueError(f"{owner}.weights must put a weight > 0 on at least one output, got "
                         f"{dict(weights)!r}: with no cost on the outputs the regulator is "
                         f"K = 0, a controller that does nothing")
    noise = dict(measurement_noise or {})
    rows = np.array([C[labels.index(n)] for n in measured])
    V = np.diag([_checks.real(owner, f"measurement_noise[{n!r}]", noise.get(n, 1e-8),
                              low=0.0, low_open=True) for n in measured])
    if _rigid_motion_unobserved(Phi, rows):
        # the predictor's Riccati equation would fail with a bare LinAlgError
        raise ValueError(f"{owner}.measured = {list(measured)}: the rigid-body (hub) angle "
                         f"cannot be observed from these outputs (rates, deflections and "
                         f"strains do not change when the whole link turns), so no predictor "
                         f"converges; measure hub_angle or endpoint as well")
    # Both Riccati equations have a stabilising solution only if no mode on the unit circle
    # (|z| = 1: an undamped flexible mode, the rigid angle) is invisible to their cost or
    # measurement rows, or out of reach of the torque. That is tested here (PBH) and not left
    # to the solver: scipy's solvers fail in a different order from version to version, and
    # scipy 1.17's dlqr returned a gain without error on such a plant.
    weighted = np.array([C[labels.index(n)] for n, w in weights.items() if w > 0])
    unseen = _unit_circle_modes_unseen(Phi, weighted)
    unreached = _unit_circle_modes_unseen(Phi.T, Gam.T)
    if unseen or unreached:
        which = unseen or unreached
        raise ValueError(f"{owner}.weights = {dict(weights)!r}: the regulator's Riccati "
                         f"equation has no stabilising solution: a mode of the plant that does "
                         f"not decay (|z| = {_format_modes(which, T)}) has no cost in these "
                         f"weights{'' if unseen else ' (the torque cannot move it)'}; weight an "
                         f"output that sees it ({_seeing_outputs(which)}), or add damping")
    unseen = _unit_circle_modes_unseen(Phi, rows)
    if unseen:
        # what the rigid-angle check above does not catch: an undamped flexible mode none of
        # the measured outputs sees (e.g. a strain gauge at a node of it, damping_ratio 0)
        raise ValueError(f"{owner}.measured = {list(measured)}: the Kalman predictor's "
                         f"Riccati equation has no stabilising solution: a mode of the plant "
                         f"that does not decay (|z| = {_format_modes(unseen, T)}) is not seen "
                         f"by these outputs; measure one that sees it "
                         f"({_seeing_outputs(unseen)}), or add damping")
    try:
        K, _, poles_r = ct.dlqr(Phi, Gam, Q, np.array([[R]]))
        L, _, poles_e = ct.dlqe(Phi, Gam, rows, np.array([[W]]), V)
    except (np.linalg.LinAlgError, ValueError) as error:   # scipy raises either
        raise ValueError(f"{owner}: a Riccati equation failed on a plant that passed the "
                         f"detectability tests ({error}); its modes may be too ill-conditioned "
                         f"at sample_time = {T:g} s: try a longer sample_time or fewer "
                         f"modes") from error
    for what, poles in (("regulator", poles_r), ("predictor", poles_e)):
        worst = float(np.max(np.abs(poles)))
        if not np.isfinite(worst) or worst >= 1.0:
            raise ValueError(f"{owner}: the {what}'s Riccati solution is not stabilising "
                             f"(largest |z| = {worst:.6g}); the solver lost accuracy on this "
                             f"plant: try a longer sample_time or fewer modes")
    K, L = np.asarray(K), np.asarray(L)
    compensator = ct.ss(Phi - Gam @ K - L @ rows, L, -K, np.zeros((1, len(measured))), dt=T,
                        inputs=list(measured), outputs=["torque"], name="lqg")
    controller = LinearController(compensator, T, setpoint=setpoint)
    controller.gains = (K, L)
    controller.poles = (np.asarray(poles_r), np.asarray(poles_e))
    return controller


def _unit_circle_modes_unseen(Phi: np.ndarray, rows: np.ndarray,
                              circle_tolerance: float = 1e-9) -> list:
    """The eigenvalues z of Φ on the unit circle whose modes the rows do not see (PBH test).

    A mode with eigenvalue z is unobservable from the rows C when [Φ − zI; C] loses rank;
    with C's rows scaled to unit norm the smallest singular value is then zero to round-off,
    while a mode the rows see gives at least the size of its eigenvector's component along
    them (1.6e-2 for a 10 Hz oscillator's deflection). Pass (Φᵀ, Γᵀ) for the dual test:
    modes the input cannot reach. Only modes with ||z| − 1| ≤ ``circle_tolerance`` count (an
    undamped mode after the zero-order hold has |z| = 1 to ~1e-15; a damping ratio of 1e-4
    at 1 Hz and 1 ms is 6e-7 inside): damped modes never stop a Riccati equation.

    Returns
    -------
    list of complex
        The unseen eigenvalues, each once (empty when every mode on the circle is seen).
    """
    n = Phi.shape[0]
    rows = np.atleast_2d(np.asarray(rows, float)) if np.size(rows) else np.zeros((0, n))
    norms = np.linalg.norm(rows, axis=1)
    scaled = rows[norms > 0] / norms[norms > 0, None]
    unseen = []
    for z in np.linalg.eigvals(Phi):
        if abs(z - 1.0) < 1e-6:
            # the rigid angle's double eigenvalue is defective: eigvals splits it by
            # ~sqrt(eps) around 1, so test z = 1 itself
            z = 1.0 + 0j
        if abs(abs(z) - 1.0) > circle_tolerance:
            continue
        if any(abs(z - u) < 1e-6 for u in unseen):
            continue
        stacked = np.vstack([Phi - z * np.eye(n), scaled.astype(complex)])
        if np.linalg.svd(stacked, compute_uv=False)[-1] <= 1e-9:
            unseen.append(complex(z))
    return unseen


def _format_modes(eigenvalues: list, sample_time: float) -> str:
    """Unit-circle eigenvalues as 'z = 1 (rigid)' or '1 at 10 Hz' for messages."""
    parts = []
    for z in eigenvalues:
        f = abs(np.angle(z)) / (2 * np.pi * sample_time)
        if f < 1e-9 / sample_time:
            parts.append("1: the rigid angle")
        elif np.angle(z) > 0:
            parts.append(f"1 at {f:.4g} Hz")
    return ", ".join(parts) or "1"


def _seeing_outputs(eigenvalues: list) -> str:
    """Which outputs see the unseen modes, for the advice of a message."""
    names = []
    if any(abs(z - 1.0) < 1e-12 for z in eigenvalues):
        names.append("hub_angle or endpoint for the rigid angle")
    if any(abs(z - 1.0) >= 1e-12 for z in eigenvalues):
        names.append("tip_deflection or endpoint for the link's modes")
    return "; ".join(names)


def _rigid_motion_unobserved(Phi: np.ndarray, rows: np.ndarray) -> bool:
    """Whether a motion the sampled plant keeps unchanged (Φ v = v: a free hub's rigid-body
    angle) is invisible to the measured rows (C_m v = 0): the PBH test at z = 1.

    The smallest singular value of [Φ − I; C_m] (rows scaled to unit norm, so units do not
    matter) is then zero to round-off (~1e-16); for an observed rigid mode it is of order
    T/(1 s) at small T (the angle moves by T θ̇ per sample): measured on Table I's AMM
    9.5e-4 at T = 1 ms, 1.0e-5 at 10 µs (16 modes: 2.2e-4 at 1 ms). The threshold leaves
    sample times down to ~1e-9 s.
    """
    n = Phi.shape[0]
    norms = np.linalg.norm(rows, axis=1)
    scaled = rows[norms > 0] / norms[norms > 0, None]
    stacked = np.vstack([Phi - np.eye(n), scaled])
    return bool(np.linalg.svd(stacked, compute_uv=False)[-1] <= 1e-12 * max(1.0, n))
