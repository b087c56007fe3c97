"""Measured runs simulated by the models under the rig's own controller, and compared.

:func:`simulate_runs` runs every run of a recording in a model (``"amm"``, ``"cms"``,
``"ancf"``, or ``"maker"``: the maker's lumped model) as the rig ran it:

- **the controller as recorded**: the rig's discrete block (``u = C x + D v``, ``x⁺ = A x +
  B v``, v = [θ11, θ12, θ̇11, θ̇12, r, r, 0, 0] for the stage-1 LQG) at its own sample time,
  fed the model's hub angle (rounded to the encoder's resolution), the model's deflection
  angle and the logged reference; its current command clipped at the rig's limit and turned
  into the motor torque (:class:`~flm_exu.rig.setup.RigSetup`);
- **each run from the measured state**: the runs are consecutive pieces of one recording
  (:func:`~flm_exu.rig.runs.chain_order` finds the order), so each starts with the link
  still ringing. The model starts from the logged hub angle and rate and the logged
  deflection angle and rate (a line fitted to the first 8 ms), read as the link's first
  clamped mode (:meth:`flm_exu.InitialState.from_outputs`);
- **the controller's state, which the rig did not log**, is replayed: the block is run on the
  logged signals along the chain from the first run (which starts at rest, the block's state
  at its rest value for that input), and each run starts from the state the replay reached
  at its start (:func:`replay_states`). Replayed on a logged run, the block reproduces the
  rig's own command to round-off (tests/test_rig_controller.py).

:func:`compare_run` measures a simulated run against its measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .runs import DiscreteController, Run, chain_order, ringing_frequency, RINGING_DELAY
from .setup import RigSetup

__all__ = ["LQG_INPUTS", "RigResult", "RunComparison", "simulate_runs", "compare_run",
           "replay_states", "initial_state_of", "start_signals", "DEFAULT_PARAMS"]

#: what each input of the stage-1 LQG block reads (the data's README)
LQG_INPUTS = ("hub_angle", "deflection_angle", None, None, "reference", "reference", None, None)
#: the preset simulate_runs uses by default: the published numbers with the identified ones
DEFAULT_PARAMS = "quanser_2dsfl_stage1_identified"
_FIT_SAMPLES = 5          # the first 8 ms at 500 Hz: the start state's line fit
_DEG = 180.0 / math.pi


@dataclass
class RigResult:
    """A run simulated as the rig ran it, on the run's own time grid (rig conventions, SI).

    Attributes
    ----------
    name : str
        The run's name.
    model : str
        ``"amm"``, ``"cms"``, ``"ancf"`` or ``"maker"``.
    t : ndarray
        The run's sample times [s].
    hub_angle, deflection_angle : ndarray
        θ11 and θ12 [rad] (θ12 the strain gauge's reading, (2/3)(L/t) ε at the root).
    current : ndarray
        The clipped current command held at each sample [A].
    success : bool
        Whether the model vouches for the run (``result.success``; the maker's model: True).
    message : str
    result : SimulationResult or None
        The model's whole result (None for the maker's model).
    """

    name: str
    model: str
    t: np.ndarray
    hub_angle: np.ndarray
    deflection_angle: np.ndarray
    current: np.ndarray
    success: bool = True
    message: str = ""
    result: Any = None

    def __repr__(self) -> str:
        return (f"RigResult({self.name!r}, {self.model}, {'ok' if self.success else 'FAILED'}, "
                f"{len(self.t)} samples)")


class _RigController:
    """The block as the models' Feedback controller: the hub angle rounded as the encoder
    does, the command clipped, the clipped current kept per sample."""

    def __init__(self, law, encoder_step: float | None, torque_per_ampere: float,
                 current_limit: float):
        self.law, self.outputs = law, law.outputs
        self.sample_time = law.sample_time
        self.encoder_step = encoder_step
        self.per_ampere = torque_per_ampere
        self.limit = current_limit
        self.log: list[tuple[float, float]] = []

    def reset(self) -> None:
        self.law.reset()
        self.log = []

    def __call__(self, t, y):
        values = dict(y)
        if self.encoder_step is not None:
            values["hub_angle"] = self.encoder_step * round(values["hub_angle"]
                                                            / self.encoder_step)
        torque = self.law(t, values)
        current = min(max(torque / self.per_ampere, -self.limit), self.limit)
        self.log.append((float(t), current))
        return current * self.per_ampere


def _reference_signal(run: Run):
    """r(t) as logged (the sample at or just before t)."""
    t0, dt, values = float(run.t[0]), run.sample_time, run.reference

    def r(t):
        k = min(max(int(math.floor((t - t0) / dt + 1e-6)), 0), len(values) - 1)
        return float(values[k])

    return r


def _block_input(run: Run, k: int, inputs) -> np.ndarray:
    """The block's input vector v at logged sample k."""
    signals = {"hub_angle": run.hub_angle[k], "deflection_angle": run.deflection_angle[k],
               "hub_rate": 0.0 if run.hub_rate is None else run.hub_rate[k],
               "deflection_rate": 0.0 if run.deflection_rate is None else run.deflection_rate[k],
               "reference": run.reference[k]}
    return np.array([0.0 if name is None else float(signals[name]) for name in inputs])


def replay_states(controller: DiscreteController, chain: list[Run], inputs=LQG_INPUTS
                  ) -> list[np.ndarray]:
    """The block's state at the start of each run of ``chain`` (in recording order).

    The first run starts from the block's rest state for its first input v₀, x = (I − A)⁻¹ B v₀
    (least squares if I − A is singular); the block then runs on the logged signals at its
    sample instants (every ``sample_time``, the sample at or before each), run after run.
    """
    A, B = controller.A, controller.B
    v0 = _block_input(chain[0], 0, inputs)
    x = np.linalg.lstsq(np.eye(A.shape[0]) - A, B @ v0, rcond=None)[0]
    states = []
    for run in chain:
        states.append(x.copy())
        steps = int(round((run.t[-1] - run.t[0] + run.sample_time) / controller.sample_time))
        for j in range(steps):
            k = min(int(math.floor(j * controller.sample_time / run.sample_time + 1e-6)),
                    len(run.t) - 1)
            x = A @ x + B @ _block_input(run, k, inputs)
    return states


def initial_state_of(run: Run, params):
    """The measured state at the run's start as an :class:`~flm_exu.InitialState`: θ11, θ̇11
    logged; θ12 and θ̇12 from a straight line fitted to the first 8 ms (the strain signal's
    noise averaged; the ringing moves it by < 0.5 % of its amplitude in that time)."""
    from ..initial import InitialState

    hub, hub_rate, deflection, deflection_rate = start_signals(run)
    return InitialState.from_outputs(params, hub_angle=hub, hub_rate=hub_rate,
                                     deflection_angle=deflection,
                                     deflection_rate=deflection_rate)


def start_signals(run: Run) -> tuple[float, float, float, float]:
    """(θ11, θ̇11, θ12, θ̇12) at the run's start [rad, rad/s] (see :func:`initial_state_of`)."""
    n = min(_FIT_SAMPLES, len(run.t))
    slope, value = np.polyfit(run.t[:n] - run.t[0], run.deflection_angle[:n], 1)
    rate = 0.0 if run.hub_rate is None else float(run.hub_rate[0])
    return float(run.hub_angle[0]), rate, float(value), float(slope)


def _resolve(params, setup):
    from ..params import LinkParams

    if isinstance(params, (str, Path)):
        p = LinkParams.from_preset(params)
        if setup is None:
            try:
                setup = RigSetup.from_preset(params)
            except ValueError:
                setup = RigSetup()
    elif isinstance(params, LinkParams):
        p = params
    else:
        raise TypeError(f"simulate_runs: params must be a LinkParams or a preset name, got "
                        f"{type(params).__name__}")
    if setup is None:
        setup = RigSetup()
    if not isinstance(setup, RigSetup):
        raise TypeError(f"simulate_runs: setup must be a RigSetup, got {type(setup).__name__}")
    return p, setup


def simulate_runs(model: str, runs: list[Run], controller: DiscreteController,
                  params=DEFAULT_PARAMS, settings: Any = None, setup: RigSetup | None = None,
                  inputs=LQG_INPUTS, maker_values: dict | None = None) -> list[RigResult]:
    """Simulate measured runs in a model under the rig's controller (see the module).

    Parameters
    ----------
    model : str
        ``"amm"``, ``"cms"``, ``"ancf"``, or ``"maker"`` (the maker's lumped model,
        :mod:`flm_exu.rig.maker`, with ``maker_values`` overriding its published numbers).
    runs : list of Run
        Runs of one recording, in any order (their chain is found:
        :func:`~flm_exu.rig.runs.chain_order`; ValueError if they are not one).
    controller : DiscreteController
        The rig's block (:func:`~flm_exu.rig.load_controller`).
    params : LinkParams or str
        The link, or a preset name (its ``[rig]`` table gives ``setup``); default the
        Quanser stage 1 with its identified parameters.
    settings : dict or settings, optional
        The model's settings; the output step is set to the runs' sample time.
    setup : RigSetup, optional
        Motor, clip and encoder (default: the preset's ``[rig]`` table, else the Quanser's).
    inputs : sequence
        What each of the block's inputs reads (default :data:`LQG_INPUTS`).

    Returns
    -------
    list of RigResult
        In the order of ``runs``.
    """
    from ..models.registry import get_model

    runs = list(runs)
    if not runs or not all(isinstance(r, Run) for r in runs):
        raise TypeError("simulate_runs: runs must be a non-empty list of rig.Run "
                        "(rig.load_runs(folder))")
    if not isinstance(controller, DiscreteController):
        raise TypeError(f"simulate_runs: controller must be a rig.DiscreteController "
                        f"(rig.load_controller), got {type(controller).__name__}")
    if model != "maker":
        get_model(model)                   # an unknown name is refused before any work
    p, setup = _resolve(params, setup)
    order = chain_order(runs)
    chain = [runs[i] for i in order]
    states = dict(zip(order, replay_states(controller, chain, inputs)))
    out: list[RigResult | None] = [None] * len(runs)
    for i in order:
        if model == "maker":
            out[i] = _maker_run(runs[i], controller, states[i], setup, inputs, maker_values)
        else:
            out[i] = _model_run(model, runs[i], controller, states[i], p, settings, setup,
                                inputs)
    return out


def _model_run(model, run: Run, controller, x0, p, settings, setup, inputs) -> RigResult:
    from ..drives import Feedback
    from ..models.registry import get_model, simulate
    from ..outputs import OUTPUT_INFO

    per_ampere = setup.torque_per_ampere / p.gear_ratio      # motor torque at the rotor
    law = controller.linear_controller(inputs, torque_per_unit=setup.torque_per_ampere
                                       / p.gear_ratio,
                                       references={"reference": _reference_signal(run)},
                                       initial_state=x0)
    wrapped = _RigController(law, setup.encoder_step(p.gear_ratio), per_ampere,
                             setup.current_limit)
    drive = Feedback(wrapped, outputs=law.outputs, sample_time=law.sample_time)
    n = len(run.t)
    t_end = float(run.t[-1] - run.t[0]) + run.sample_time
    base = get_model(model).make_settings(settings)
    from dataclasses import replace

    chosen = replace(base, output_step=run.sample_time)
    result = simulate(model, p, drive, t_end, chosen, initial=initial_state_of(run, p))
    coefficients = OUTPUT_INFO["deflection_angle"].combination(p)
    deflection = sum(c * np.asarray(getattr(result, name)) for name, c in coefficients.items())
    k = min(n, len(result.t))
    current = _held(wrapped.log, run.t[:k] - run.t[0])
    return RigResult(run.name, model, run.t[:k].copy(), np.asarray(result.hub_angle)[:k],
                     deflection[:k], current, bool(result.success), result.message, result)


def _held(log, times) -> np.ndarray:
    """The command held at each time (the last sample at or before it)."""
    if not log:
        return np.zeros(len(times))
    t, u = np.array(log).T
    k = np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(u) - 1)
    return u[k]


def _maker_run(run: Run, controller, x0, setup, inputs, values) -> RigResult:
    """The maker's lumped model under the block: the plant held over the log's sample time
    (zero-order hold, exact for the held current), the block every ``sample_time``."""
    import control as ct

    from . import maker

    plant = ct.c2d(maker.lumped_model(values), run.sample_time, "zoh")
    Ap, Bp = plant.A, plant.B[:, 0]
    v = {**maker.PUBLISHED, **(values or {})}
    every = int(round(controller.sample_time / run.sample_time))
    hub0, hub_rate0, defl0, defl_rate0 = start_signals(run)
    s = np.array([hub0, defl0, hub_rate0, defl_rate0])
    x, u = x0.copy(), 0.0
    r = _reference_signal(run)
    step = setup.encoder_step(v.get("gear_ratio", 100.0))
    n = len(run.t)
    hub, defl, cur = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        hub[k], defl[k] = s[0], s[1]
        if k % every == 0:
            signals = {"hub_angle": s[0] if step is None else step * round(s[0] / step),
                       "deflection_angle": s[1], "hub_rate": s[2], "deflection_rate": s[3],
                       "reference": r(run.t[k] - run.t[0])}
            vk = np.array([0.0 if name is None else signals[name] for name in inputs])
            u = float((controller.C @ x + controller.D @ vk)[0])
            u = min(max(u, -setup.current_limit), setup.current_limit)
            x = controller.A @ x + controller.B @ vk
        cur[k] = u
        s = Ap @ s + Bp * u
    return RigResult(run.name, "maker", run.t.copy(), hub, defl, cur)


@dataclass(frozen=True)
class RunComparison:
    """A simulated run against its measurement (angles in degrees).

    Attributes
    ----------
    name, model : str
    rms_hub, rms_deflection : float
        RMS of (model − measured) θ11 and θ12 over the run [deg].
    peak_hub, peak_deflection : float
        Largest |model − measured| [deg].
    ringing_model, ringing_measured : float
        Frequency of θ12's ringing from 1 s after the reference stops [Hz] (nan: none).
    overshoot_model, overshoot_measured : float
        The hub's overshoot beyond the final reference, in % of the step (nan: no step).
    damping_model, damping_measured : float
        The ringing's damping ratio [-].
    """

    name: str
    model: str
    rms_hub: float
    rms_deflection: float
    peak_hub: float
    peak_deflection: float
    ringing_model: float
    ringing_measured: float
    damping_model: float
    damping_measured: float
    overshoot_model: float
    overshoot_measured: float
    valid: bool = True
    notes: tuple = field(default_factory=tuple)

    def as_row(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "notes"}


def _overshoot(t, hub, reference) -> float:
    step = float(reference[-1] - reference[0])
    if abs(step) < 1e-9:
        return math.nan
    beyond = (hub - reference[-1]) * math.copysign(1.0, step)
    return float(100.0 * max(0.0, float(np.max(beyond))) / abs(step))


def compare_run(result: RigResult, run: Run) -> RunComparison:
    """RMS and peak errors of θ11 and θ12 [deg], the ringing (frequency, damping) and the
    hub's overshoot, model against measurement, on the samples both have."""
    n = min(len(result.t), len(run.t))
    dh = (np.asarray(result.hub_angle[:n]) - run.hub_angle[:n]) * _DEG
    dd = (np.asarray(result.deflection_angle[:n]) - run.deflection_angle[:n]) * _DEG
    moving = np.flatnonzero(np.diff(run.reference) != 0.0)
    since = (float(run.t[moving[-1] + 1]) if len(moving) else 0.0) + RINGING_DELAY
    model_ring = ringing_frequency(result.t[:n], result.deflection_angle[:n], since)
    measured_ring = ringing_frequency(run.t, run.deflection_angle, since)
    notes = () if n == len(run.t) else (f"the model's result ends at t = {result.t[n - 1]:g} s",)
    return RunComparison(
        name=run.name, model=result.model,
        rms_hub=float(np.sqrt(np.mean(dh**2))), rms_deflection=float(np.sqrt(np.mean(dd**2))),
        peak_hub=float(np.max(np.abs(dh))), peak_deflection=float(np.max(np.abs(dd))),
        ringing_model=float(model_ring.frequency), ringing_measured=float(measured_ring.frequency),
        damping_model=float(model_ring.damping_ratio),
        damping_measured=float(measured_ring.damping_ratio),
        overshoot_model=_overshoot(result.t[:n], np.asarray(result.hub_angle[:n]),
                                   run.reference[:n]),
        overshoot_measured=_overshoot(run.t, run.hub_angle, run.reference),
        valid=bool(result.success) and n == len(run.t), notes=notes)
