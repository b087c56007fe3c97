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

from ..results import OutputNotVouched, SimulationError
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
        θ11 and θ12 [rad] as the rig logs them: θ12 the strain gauge's reading, (2/3)(L/t) ε
        at the root, through the rig's strain filter (``RigSetup.deflection_filter``).
    current : ndarray
        The clipped current command held at each sample [A].
    success : bool
        Whether the model vouches for the run (``result.success``; the maker's model: True).
    message : str
    result : SimulationResult or None
        The model's whole result (None for the maker's model).
    deflection_raw : ndarray or None
        The model's θ12 before the strain filter [rad].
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
    deflection_raw: Any = None

    #: the rig's outputs (the model result's outputs of the same names)
    OUTPUTS = ("hub_angle", "deflection_angle")

    @property
    def vouched(self) -> tuple[str, ...]:
        """The rig's outputs (``hub_angle``, ``deflection_angle``) the model's checks vouch
        for (:attr:`flm_exu.results.SimulationResult.coverage`; the CMS's θ12 is its
        solid's strain at the clamp, which no check estimates). The maker's lumped model
        has no checks: none."""
        if self.result is None:
            return ()
        out = []
        for name in self.OUTPUTS:
            try:
                self.result.check(name)
            except SimulationError:
                continue
            out.append(name)
        return tuple(out)

    def check(self, *outputs: str) -> "RigResult":
        """Return self, or raise :class:`~flm_exu.results.SimulationError` if the model's
        run failed, or :class:`~flm_exu.results.OutputNotVouched` if a named rig output
        (``"hub_angle"``, ``"deflection_angle"``) is not vouched for (the maker's lumped
        model, which has no checks: any named output)."""
        for name in outputs:
            if name not in self.OUTPUTS:
                raise ValueError(f"RigResult.check: {name!r} is not a rig output; valid: "
                                 f"{', '.join(self.OUTPUTS)}")
        if self.result is None:
            if outputs:
                raise OutputNotVouched(f"{self.model}: the maker's lumped model has no "
                                       f"checks; nothing vouches for its {outputs[0]}")
            return self
        self.result.check(*outputs)
        return self

    def __repr__(self) -> str:
        return (f"RigResult({self.name!r}, {self.model}, {'ok' if self.success else 'FAILED'}, "
                f"{len(self.t)} samples)")


class _RigSignals:
    """The rig's sensor chain and controller, called by the models' Feedback at every logged
    sample (the log's sample time): the hub angle rounded as the encoder does; the
    deflection angle through the strain filter (a second-order low-pass, states [y, ẏ],
    held over the sample: zero-order hold), as the rig logs it; the block every
    ``sample_time`` of its own on those signals and the logged reference, its command
    clipped and held. Keeps the logged-equivalent signals and the current per sample."""

    def __init__(self, controller: DiscreteController, x0, inputs, reference, setup: RigSetup,
                 gear_ratio: float, log_step: float, filter_start=(0.0, 0.0)):
        self.block, self.x0, self.inputs = controller, np.array(x0), inputs
        self.reference = reference
        self.per_ampere = setup.torque_per_ampere / gear_ratio       # at the rotor
        self.limit = setup.current_limit
        self.encoder_step = setup.encoder_step(gear_ratio)
        self.sample_time = log_step
        self.every = int(round(controller.sample_time / log_step))
        if self.every < 1 or abs(self.every * log_step - controller.sample_time) > 1e-9:
            raise ValueError(f"the controller's sample time {controller.sample_time:g} s is "
                             f"not a whole number of the log's {log_step:g} s")
        needed = {"hub_angle", "deflection_angle"} | {n for n in inputs
                                                      if n in ("hub_rate", "deflection_rate")}
        self.outputs = tuple(n for n in ("hub_angle", "deflection_angle", "hub_rate",
                                         "deflection_rate") if n in needed)
        self.filter = None
        if setup.deflection_filter is not None:
            from scipy.signal import cont2discrete

            wn = 2.0 * math.pi * setup.deflection_filter[0]
            zeta = setup.deflection_filter[1]
            A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
            B = np.array([[0.0], [wn * wn]])
            Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), log_step, "zoh")
            self.filter = (Ad, Bd[:, 0])
        self.filter_start = np.array(filter_start, float)
        self.reads_raw = setup.controller_reads == "raw"
        self.reset()

    def reset(self) -> None:
        self.x, self.k, self.u = self.x0.copy(), 0, 0.0
        self.z = self.filter_start.copy()
        self.log: list[tuple[float, float, float, float]] = []

    def read(self, t: float, hub: float, deflection: float, rates=None) -> float:
        """One logged sample: the rig's signals from the plant's, the current [A] to hold."""
        if self.encoder_step is not None:
            hub = self.encoder_step * round(hub / self.encoder_step)
        if self.filter is not None:
            logged = float(self.z[0])
            self.z = self.filter[0] @ self.z + self.filter[1] * deflection
        else:
            logged = deflection
        if self.k % self.every == 0:
            rates = rates or {}
            signals = {"hub_angle": hub,
                       "deflection_angle": deflection if self.reads_raw else logged,
                       "reference": self.reference(t),
                       "hub_rate": rates.get("hub_rate", 0.0),
                       "deflection_rate": rates.get("deflection_rate", 0.0)}
            v = np.array([0.0 if n is None else float(signals[n]) for n in self.inputs])
            u = float((self.block.C @ self.x + self.block.D @ v)[0])
            self.x = self.block.A @ self.x + self.block.B @ v
            self.u = min(max(u, -self.limit), self.limit)
        self.k += 1
        self.log.append((float(t), hub, logged, self.u))
        return self.u

    def __call__(self, t, y):
        rates = {n: y[n] for n in ("hub_rate", "deflection_rate") if n in y}
        return self.read(t, y["hub_angle"], y["deflection_angle"], rates) * self.per_ampere

    def reference_table(self, times) -> np.ndarray:
        """The reference at each sample instant [rad] (for the compiled loop)."""
        return np.array([self.reference(float(t)) for t in times])

    def compiled_chain(self):
        """This chain as the arrays of the AMM's compiled loop (its ``_chain_law``), and a
        ``finish(times, logs, n, u, z, x)`` that leaves this object as the Python calls
        would have (the same history to round-off, the per-sample log). The chain reads the
        outputs linear in the state (hub angle, deflection angle, hub rate); None for a
        block that reads the deflection rate (the models' outputs lack it)."""
        names = self.outputs
        if "deflection_rate" in names:
            return None
        codes = {None: -1, "hub_angle": -2, "deflection_angle": -3, "reference": -4}
        imap = np.array([codes[n] if n in codes else names.index(n) for n in self.inputs],
                        dtype=np.int64)
        has_filter = self.filter is not None
        Ad = self.filter[0] if has_filter else np.zeros((2, 2))
        Bd = self.filter[1] if has_filter else np.zeros(2)
        prm = np.array([self.encoder_step or 0.0, float(self.every), self.per_ampere,
                        self.limit, 1.0 if self.reads_raw else 0.0,
                        1.0 if has_filter else 0.0, 0.0, 0.0])
        block = self.block

        def finish(times, logs, n, u, z, x):
            self.log = [(float(t), *map(float, row)) for t, row in zip(times[:n], logs[:n])]
            self.k, self.u, self.z, self.x = n, float(u), np.array(z), np.array(x)

        return (names, prm, np.ascontiguousarray(Ad, float), np.ascontiguousarray(Bd, float),
                self.filter_start.astype(float).copy(),
                np.ascontiguousarray(block.A, float), np.ascontiguousarray(block.B, float),
                np.ascontiguousarray(block.C[0], float), np.ascontiguousarray(block.D[0], float),
                self.x0.astype(float).copy(), imap, finish)


def _filter_start(run: Run, setup: RigSetup):
    """The strain filter's state [y, ẏ] at the run's start (the logged θ12 and its rate) and
    the raw deflection angle and rate behind it, read as the ringing at the run's measured
    frequency ω (ÿ = −ω² y): raw = y + (2ζ/ωₙ) ẏ + ÿ/ωₙ², its rate likewise."""
    return _memo(("filter", id(run), setup.deflection_filter), (run,),
                 lambda: _filter_start_of(run, setup))


def _filter_start_of(run: Run, setup: RigSetup):
    from .runs import measured_ringing

    _, _, y, y_t = start_signals(run)
    if setup.deflection_filter is None:
        return (y, y_t), (y, y_t)
    wn = 2.0 * math.pi * setup.deflection_filter[0]
    zeta = setup.deflection_filter[1]
    f = measured_ringing(run).frequency
    w2 = (2.0 * math.pi * f) ** 2 if math.isfinite(f) else 0.0
    raw = y * (1.0 - w2 / wn**2) + 2.0 * zeta / wn * y_t
    raw_t = y_t * (1.0 - w2 / wn**2) - 2.0 * zeta / wn * w2 * y
    return (y, y_t), (raw, raw_t)


def _reference_signal(run: Run):
    """r(t) as logged (the sample at or just before t)."""
    t0, dt = float(run.t[0]), run.sample_time
    # a read-only copy: the function keeps no state, so the checks' companions may call it
    # again (flm_exu.drives.Feedback.fresh)
    values = np.array(run.reference, dtype=float)
    values.setflags(write=False)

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


#: the last replays and filter starts (their inputs kept alive with them, so that the ids
#: that key them stay theirs): an identification asks for the same ones at every evaluation
_MEMO: dict = {}
_MEMO_MAX = 64


def _memo(key, objects, compute):
    if key in _MEMO:
        return _MEMO[key][1]
    value = compute()
    _MEMO[key] = (objects, value)
    while len(_MEMO) > _MEMO_MAX:
        del _MEMO[next(iter(_MEMO))]
    return value


def replay_states(controller: DiscreteController, chain: list[Run], inputs=LQG_INPUTS
                  ) -> list[np.ndarray]:
    """The block's state at the start of each run of ``chain`` (in recording order).

    The first run starts from the block's rest state for its first input v₀, x = (I − A)⁻¹ B v₀
    (least squares if I − A is singular); the block then runs on the logged signals at its
    sample instants (every ``sample_time``, the sample at or before each), run after run.
    """
    key = ("replay", id(controller), tuple(id(r) for r in chain), tuple(inputs))
    states = _memo(key, (controller, tuple(chain)),
                   lambda: _replay(controller, chain, inputs))
    return [x.copy() for x in states]


def _replay(controller: DiscreteController, chain: list[Run], inputs) -> list[np.ndarray]:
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


def initial_state_of(run: Run, params, setup: RigSetup | None = None):
    """The measured state at the run's start as an :class:`~flm_exu.InitialState`, the one a
    model run of :func:`simulate_runs` starts from: θ11, θ̇11 logged; θ12 and θ̇12 from a
    straight line fitted to the first 8 ms (the strain signal's noise averaged; the ringing
    moves it by < 0.5 % of its amplitude in that time), and, with a ``setup`` whose strain
    filter the log went through, the raw deflection behind it (:func:`_filter_start`)."""
    from ..initial import InitialState

    hub, hub_rate, _, _ = start_signals(run)
    _, raw = _filter_start(run, setup if setup is not None
                           else RigSetup(deflection_filter=None))
    return InitialState.from_outputs(params, hub_angle=hub, hub_rate=hub_rate,
                                     deflection_angle=raw[0], deflection_rate=raw[1])


def start_signals(run: Run) -> tuple[float, float, float, float]:
    """(θ11, θ̇11, θ12, θ̇12) at the run's start [rad, rad/s] (see :func:`initial_state_of`)."""
    n = min(_FIT_SAMPLES, len(run.t))
    slope, value = np.polyfit(run.t[:n] - run.t[0], run.deflection_angle[:n], 1)
    rate = 0.0 if run.hub_rate is None else float(run.hub_rate[0])
    return float(run.hub_angle[0]), rate, float(value), float(slope)


def _resolve(params, setup, owner: str = "simulate_runs"):
    """(LinkParams, RigSetup): a preset gives both (its ``[rig]`` table); a LinkParams needs
    ``setup`` (no rig's values are assumed for a link given by hand)."""
    from ..params import LinkParams

    if isinstance(params, (str, Path)):
        p = LinkParams.from_preset(params)
        if setup is None:
            setup = RigSetup.from_preset(params)      # ValueError naming the file if none
    elif isinstance(params, LinkParams):
        p = params
        if setup is None:
            raise TypeError(f"{owner}: params is a LinkParams, so give setup= too: the rig's "
                            f"motor, current clip, encoder and strain filter "
                            f"(rig.RigSetup(torque_per_ampere=..., current_limit=..., "
                            f"encoder_counts=..., deflection_filter=...), or "
                            f"rig.RigSetup.from_preset('quanser_2dsfl_stage1') for the "
                            f"Quanser's)")
    else:
        raise TypeError(f"{owner}: params must be a LinkParams or a preset name, got "
                        f"{type(params).__name__}")
    if not isinstance(setup, RigSetup):
        raise TypeError(f"{owner}: setup must be a rig.RigSetup, got {type(setup).__name__}")
    return p, setup


def simulate_runs(model: str, runs: list[Run], controller: DiscreteController,
                  params=DEFAULT_PARAMS, settings: Any = None, setup: RigSetup | None = None,
                  inputs=LQG_INPUTS, maker_values: dict | None = None,
                  recording: list[Run] | None = None) -> list[RigResult]:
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
    recording : list of Run, optional
        The whole recording ``runs`` belong to, when ``runs`` is only part of it (the
        chain and the controller's replayed state come from the recording).

    Returns
    -------
    list of RigResult
        In the order of ``runs``.
    """
    from ..models.registry import get_model

    if isinstance(runs, Run):
        raise TypeError("simulate_runs: runs must be a list of rig.Run; for one run give "
                        "[run] (and recording= the whole recording it belongs to)")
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
    if len(inputs) != controller.n_inputs:
        raise ValueError(f"simulate_runs: inputs names {len(inputs)} signals, but the "
                         f"controller {controller.name!r} takes {controller.n_inputs}; give "
                         f"inputs= one name per input (an output name, 'reference', or None)")
    if not math.isclose(setup.current_limit, controller.umax, rel_tol=1e-9):
        import warnings

        warnings.warn(f"simulate_runs: the rig's current clip RigSetup.current_limit = "
                      f"{setup.current_limit:g} A differs from the controller's umax = "
                      f"{controller.umax:g} A; the RigSetup's is used", stacklevel=2)
    whole = list(recording) if recording is not None else runs
    order = chain_order(whole)
    chain = [whole[i] for i in order]
    replayed = {id(run): x for run, x in zip(chain, replay_states(controller, chain, inputs))}
    missing = [run.name for run in runs if id(run) not in replayed]
    if missing:
        raise ValueError(f"simulate_runs: run(s) {missing} are not in the recording")
    states = {i: replayed[id(run)] for i, run in enumerate(runs)}
    out: list[RigResult | None] = [None] * len(runs)
    for i in range(len(runs)):
        if model == "maker":
            out[i] = _maker_run(runs[i], controller, states[i], setup, inputs, maker_values)
        else:
            out[i] = _model_run(model, runs[i], controller, states[i], p, settings, setup,
                                inputs)
    return out


def _model_run(model, run: Run, controller, x0, p, settings, setup, inputs) -> RigResult:
    from dataclasses import replace

    from ..drives import Feedback
    from ..models.registry import get_model, simulate
    from ..outputs import OUTPUT_INFO

    logged0, _ = _filter_start(run, setup)
    signals = _RigSignals(controller, x0, inputs, _reference_signal(run), setup, p.gear_ratio,
                          run.sample_time, logged0)
    drive = Feedback(signals, outputs=signals.outputs, sample_time=run.sample_time)
    n = len(run.t)
    t_end = float(run.t[-1] - run.t[0]) + run.sample_time
    chosen = replace(get_model(model).make_settings(settings), output_step=run.sample_time)
    result = simulate(model, p, drive, t_end, chosen, initial=initial_state_of(run, p, setup))
    coefficients = OUTPUT_INFO["deflection_angle"].combination(p)
    raw = sum(c * np.asarray(getattr(result, name)) for name, c in coefficients.items())
    k = min(n, len(result.t), len(signals.log))
    log = np.array(signals.log[:k]).reshape(-1, 4)
    return RigResult(run.name, model, run.t[:k].copy(), np.asarray(result.hub_angle)[:k],
                     log[:, 2], log[:, 3], bool(result.success), result.message, result,
                     deflection_raw=raw[:k])


def _held(log, times) -> np.ndarray:
    """The command held at each time (the last sample at or before it)."""
    if not log:
        return np.zeros(len(times))
    t, u = np.array(log).T
    k = np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(u) - 1)
    return u[k]


def _maker_run(run: Run, controller, x0, setup, inputs, values) -> RigResult:
    """The maker's lumped model under the block and the same sensor chain: the plant held
    over the log's sample time (zero-order hold, exact for the held current)."""
    import control as ct

    from . import maker

    plant = ct.c2d(maker.lumped_model(values), run.sample_time, "zoh")
    Ap, Bp = plant.A, plant.B[:, 0]
    v = {**maker.PUBLISHED, **(values or {})}
    logged0, raw0 = _filter_start(run, setup)
    hub0, hub_rate0, _, _ = start_signals(run)
    signals = _RigSignals(controller, x0, inputs, _reference_signal(run), setup,
                          v["gear_ratio"], run.sample_time, logged0)
    s = np.array([hub0, raw0[0], hub_rate0, raw0[1]])
    n = len(run.t)
    hub, raw = np.zeros(n), np.zeros(n)
    for k in range(n):
        hub[k], raw[k] = s[0], s[1]
        u = signals.read(run.t[k] - run.t[0], s[0], s[1],
                         {"hub_rate": s[2], "deflection_rate": s[3]})
        s = Ap @ s + Bp * u
    log = np.array(signals.log)
    return RigResult(run.name, "maker", run.t.copy(), hub, log[:, 2], log[:, 3],
                     deflection_raw=raw)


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
    hub's overshoot, model against measurement, on the samples both have.

    Raises TypeError for arguments of the wrong kind (or order), ValueError for a result of
    another run or one without samples."""
    if not isinstance(result, RigResult) or not isinstance(run, Run):
        raise TypeError(f"compare_run(result, run): a rig.RigResult and the rig.Run it "
                        f"simulates, got {type(result).__name__} and {type(run).__name__}")
    if result.name != run.name:
        raise ValueError(f"compare_run: the result is of run {result.name!r}, not of "
                         f"{run.name!r}")
    n = min(len(result.t), len(run.t))
    if n < 2:
        raise ValueError(f"compare_run: the {result.model} result of {run.name!r} has "
                         f"{len(result.t)} sample(s): nothing to compare"
                         + (f" ({result.message})" if result.message else ""))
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
