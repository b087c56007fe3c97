r"""The AMM arm's fast path: the equations of :mod:`flm_exu.models.amm.arm_kernels` (the
same M(z), velocity-product and gravity terms, the same RK4 loop and output rows, equal to
round-off), assembled in each link's own frame.

Why it is cheaper: the general kernel forms each link's Jacobians G_α (2 × N, one per basis
function ψ_α) in the ground frame and sums Q_αβ G_αᵀ G_β over all pairs, ~(m + 2)² · 2N² flops
per link and stage. In link i's frame (eᵢ, nᵢ) the rows of G_α are few N-vectors: the joint's
Jacobian (P_e, P_n) = (J_P·eᵢ, J_P·nᵢ), the hub's row a = aᵢ and the unit rows ε_k of the
link's modal coordinates,

    G̃₀ = (P_e, P_n),  G̃₁ = (0, a),  G̃_{2+k} = (−δ_k a, ε_k),
    G̃_{kl} = (−½(δ_l ε_k + δ_k ε_l), −½ δ_k δ_l a)   (the foreshortening, S_kl),

so the sum collapses to (Q̄ the 2 × 2 + m corner of Q, Q^c_kl = Q_{c,(kl)} the foreshortening's
Gram rows against 1 and x, c = 0, 1)

    M_i = Q₀₀ (P_e P_eᵀ + P_n P_nᵀ) + sym(P_e ⊗ U_e) + sym(P_n ⊗ U_n) + sym(a ⊗ U_a)
          + Q_δδ on the link's own block,
    U_e = −(Q₀δ · δ) a − ε(Q⁰δ),  U_n = (Q₀₁ − ½ δᵀQ⁰δ) a + ε(Q₀δ),
    U_a = ½ (δᵀQ_δδ δ + Q₁₁ − δᵀQ¹δ) a + ε(Q₁δ),

(sym(x ⊗ y) = x yᵀ + y xᵀ; Q₀δ, Q₁δ the rows Q_{0,2+k}, Q_{1,2+k}; the foreshortening's terms
only with ``ms`` > 0), ~10 flops per entry of the lower triangle, on the link's support only
(joints 1 … i and the modes of links 1 … i: nothing beyond link i moves link i; in the
rows of link i's own modes only the products with U_e, U_n, U_a are not zero). The
velocity-product and gravity terms and the next joint's Jacobian collapse likewise. The
mass matrix is then solved by the same dense Cholesky (:func:`_cholesky_lower`, reading the
lower triangle only).

Covered (:func:`covers`): rigid joints without friction, none prescribed, under torque
drives or an arm's Feedback (nothing held, no friction switches); joint springs, friction
and prescribed joints stay with :mod:`~flm_exu.models.amm.arm_kernels`. The signatures of :func:`fast_rk4` and
:func:`fast_rows` are those of ``_arm_rk4`` and ``_arm_rows``, so a caller only picks the
function.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ... import _oneoff

_oneoff.watch_numba()   # compilation is a one-off cost (result.setup_time)

__all__ = ["covers", "fast_rk4", "fast_rows"]


def covers(system) -> bool:
    """Whether the fast path integrates this :class:`~flm_exu.models.amm.arm.ArmSystem`:
    every joint's drive train on its own joint angle (no rotor coordinate of a joint spring,
    no prescribed joint) and no Coulomb friction: the general kernel's equations without
    held coordinates or friction switches."""
    cols = np.asarray(system.joint_cols)
    par = np.asarray(system.joint_par)
    return (system.n_rotors == 0 and np.array_equal(cols, np.arange(system.n))
            and not np.any(par[:, 2:] > 0.0))


@njit(cache=True)
def _support(n, m):
    """Per link i, the coordinates its points depend on (joints 1 … i+1, the modes of links
    1 … i+1), ascending: rows of ``sup`` (n, N), counts in ``ns``."""
    N = n + n * m
    sup = np.zeros((n, N), dtype=np.int64)
    ns = np.zeros(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for a in range(i + 1):
            sup[i, c] = a
            c += 1
        for a in range(n, n + (i + 1) * m):
            sup[i, c] = a
            c += 1
        ns[i] = c
    return sup, ns


@njit(cache=True)
def _fast_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, Mc, sup, ns, M, f, fg, JP, Pe, Pn,
                Ue, Un, Ua, pos):
    """The lower triangle of M(z) with the constant rotations Mc (into M), the velocity
    products Σ Jᵀ J̇ ż (into f) and gravity's generalised force (into fg) at the state y;
    returns gravity's potential [J]; ``pos`` the end effector [m]. As ``_arm_terms`` of
    :mod:`.arm_kernels` (the module's docstring has the algebra); JP (2, N) and the
    N-vectors Pe … Ua are scratch."""
    for a in range(N):
        f[a] = 0.0
        fg[a] = 0.0
        JP[0, a] = 0.0
        JP[1, a] = 0.0
        for b in range(a + 1):
            M[a, b] = Mc[a, b]
    bx = 0.0
    by = 0.0
    px = 0.0
    py = 0.0
    V = 0.0
    for i in range(n):
        phi = 0.0
        om = 0.0
        for a in range(N):
            phi += A[i, a] * y[a]
            om += A[i, a] * y[N + a]
        c = math.cos(phi)
        s = math.sin(phi)
        off = n + i * m
        cnt = ns[i]
        om2 = om * om
        # the joint's Jacobian and velocity-product acceleration in the link's frame
        for r in range(cnt):
            a = sup[i, r]
            Pe[a] = c * JP[0, a] + s * JP[1, a]
            Pn[a] = -s * JP[0, a] + c * JP[1, a]
        be = c * bx + s * by
        bn = -s * bx + c * by
        # modal sums: Q₀δ·δ, δᵀQ_δδ δ, and the base block's Fe_α, Fn_α = Σ_β Q_αβ g̃_β with
        # g̃₀ = (be, bn), g̃₁ = (−ω², 0), g̃_{2+k} = (−2ω δ̇_k, −ω² δ_k)
        q0d = 0.0
        dQd = 0.0
        for k in range(m):
            dk = y[off + k]
            q0d += Q[i, 0, 2 + k] * dk
            acc = 0.0
            for l in range(m):
                acc += Q[i, 2 + k, 2 + l] * y[off + l]
            dQd += dk * acc
        f0e = Q[i, 0, 0] * be - Q[i, 0, 1] * om2
        f0n = Q[i, 0, 0] * bn
        f1n = Q[i, 1, 0] * bn
        for l in range(m):
            f0e -= 2.0 * om * Q[i, 0, 2 + l] * y[N + off + l]
            f0n -= om2 * Q[i, 0, 2 + l] * y[off + l]
            f1n -= om2 * Q[i, 1, 2 + l] * y[off + l]
        # f = Pe Fe₀ + Pn Fn₀ + a (Fn₁ − Σ_k δ_k Fe_{2+k}) + Σ_k ε_k Fn_{2+k}
        fa = f1n
        for k in range(m):
            fek = Q[i, 2 + k, 0] * be - Q[i, 2 + k, 1] * om2
            fnk = Q[i, 2 + k, 0] * bn
            for l in range(m):
                fek -= 2.0 * om * Q[i, 2 + k, 2 + l] * y[N + off + l]
                fnk -= om2 * Q[i, 2 + k, 2 + l] * y[off + l]
            fa -= y[off + k] * fek
            f[off + k] += fnk
        # the foreshortening's sums with 1 and x (Q⁰, Q¹): δᵀQᶜδ, δ̇ᵀQᶜδ̇, δ̇ᵀQᶜδ
        d0 = 0.0
        d1 = 0.0
        if ms > 0:
            v0 = 0.0
            x0 = 0.0
            x1 = 0.0
            for k in range(m):
                for l in range(m):
                    j = 2 + m + k * m + l
                    dk = y[off + k]
                    dl = y[off + l]
                    vk = y[N + off + k]
                    vl = y[N + off + l]
                    d0 += Q[i, 0, j] * dk * dl
                    d1 += Q[i, 1, j] * dk * dl
                    v0 += Q[i, 0, j] * vk * vl
                    x0 += Q[i, 0, j] * vk * dl
                    x1 += Q[i, 1, j] * vk * dl
            # w_c = Σ_S Q_cj g̃_j: (−δ̇ᵀQᶜδ̇ + ½ω² δᵀQᶜδ, −2ω δ̇ᵀQᶜδ); the pairs' forces
            # Pe w0e + Pn w0n − ε(Q⁰δ) be − ½ δᵀQ⁰δ bn a + a w1n + ω² ε(Q¹δ)
            w0e = -v0 + 0.5 * om2 * d0
            w0n = -2.0 * om * x0
            w1n = -2.0 * om * x1
            f0e += w0e
            f0n += w0n
            fa += w1n - 0.5 * d0 * bn
            for k in range(m):
                r0 = 0.0
                r1 = 0.0
                for l in range(m):
                    j = 2 + m + k * m + l
                    r0 += Q[i, 0, j] * y[off + l]
                    r1 += Q[i, 1, j] * y[off + l]
                f[off + k] += -r0 * be + om2 * r1
        for r in range(cnt):
            a = sup[i, r]
            f[a] += Pe[a] * f0e + Pn[a] * f0n + A[i, a] * fa
        # the mass matrix's vectors U_e, U_n, U_a (the module's docstring)
        ce = -q0d
        cn = Q[i, 0, 1] - 0.5 * d0
        ca = 0.5 * (dQd + Q[i, 1, 1] - d1)
        for r in range(cnt):
            a = sup[i, r]
            Ue[a] = ce * A[i, a]
            Un[a] = cn * A[i, a]
            Ua[a] = ca * A[i, a]
        for k in range(m):
            Un[off + k] += Q[i, 0, 2 + k]
            Ua[off + k] += Q[i, 1, 2 + k]
            if ms > 0:
                r0 = 0.0
                for l in range(m):
                    r0 += Q[i, 0, 2 + m + k * m + l] * y[off + l]
                Ue[off + k] -= r0
        q00 = Q[i, 0, 0]
        for r in range(cnt):
            a = sup[i, r]
            if a >= off:
                break            # (ascending: the link's own modes come last, below)
            pea = Pe[a]
            pna = Pn[a]
            aa = A[i, a]
            ce_a = q00 * pea + Ue[a]
            cn_a = q00 * pna + Un[a]
            uaa = Ua[a]
            # (two contiguous column ranges of the lower triangle: the loops vectorise)
            for b in range(min(a, i) + 1):
                M[a, b] += (ce_a * Pe[b] + cn_a * Pn[b] + pea * Ue[b] + pna * Un[b]
                            + aa * Ua[b] + uaa * A[i, b])
            for b in range(n, a + 1):
                M[a, b] += (ce_a * Pe[b] + cn_a * Pn[b] + pea * Ue[b] + pna * Un[b]
                            + aa * Ua[b] + uaa * A[i, b])
        # the link's own modes: P_e, P_n and a vanish there (nothing before the link moves
        # with its modes), so their rows keep only the products with the row's U_e, U_n,
        # U_a, and their block only Q_δδ (the same sums as above less exact zeros)
        for k in range(m):
            a = off + k
            uea = Ue[a]
            una = Un[a]
            uaa = Ua[a]
            for b in range(i + 1):
                M[a, b] += uea * Pe[b] + una * Pn[b] + uaa * A[i, b]
            for b in range(n, off):
                M[a, b] += uea * Pe[b] + una * Pn[b] + uaa * A[i, b]
            for l in range(k + 1):
                M[a, off + l] += Q[i, 2 + k, 2 + l]
        # gravity: −g Σ_α Q_α0 G_α[y] = −g (Q₀₀ J_Py + (Q₀₁ c − Q₀δ·δ s − ½ δᵀQ⁰δ c) a
        # + c ε(Q₀δ) − s ε(Q⁰δ))
        if grav != 0.0:
            ga = Q[i, 0, 1] * c - q0d * s - 0.5 * d0 * c
            for r in range(cnt):
                a = sup[i, r]
                fg[a] -= grav * (q00 * JP[1, a] + ga * A[i, a])
            for k in range(m):
                gk = c * Q[i, 0, 2 + k]
                if ms > 0:
                    for l in range(m):
                        gk -= s * Q[i, 0, 2 + m + k * m + l] * y[off + l]
                fg[off + k] -= grav * gk
        # potential g Σ_α Q₀α y_α; the next joint at x = L (as _arm_terms)
        pot = Q[i, 0, 0] * py + Q[i, 0, 1] * s
        wL = 0.0
        uL = 0.0
        vwL = 0.0
        for k in range(m):
            pot += Q[i, 0, 2 + k] * y[off + k] * c
            wL += tv[i, k] * y[off + k]
            vwL += tv[i, k] * y[N + off + k]
        sv = 0.0
        sx = 0.0
        if ms > 0:
            for k in range(m):
                for l in range(m):
                    half = 0.5 * y[off + k] * y[off + l]
                    pot -= Q[i, 0, 2 + m + k * m + l] * half * s
                    uL += SL[i, k, l] * half
                    sv += SL[i, k, l] * y[N + off + k] * y[N + off + l]
                    sx += SL[i, k, l] * y[N + off + k] * y[off + l]
        V += grav * pot
        px += (L[i] - uL) * c - wL * s
        py += (L[i] - uL) * s + wL * c
        # J_P ← J_P + (L − u_L) n aᵀ − w_L e aᵀ + n ε(φ(L))ᵀ − e ε(S(L)δ)ᵀ
        ax = -(L[i] - uL) * s - wL * c
        ay = (L[i] - uL) * c - wL * s
        for r in range(cnt):
            a = sup[i, r]
            JP[0, a] += ax * A[i, a]
            JP[1, a] += ay * A[i, a]
        for k in range(m):
            JP[0, off + k] += -s * tv[i, k]
            JP[1, off + k] += c * tv[i, k]
            if ms > 0:
                sd = 0.0
                for l in range(m):
                    sd += SL[i, k, l] * y[off + l]
                JP[0, off + k] -= c * sd
                JP[1, off + k] -= s * sd
        # J̇_P ż ← + e (−L ω² − 2ω φ(L)·δ̇ − δ̇ᵀS(L)δ̇ + ω² u_L) + n (−ω² w_L − 2ω δ̇ᵀS(L)δ)
        ge = -L[i] * om2 - 2.0 * om * vwL - sv + om2 * uL
        gn = -om2 * wL - 2.0 * om * sx
        bx += ge * c - gn * s
        by += ge * s + gn * c
    pos[0] = px
    pos[1] = py
    return V


@njit(cache=True)
def _cholesky_lower(M, b, x, dinv):
    """Solve M x = b for a symmetric positive definite M given by its lower triangle (M's
    lower triangle overwritten by its Cholesky factor, ``dinv`` by the reciprocals of its
    diagonal: one division a column instead of one an entry); False if M is not positive
    definite."""
    N = M.shape[0]
    for j in range(N):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        M[j, j] = d
        r = 1.0 / d
        dinv[j] = r
        for i in range(j + 1, N):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s * r
    for i in range(N):
        s = b[i]
        for k in range(i):
            s -= M[i, k] * x[k]
        x[i] = s * dinv[i]
    for i in range(N - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, N):
            s -= M[k, i] * x[k]
        x[i] = s * dinv[i]
    return True


@njit(cache=True)
def _fast_accel(y, u, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, gear, cbear, qdd, sup,
                ns, M, f, fg, JP, Pe, Pn, Ue, Un, Ua, pos, rhs, dinv):
    """Accelerations z̈ (into qdd) and (input, dissipated) power [W] (NaN if M is not
    positive definite), as ``_arm_accel``."""
    N = qdd.shape[0]
    _fast_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, Mc, sup, ns, M, f, fg, JP, Pe, Pn,
                Ue, Un, Ua, pos)
    p_in = 0.0
    p_diss = 0.0
    for a in range(N):
        rhs[a] = fg[a] - f[a]
    for i in range(n):
        rate = y[N + i]
        rhs[i] += gear[i] * u[i] - gear[i] * gear[i] * cbear[i] * rate
        p_in += gear[i] * u[i] * rate
        p_diss += gear[i] * gear[i] * cbear[i] * rate * rate
        off = n + i * m
        for k in range(m):
            el = 0.0
            dm = 0.0
            for l in range(m):
                el += Kb[i, k, l] * y[off + l]
                dm += Cb[i, k, l] * y[N + off + l]
            rhs[off + k] -= el + dm
            p_diss += y[N + off + k] * dm
    if not _cholesky_lower(M, rhs, qdd, dinv):
        for a in range(N):
            qdd[a] = math.nan
        return math.nan, math.nan
    return p_in, p_diss


@njit(cache=True)
def fast_rk4(y, knots, out_index, u_a, slope, h_max, n, m, ms, L, Q, tv, SL, A, grav, Mc,
             Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, max_events, Y, U, FR):
    """``_arm_rk4`` of :mod:`.arm_kernels` (the same arguments, steps and results) on the
    fast equations, for the arms :func:`covers` takes: fixed-step RK4 over the knot
    intervals (each cut into equal steps ≤ h_max), torques u_a + slope (t − knot), joint i's
    gear and bearing ``jpar[i, :2]``; nothing held, no friction (FR zero, ``fst``, ``q0``,
    the motion tables ``pt``, ``pv``, ``poff`` and ``max_events`` unused). Returns (outputs
    filled, status 0 ok / 1 non-finite, steps, 0 switches)."""
    mm = y.shape[0]
    N = (mm - 2) // 2
    sup, ns = _support(n, m)
    gear = np.zeros(n)
    cbear = np.zeros(n)
    for j in range(n):
        gear[j] = jpar[j, 0]
        cbear[j] = jpar[j, 1]
    k = np.zeros((4, mm))
    yt = np.zeros(mm)
    qdd = np.zeros(N)
    M = np.zeros((N, N))
    f = np.zeros(N)
    fg = np.zeros(N)
    JP = np.zeros((2, N))
    Pe = np.zeros(N)
    Pn = np.zeros(N)
    Ue = np.zeros(N)
    Un = np.zeros(N)
    Ua = np.zeros(N)
    pos = np.zeros(2)
    rhs = np.zeros(N)
    dinv = np.zeros(N)
    us = np.zeros(n)
    n_out = out_index.shape[0]
    k_out = 0
    steps = 0
    status = 0
    for kk in range(-1, knots.shape[0] - 1):
        if kk >= 0:
            t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
            n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
            h_nom = (t_end - t) / n_sub
            while t_end - t > 1e-14:
                h = min(h_nom, t_end - t)
                for s in range(4):
                    if s == 0:
                        for i in range(mm):
                            yt[i] = y[i]
                        tau = 0.0
                    elif s == 3:
                        for i in range(mm):
                            yt[i] = y[i] + h * k[2, i]
                        tau = h
                    else:
                        for i in range(mm):
                            yt[i] = y[i] + 0.5 * h * k[s - 1, i]
                        tau = 0.5 * h
                    for j in range(n):
                        us[j] = u_a[kk, j] + slope[kk, j] * (t + tau - t_a)
                    p_in, p_diss = _fast_accel(yt, us, n, m, ms, L, Q, tv, SL, A, grav, Mc,
                                               Kb, Cb, gear, cbear, qdd, sup, ns, M, f, fg,
                                               JP, Pe, Pn, Ue, Un, Ua, pos, rhs, dinv)
                    for i in range(N):
                        k[s, i] = yt[N + i]
                        k[s, N + i] = qdd[i]
                    k[s, 2 * N] = p_diss
                    k[s, 2 * N + 1] = p_in
                for i in range(mm):
                    y[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i]
                                               + k[3, i])
                steps += 1
                t += h
            finite = True
            for i in range(mm):
                finite = finite and math.isfinite(y[i])
            if not finite:
                status = 1
                break
        if k_out < n_out and out_index[k_out] == kk + 1:
            kq = max(kk, 0)
            tq = knots[kk + 1]
            for i in range(mm):
                Y[k_out, i] = y[i]
            for j in range(n):
                U[k_out, j] = u_a[kq, j] + slope[kq, j] * (tq - knots[kq])
                FR[k_out, j] = 0.0
            k_out += 1
    return k_out, status, steps, 0


@njit(cache=True)
def fast_rows(Y, n, m, ms, L, Q, tv, SL, A, grav, Mc, kinetic, potential, end, M):
    """``_arm_rows`` of :mod:`.arm_kernels` on the fast equations: per stored state the
    kinetic energy ½ żᵀ M(z) ż, gravity's potential and the end effector; M (N, N) gets the
    last row's mass matrix (both triangles)."""
    N = (Y.shape[1] - 2) // 2
    sup, ns = _support(n, m)
    f = np.zeros(N)
    fg = np.zeros(N)
    JP = np.zeros((2, N))
    Pe = np.zeros(N)
    Pn = np.zeros(N)
    Ue = np.zeros(N)
    Un = np.zeros(N)
    Ua = np.zeros(N)
    pos = np.zeros(2)
    for r in range(Y.shape[0]):
        y = Y[r]
        potential[r] = _fast_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, Mc, sup, ns, M, f,
                                   fg, JP, Pe, Pn, Ue, Un, Ua, pos)
        T = 0.0
        for a in range(N):
            T += y[N + a] * M[a, a] * y[N + a]
            for b in range(a):
                T += 2.0 * y[N + a] * M[a, b] * y[N + b]
        kinetic[r] = 0.5 * T
        end[r, 0] = pos[0]
        end[r, 1] = pos[1]
    for a in range(N):
        for b in range(a):
            M[b, a] = M[a, b]
