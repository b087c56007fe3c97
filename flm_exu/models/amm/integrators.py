"""The AMM's integration paths in Python: the open-loop torque run (compiled RK4, with or
without stick/slip friction, or scipy's adaptive ``solve_ivp``), the prescribed hub motion
(chunked RK4 or ``solve_ivp``), and the assembly of a torque-driven run's result from its
output samples (:class:`TorqueSamples`, also what the feedback loop gives). Which path a
drive takes is decided in one place, :func:`flm_exu.models.amm.drives.integrate`."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...drives import Drive, PrescribedMotion
from .histories import _assemble, _link_histories, _torque_link_histories
from .kernels import (_derivative, _friction_after_switch, _friction_at_step_start,
                      _integrate_friction, _integrate_prescribed, _integrate_smooth,
                      _output_accel, _prescribed_rate, _prescribed_torques, _switch_fn)
from .settings import AMMSettings
from .system import AMMSystem, initial_vector

#: steps of the prescribed-motion RK4 integrated per compiled call (bounds its scratch arrays)
_CHUNK_STEPS = 1 << 15


def _integrate_adaptive(system: AMMSystem, settings: AMMSettings, y0, knots, out_index,
                        u_a, slope, breaks, fstate=(0.0, 0.0, 1.0)):
    """solve_ivp between the drive's breakpoints, restarted at every stick/slip switch
    (``fstate``: the friction state (stick, slip sign, check) at the start)."""
    # imported here: scipy.integrate is 0.3 s of the module's import and only this path uses it
    from scipy.integrate import solve_ivp

    arrays = system.kernel_arrays
    nq, Ts = system.n_coordinates, arrays[-1][5]
    scratch = (np.zeros(nq), np.zeros(system.mass.shape[0]))
    model = arrays + scratch          # the kernels' trailing arguments
    out_t = knots[out_index]
    Y = np.zeros((len(out_t), len(y0)))
    stuck = np.zeros(len(out_t), dtype=bool)
    Y[0] = y0
    filled = 1
    # the drive is one polynomial between breakpoints: integrate breakpoint to breakpoint
    scale = 1e-12 * max(1.0, knots[-1])
    seg_ends = [i for i in range(1, len(knots))
                if i == len(knots) - 1 or np.min(np.abs(breaks - knots[i]), initial=1.0) < scale]
    y, t, stick, slip_sign = y0.copy(), 0.0, bool(fstate[0]), float(fstate[1])
    check_stick = Ts > 0 and bool(fstate[2])
    nfev, events, start = 0, 0, 0
    for end in seg_ends:
        ua, sl, ta, t_seg_end = u_a[start], slope[start], knots[start], knots[end]
        while t_seg_end - t > 1e-14:
            if Ts > 0 and (stick or check_stick):
                stick, slip_sign = _friction_at_step_start(y, ua + sl * (t - ta), stick,
                                                           slip_sign, check_stick, *model)
                check_stick = False
                if t == 0.0:
                    stuck[0] = stick

            def rhs(tt, yy, stick=stick, slip_sign=slip_sign):
                dy = np.empty_like(yy)
                _derivative(yy, ua + sl * (tt - ta), stick, slip_sign, *model, dy)
                return dy

            def event(tt, yy, stick=stick, slip_sign=slip_sign):
                return _switch_fn(yy, ua + sl * (tt - ta), stick, slip_sign, *model)

            event.terminal, event.direction = True, -1
            wanted = out_t[(out_t > t + 1e-14) & (out_t < t_seg_end - 1e-14)]
            sol = solve_ivp(rhs, (t, t_seg_end), y, method=settings.method,
                            t_eval=np.append(wanted, t_seg_end), rtol=settings.rtol,
                            atol=settings.atol, events=event if Ts > 0 else None)
            nfev += sol.nfev
            if sol.status < 0:
                return Y[:filled], stuck[:filled], 1, nfev, events, sol.message
            states = np.asarray(sol.y).reshape(len(y0), -1).T
            times = np.asarray(sol.t)
            is_output = np.isin(times, out_t)   # t_seg_end may be a breakpoint only
            m = int(is_output.sum())
            Y[filled:filled + m] = states[is_output]
            stuck[filled:filled + m] = stick
            filled += m
            if sol.status == 1:
                t, y = float(sol.t_events[0][0]), sol.y_events[0][0].copy()
                events += 1
                stick, slip_sign, check_stick = _friction_after_switch(
                    y, ua + sl * (t - ta), stick, slip_sign, *model)
                if events > settings.max_events:
                    return Y[:filled], stuck[:filled], 2, nfev, events, ""
            else:
                t, y = t_seg_end, states[-1].copy()
            if not np.all(np.isfinite(y)):
                return Y[:filled], stuck[:filled], 1, nfev, events, ""
        start = end
    return Y[:filled], stuck[:filled], 0, nfev, events, ""


class TorqueSamples(NamedTuple):
    """A torque-driven run at its output samples, before the result is assembled.

    ``Y`` the states (rows: outputs reached), ``u`` the input on the interval that ends at
    each (the state there was reached under it) [N m], ``stuck`` the rotor's stick flags;
    ``friction`` [N m] and ``a0`` (the acceleration of coordinate 0) where the integrator
    gave them (the stick/slip kernel), else None; ``status`` 0 ok, 1 non-finite state, 2
    too many friction switches; ``stats`` for the result; ``detail`` the solver's message.
    """

    Y: np.ndarray
    u: np.ndarray
    stuck: np.ndarray
    friction: np.ndarray | None
    a0: np.ndarray | None
    status: int
    stats: dict
    detail: str = ""


def _open_loop_samples(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
                       grid: tuple, h: float | None, initial=None) -> TorqueSamples:
    """A torque given as a table (``grid``'s u_a, slope) integrated by RK4 (step ``h``) or
    ``solve_ivp``, from rest or from ``initial`` (an InitialState)."""
    knots, out_index, u_a, slope = grid
    model = system.kernel_arrays
    nq = system.n_coordinates
    m, n_out = 2 * nq + 2, len(out_index)
    y, fstate = initial_vector(system, initial)
    scratch = (np.zeros(nq), np.zeros(system.mass.shape[0]))      # qdd, fd
    friction_free = system.params.friction_torque == 0.0
    friction = a0 = None
    if settings.integrator == "rk4":
        Y, u = np.zeros((n_out, m)), np.zeros(n_out)
        if friction_free:      # the default path: no stick/slip logic compiled or run
            filled, status, steps = _integrate_smooth(
                y, knots, out_index, u_a, slope, h, *model, Y, u, np.zeros((4, m)),
                np.zeros(m), *scratch)
            stuck, events = np.zeros(filled, dtype=bool), 0
        else:
            stuck, friction, a0 = np.zeros(n_out, dtype=bool), np.zeros(n_out), np.zeros(n_out)
            filled, status, steps, events = _integrate_friction(
                y, knots, out_index, u_a, slope, h, *model, settings.max_events, Y, u, stuck,
                friction, a0, np.zeros((4, m)), np.zeros(m), *scratch, np.zeros(m),
                np.zeros(m), fstate)
            stuck, friction, a0 = stuck[:filled], friction[:filled], a0[:filled]
        Y, u = Y[:filled], u[:filled]
        stats = {"integrator": "rk4", "step": h, "steps": int(steps), "events": int(events)}
        return TorqueSamples(Y, u, stuck, friction, a0, status, stats)
    Y, stuck, status, nfev, events, detail = _integrate_adaptive(
        system, settings, y, knots, out_index, u_a, slope, drive.breakpoints(t_end), fstate)
    stats = {"integrator": settings.method, "rhs_evaluations": int(nfev),
             "events": int(events)}
    # the input on the interval that ends at each output: the state there was reached
    # under it (at a jump of the input the new value only acts from the next step on)
    t = knots[out_index][:len(Y)]
    seg = np.clip(np.searchsorted(knots, t, side="left") - 1, 0, len(u_a) - 1)
    u = u_a[seg] + slope[seg] * (t - knots[seg])
    return TorqueSamples(Y, u, stuck, None, None, status, stats, detail)


def _torque_result(system: AMMSystem, settings: AMMSettings, drive: Drive, knots, out_index,
                   samples: TorqueSamples):
    """The SimulationResult of a torque-driven run from its output samples."""
    Y, u, stuck, friction, a0, status, stats, detail = samples
    model = system.kernel_arrays
    nq = system.n_coordinates
    scratch = (np.zeros(nq), np.zeros(system.mass.shape[0]))      # qdd, fd
    friction_free = system.params.friction_torque == 0.0
    t = knots[out_index][:len(Y)]
    rigid_rotor = not system.has_rotor and system.rotor_inertia != 0.0
    if settings.integrator == "rk4" and not friction_free:
        pass                     # the friction kernel gave them (also under feedback)
    elif friction_free and not rigid_rotor:
        # nothing to evaluate: the friction torque is zero and the hub torque needs no
        # acceleration (the paper case: a rigid joint without rotor inertia)
        a0, friction = np.zeros(len(Y)), np.zeros(len(Y))
    else:
        a0, friction = np.zeros(len(Y)), np.zeros(len(Y))
        _output_accel(np.ascontiguousarray(Y), u, stuck, *model, a0, friction, *scratch)
    p = system.params
    h_idx = 1 if system.has_rotor else 0
    hub_torque = _hub_torque(system, Y, u, friction, a0)
    if system.has_rotor:
        joint = 0.5 * p.joint_stiffness * (Y[:, 0] - Y[:, 1]) ** 2
    else:
        joint = np.zeros(len(t))
    message = _status_message(status, settings, stats, detail)
    link, outputs = _torque_link_histories(system, settings, Y, u, friction, stuck)
    result = _assemble(system, drive, t, Y[:, :nq], Y[:, nq:2 * nq], Y[:, 2 * nq],
                       Y[:, 2 * nq + 1], hub_torque, joint, h_idx, status == 0, message,
                       stats, {"friction_torque": friction, "stuck": stuck.astype(float)},
                       link, outputs)
    return result


def _hub_torque(system: AMMSystem, Y: np.ndarray, u, friction, a0) -> np.ndarray:
    """The torque the drive applies to the hub [N m] at the stored states Y: the joint
    spring's K_s(α/G − θ), or through a rigid joint G(u + T_f − G c_b θ̇) − G² I_r θ̈ (u
    the input, T_f the friction torque, a0 = θ̈ at each state)."""
    p = system.params
    if system.has_rotor:
        return p.joint_stiffness * (Y[:, 0] - Y[:, 1])
    nq = system.n_coordinates
    return (p.gear_ratio * (u + friction - p.bearing_damping * p.gear_ratio * Y[:, nq])
            - system.rotor_inertia * a0)


def sensor_histories(system: AMMSystem, Y: np.ndarray, u: np.ndarray) -> dict:
    """``root_strain``, ``tip_acceleration`` and ``hub_torque`` at the stored states Y of a
    friction-free torque run (``u`` [N m] the input at each), as its result gives them:
    what a companion run on the fast path (the kernel's states only) is compared by."""
    rows = len(Y)
    stuck, friction, a0 = np.zeros(rows, dtype=bool), np.zeros(rows), np.zeros(rows)
    if not system.has_rotor and system.rotor_inertia != 0.0:
        nq = system.n_coordinates
        _output_accel(np.ascontiguousarray(Y), u, stuck, *system.kernel_arrays, a0,
                      friction, np.zeros(nq), np.zeros(system.mass.shape[0]))
    _, outputs = _torque_link_histories(system, system.settings, Y, u, friction, stuck)
    return {"root_strain": outputs["root_strain"],
            "tip_acceleration": outputs["tip_acceleration"],
            "hub_torque": _hub_torque(system, Y, u, friction, a0)}


def _step_grid(knots: np.ndarray, h: float) -> np.ndarray:
    """Sub-steps per knot interval: the fewest of equal length <= h."""
    return np.maximum(1, np.ceil(np.diff(knots) / h - 1e-9)).astype(np.int64)


def _rk4_prescribed_chunked(drive, y0, knots, out_index, h, model):
    """RK4 on the knot intervals, each cut into equal steps <= h, keeping the output states.

    Integrated in chunks of about ``_CHUNK_STEPS`` steps (the drive's rate and acceleration
    are tabulated per chunk), so the scratch memory does not grow with the run.
    Returns (Y at the outputs reached, status 0 ok / 1 non-finite, steps).
    """
    n_sub = _step_grid(knots, h)
    Y = np.zeros((len(out_index), len(y0)))
    k, yt = np.zeros((4, len(y0) + model[0].shape[0])), np.zeros(len(y0))    # scratch
    Y[0] = y0
    filled, y, steps, k0 = 1, y0.copy(), 0, 0
    n_int = len(knots) - 1
    while k0 < n_int:
        # knot intervals k0 .. k1-1 in this chunk (at least one)
        total = np.cumsum(n_sub[k0:min(n_int, k0 + _CHUNK_STEPS)])
        k1 = k0 + max(1, int(np.searchsorted(total, _CHUNK_STEPS, side="right")))
        m = n_sub[k0:k1]
        idx = np.repeat(np.arange(k0, k1), m)
        ends = np.cumsum(m)
        j = np.arange(1, ends[-1] + 1) - np.repeat(ends - m, m)
        frac = j / np.repeat(m, m)
        times = knots[idx] + frac * (knots[idx + 1] - knots[idx])
        times[ends - 1] = knots[k0 + 1:k1 + 1]      # end exactly on every knot
        times = np.concatenate([[knots[k0]], times])
        stage = np.column_stack([times[:-1], 0.5 * (times[:-1] + times[1:]),
                                 times[1:]]).ravel()
        Yc = np.zeros((len(times), len(y0)))
        rows_filled, status = _integrate_prescribed(
            y, times, np.asarray(drive.rate(stage), float),
            np.asarray(drive.acceleration(stage), float), *model, Yc, k, yt)
        Yc = Yc[:rows_filled]
        steps += len(Yc) - 1
        # outputs at knots k0+1 .. k1: the row of knot k is its step count in the chunk
        row_of_knot = np.concatenate([[0], ends])
        want = out_index[filled:]
        want = want[want <= k1]
        rows = row_of_knot[want - k0]
        rows = rows[rows < len(Yc)]
        Y[filled:filled + len(rows)] = Yc[rows]
        filled += len(rows)
        if status != 0:
            return Y[:filled], 1, steps
        k0 = k1          # y holds the chunk's last state
    return Y[:filled], 0, steps


def _prescribed_result(system, settings, drive: PrescribedMotion, t_end, grid, h):
    knots, out_index = grid[:2]
    Mc, K, C, Minv, _, b, _ = system.kernel_arrays
    p = system.params
    I0 = p.hub_inertia + system.link_inertia     # an ideal drive: the rotor is bypassed
    model = (Mc, K, C, Minv, b, I0)
    n = Mc.shape[0]
    y0 = np.zeros(2 * n + 2)
    if settings.integrator == "rk4":
        Y, status, steps = _rk4_prescribed_chunked(drive, y0, knots, out_index, h, model)
        stats = {"integrator": "rk4", "step": h, "steps": int(steps)}
        detail = ""
    else:
        from scipy.integrate import solve_ivp   # the adaptive path only (0.3 s to import)

        scratch = np.zeros(3 * n + 2)

        def rhs(tt, yy):
            _prescribed_rate(yy, float(drive.rate(tt)), float(drive.acceleration(tt)), *model,
                             scratch)
            return scratch[:2 * n + 2].copy()
        out_t = knots[out_index]
        sol = solve_ivp(rhs, (0.0, t_end), y0, method=settings.method, t_eval=out_t,
                        rtol=settings.rtol, atol=settings.atol,
                        first_step=None)
        Y = sol.y.T
        finite = np.all(np.isfinite(Y), axis=1)
        status = 0 if sol.status == 0 and finite.all() else 1
        Y = Y[:np.argmin(finite)] if not finite.all() else Y   # the valid part only
        stats = {"integrator": settings.method, "rhs_evaluations": int(sol.nfev)}
        detail = "" if sol.status == 0 else sol.message
    t = knots[out_index][:len(Y)]
    theta, rate, accel = (np.asarray(f(t), float) for f in
                          (drive.angle, drive.rate, drive.acceleration))
    hub_torque = np.zeros(len(t))
    _prescribed_torques(np.ascontiguousarray(Y), rate, accel, *model, hub_torque,
                        np.zeros(3 * n + 2))
    q = np.column_stack([theta, Y[:, :n]])
    qd = np.column_stack([rate, Y[:, n:2 * n]])
    message = _status_message(status, settings, stats, detail)
    link, outputs = _link_histories(system, settings, Y, 0, n, rate, theta, I0, accel=accel)
    return _assemble(system, drive, t, q, qd, Y[:, 2 * n], Y[:, 2 * n + 1], hub_torque,
                     np.zeros(len(t)), 0, status == 0, message, stats, {}, link, outputs)


def _status_message(status: int, settings: AMMSettings, stats: dict, detail: str) -> str:
    if status == 0:
        return f"ok ({', '.join(f'{k}={v:.4g}' if isinstance(v, float) else f'{k}={v}' for k, v in stats.items())})"
    if status == 2:
        return (f"more than max_events = {settings.max_events} stick/slip switches: friction "
                f"chatters; raise AMMSettings.max_events or check friction_torque")
    # the advice is added by simulate, which knows the whole run
    return (f"integration failed (non-finite state{': ' + detail if detail else ''}): the "
            f"state diverged after the last sample returned")


