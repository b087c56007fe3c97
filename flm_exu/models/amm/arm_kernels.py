r"""The compiled (numba) equations of the AMM arm (:mod:`flm_exu.models.amm.arm`): the
mass matrix, velocity-product and gravity terms of the planar chain at one state, its
accelerations, a fixed-step RK4 loop, and the output histories.

Coordinates z = [q₁ … qₙ, δ₁ (m), …, δₙ (m), ψ …] (N = n + n m + n_r): the joint angles,
each link's modal coordinates, then one rotor coordinate per sprung joint (ψᵢ, the gearbox
output's turn in its housing, on the spring K_s (ψᵢ − qᵢ)); the state y = [z, ż,
E_dissipated, W_input]. Prescribed joints and stuck rotors are held coordinates: their
accelerations are given, the free block of M is solved and the held rows give the
constraint's force (:func:`_arm_accel`).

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
def _arm_accel(y, u, fsl, held, hacc, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, jcol,
               jpar, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx):
    """Accelerations z̈ (into qdd) at state y under the motor torques u (n) [N m], and the
    generalised forces the held coordinates take (into lam); returns (input power,
    dissipated power) [W], or NaN powers if the free block of M is not positive definite.

    Joint i's drive train acts on coordinate ``jcol[i]`` (its own qᵢ for a rigid joint, its
    rotor's ψᵢ, the gearbox output's turn in its housing, for a sprung one; −1: a prescribed
    joint, an ideal drive without rotor, bearing or friction); ``jpar[i]`` = (G, c_b, K_s,
    T_s): the torque G u, the bearing G² c_b ψ̇, the slipping friction G ``fsl[i]`` (motor
    side) on ψ, the spring K_s (ψ − qᵢ) between rotor and joint. ``held[a]`` > 0: coordinate
    a's acceleration is given (``hacc``: a prescribed joint's, a stuck rotor's 0); the free
    ones solve M_ff z̈_f = rhs_f − M_fh z̈_h, and lam_h = M_hf z̈_f + M_hh z̈_h − rhs_h is the
    force the constraint adds (a prescribed joint's torque, G × a stuck rotor's holding
    friction). The input power counts G u ψ̇ and every prescribed joint's lam q̇. Mc the
    constant rotations' mass, Kb / Cb the links' modal stiffness and damping blocks (n, m,
    m); Mf (N, N), xf (N), fidx (N) scratch."""
    N = qdd.shape[0]
    _arm_terms(y, N, n, m, ms, L, Q, tv, SL, A, grav, M, f, fg, JP, G, H, gb, pos)
    p_in = 0.0
    p_diss = 0.0
    for a in range(N):
        rhs[a] = fg[a] - f[a]
        for b in range(N):
            M[a, b] += Mc[a, b]
    for i in range(n):
        c = jcol[i]
        if c >= 0:
            # the drive's G u, the relative bearing G² c_b ψ̇ and friction G T on ψ
            gr = jpar[i, 0]
            rate = y[N + c]
            rhs[c] += gr * u[i] - gr * gr * jpar[i, 1] * rate + gr * fsl[i]
            p_in += gr * u[i] * rate
            p_diss += gr * gr * jpar[i, 1] * rate * rate - gr * fsl[i] * rate
            if jpar[i, 2] > 0.0:
                spring = jpar[i, 2] * (y[c] - y[i])
                rhs[c] -= spring
                rhs[i] += spring
        off = n + i * m
        for k in range(m):
            el = 0.0
            dm = 0.0
            for l in range(m):
                el += Kb[i, k, l] * y[off + l]
                dm += Cb[i, k, l] * y[N + off + l]
            rhs[off + k] -= el + dm
            p_diss += y[N + off + k] * dm
    nf = 0
    for a in range(N):
        if held[a] == 0:
            fidx[nf] = a
            nf += 1
    if nf == N:
        # nothing held: M solved in place (no copy, no constraint force)
        if not _cholesky_solve(M, rhs, qdd):
            for a in range(N):
                qdd[a] = math.nan
            return math.nan, math.nan
        for a in range(N):
            lam[a] = 0.0
        return p_in, p_diss
    for r in range(nf):
        a = fidx[r]
        s = rhs[a]
        for b in range(N):
            if held[b] != 0:
                s -= M[a, b] * hacc[b]
        xf[r] = s
        for e in range(nf):
            Mf[r, e] = M[a, fidx[e]]
    # (in place: the forward pass reads b[i] before it writes x[i])
    if not _cholesky_solve(Mf[:nf, :nf], xf[:nf], xf[:nf]):
        for a in range(N):
            qdd[a] = math.nan
        return math.nan, math.nan
    for a in range(N):
        if held[a] != 0:
            qdd[a] = hacc[a]
    for r in range(nf):
        qdd[fidx[r]] = xf[r]
    for a in range(N):
        lam[a] = 0.0
        if held[a] != 0:
            s = -rhs[a]
            for b in range(N):
                s += M[a, b] * qdd[b]
            lam[a] = s
    for i in range(n):
        if jcol[i] < 0:
            p_in += lam[i] * y[N + i]
    return p_in, p_diss


@njit(cache=True)
def _motion(t, kk, pt, pv, poff, j, out):
    """Prescribed joint j's (angle change, rate, acceleration) at time t of knot interval kk
    (into out): the quintic Hermite interpolant of the motion's values at the interval's
    nodes pt[poff[kk]] … pt[poff[kk + 1] − 1] (pv (nodes, n, 3)); exact at the nodes, between
    them of order h⁶ (below RK4's h⁴), consistent: its rate and acceleration are its
    derivatives."""
    a = poff[kk]
    nsub = poff[kk + 1] - 1 - a
    t0 = pt[a]
    t1 = pt[a + nsub]
    r = int((t - t0) / (t1 - t0) * nsub) if t1 > t0 else 0
    r = min(max(r, 0), nsub - 1)
    i0 = a + r
    h = pt[i0 + 1] - pt[i0]
    s = (t - pt[i0]) / h
    p0, v0, a0 = pv[i0, j, 0], pv[i0, j, 1], pv[i0, j, 2]
    p1, v1, a1 = pv[i0 + 1, j, 0], pv[i0 + 1, j, 1], pv[i0 + 1, j, 2]
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s
    s5 = s4 * s
    dp = p0 - p1
    out[0] = (p0 + dp * (-10.0 * s3 + 15.0 * s4 - 6.0 * s5)
              + h * (v0 * (s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5)
                     + v1 * (-4.0 * s3 + 7.0 * s4 - 3.0 * s5))
              + h * h * (a0 * (0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5)
                         + a1 * (0.5 * s3 - s4 + 0.5 * s5)))
    out[1] = (dp * (-30.0 * s2 + 60.0 * s3 - 30.0 * s4) / h
              + v0 * (1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4)
              + v1 * (-12.0 * s2 + 28.0 * s3 - 15.0 * s4)
              + h * (a0 * (s - 4.5 * s2 + 6.0 * s3 - 2.5 * s4)
                     + a1 * (1.5 * s2 - 4.0 * s3 + 2.5 * s4)))
    out[2] = (dp * (-60.0 * s + 180.0 * s2 - 120.0 * s3) / (h * h)
              + (v0 * (-36.0 * s + 96.0 * s2 - 60.0 * s3)
                 + v1 * (-24.0 * s + 84.0 * s2 - 60.0 * s3)) / h
              + a0 * (1.0 - 9.0 * s + 18.0 * s2 - 10.0 * s3)
              + a1 * (3.0 * s - 12.0 * s2 + 10.0 * s3))


@njit(cache=True, inline="always")
def _prescribe(y, t, kk, jcol, q0, pt, pv, poff, hacc, mo):
    """The prescribed joints' angles and rates at time t into the state y, their
    accelerations into hacc (mo: scratch of 3)."""
    N = (y.shape[0] - 2) // 2
    for i in range(jcol.shape[0]):
        if jcol[i] < 0:
            _motion(t, kk, pt, pv, poff, i, mo)
            y[i] = q0[i] + mo[0]
            y[N + i] = mo[1]
            hacc[i] = mo[2]


@njit(cache=True)
def _arm_step(y, t, h, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb,
              jcol, jpar, q0, pt, pv, poff, fsl, held, hacc, k, yt, qdd, lam, M, f, fg, JP, G,
              H, gb, pos, rhs, Mf, xf, fidx, us, mo, y_out):
    """One classical RK4 step of size h from y at time t (knot interval kk, torques u_a +
    slope (t − t_a)) into y_out, the friction state (``held``, ``fsl``) fixed; the prescribed
    joints set from their motion at every stage and exactly at the step's end. Returns
    False if the free mass block was not positive definite."""
    mm = y.shape[0]
    N = (mm - 2) // 2
    ok = True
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
        _prescribe(yt, t + tau, kk, jcol, q0, pt, pv, poff, hacc, mo)
        for j in range(n):
            us[j] = u_a[kk, j] + slope[kk, j] * (t + tau - t_a)
        p_in, p_diss = _arm_accel(yt, us, fsl, held, hacc, n, m, ms, L, Q, tv, SL, A, grav,
                                  Mc, Kb, Cb, jcol, jpar, qdd, lam, M, f, fg, JP, G, H, gb,
                                  pos, rhs, Mf, xf, fidx)
        ok = ok and math.isfinite(p_in)
        for i in range(N):
            k[s, i] = yt[N + i]
            k[s, N + i] = qdd[i]
        k[s, 2 * N] = p_diss
        k[s, 2 * N + 1] = p_in
    for i in range(mm):
        y_out[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
    _prescribe(y_out, t + h, kk, jcol, q0, pt, pv, poff, hacc, mo)
    return ok


@njit(cache=True)
def _friction_set(jcol, jpar, fst, held, hacc, fsl):
    """The held flags and slipping friction torques of the friction state fst (n, 3) =
    (stick, slip sign, undecided at rest) per joint: a stuck (or undecided) rotor's
    coordinate held at zero acceleration, a slipping one's kinetic friction −T_s · sign."""
    for j in range(jcol.shape[0]):
        c = jcol[j]
        if c < 0 or jpar[j, 3] <= 0.0:
            continue
        if fst[j, 0] > 0.5 or fst[j, 2] > 0.5:
            held[c] = 1
            hacc[c] = 0.0
            fsl[j] = 0.0
        else:
            held[c] = 0
            fsl[j] = -jpar[j, 3] * fst[j, 1]


@njit(cache=True)
def _friction_start(y, t, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb,
                    jcol, jpar, q0, pt, pv, poff, fst, fsl, held, hacc, qdd, lam, M, f, fg,
                    JP, G, H, gb, pos, rhs, Mf, xf, fidx, us, mo):
    """The friction state for the step starting at y (the single link's rule, per joint):
    every rotor that sticks or came to rest is held; while one's holding torque exceeds its
    T_s, the one that exceeds it most (relative to its T_s) slips against it and the rest
    are held again; those left stick (their rates set to zero in y)."""
    N = (y.shape[0] - 2) // 2
    _prescribe(y, t, kk, jcol, q0, pt, pv, poff, hacc, mo)
    for j in range(n):
        us[j] = u_a[kk, j] + slope[kk, j] * (t - t_a)
    for _ in range(n + 1):
        _friction_set(jcol, jpar, fst, held, hacc, fsl)
        candidates = 0
        for j in range(n):
            if jcol[j] >= 0 and jpar[j, 3] > 0.0 and (fst[j, 0] > 0.5 or fst[j, 2] > 0.5):
                candidates += 1
        if candidates == 0:
            return
        _arm_accel(y, us, fsl, held, hacc, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, jcol,
                   jpar, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx)
        worst = -1
        excess = 1.0
        holding = 0.0
        for j in range(n):
            c = jcol[j]
            if c >= 0 and jpar[j, 3] > 0.0 and (fst[j, 0] > 0.5 or fst[j, 2] > 0.5):
                fr = lam[c] / jpar[j, 0]
                ratio = abs(fr) / jpar[j, 3]
                if ratio > excess:
                    worst, excess, holding = j, ratio, fr
        if worst < 0:
            for j in range(n):
                c = jcol[j]
                if c >= 0 and jpar[j, 3] > 0.0 and (fst[j, 0] > 0.5 or fst[j, 2] > 0.5):
                    fst[j, 0] = 1.0
                    fst[j, 2] = 0.0
                    y[N + c] = 0.0
            return
        fst[worst, 0] = 0.0
        fst[worst, 2] = 0.0
        fst[worst, 1] = -1.0 if holding > 0.0 else 1.0


@njit(cache=True)
def _switch(y, t, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, jcol,
            jpar, q0, pt, pv, poff, fst, fsl, held, hacc, qdd, lam, M, f, fg, JP, G, H, gb, pos,
            rhs, Mf, xf, fidx, us, mo, sw):
    """The friction switching function at y (time t): min over the frictional joints of
    T_s − |holding torque| (stuck) and sign · ψ̇ (slipping), > 0 while the state holds;
    sw = (its value, the joint, that joint's holding torque)."""
    N = (y.shape[0] - 2) // 2
    stuck = False
    for j in range(n):
        if jcol[j] >= 0 and jpar[j, 3] > 0.0 and fst[j, 0] > 0.5:
            stuck = True
    if stuck:
        _prescribe(y, t, kk, jcol, q0, pt, pv, poff, hacc, mo)
        for j in range(n):
            us[j] = u_a[kk, j] + slope[kk, j] * (t - t_a)
        _arm_accel(y, us, fsl, held, hacc, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb, Cb, jcol,
                   jpar, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx)
    sw[0] = math.inf
    sw[1] = -1.0
    sw[2] = 0.0
    for j in range(n):
        c = jcol[j]
        if c < 0 or jpar[j, 3] <= 0.0:
            continue
        if fst[j, 0] > 0.5:
            fr = lam[c] / jpar[j, 0]
            g = jpar[j, 3] - abs(fr)
        else:
            fr = 0.0
            g = fst[j, 1] * y[N + c]
        if g < sw[0]:
            sw[0] = g
            sw[1] = j
            sw[2] = fr


@njit(cache=True)
def _arm_rk4(y, knots, out_index, u_a, slope, h_max, n, m, ms, L, Q, tv, SL, A, grav, Mc,
             Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, max_events, Y, U, FR):
    """Fixed-step classical RK4 over the intervals between ``knots`` (each cut into equal
    steps ≤ h_max), the torques u = u_a + slope (t − knot) per interval (rows: intervals,
    columns: joints), with located stick/slip switches (as the single link's
    ``_integrate_friction``: Illinois regula falsi on the step size to 1e-13 s) and the
    prescribed joints' motions (:func:`_motion`). ``y`` is advanced in place; Y[i], U[i]
    get the state and the input on the interval ending there at the output knots (a
    prescribed joint's column: the torque its constraint takes there), FR[i] each joint's
    friction torque (motor side: the holding torque while stuck, −T_s sign while slipping).
    ``fst`` (n, 3) is the friction state at the start (from rest (0, 0, 1)) and at the end.
    Returns (outputs filled, status 0 ok / 1 non-finite / 2 too many friction switches,
    steps, switches)."""
    mm = y.shape[0]
    N = (mm - 2) // 2
    nb = m + 2 + ms
    k = np.zeros((4, mm))
    yt = np.zeros(mm)
    y_new = np.zeros(mm)
    y_try = np.zeros(mm)
    qdd = np.zeros(N)
    lam = np.zeros(N)
    M = np.zeros((N, N))
    Mf = np.zeros((N, N))
    xf = np.zeros(N)
    fidx = np.zeros(N, dtype=np.int64)
    held = np.zeros(N, dtype=np.int64)
    hacc = np.zeros(N)
    f = np.zeros(N)
    fg = np.zeros(N)
    JP = np.zeros((2, N))
    G = np.zeros((nb, 2, N))
    H = np.zeros((nb, 2, N))
    gb = np.zeros((nb, 2))
    pos = np.zeros(2)
    rhs = np.zeros(N)
    us = np.zeros(n)
    fsl = np.zeros(n)
    mo = np.zeros(3)
    sw = np.zeros(3)
    frictional = False
    special = False
    for j in range(n):
        if jcol[j] < 0:
            held[j] = 1
            special = True
        elif jpar[j, 3] > 0.0:
            frictional = True
            special = True
    n_out = out_index.shape[0]
    k_out = 0
    steps = 0
    events = 0
    status = 0
    for kk in range(-1, knots.shape[0] - 1):
        if kk >= 0:
            t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
            n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
            h_nom = (t_end - t) / n_sub
            while t_end - t > 1e-14:
                h = min(h_nom, t_end - t)
                if frictional:
                    _friction_start(y, t, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A,
                                    grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl,
                                    held, hacc, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs,
                                    Mf, xf, fidx, us, mo)
                # the step (_arm_step written out: a call with its ~50 arguments per step
                # cost ~40 % of a two-link arm's run)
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
                    if special:
                        _prescribe(yt, t + tau, kk, jcol, q0, pt, pv, poff, hacc, mo)
                    for j in range(n):
                        us[j] = u_a[kk, j] + slope[kk, j] * (t + tau - t_a)
                    p_in, p_diss = _arm_accel(yt, us, fsl, held, hacc, n, m, ms, L, Q, tv, SL,
                                              A, grav, Mc, Kb, Cb, jcol, jpar, qdd, lam, M, f,
                                              fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx)
                    for i in range(N):
                        k[s, i] = yt[N + i]
                        k[s, N + i] = qdd[i]
                    k[s, 2 * N] = p_diss
                    k[s, 2 * N + 1] = p_in
                for i in range(mm):
                    y_new[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i]
                                                   + k[3, i])
                if special:
                    _prescribe(y_new, t + h, kk, jcol, q0, pt, pv, poff, hacc, mo)
                steps += 1
                located = False
                if frictional:
                    _switch(y_new, t + h, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A,
                            grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl, held, hacc,
                            qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx, us, mo,
                            sw)
                    located = sw[0] < 0.0
                if located:
                    # the earliest switch in the step: Illinois regula falsi on τ ↦ g(RK4(y, τ))
                    g_hi = sw[0]
                    _switch(y, t, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A, grav, Mc,
                            Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl, held, hacc, qdd,
                            lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx, us, mo, sw)
                    lo, hi = 0.0, h
                    g_lo = max(sw[0], 0.0)
                    side = 0
                    for _ in range(200):
                        if hi - lo < 1e-13:
                            break
                        tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo) if g_lo != g_hi \
                            else 0.5 * (lo + hi)
                        if not lo < tau < hi:
                            tau = 0.5 * (lo + hi)
                        _arm_step(y, t, tau, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A,
                                  grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fsl, held,
                                  hacc, k, yt, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf,
                                  xf, fidx, us, mo, y_try)
                        _switch(y_try, t + tau, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL,
                                A, grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl,
                                held, hacc, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf,
                                fidx, us, mo, sw)
                        gv = sw[0]
                        if gv > 0.0:
                            lo, g_lo = tau, gv
                            if side == 1:
                                g_hi *= 0.5
                            side = 1
                        elif gv < 0.0:
                            hi, g_hi = tau, gv
                            if side == -1:
                                g_lo *= 0.5
                            side = -1
                        else:
                            hi = tau
                            break
                    # the state at the bracket's end, just past the switch
                    _arm_step(y, t, hi, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A, grav,
                              Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fsl, held, hacc, k,
                              yt, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx, us,
                              mo, y_try)
                    _switch(y_try, t + hi, kk, t_a, u_a, slope, n, m, ms, L, Q, tv, SL, A,
                            grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl, held, hacc,
                            qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx, us, mo,
                            sw)
                    for i in range(mm):
                        y[i] = y_try[i]
                    t += hi
                    events += 1
                    j = int(sw[1])
                    if j >= 0:
                        if fst[j, 0] > 0.5:
                            # a stuck rotor whose holding torque reached T_s slips against it
                            fst[j, 0] = 0.0
                            fst[j, 1] = -1.0 if sw[2] > 0.0 else 1.0
                        else:
                            # a slipping rotor come to rest: exactly at rest, to stick or
                            # reverse as the next step decides
                            y[N + jcol[j]] = 0.0
                            fst[j, 2] = 1.0
                    if events > max_events:
                        status = 2
                        break
                else:
                    for i in range(mm):
                        y[i] = y_new[i]
                    t += h
            if status != 0:
                break
            finite = True
            for i in range(mm):
                finite = finite and math.isfinite(y[i])
            if not finite:
                status = 1
                break
        elif frictional:
            # from rest: which rotors stick at the start (before the first output)
            _friction_start(y, knots[0], 0, knots[0], u_a, slope, n, m, ms, L, Q, tv, SL, A,
                            grav, Mc, Kb, Cb, jcol, jpar, q0, pt, pv, poff, fst, fsl, held,
                            hacc, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf, fidx, us,
                            mo)
        if k_out < n_out and out_index[k_out] == kk + 1:
            kq = max(kk, 0)
            tq = knots[kk + 1]
            for i in range(mm):
                Y[k_out, i] = y[i]
            for j in range(n):
                U[k_out, j] = u_a[kq, j] + slope[kq, j] * (tq - knots[kq])
                FR[k_out, j] = 0.0
            if special:
                # the prescribed joints' torques and the stuck rotors' holding torques there
                if frictional:
                    _friction_set(jcol, jpar, fst, held, hacc, fsl)
                for i in range(mm):
                    yt[i] = y[i]
                _prescribe(yt, tq, kq, jcol, q0, pt, pv, poff, hacc, mo)
                for j in range(n):
                    us[j] = U[k_out, j]
                _arm_accel(yt, us, fsl, held, hacc, n, m, ms, L, Q, tv, SL, A, grav, Mc, Kb,
                           Cb, jcol, jpar, qdd, lam, M, f, fg, JP, G, H, gb, pos, rhs, Mf, xf,
                           fidx)
                for j in range(n):
                    c = jcol[j]
                    if c < 0:
                        U[k_out, j] = lam[j]
                    elif jpar[j, 3] > 0.0:
                        if held[c] != 0:
                            FR[k_out, j] = lam[c] / jpar[j, 0]
                        else:
                            FR[k_out, j] = fsl[j]
            k_out += 1
    return k_out, status, steps, events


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
