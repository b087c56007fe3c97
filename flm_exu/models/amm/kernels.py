"""The AMM's compiled (numba) kernels: the equations, the RK4 step they share, the
integration loops (smooth, stick/slip friction, a linear controller in the loop, prescribed
hub motion) and the row-by-row output histories.

Layout of the state y = [q (nq), q̇ (nq), E_dissipated, W_input]. Rotor coordinate index 0
(the hub itself for a rigid joint); hub index h; modes from h+1. The model enters as flat
arrays (AMMSystem.kernel_arrays): Mc = M̃, K, C = βK, Minv = M⁻¹ (n × n), g = M⁻¹b, b (n),
c = (I0, Jr, Ks, G, c_b, T_s, has_rotor, bᵀg).

Written for compile time as much as for speed (measured in benchmarks/bench_amm.py): each
kernel is one flat function that allocates nothing (the caller passes its output and scratch
arrays) and returns only scalars; the equations live once, in ``_accel``, and the RK4 step
once, in ``_rk4_step`` (its stage states and weighted sum in ``_rk4_stage_state`` and
``_rk4_update``, which the prescribed-motion loop shares), all inlined into their callers
(numba IR inlining). Array allocation, slicing and tuples of arrays inside a kernel cost ~2 s
of compile time, and a call to another kernel on every RK4 stage tripled the run time, so the
step is inlined, not called. The stepping loops are compiled without numba's reference
counting (``_nrt=False``): they allocate nothing, and the counts numba adds for the arrays
handed through an inlined function cost ~50 % of the smooth kernel's time (measured with
the shared ``_rk4_step``; without them it runs as fast as the stage loop written out did,
the stick/slip kernel 1.6 x faster). Each kernel compiles (or loads from numba's cache) on its first
call, so a run pays only for its own path: the default run (no friction) needs
``_integrate_smooth`` alone (~1.5 s from an empty cache); friction adds
``_integrate_friction`` with ``_locate`` and ``_dynamics``; a prescribed motion
``_integrate_prescribed`` and ``_prescribed_torques``; the adaptive integrator
``_derivative`` and ``_output_accel``.
"""

from __future__ import annotations

import math

from numba import njit, prange

from ... import _oneoff

_oneoff.watch_numba()   # the kernels' compilation is a one-off cost (result.setup_time)

@njit(cache=True, inline="always")
def _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Accelerations (into qdd); returns friction torque (motor side), input and dissipated power.

    ``stick``: the rotor is held by stiction (its rate is zero and stays zero); otherwise the
    rotor slips with kinetic friction −T_s·slip_sign. The mass matrix [[m(δ), bᵀ], [b, M]]
    is solved by block elimination with the constant M⁻¹ and g = M⁻¹b precomputed: only the
    scalar m(δ) − bᵀg changes with the state (a rotor row, if any, is uncoupled in the mass).
    ``fd`` is scratch of length n.
    """
    I0, Jr, Ks, G, cb, Ts, bg = c[0], c[1], c[2], c[3], c[4], c[5], c[7]
    n = Mc.shape[0]
    h = 1 if c[6] > 0.5 else 0
    d0 = h + 1
    nq = d0 + n
    th_d = y[nq + h]
    dmd = 0.0
    dmv = 0.0
    p_struct = 0.0
    gf = 0.0
    for i in range(n):
        a = 0.0
        cv = 0.0
        ks = 0.0
        cs = 0.0
        for j in range(n):
            a += Mc[i, j] * y[d0 + j]
            cv += Mc[i, j] * y[nq + d0 + j]
            ks += K[i, j] * y[d0 + j]
            cs += C[i, j] * y[nq + d0 + j]
        dmd += y[d0 + i] * a
        dmv += y[d0 + i] * cv
        fd[i] = th_d * th_d * a - ks - cs
        gf += g[i] * fd[i]
        p_struct += y[nq + d0 + i] * cs
    schur = I0 + dmd - bg
    f_hub = -2.0 * th_d * dmv
    motor_rate = G * y[nq]
    drive = u - cb * motor_rate          # motor-side torque on the rotor, friction aside
    if h == 1:
        spring = Ks * (y[0] - y[1])
        f_hub += spring
        if stick:
            qdd[0] = 0.0
            friction = spring / G - drive
        else:
            friction = -Ts * slip_sign
            qdd[0] = (G * (drive + friction) - spring) / Jr
        th_dd = (f_hub - gf) / schur
    elif stick:
        th_dd = 0.0
        friction = -f_hub / G - drive
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Minv[i, j] * fd[j]
            friction += b[i] * s / G
    else:
        friction = -Ts * slip_sign
        th_dd = (f_hub + G * (drive + friction) - gf) / schur
    qdd[h] = th_dd
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Minv[i, j] * fd[j]
        qdd[d0 + i] = s - g[i] * th_dd
    p_in = u * motor_rate
    p_diss = -friction * motor_rate + cb * motor_rate * motor_rate + p_struct
    return friction, p_in, p_diss


@njit(cache=True, inline="always")
def _rk4_stage_state(y, h, k, s, yt):
    """The state at which stage ``s`` (0 … 3) of a classical RK4 step of size h from y
    evaluates the right-hand side (into yt): y, y + h/2 k₀, y + h/2 k₁, y + h k₂."""
    m = y.shape[0]
    if s == 0:
        for i in range(m):
            yt[i] = y[i]
    elif s == 3:
        for i in range(m):
            yt[i] = y[i] + h * k[2, i]
    else:
        for i in range(m):
            yt[i] = y[i] + 0.5 * h * k[s - 1, i]


@njit(cache=True, inline="always")
def _rk4_update(y, h, k, y_out):
    """y + h/6 (k₀ + 2k₁ + 2k₂ + k₃) into y_out (which may be y)."""
    for i in range(y.shape[0]):
        y_out[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])


@njit(cache=True, inline="always")
def _rk4_step(y, h, u0, sl, stick, slip_sign, Mc, K, C, Minv, g, b, c, k, yt, qdd, fd,
              y_out):
    """One classical RK4 step of the torque-driven equations (``_accel``) from y over h,
    into y_out (which may be y), with the input u(t) = u0 + sl (t − t₀) on the step and the
    friction state (stick, slip_sign) held. k (4 × len(y)), yt (len(y)), qdd (nq), fd (n)
    are scratch; k holds the stages on return."""
    m = y.shape[0]
    nq = (m - 2) // 2
    um = u0 + 0.5 * h * sl
    for s in range(4):
        _rk4_stage_state(y, h, k, s, yt)
        if s == 0:
            us = u0
        elif s == 3:
            us = u0 + h * sl
        else:
            us = um
        _, p_in, p_diss = _accel(yt, us, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)
        for i in range(nq):
            k[s, i] = yt[nq + i]
            k[s, nq + i] = qdd[i]
        k[s, 2 * nq] = p_diss
        k[s, 2 * nq + 1] = p_in
    _rk4_update(y, h, k, y_out)


@njit(cache=True, _nrt=False)
def _integrate_smooth(y, knots, out_index, u_a, slope, h_max, Mc, K, C, Minv, g, b, c, Y,
                      u_out, k, yt, qdd, fd):
    """Fixed-step RK4 over the intervals between ``knots``, without friction (T_s = 0).

    ``y`` (the initial state) is advanced in place. Fills Y[i] (the state) and u_out[i] (the
    input on the interval that ends there: the state was reached under it) at the output
    knots; k (4 × len(y)), yt (len(y)), qdd (nq), fd (n) are scratch. Returns (outputs
    filled, status 0 ok / 1 non-finite state, steps).
    """
    m = y.shape[0]
    n_out = out_index.shape[0]
    steps = 0
    status = 0
    for i in range(m):
        Y[0, i] = y[i]
    u_out[0] = u_a[0]
    k_out = 1
    for kk in range(knots.shape[0] - 1):
        t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
        n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
        h_nom = (t_end - t) / n_sub
        ua, sl = u_a[kk], slope[kk]
        while t_end - t > 1e-14:
            h = min(h_nom, t_end - t)
            # one classical RK4 step; u(t) = u_a + slope (t − t_a) on the interval
            _rk4_step(y, h, ua + sl * (t - t_a), sl, False, 0.0, Mc, K, C, Minv, g, b, c, k,
                      yt, qdd, fd, y)
            steps += 1
            t += h
        finite = True
        for i in range(m):
            finite = finite and math.isfinite(y[i])
        if not finite:
            status = 1
            break
        if k_out < n_out and out_index[k_out] == kk + 1:
            for i in range(m):
                Y[k_out, i] = y[i]
            u_out[k_out] = ua + sl * (knots[kk + 1] - knots[kk])
            k_out += 1
    return k_out, status, steps


@njit(cache=True, parallel=True)
def _integrate_smooth_many(y, knots, out_index, u_a, slope, h_max, Mc, K, C, Minv, g, b, c,
                           Y, u_out, k, yt, qdd, fd, filled, status, steps):
    """:func:`_integrate_smooth` for many cases on one time grid, in parallel over the cases
    (the first axis of every array but the grid's; ``filled``, ``status``, ``steps`` get
    each case's returns). Each case runs the same compiled loop on its own rows, so its
    numbers are the single run's, bit for bit (no reduction across cases, no fastmath)."""
    for i in prange(y.shape[0]):
        f, s, st = _integrate_smooth(y[i], knots, out_index, u_a, slope, h_max[i], Mc[i],
                                     K[i], C[i], Minv[i], g[i], b[i], c[i], Y[i], u_out[i],
                                     k[i], yt[i], qdd[i], fd[i])
        filled[i] = f
        status[i] = s
        steps[i] = st


@njit(cache=True)
def _output_accel(Y, u, stuck, Mc, K, C, Minv, g, b, c, a0, friction, qdd, fd):
    """Acceleration of coordinate 0 and friction torque at the stored states (into a0,
    friction), for the hub torque; qdd (nq), fd (n) are scratch."""
    nq = (Y.shape[1] - 2) // 2
    for i in range(Y.shape[0]):
        rate = Y[i, nq]
        sign = 1.0 if rate > 0.0 else (-1.0 if rate < 0.0 else 0.0)
        fr, _, _ = _accel(Y[i], u[i], stuck[i], sign, Mc, K, C, Minv, g, b, c, qdd, fd)
        friction[i] = fr
        a0[i] = qdd[0]


@njit(cache=True)
def _derivative(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd, dy):
    """dy/dt of y = [q, q̇, E_diss, W_in] (into dy): the adaptive integrator's right-hand side."""
    nq = (y.shape[0] - 2) // 2
    _, p_in, p_diss = _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)
    for i in range(nq):
        dy[i] = y[nq + i]
        dy[nq + i] = qdd[i]
    dy[2 * nq] = p_diss
    dy[2 * nq + 1] = p_in


# ---- stick/slip friction: compiled on the first run with friction_torque > 0 --------------
# The friction kernel and the switch location step like ``_integrate_smooth`` (the same
# ``_rk4_step``); the holding torque is a separate, not inlined function (``_dynamics``): it
# runs only while the rotor sticks or at a switch, and each inlined copy of the equations
# costs compile time on every first run with friction.
@njit(cache=True)
def _dynamics(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """``_accel`` as a function of its own, for what runs only while the rotor sticks or at a
    switch (an inlined copy there would cost compile time, not run time): accelerations into
    qdd; returns (friction torque [N m, motor side], input power, dissipated power). With
    ``stick``, the friction torque is the one that keeps the rotor at rest (the holding
    torque)."""
    return _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)


@njit(cache=True, inline="always")
def _switch_fn(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Switching function: > 0 while the current friction state holds, crosses 0 at a switch.

    Slip: slip_sign · α̇ (the rotor rate reaching zero). Stick: T_s − |holding torque|.
    """
    if stick:
        return c[5] - abs(_dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0])
    return slip_sign * y[(y.shape[0] - 2) // 2]


@njit(cache=True, inline="always")
def _friction_at_step_start(y, u, stick, slip_sign, check_stick, Mc, K, C, Minv, g, b, c,
                            qdd, fd):
    """Friction state for the step starting at state y: (stick, slip_sign).

    Sticking is decided only where the rotor came to rest (``check_stick``); a rotor that
    sticks, or is at rest, slips once the holding torque exceeds T_s (also when the input
    jumps), against that torque. The rotor rate of a rotor that sticks is set to zero in y.
    """
    fr = _dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
    if abs(fr) <= c[5]:
        if check_stick:
            y[(y.shape[0] - 2) // 2] = 0.0
            return True, slip_sign
        return stick, slip_sign
    return False, (-1.0 if fr > 0.0 else 1.0)


@njit(cache=True, inline="always")
def _friction_after_switch(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Friction state after a located switch at state y: (stick, slip_sign, check_stick).

    A sticking rotor whose holding torque reached T_s slips against it; a slipping rotor whose
    rate reached zero is set exactly at rest, to stick or reverse as the next step decides.
    """
    if stick:
        fr = _dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
        return False, (-1.0 if fr > 0.0 else 1.0), False
    y[(y.shape[0] - 2) // 2] = 0.0
    return False, slip_sign, True


@njit(cache=True, _nrt=False)
def _locate(y, t, h, u_a, slope, t_a, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd,
            k, yt, y_try):
    """Step size τ in (0, h] at which the switching function of an RK4 step from y vanishes.

    Illinois-modified regula falsi on τ ↦ g(RK4(y, τ)), g(0) ≥ 0 > g(h), to |Δτ| < 1e-13 s
    (at most 200 trials). The state at τ is left in y_try. One loop takes every RK4 step (the
    full step, the trials, the final step at the bracket's end), so the RK4 step
    (``_rk4_step``, as in ``_integrate_smooth``) is compiled into it once.
    """
    lo, hi = 0.0, h
    g_lo = _switch_fn(y, u_a + slope * (t - t_a), stick, slip_sign, Mc, K, C, Minv, g, b, c,
                      qdd, fd)
    g_hi = 0.0
    side = 0
    trials = 0
    phase = 0                  # 0: the full step h; 1: the trials; 2: the final step at hi
    hs = h
    while True:
        _rk4_step(y, hs, u_a + slope * (t - t_a), slope, stick, slip_sign, Mc, K, C, Minv,
                  g, b, c, k, yt, qdd, fd, y_try)
        if phase == 2:
            return hi
        gv = _switch_fn(y_try, u_a + slope * (t + hs - t_a), stick, slip_sign, Mc, K, C, Minv,
                        g, b, c, qdd, fd)
        if phase == 0:
            g_hi = gv
            phase = 1
        else:
            trials += 1
            if gv > 0.0:
                lo, g_lo = hs, gv
                if side == 1:
                    g_hi *= 0.5
                side = 1
            elif gv < 0.0:
                hi, g_hi = hs, gv
                if side == -1:
                    g_lo *= 0.5
                side = -1
            else:
                return hs
        if trials >= 200 or hi - lo < 1e-13:
            phase, hs = 2, hi
        else:
            tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo) if g_lo != g_hi else 0.5 * (lo + hi)
            if not lo < tau < hi:
                tau = 0.5 * (lo + hi)
            hs = tau


@njit(cache=True, _nrt=False)
def _integrate_friction(y, knots, out_index, u_a, slope, h_max, Mc, K, C, Minv, g, b, c,
                        max_events, Y, u_out, stuck, friction, a0, k, yt, qdd, fd, y_new,
                        y_try, fstate):
    """Fixed-step RK4 with located stick/slip switches over the intervals between ``knots``.

    As ``_integrate_smooth`` (``y`` advanced in place, Y and u_out filled at the outputs),
    with the stick flags, the friction torque and the acceleration of coordinate 0 (for the
    hub torque) at the outputs into ``stuck``, ``friction`` and ``a0``; y_new, y_try
    (len(y)) are scratch. ``fstate`` = (stick, slip_sign, check_stick) is the friction
    state at the start (from rest: (0, 0, 1)), and at the end on return (a feedback run
    continues from it at the next sample). Returns (outputs filled, status 0 ok / 1
    non-finite state / 2 too many friction switches, steps, events).
    """
    m = y.shape[0]
    nq = (m - 2) // 2
    n_out = out_index.shape[0]
    Ts = c[5]
    stick = fstate[0] > 0.5
    slip_sign = fstate[1]
    check_stick = Ts > 0.0 and fstate[2] > 0.5    # from rest: does the rotor start stuck
    steps = 0
    events = 0
    status = 0
    for i in range(m):
        Y[0, i] = y[i]
    u_out[0] = u_a[0]
    stuck[0] = stick
    k_out = 1
    for kk in range(knots.shape[0] - 1):
        t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
        n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
        h_nom = (t_end - t) / n_sub
        ua, sl = u_a[kk], slope[kk]
        while t_end - t > 1e-14:
            h = min(h_nom, t_end - t)
            u_now = ua + sl * (t - t_a)
            if Ts > 0.0 and (stick or check_stick):
                # _friction_at_step_start, written out (an inlined call with array arguments
                # costs ~0.2 µs per step)
                fr = _dynamics(y, u_now, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
                if abs(fr) <= Ts:
                    if check_stick:
                        y[nq] = 0.0
                        stick = True
                else:
                    stick, slip_sign = False, (-1.0 if fr > 0.0 else 1.0)
                check_stick = False
                if t == knots[0]:
                    stuck[0] = stick
            # one RK4 step into y_new
            _rk4_step(y, h, ua + sl * (t - t_a), sl, stick, slip_sign, Mc, K, C, Minv, g, b,
                      c, k, yt, qdd, fd, y_new)
            steps += 1
            # _switch_fn at the step's end, written out
            if stick:
                switch = Ts - abs(_dynamics(y_new, u_now + h * sl, True, 0.0, Mc, K, C, Minv,
                                            g, b, c, qdd, fd)[0])
            else:
                switch = slip_sign * y_new[nq]
            if Ts > 0.0 and switch < 0.0:
                tau = _locate(y, t, h, ua, sl, t_a, stick, slip_sign, Mc, K, C, Minv, g, b, c,
                              qdd, fd, k, yt, y_try)
                for i in range(m):
                    y[i] = y_try[i]
                t += tau
                events += 1
                stick, slip_sign, check_stick = _friction_after_switch(
                    y, ua + sl * (t - t_a), stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)
                if events > max_events:
                    status = 2
                    break
            else:
                for i in range(m):
                    y[i] = y_new[i]
                t += h
        if status != 0:
            break
        finite = True
        for i in range(m):
            finite = finite and math.isfinite(y[i])
        if not finite:
            status = 1
            break
        if k_out < n_out and out_index[k_out] == kk + 1:
            for i in range(m):
                Y[k_out, i] = y[i]
            u_out[k_out] = ua + sl * (knots[kk + 1] - knots[kk])
            stuck[k_out] = stick
            k_out += 1
    # friction and acceleration at the outputs, as _output_accel gives them: the holding
    # torque while stuck, −T_s sign(α̇) while slipping (the acceleration only where the hub
    # torque needs it: a rigid joint with rotor inertia)
    need_accel = c[6] < 0.5 and c[1] != 0.0
    for i in range(k_out):
        rate = Y[i, nq]
        sign = 1.0 if rate > 0.0 else (-1.0 if rate < 0.0 else 0.0)
        if stuck[i] or need_accel:
            friction[i] = _dynamics(Y[i], u_out[i], stuck[i], sign, Mc, K, C, Minv, g, b, c,
                                    qdd, fd)[0]
            a0[i] = qdd[0]
        else:
            friction[i] = -Ts * sign
            a0[i] = 0.0
    fstate[0] = 1.0 if stick else 0.0
    fstate[1] = slip_sign
    fstate[2] = 1.0 if check_stick else 0.0
    return k_out, status, steps, events


# ---- a linear controller in the loop (Feedback with a LinearController) ------------------
@njit(cache=True, inline="always")
def _linear_law(y, Cm, r, z, Ac, Bc, Cc, Dc, saturation, e, z_new):
    """The torque of the discrete law z⁺ = A z + B e, u = C z + D e, e = Cm y − r at a sample
    (z advanced in place; e, z_new scratch), clipped to ±saturation [N m]."""
    for i in range(Cm.shape[0]):
        s = 0.0
        for j in range(Cm.shape[1]):
            s += Cm[i, j] * y[j]
        e[i] = s - r[i]
    u = 0.0
    for i in range(z.shape[0]):
        u += Cc[i] * z[i]
    for i in range(e.shape[0]):
        u += Dc[i] * e[i]
    for i in range(z.shape[0]):
        s = 0.0
        for j in range(z.shape[0]):
            s += Ac[i, j] * z[j]
        for j in range(e.shape[0]):
            s += Bc[i, j] * e[j]
        z_new[i] = s
    for i in range(z.shape[0]):
        z[i] = z_new[i]
    return min(max(u, -saturation), saturation)


@njit(cache=True)
def _integrate_linear_feedback(y, knots, bounds, out_index, first, last, h, Mc, K, C, Minv, g,
                               b, c, max_events, law, Cm, r, z, Ac, Bc, Cc, Dc, held, zero, Y,
                               u_out, stuck, friction, a0, Ys, us, ss, fs, a0s, index, k4, yt,
                               qdd, fd, y_new, y_try, fstate, e, z_new):
    """:func:`_integrate_feedback`'s sample loop compiled, for a linear controller (the
    Python call of a controller costs ~4 µs a sample, 8 x the RK4 work between two samples
    of the paper case). ``law`` = (saturation, friction-free flag); the controller's state z
    is advanced in place. Returns (outputs filled, status (0 ok, 1 non-finite state, 2 too
    many friction switches, 3 non-finite controller torque: held[a] holds it), steps, events)."""
    m = y.shape[0]
    saturation, friction_free = law[0], law[1] > 0.5
    filled, status, steps, events = 1, 0, 0, 0
    for k in range(bounds.shape[0] - 1):
        a, bk = bounds[k], bounds[k + 1]
        u_k = _linear_law(y, Cm, r, z, Ac, Bc, Cc, Dc, saturation, e, z_new)
        if not math.isfinite(u_k):
            held[a] = u_k                  # a non-finite torque: said as such by the caller
            status = 3
            break
        for i in range(a, bk):
            held[i] = u_k
        count = last[k] - first[k]
        index[0] = 0
        for i in range(count):
            index[i + 1] = out_index[first[k] + i] - a
        if friction_free:
            got, status, done = _integrate_smooth(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, Ys, us, k4, yt, qdd, fd)
        else:
            got, status, done, switches = _integrate_friction(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, max_events - events, Ys, us, ss, fs, a0s, k4, yt, qdd, fd,
                y_new, y_try, fstate)
            events += switches
            for i in range(1, got):
                stuck[filled + i - 1] = ss[i]
                friction[filled + i - 1] = fs[i]
                a0[filled + i - 1] = a0s[i]
        for i in range(1, got):
            for j in range(m):
                Y[filled + i - 1, j] = Ys[i, j]
            u_out[filled + i - 1] = us[i]
        filled += got - 1
        steps += done
        if status != 0:
            break
    return filled, status, steps, events

@njit(cache=True, inline="always")
def _chain_law(y, Cm, k, prm, Ad, Bd, zf, Ab, Bb, Cb, Db, xb, imap, rtab, logs, e, v, x_new):
    """One sample k of a sampled sensor chain and discrete block (``compiled_chain`` of the
    controller, e.g. the rig's): the measured outputs e = Cm y; the hub angle (e[0]) rounded
    to the encoder step prm[0] (0: none); the deflection (e[1]) through the held second-order
    filter z⁺ = Ad z + Bd e[1] (prm[5] > 0.5; logged value z[0] before the update); every
    prm[1]-th sample the block u = Cb x + Db v, x⁺ = Ab x + Bb v on v picked by imap (−1
    none, −2 the rounded hub, −3 the deflection (raw if prm[4] > 0.5, else the logged), −4
    the reference rtab[k], i ≥ 0 the output e[i]), clipped to ±prm[3] and held (prm[6]);
    logs[k] = (hub, logged, u); prm[7] counts the samples. Returns the torque u · prm[2]."""
    for i in range(Cm.shape[0]):
        s = 0.0
        for j in range(Cm.shape[1]):
            s += Cm[i, j] * y[j]
        e[i] = s
    hub = e[0]
    if prm[0] > 0.0:
        hub = prm[0] * round(hub / prm[0])
    if prm[5] > 0.5:
        logged = zf[0]
        z0 = Ad[0, 0] * zf[0] + Ad[0, 1] * zf[1] + Bd[0] * e[1]
        z1 = Ad[1, 0] * zf[0] + Ad[1, 1] * zf[1] + Bd[1] * e[1]
        zf[0] = z0
        zf[1] = z1
    else:
        logged = e[1]
    every = int(prm[1] + 0.5)
    if k % every == 0:
        for j in range(imap.shape[0]):
            code = imap[j]
            if code == -1:
                v[j] = 0.0
            elif code == -2:
                v[j] = hub
            elif code == -3:
                v[j] = e[1] if prm[4] > 0.5 else logged
            elif code == -4:
                v[j] = rtab[k]
            else:
                v[j] = e[code]
        u = 0.0
        for i in range(xb.shape[0]):
            u += Cb[i] * xb[i]
        for j in range(v.shape[0]):
            u += Db[j] * v[j]
        for i in range(xb.shape[0]):
            s = 0.0
            for j in range(xb.shape[0]):
                s += Ab[i, j] * xb[j]
            for j in range(v.shape[0]):
                s += Bb[i, j] * v[j]
            x_new[i] = s
        for i in range(xb.shape[0]):
            xb[i] = x_new[i]
        prm[6] = min(max(u, -prm[3]), prm[3])
    logs[k, 0] = hub
    logs[k, 1] = logged
    logs[k, 2] = prm[6]
    prm[7] = k + 1.0
    return prm[6] * prm[2]


@njit(cache=True)
def _integrate_chain_feedback(y, knots, bounds, out_index, first, last, h, Mc, K, C, Minv, g,
                              b, c, max_events, friction_free_flag, Cm, prm, Ad, Bd, zf, Ab,
                              Bb, Cb, Db, xb, imap, rtab, logs, held, zero, Y, u_out, stuck,
                              friction, a0, Ys, us, ss, fs, a0s, index, k4, yt, qdd, fd,
                              y_new, y_try, fstate, e, v, x_new):
    """:func:`_integrate_linear_feedback` with the sampled sensor chain and block of
    :func:`_chain_law` as the controller (the rig's: the Python call of its chain cost 97 %
    of a rig run). Returns (outputs filled, status, steps, events) as that kernel."""
    m = y.shape[0]
    friction_free = friction_free_flag > 0.5
    filled, status, steps, events = 1, 0, 0, 0
    for k in range(bounds.shape[0] - 1):
        a, bk = bounds[k], bounds[k + 1]
        u_k = _chain_law(y, Cm, k, prm, Ad, Bd, zf, Ab, Bb, Cb, Db, xb, imap, rtab, logs, e,
                         v, x_new)
        if not math.isfinite(u_k):
            held[a] = u_k
            status = 3
            break
        for i in range(a, bk):
            held[i] = u_k
        count = last[k] - first[k]
        index[0] = 0
        for i in range(count):
            index[i + 1] = out_index[first[k] + i] - a
        if friction_free:
            got, status, done = _integrate_smooth(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, Ys, us, k4, yt, qdd, fd)
        else:
            got, status, done, switches = _integrate_friction(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, max_events - events, Ys, us, ss, fs, a0s, k4, yt, qdd, fd,
                y_new, y_try, fstate)
            events += switches
            for i in range(1, got):
                stuck[filled + i - 1] = ss[i]
                friction[filled + i - 1] = fs[i]
                a0[filled + i - 1] = a0s[i]
        for i in range(1, got):
            for j in range(m):
                Y[filled + i - 1, j] = Ys[i, j]
            u_out[filled + i - 1] = us[i]
        filled += got - 1
        steps += done
        if status != 0:
            break
    return filled, status, steps, events

# ---- prescribed hub motion: y = [δ (n), δ̇ (n), E_diss, W_in] ------------------------------
@njit(cache=True, inline="always")
def _prescribed_rate(y, rate, accel, Mc, K, C, Minv, b, I0, dy):
    """dy/dt under a prescribed hub motion (into dy[:2n+2]); returns the hub torque [N m].

    M δ̈ = −b θ̈ + θ̇² M̃ δ − K δ − βK δ̇ (with the constant M⁻¹), and the torque that drives
    the hub, (I₀ + δᵀM̃δ) θ̈ + 2 θ̇ δᵀM̃δ̇ + bᵀδ̈. ``dy`` has n more entries, scratch.
    """
    n = Mc.shape[0]
    dmd = 0.0
    dmv = 0.0
    p_struct = 0.0
    for i in range(n):
        a = 0.0
        cv = 0.0
        ks = 0.0
        cs = 0.0
        for j in range(n):
            a += Mc[i, j] * y[j]
            cv += Mc[i, j] * y[n + j]
            ks += K[i, j] * y[j]
            cs += C[i, j] * y[n + j]
        dmd += y[i] * a
        dmv += y[i] * cv
        p_struct += y[n + i] * cs
        dy[2 * n + 2 + i] = -b[i] * accel + rate * rate * a - ks - cs     # the modal force
        dy[i] = y[n + i]
    bdd = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Minv[i, j] * dy[2 * n + 2 + j]
        dy[n + i] = s
        bdd += b[i] * s
    torque = (I0 + dmd) * accel + 2.0 * rate * dmv + bdd
    dy[2 * n] = p_struct
    dy[2 * n + 1] = torque * rate
    return torque


@njit(cache=True, _nrt=False)
def _integrate_prescribed(y, times, rates, accels, Mc, K, C, Minv, b, I0, Y, k, yt):
    """RK4 on the step grid ``times``; rates/accels at t, t+h/2, t+h of each step (3 per step).

    ``y`` is advanced in place; Y[i] is the state at times[i]; k (4 × (len(y) + n)) and yt
    (len(y)) are scratch. Returns (rows filled, status 0 ok / 1 non-finite state: the rows
    stop before it).
    """
    m = y.shape[0]
    for j in range(m):
        Y[0, j] = y[j]
    for i in range(times.shape[0] - 1):
        h = times[i + 1] - times[i]
        for s in range(4):
            _rk4_stage_state(y, h, k, s, yt)
            stage = 3 * i + (s + 1) // 2
            _prescribed_rate(yt, rates[stage], accels[stage], Mc, K, C, Minv, b, I0, k[s])
        _rk4_update(y, h, k, y)
        finite = True
        for j in range(m):
            finite = finite and math.isfinite(y[j])
        if not finite:
            return i + 1, 1          # the valid part only, never a non-finite row
        for j in range(m):
            Y[i + 1, j] = y[j]
    return times.shape[0], 0


@njit(cache=True)
def _prescribed_torques(Y, rates, accels, Mc, K, C, Minv, b, I0, torque, dy):
    """Hub torque [N m] at the stored states under the prescribed motion (into torque)."""
    for i in range(Y.shape[0]):
        torque[i] = _prescribed_rate(Y[i], rates[i], accels[i], Mc, K, C, Minv, b, I0, dy)



@njit(cache=True)
def _row_histories(R, delta, delta_d, rate, theta, hub_terms, stuck, free_hub, accel, n, I0,
                   inertia, g_tip, L, mass, stiffness, coupling, kinetic, strain, tip_acc,
                   tip_position):
    """Row by row, from R = Y @ W (:func:`_output_map`) and the link coordinates: θ̈ into
    ``accel`` if ``free_hub`` (else ``accel`` is the prescribed θ̈), the kinetic energy of
    the hub side and link, the strain energy, the tip's normal acceleration and position.

    Torque drive: θ̈ = (−2θ̇ δ̇·M̃δ − θ̇² (M̃δ)·g − l·g + hub_terms) / (I₀ − bᵀg + δ·M̃δ), the
    block elimination of ``_accel`` (hub_terms: the joint spring's or the drive's torque on
    the hub; 0 where ``stuck``). One compiled pass replaces ~40 array operations (a third of
    the paper case's run time).
    """
    for t in range(R.shape[0]):
        dmd = 0.0
        dvd = 0.0
        for i in range(n):
            dmd += delta[t, i] * R[t, i]
            dvd += delta_d[t, i] * R[t, i]
        td = rate[t]
        rate2 = td * td
        if free_hub:
            if stuck[t]:
                accel[t] = 0.0
            else:
                accel[t] = (-2.0 * td * dvd - (rate2 * R[t, n] + R[t, n + 1]) + hub_terms[t]) \
                    / (I0 + dmd)
        tdd = accel[t]
        v, vd, psi = R[t, n + 4], R[t, n + 5], R[t, n + 6]
        vdd = rate2 * R[t, n + 2] + R[t, n + 3] - tdd * g_tip
        # flm_exu.control.tip_normal_acceleration's formula, row by row
        tip_acc[t] = ((vdd + tdd * L - rate2 * v) * math.cos(psi)
                      + (tdd * v + 2.0 * td * vd + rate2 * L) * math.sin(psi))
        cross = 0.0
        vmv = 0.0
        dkd = 0.0
        for i in range(n):
            cross += delta_d[t, i] * coupling[i]
            mi = 0.0
            ki = 0.0
            for j in range(n):
                mi += mass[i, j] * delta_d[t, j]
                ki += stiffness[i, j] * delta[t, j]
            vmv += delta_d[t, i] * mi
            dkd += delta[t, i] * ki
        kinetic[t] = 0.5 * (inertia + dmd) * rate2 + td * cross + 0.5 * vmv
        strain[t] = 0.5 * dkd
        c, s = math.cos(theta[t]), math.sin(theta[t])
        tip_position[t, 0] = L * c - v * s
        tip_position[t, 1] = L * s + v * c


