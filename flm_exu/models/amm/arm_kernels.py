r"""The compiled (numba) equations of the AMM arm (:mod:`flm_exu.models.amm.arm`): the
mass matrix, velocity-product and gravity terms of the planar chain at one state, its
accelerations, a fixed-step RK4 loop, and the output histories.

Coordinates z = [q₁ … qₙ, δ₁ (m), …, δₙ (m)] (N = n + n m): the joint angles, then each
link's modal coordinates; the state y = [z, ż, E_dissipated, W_input].

The formulation (De Luca & Siciliano 1991's closed-form Lagrangian of planar flexible arms,
assembled numerically): every material point of link i is r = Pᵢ + x eᵢ + wᵢ(x) nᵢ with
eᵢ = (cos φᵢ, sin φᵢ), nᵢ = (−sin φᵢ, cos φᵢ), φᵢ = aᵢ · z the hub's absolute angle (a
constant row: φᵢ = Σ_{j≤i} q_j + Σ_{j<i} w_j'(L_j)) and Pᵢ the joint, link i−1's deformed
tip. Its Jacobian and velocity-product acceleration are linear combinations of the basis
ψ = (1, x, φ₁(x) … φ_m(x)):

    J(x) = Σ_α ψ_α(x) G_α,   G₀ = J_P,  G₁ = n aᵀ,  G_{2+k} = −δ_k e aᵀ + n ε_kᵀ,
    J̇ż(x) = Σ_α ψ_α(x) g_α,  g₀ = J̇_P ż,  g₁ = −φ̇² e,  g_{2+k} = −φ̇² δ_k n − 2 φ̇ δ̇_k e,

so that the link with its tip body (a point of ψ = (1, L + e, φ(L) + e φ'(L))) contributes
Σ_αβ Q_αβ G_αᵀ G_β to M(z), Σ_αβ Q_αβ G_αᵀ g_β to the velocity-product terms h(z, ż) and
−g Σ_α Q₀α G_α[y] to the gravity force, Q = ∫ρA ψψᵀ dx + m_p ψ_c ψ_cᵀ the link's Gram
matrix (precomputed). Lagrange's equations of T = ½ żᵀ M(z) ż for bodies whose velocity is
J(z) ż are exactly M z̈ + Σ m Jᵀ J̇ ż = Q (the ∂T/∂z terms cancel against Jᵀ's time
derivative). The rotations (hubs, rotors, tip bodies' J_p) turn at constant rows of ż and
add a constant matrix. Next joint: J_P ← Σ_α ψ_α(L) G_α, J̇_P ż ← Σ_α ψ_α(L) g_α.

With the geometric stiffening the points also foreshorten, r ⊃ −½ Σ_kl S_kl(x) δ_k δ_l e
(S(x) = ∫₀ˣ φ'φ'ᵀ ds; the tip body's centre −½ e (w'(L))² more): m² more basis functions,
whose Gram entries are kept with 1 and x only (∫ρA S, ∫ρA x S and the tip body's), the
terms of T of second order in δ; the dropped ones are of third and fourth order. Lagrange's
equations stay exact for the kinetic energy so defined (Σ_αβ Q_αβ ṙ_α·ṙ_β / 2 with any
constant symmetric Q), so the balance still measures the integrator alone; for one link it
is the single link's M̃ → M̃ − K_g exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ... import _oneoff

_oneoff.watch_numba()   # compilation is a one-off cost (result.setup_time)


@njit(cache=True)
def _arm_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, M, f, fg, JP, G, H, gb, pos):
    """M(z) without the constant rotations (into M), the velocity-product forces Σ Jᵀ J̇ ż
    (into f) and gravity's generalised force (into fg) at the state y = (z, ż, ...), z and
    ż of N entries each (the whole state passed, not slices: one compiled signature for
    every caller); returns gravity's
    potential [J]. ``pos`` gets the last link's tip (the end effector) [m]. ``ms``: 0, or
    m² with the foreshortening (basis functions S_kl, S(L) in SL). JP (2, N), G and H
    (m + 2 + ms, 2, N), gb (m + 2 + ms, 2) are scratch."""
    nb = m + 2 + ms
    for a in range(N):
        f[a] = 0.0
        fg[a] = 0.0
        JP[0, a] = 0.0
        JP[1, a] = 0.0
        for b in range(N):
            M[a, b] = 0.0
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
        for a in range(N):
            G[0, 0, a] = JP[0, a]
            G[0, 1, a] = JP[1, a]
            G[1, 0, a] = -s * A[i, a]
            G[1, 1, a] = c * A[i, a]
        gb[0, 0] = bx
        gb[0, 1] = by
        gb[1, 0] = -om * om * c
        gb[1, 1] = -om * om * s
        for k in range(m):
            d = y[off + k]
            dd = y[N + off + k]
            for a in range(N):
                G[2 + k, 0, a] = -d * c * A[i, a]
                G[2 + k, 1, a] = -d * s * A[i, a]
            G[2 + k, 0, off + k] += -s
            G[2 + k, 1, off + k] += c
            gb[2 + k, 0] = om * om * d * s - 2.0 * om * dd * c
            gb[2 + k, 1] = -om * om * d * c - 2.0 * om * dd * s
        if ms > 0:
            # the foreshortening −½ Σ S_kl(x) δ_k δ_l e: its Jacobian and velocity products
            for k in range(m):
                dk = y[off + k]
                vk = y[N + off + k]
                for l in range(m):
                    dl = y[off + l]
                    vl = y[N + off + l]
                    j = 2 + m + k * m + l
                    half = 0.5 * dk * dl
                    for a in range(N):
                        G[j, 0, a] = half * s * A[i, a]
                        G[j, 1, a] = -half * c * A[i, a]
                    G[j, 0, off + k] -= 0.5 * dl * c
                    G[j, 1, off + k] -= 0.5 * dl * s
                    G[j, 0, off + l] -= 0.5 * dk * c
                    G[j, 1, off + l] -= 0.5 * dk * s
                    cross = (vk * dl + dk * vl) * om
                    gb[j, 0] = (-vk * vl + half * om * om) * c + cross * s
                    gb[j, 1] = (-vk * vl + half * om * om) * s - cross * c
        # the base block (1, x, φ_k): H_β = Σ_α Q_αβ G_α, M += Σ_β H_βᵀ G_β, f += Σ_β H_βᵀ g_β
        nbb = m + 2
        for b in range(nbb):
            for r in range(2):
                for a in range(N):
                    acc = 0.0
                    for al in range(nbb):
                        acc += Q[i, al, b] * G[al, r, a]
                    H[b, r, a] = acc
        for b in range(nbb):
            g0 = gb[b, 0]
            g1 = gb[b, 1]
            for a in range(N):
                h0 = H[b, 0, a]
                h1 = H[b, 1, a]
                if h0 == 0.0 and h1 == 0.0:
                    continue           # most rows: the coordinates beyond link i
                f[a] += h0 * g0 + h1 * g1
                for e in range(N):
                    M[a, e] += h0 * G[b, 0, e] + h1 * G[b, 1, e]
        for a in range(N):
            fg[a] -= grav * H[0, 1, a]
        if ms > 0:
            # the foreshortening's S_kl pair with 1 and x only: with Z_c = Σ_S Q_cβ G_β and
            # w_c = Σ_S Q_cβ g_β (c = 0, 1), M += G_cᵀ Z_c + Z_cᵀ G_c and
            # f += G_cᵀ w_c + Z_cᵀ g_c (H[0], H[1] reused as Z_0, Z_1)
            for cc in range(2):
                w0 = 0.0
                w1 = 0.0
                for r in range(2):
                    for a in range(N):
                        H[cc, r, a] = 0.0
                for b in range(nbb, nb):
                    q = Q[i, cc, b]
                    w0 += q * gb[b, 0]
                    w1 += q * gb[b, 1]
                    for r in range(2):
                        for a in range(N):
                            H[cc, r, a] += q * G[b, r, a]
                for a in range(N):
                    z0 = H[cc, 0, a]
                    z1 = H[cc, 1, a]
                    c0 = G[cc, 0, a]
                    c1 = G[cc, 1, a]
                    f[a] += c0 * w0 + c1 * w1 + z0 * gb[cc, 0] + z1 * gb[cc, 1]
                    for e in range(N):
                        M[a, e] += (c0 * H[cc, 0, e] + c1 * H[cc, 1, e]
                                    + z0 * G[cc, 0, e] + z1 * G[cc, 1, e])
                if cc == 0:
                    for a in range(N):
                        fg[a] -= grav * H[0, 1, a]
        # potential g Σ_α Q₀α y_α, y = (P_y, sin φ, δ_k cos φ); the next joint at x = L
        pot = Q[i, 0, 0] * py + Q[i, 0, 1] * s
        wL = 0.0
        uL = 0.0
        for k in range(m):
            pot += Q[i, 0, 2 + k] * y[off + k] * c
            wL += tv[i, k] * y[off + k]
        if ms > 0:
            for k in range(m):
                for l in range(m):
                    half = 0.5 * y[off + k] * y[off + l]
                    pot -= Q[i, 0, 2 + m + k * m + l] * half * s
                    uL += SL[i, k, l] * half
        V += grav * pot
        px += (L[i] - uL) * c - wL * s
        py += (L[i] - uL) * s + wL * c
        for r in range(2):
            for a in range(N):
                acc = G[0, r, a] + L[i] * G[1, r, a]
                for k in range(m):
                    acc += tv[i, k] * G[2 + k, r, a]
                if ms > 0:
                    for k in range(m):
                        for l in range(m):
                            acc += SL[i, k, l] * G[2 + m + k * m + l, r, a]
                JP[r, a] = acc
        nbx = gb[0, 0] + L[i] * gb[1, 0]
        nby = gb[0, 1] + L[i] * gb[1, 1]
        for k in range(m):
            nbx += tv[i, k] * gb[2 + k, 0]
            nby += tv[i, k] * gb[2 + k, 1]
        if ms > 0:
            for k in range(m):
                for l in range(m):
                    nbx += SL[i, k, l] * gb[2 + m + k * m + l, 0]
                    nby += SL[i, k, l] * gb[2 + m + k * m + l, 1]
        bx = nbx
        by = nby
    pos[0] = px
    pos[1] = py
    return V


@njit(cache=True)
def _cholesky_solve(M, b, x):
    """Solve M x = b for a symmetric positive definite M (M overwritten by its Cholesky
    factor); returns False if M is not positive definite."""
    N = M.shape[0]
    for j in range(N):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, N):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    for i in range(N):
        s = b[i]
        for k in range(i):
            s -= M[i, k] * x[k]
        x[i] = s / M[i, i]
    for i in range(N - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, N):
            s -= M[k, i] * x[k]
        x[i] = s / M[i, i]
    return True


@njit(cache=True)
def _arm_accel(y, u, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, gear, cbear, qdd,
               M, f, fg, JP, G, H, gb, pos, rhs):
    """Accelerations z̈ (into qdd) at state y under the motor torques u (n) [N m];
    returns (input power, dissipated power) [W], or NaN powers if M is not positive
    definite. Mc the constant rotations' mass, Kb / Cb the links' modal stiffness and
    damping blocks (n, m, m), gear G and cbear c_b per joint."""
    N = qdd.shape[0]
    _arm_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, M, f, fg, JP, G, H, gb, pos)
    p_in = 0.0
    p_diss = 0.0
    for a in range(N):
        rhs[a] = fg[a] - f[a]
        for b in range(N):
            M[a, b] += Mc[a, b]
    for i in range(n):
        # joint i: the drive's G u, the relative bearing G² c_b q̇ (motor side c_b G q̇)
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
    if not _cholesky_solve(M, rhs, qdd):
        return math.nan, math.nan
    return p_in, p_diss


@njit(cache=True)
def _arm_rk4(y, knots, out_index, u_a, slope, h_max, n, m, ms, L, Q, tv, SL, A, grav, Mc,
             Kb, Cb, gear, cbear, Y, U):
    """Fixed-step classical RK4 over the intervals between ``knots`` (each cut into equal
    steps ≤ h_max), the torques u = u_a + slope (t − knot) per interval (rows: intervals,
    columns: joints). ``y`` is advanced in place; Y[i], U[i] get the state and the input on
    the interval ending there at the output knots. Returns (outputs filled, status 0 ok /
    1 non-finite, steps)."""
    mm = y.shape[0]
    N = (mm - 2) // 2
    nb = m + 2 + ms
    k = np.zeros((4, mm))
    yt = np.zeros(mm)
    qdd = np.zeros(N)
    M = np.zeros((N, N))
    f = np.zeros(N)
    fg = np.zeros(N)
    JP = np.zeros((2, N))
    G = np.zeros((nb, 2, N))
    H = np.zeros((nb, 2, N))
    gb = np.zeros((nb, 2))
    pos = np.zeros(2)
    rhs = np.zeros(N)
    us = np.zeros(n)
    n_out = out_index.shape[0]
    for i in range(mm):
        Y[0, i] = y[i]
    for j in range(n):
        U[0, j] = u_a[0, j]
    k_out = 1
    steps = 0
    status = 0
    for kk in range(knots.shape[0] - 1):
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
                p_in, p_diss = _arm_accel(yt, us, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb,
                                          Cb, gear, cbear, qdd, M, f, fg, JP, G, H, gb, pos,
                                          rhs)
                for i in range(N):
                    k[s, i] = yt[N + i]
                    k[s, N + i] = qdd[i]
                k[s, 2 * N] = p_diss
                k[s, 2 * N + 1] = p_in
            for i in range(mm):
                y[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
            steps += 1
            t += h
        finite = True
        for i in range(mm):
            finite = finite and math.isfinite(y[i])
        if not finite:
            status = 1
            break
        if k_out < n_out and out_index[k_out] == kk + 1:
            for i in range(mm):
                Y[k_out, i] = y[i]
            for j in range(n):
                U[k_out, j] = u_a[kk, j] + slope[kk, j] * (knots[kk + 1] - knots[kk])
            k_out += 1
    return k_out, status, steps


@njit(cache=True)
def _arm_rows(Y, n, m, ms, L, Q, tv, SL, A, grav, Mc, kinetic, potential, end, M):
    """Per stored state: the kinetic energy ½ żᵀ M(z) ż, gravity's potential and the end
    effector (into kinetic, potential, end); M (N, N) gets the last row's mass matrix (with
    the rotations): the linearisation's, from a row (z, 0). One entry point for both (each
    compiled kernel links and optimises the whole equations again: ~9 s from an empty
    cache)."""
    N = (Y.shape[1] - 2) // 2
    nb = m + 2 + ms
    f = np.zeros(N)
    fg = np.zeros(N)
    JP = np.zeros((2, N))
    G = np.zeros((nb, 2, N))
    H = np.zeros((nb, 2, N))
    gb = np.zeros((nb, 2))
    pos = np.zeros(2)
    for r in range(Y.shape[0]):
        y = Y[r]
        potential[r] = _arm_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, M, f, fg, JP, G,
                                  H, gb, pos)
        T = 0.0
        for a in range(N):
            for b in range(N):
                M[a, b] += Mc[a, b]
                T += y[N + a] * M[a, b] * y[N + b]
        kinetic[r] = 0.5 * T
        end[r, 0] = pos[0]
        end[r, 1] = pos[1]
