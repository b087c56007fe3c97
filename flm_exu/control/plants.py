"""Linear plants of the models and their exact responses.

- :class:`SecondOrderPlant` (from :mod:`flm_exu.models.plant`): a model linearised about
  rest, M q̈ + C q̇ + K q = b u, as the models' ``linear_plant`` hook gives it.
- :func:`linearize` turns a model's plant into a python-control ``StateSpace`` with one input
  (``torque``, the motor torque [N m]) and the outputs asked for by name
  (:data:`flm_exu.outputs.OUTPUTS`).
- :func:`linear_response` is a plant's exact response to a drive or a Feedback (the
  small-amplitude reference for the models' runs), :func:`harmonic_response` a Bode point
  measured on a run; :func:`tip_normal_acceleration` (the accelerometer's kinematics) is
  :mod:`flm_exu.outputs`'.

python-control is imported only when a plant is built, so that ``import flm_exu`` stays light.
"""

from __future__ import annotations

import math

import numpy as np

from .. import _checks
from ..models.plant import SecondOrderPlant
from ..outputs import check_outputs, tip_normal_acceleration
from ..arm import with_configuration
from ..params import LinkParams

__all__ = ["SecondOrderPlant", "linearize", "arm_equilibrium", "linear_response",
           "harmonic_response",
           "tip_normal_acceleration"]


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


def _arm_entry(model: str, params, configuration, settings, owner: str):
    from ..arm import ArmParams
    from ..models.registry import _check_common, get_model

    entry = get_model(model)
    _check_common(params, systems=entry.load().systems, model_name=model)
    if not isinstance(params, ArmParams):
        raise TypeError(f"{owner}: params must be an ArmParams, got {type(params).__name__}")
    arm = with_configuration(params, configuration, owner)
    return entry, arm, entry.make_settings(settings)


def arm_equilibrium(model: str, arm, configuration=None, settings=None):
    """An arm's static equilibrium at rest in ``configuration``: the joint torques that hold
    it under gravity and the links' static deflections.

    Parameters
    ----------
    model : {"amm", "ancf", "cms"}
    arm : ArmParams
    configuration : sequence of float, optional
        The n joint angles [rad] (relative, as ``ArmParams.joint_angles``); default the
        arm's own.
    settings : settings dataclass, dict or None

    Returns
    -------
    flm_exu.models.plant.ArmEquilibrium
        ``holding_torque`` [N m] (motor side) and ``joint_torque`` [N m] (G u: for rigid
        links the gravity torques of :func:`flm_exu.arm.rigid_dynamics`), each link's static
        ``tip_deflection`` [m], ``root_strain`` [-] and ``deflection`` at ``stations`` [m].
        Without gravity: rest, all zero.
    """
    entry, arm, settings = _arm_entry(model, arm, configuration, settings, "arm_equilibrium")
    return entry.load().arm_equilibrium(arm, settings)


def _linearize_arm(model: str, arm, outputs, settings, configuration):
    import control as ct

    from ..outputs import arm_outputs, check_arm_outputs

    entry, arm, settings = _arm_entry(model, arm, configuration, settings, "linearize")
    n = arm.n_joints
    outputs = (arm_outputs(n, "joint_angle") if outputs is None
               else check_arm_outputs("linearize.outputs", outputs, n))
    plant = entry.load().linear_arm_plant(arm, settings)
    A, B, C, D = plant.state_space_matrices(outputs)
    states = plant.state_names()
    system = ct.ss(A, B, C, D, inputs=[f"torque_{i + 1}" for i in range(n)],
                   outputs=list(outputs), states=states, name=f"{model}_arm_plant")
    system.equilibrium = plant.equilibrium
    return system


def linearize(model: str, params: LinkParams, outputs=None, settings=None,
              configuration=None):
    r"""A model's linear plant about rest, torque → outputs, as a python-control StateSpace.

    For an arm (:class:`~flm_exu.arm.ArmParams`; models ``amm``, ``ancf`` and ``cms``) a MIMO plant
    about the static equilibrium at rest in ``configuration`` (see "Arms" below).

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
        Default ``("hub_angle",)``; for an arm ``joint_angle_1`` … ``joint_angle_n``.
    settings : settings dataclass, dict or None
        The model's numerical settings (AMMSettings: n_modes, shapes; ...).
    configuration : sequence of float, optional
        An arm's n joint angles [rad] to linearise about (relative, as
        ``ArmParams.joint_angles``; default the arm's own). Not for a single link.

    Arms
    ----
    Inputs ``torque_1`` … ``torque_n``: the motor torques' deviations from those that hold
    the equilibrium [N m] (motor side; joint i gets Gᵢ uᵢ). Outputs, any of the arm outputs
    (:func:`flm_exu.outputs.arm_outputs`: ``joint_angle_i`` [rad], ``joint_rate_i``
    [rad/s], ``tip_deflection_i`` [m], ``root_strain_i`` [-]) as deviations from the
    equilibrium. Horizontal (``gravity=None``): about rest, the n free joints give 2n poles
    at 0 and the flexible poles are those of :func:`flm_exu.natural_frequencies` (undamped)
    in the same configuration. Under gravity: about the static equilibrium, the links
    sagged under their weight and held by the joint torques it needs; gravity's stiffness
    is in the plant (a joint above its centre of mass then has a pendulum pair of poles, a
    joint below an unstable pair). The equilibrium is the returned system's
    ``equilibrium`` attribute (:class:`~flm_exu.models.plant.ArmEquilibrium`: the holding
    torques [N m] and static deflections [m]; also :func:`arm_equilibrium`). Joint springs
    at any joint: the motor torque acts on the rotor (as the single link's plant; the
    ``amm`` plant's states ``phi_i`` are the sprung joints' rotors, the gearbox output's
    angle in its housing), under gravity the spring pre-loaded by the holding torque, the
    rotor at qᵢ + Gᵢ uᵢ / K_s (``equilibrium.rotor_angle``; a run starts with the spring
    relaxed). Coulomb friction is left out. The ``ancf`` arm's plant is Exudyn's linearisation of the assembled chain,
    under gravity about the equilibrium Newton's method finds on the chain's static
    residual with the joints held, the constraint forces' stiffness (which Exudyn's
    linearisation lacks) added by central differences
    (:mod:`flm_exu.models.exudyn_adapter.linear`); so is the ``cms`` arm's
    (:mod:`flm_exu.models.cms.arm_plant`), gravity's point force's stiffness added too, and
    refused where gravity's axial loads would stiffen its links beyond
    ``CMSSettings.max_stiffening_error`` (its bodies are linear in their deformation: the
    ``ancf`` carries that prestress).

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

    from ..arm import ArmParams
    from ..models.registry import get_model

    if isinstance(params, ArmParams):
        return _linearize_arm(model, params, outputs, settings, configuration)
    if configuration is not None:
        raise TypeError("linearize.configuration is an arm's joint angles: a single link "
                        "is linearised about rest (give an ArmParams, or leave it None)")
    entry = get_model(model)
    outputs = _check_outputs(("hub_angle",) if outputs is None else outputs)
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
# The linear response, measured responses, the accelerometer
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
