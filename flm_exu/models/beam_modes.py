"""Boundary-value problem of the flexible link: frequencies, mode shapes, modal integrals.

A uniform Euler–Bernoulli beam, 0 <= x <= L, ``EI w'''' + rhoA w_tt = 0``, with the transverse
deflection ``w(x, t)`` measured absolutely in the plane of motion. At the tip a rigid payload
(mass ``m_p``, rotary inertia ``J_p`` about its centre of mass, which lies a distance ``e``
beyond the tip along the link) moves with the tip's deflection and slope; its centre moves by
w(L) + e w'(L), so with S = m_p e and J_t = J_p + m_p e^2 (its inertia about the tip) the
variational boundary terms give

    EI w''(L)  =  omega^2 (J_t w'(L) + S w(L)),        EI w'''(L) = -omega^2 (m_p w(L) + S w'(L)).

At the root the beam is either clamped, ``w(0) = w'(0) = 0``, or clamped to a hub turning freely
about the pivot: ``w(0) = 0``, the root slope ``w'(0)`` is the hub angle and

    EI w''(0) = -J_eff(omega) omega^2 w'(0),   J_eff = J_h + K J_r / (K - J_r omega^2),

where a joint spring ``K`` couples the hub to a rotor of (reflected) inertia ``J_r`` that is
otherwise free; with a rigid joint ``J_eff = J_h``.

The mode shapes use the numerically stable basis

    w(x) = A cos(beta x) + B sin(beta x) + C exp(-beta x) + D exp(-beta (L - x)),

whose functions stay O(1) on [0, L] for every beta, so the 4x4 boundary determinant is smooth and
bounded and high modes do not overflow. Roots are bracketed on a fine grid in ``beta L`` and
polished with Brent's method; count and position are cross-checked against a Hermite-cubic finite
element model of the same system, whose frequencies are Rayleigh–Ritz upper bounds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import eigh

__all__ = [
    "BeamProblem",
    "BeamModes",
    "ModalIntegrals",
    "frequency_determinant",
    "solve_modes",
    "modal_integrals",
    "kelvin_voigt_coefficient",
]

_ROOTS = ("hub", "clamped")
_GAUSS_ORDER = 16  # points per panel of the composite Gauss–Legendre rule


def _require(name: str, value, *, positive: bool) -> float:
    """Return ``value`` as a float, or raise ValueError naming the field and its valid range."""
    message = (f"BeamProblem.{name} must be a finite number {'>' if positive else '>='} 0, "
               f"got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if not math.isfinite(v) or (v <= 0.0 if positive else v < 0.0):
        raise ValueError(message)
    return v


@dataclass(frozen=True)
class BeamProblem:
    """Uniform Euler–Bernoulli link with its root and tip boundary conditions.

    Parameters
    ----------
    length : float
        Link length L [m].
    bending_stiffness : float
        EI [N m^2].
    mass_per_length : float
        rhoA [kg/m].
    root : {"hub", "clamped"}
        ``"hub"``: the link is clamped to a hub that turns freely about the pivot (its
        zero-frequency rigid-body mode is not a flexible mode); ``"clamped"``: fixed root, hub and
        rotor ignored.
    hub_inertia : float
        J_h [kg m^2] about the pivot. With a rigid joint it must include any rigidly attached
        (reflected) rotor inertia.
    joint_stiffness : float or None
        K [N m/rad] of the spring between rotor and hub; None for a rigid joint.
    rotor_inertia : float
        Reflected rotor inertia J_r = G^2 I_r [kg m^2]; required > 0 with a joint spring and
        must be 0 without one (a rigid rotor belongs in ``hub_inertia``).
    tip_mass : float
        Payload mass m_p [kg] at x = L.
    tip_inertia : float
        Payload rotary inertia J_p [kg m^2] about its own centre of mass.
    tip_offset : float
        Distance e [m] of the payload's centre of mass beyond x = L along the link, >= 0.
    """

    length: float
    bending_stiffness: float
    mass_per_length: float
    root: str = "hub"
    hub_inertia: float = 0.0
    joint_stiffness: float | None = None
    rotor_inertia: float = 0.0
    tip_mass: float = 0.0
    tip_inertia: float = 0.0
    tip_offset: float = 0.0

    def __post_init__(self) -> None:
        setv = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731 (frozen dataclass)
        for name in ("length", "bending_stiffness", "mass_per_length"):
            setv(name, _require(name, getattr(self, name), positive=True))
        for name in ("hub_inertia", "rotor_inertia", "tip_mass", "tip_inertia", "tip_offset"):
            setv(name, _require(name, getattr(self, name), positive=False))
        if self.root not in _ROOTS:
            raise ValueError(f"BeamProblem.root must be one of {_ROOTS}, got {self.root!r}")
        setv("root", str(self.root))
        if self.joint_stiffness is None:
            if self.rotor_inertia != 0.0:
                raise ValueError(
                    "BeamProblem.rotor_inertia must be 0 when joint_stiffness is None (rigid "
                    f"joint: add the rotor to hub_inertia), got {self.rotor_inertia!r}")
        else:
            setv("joint_stiffness",
                 _require("joint_stiffness", self.joint_stiffness, positive=True))
            if self.rotor_inertia <= 0.0:
                raise ValueError("BeamProblem.rotor_inertia must be > 0 when joint_stiffness is "
                                 f"given, got {self.rotor_inertia!r}")

    @classmethod
    def from_params(cls, p, root: str = "hub") -> "BeamProblem":
        """Build the problem from a ``LinkParams``-like object (duck-typed, SI attributes).

        With a rigid joint (``p.joint_stiffness is None``) the reflected rotor inertia is added to
        the hub; with a joint spring it becomes the separate rotor of the spring.
        """
        common = dict(length=p.length, bending_stiffness=p.bending_stiffness,
                      mass_per_length=p.mass_per_length, root=root,
                      tip_mass=p.payload_mass, tip_inertia=p.payload_inertia,
                      tip_offset=getattr(p, "payload_offset", 0.0))
        if p.joint_stiffness is None:
            return cls(hub_inertia=p.hub_inertia + p.reflected_rotor_inertia, **common)
        return cls(hub_inertia=p.hub_inertia, joint_stiffness=p.joint_stiffness,
                   rotor_inertia=p.reflected_rotor_inertia, **common)

    @property
    def tip_static_moment(self) -> float:
        """S = m_p e, the payload's static moment about the tip [kg m]."""
        return self.tip_mass * self.tip_offset

    @property
    def tip_point_inertia(self) -> float:
        """J_t = J_p + m_p e^2, the payload's rotary inertia about the tip [kg m^2]."""
        return self.tip_inertia + self.tip_mass * self.tip_offset**2

    # Dimensionless groups (inertias per rhoA L^3, mass per rhoA L, static moment per rhoA L^2,
    # spring per EI/L): the eigenvalue is then lambda^4 = (beta L)^4 = omega^2 rhoA L^4 / EI.
    @property
    def _groups(self) -> tuple[float, float, float, float, float, float]:
        L, EI, rA = self.length, self.bending_stiffness, self.mass_per_length
        if self.root == "clamped":
            jh = jr = kj = 0.0
        else:
            jh, jr = self.hub_inertia / (rA * L**3), self.rotor_inertia / (rA * L**3)
            kj = 0.0 if self.joint_stiffness is None else self.joint_stiffness * L / EI
        return (jh, jr, kj, self.tip_mass / (rA * L), self.tip_point_inertia / (rA * L**3),
                self.tip_static_moment / (rA * L**2))

    @property
    def _has_spring(self) -> bool:
        return self.root == "hub" and self.joint_stiffness is not None


def _basis(beta, x, length: float, k: int) -> np.ndarray:
    """k-th x-derivative of the four basis functions, shape beta.shape + x.shape + (4,).

    d^k/dx^k cos(bx) = b^k cos(bx + k pi/2), likewise sin; written out to stay exact.
    """
    beta, x = np.asarray(beta, float), np.asarray(x, float)
    bx = np.multiply.outer(beta, x)
    b = beta.reshape(beta.shape + (1,) * x.ndim)
    c, s = np.cos(bx), np.sin(bx)
    trig = [(c, s), (-s, c), (-c, -s), (s, -c)][k]
    return np.stack([b**k * trig[0], b**k * trig[1], (-b) ** k * np.exp(-bx),
                     b**k * np.exp(np.multiply.outer(beta, x - length))], axis=-1)


def _row(a, b, phi_a, phi_b, c=0.0, phi_c=0.0) -> np.ndarray:
    """Boundary row a*phi_a + b*phi_b + c*phi_c divided by |a| + |b| + |c| (> 0), so every
    row is O(1)."""
    a, b, c = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float),
                                  np.asarray(c, float))
    return ((a[..., None] * phi_a + b[..., None] * phi_b + c[..., None] * phi_c)
            / (np.abs(a) + np.abs(b) + np.abs(c))[..., None])


def _boundary_matrix(problem: BeamProblem, lam) -> np.ndarray:
    """Scaled 4x4 boundary matrices, shape lam.shape + (4, 4), at lam = beta L.

    Derivatives enter as w^(k) / beta^k, i.e. the basis on xi = x/L with wavenumber lam.
    """
    lam = np.asarray(lam, float)
    jh, jr, kj, mu, jp, st = problem._groups
    # w^(k) / beta^k at the root (xi = 0) and the tip (xi = 1)
    phi0 = [_basis(lam, 0.0, 1.0, k) / lam[..., None] ** k for k in range(4)]
    phi1 = [_basis(lam, 1.0, 1.0, k) / lam[..., None] ** k for k in range(4)]
    one = np.ones_like(lam)
    l3 = lam**3
    if problem.root == "clamped":
        root_row = phi0[1]
    elif problem._has_spring:
        # (K - J_r w^2)(EI w'' + J_eff w^2 w') = 0, divided by K EI beta^2: no pole at
        # K = J_r w^2, where J_eff is infinite (the rotor's own resonance).
        s = 1.0 - jr * lam**4 / kj
        root_row = _row(s, (jh * s + jr) * l3, phi0[2], phi0[1])
    else:
        root_row = _row(one, jh * l3, phi0[2], phi0[1])
    rows = [phi0[0], root_row,
            # EI w''(L) - w^2 (J_t w'(L) + S w(L)) = 0
            _row(one, -jp * l3, phi1[2], phi1[1], -st * lam**2, phi1[0]),
            # EI w'''(L) + w^2 (m_p w(L) + S w'(L)) = 0
            _row(one, mu * lam, phi1[3], phi1[0], st * lam**2, phi1[1])]
    return np.stack(rows, axis=-2)


def _point_bases(lam: np.ndarray, xi: float) -> list[tuple[float, float, float, float]]:
    """``_basis(lam, xi, 1.0, k) / lam**k`` for k = 0..3 at a 0-d ``lam``: the powers and
    functions evaluated by numpy on the types :func:`_boundary_matrix` gives them at one
    point, the products in Python floats (IEEE, as numpy's), so bit for bit the same values
    without its array assembly (the root polish evaluates ~20 points a root)."""
    x = np.asarray(xi, float)
    bx = np.multiply.outer(lam, x)
    b = lam.reshape(lam.shape)
    c, s = float(np.cos(bx)), float(np.sin(bx))
    decay, grow = float(np.exp(-bx)), float(np.exp(np.multiply.outer(lam, x - 1.0)))
    out = []
    for k, (t0, t1) in enumerate(((c, s), (-s, c), (-c, -s), (s, -c))):
        bk, nbk = float(b**k), float((-b) ** k)
        dk = float((lam[..., None] ** k)[0])
        out.append((bk * t0 / dk, bk * t1 / dk, nbk * decay / dk, bk * grow / dk))
    return out


def _point_row(a: float, b: float, phi_a, phi_b, c: float = 0.0, phi_c=(0.0,) * 4) -> list:
    """:func:`_row` for scalar weights, entry by entry (the same operations)."""
    scale = abs(a) + abs(b) + abs(c)
    return [(a * pa + b * pb + c * pc) / scale for pa, pb, pc in zip(phi_a, phi_b, phi_c)]


def _point_determinant(problem: BeamProblem, lam: float) -> float:
    """``det(_boundary_matrix(problem, lam))`` at one point ``lam`` = βL, bit for bit (the
    same operations on the same values), several times cheaper: what Brent's polish of a
    root evaluates (tests/test_simulate_many.py holds the two equal)."""
    return float(np.linalg.det(_point_matrix(problem, lam)))


def _point_matrix(problem: BeamProblem, lam: float) -> np.ndarray:
    """``_boundary_matrix(problem, lam)`` at one point ``lam`` (4, 4), bit for bit."""
    lam = np.asarray(lam, float)
    jh, jr, kj, mu, jp, st = problem._groups
    phi0, phi1 = _point_bases(lam, 0.0), _point_bases(lam, 1.0)
    l2, l3, lv = float(lam**2), float(lam**3), float(lam)
    if problem.root == "clamped":
        root_row = list(phi0[1])
    elif problem._has_spring:
        spring = 1.0 - jr * float(lam**4) / kj
        root_row = _point_row(spring, (jh * spring + jr) * l3, phi0[2], phi0[1])
    else:
        root_row = _point_row(1.0, jh * l3, phi0[2], phi0[1])
    matrix = np.array([phi0[0], root_row,
                       _point_row(1.0, -jp * l3, phi1[2], phi1[1], -st * l2, phi1[0]),
                       _point_row(1.0, mu * lv, phi1[3], phi1[0], st * l2, phi1[1])])
    return matrix


def frequency_determinant(problem: BeamProblem, beta):
    """Scaled, pole-free frequency determinant; zero at the natural wavenumbers.

    Parameters
    ----------
    problem : BeamProblem
    beta : float or array_like
        Wavenumber [1/m], beta^4 = omega^2 rhoA / EI.

    Returns
    -------
    float or ndarray
        Dimensionless determinant, bounded and continuous in beta (rows normalised to O(1),
        no overflow for large beta). For a free hub it also vanishes at beta = 0, the
        rigid-body mode, which is never returned as a root.
    """
    d = np.linalg.det(_boundary_matrix(problem, np.asarray(beta, float) * problem.length))
    return float(d) if d.ndim == 0 else d


def _fe_lambdas(problem: BeamProblem, n: int, n_elements: int) -> tuple[np.ndarray, np.ndarray]:
    """First n flexible beta L of a Hermite-cubic FE model, with their round-off bounds.

    Dimensionless (EI = rhoA = L = 1), so the eigenvalues are lambda^4; each is a Rayleigh–Ritz
    upper bound of the exact one (hub, rotor and payload are exact discrete dofs, consistent
    beam mass). Rotations enter as h*w' (and h*alpha) so that all dofs are of one scale.
    Returns (lambda, bound on the relative round-off of lambda).
    """
    jh, jr, kj, mu, jp, st = problem._groups
    h = 1.0 / n_elements
    ke = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]]) / h**3
    me = np.array([[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22],
                   [-13, -3, -22, 4]]) * (h / 420)
    spring = problem._has_spring
    nd = 2 * (n_elements + 1) + spring  # (w, h w') per node, then h * rotor angle
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_elements):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += ke
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += me
    tip = nd - 2 - spring
    M[tip, tip] += mu
    M[tip + 1, tip + 1] += jp / h**2
    M[tip, tip + 1] += st / h
    M[tip + 1, tip] += st / h
    if problem.root == "clamped":
        free = np.arange(2, nd)
    else:
        M[1, 1] += jh / h**2
        if spring:
            M[-1, -1] += jr / h**2
            K[np.ix_([1, nd - 1], [1, nd - 1])] += kj / h**2 * np.array([[1.0, -1.0], [-1.0, 1.0]])
        free = np.arange(1, nd)
    # Full spectrum (cheap at this size; the subset drivers bisect only to ~eps * ||K||).
    # Round-off of each eigenvalue ~ eps * the largest one (x 100 margin, / 4 for the 4th root);
    # a free hub's lowest eigenvalue is its rigid mode.
    ev = eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], eigvals_only=True, driver="gvd")
    flexible = np.abs(ev[problem.root == "hub":][:n])
    round_off = 25 * np.finfo(float).eps * ev[-1] / flexible
    return flexible ** 0.25, round_off


#: Brent's tolerances of the roots' polish (scipy's brentq)
_XTOL, _RTOL = 1e-15, 4 * np.finfo(float).eps


def _scan_grid(problem: BeamProblem, lo: float, hi: float, step: float):
    """The scan's grid on [lo, hi] (spacing <= step), the determinant on it, the grid's exact
    zeros and the brackets of its sign changes (left ends' indices)."""
    grid = np.linspace(lo, hi, int(math.ceil((hi - lo) / step)) + 1)
    d = np.linalg.det(_boundary_matrix(problem, grid))
    return grid, list(grid[d == 0.0]), np.flatnonzero(d[:-1] * d[1:] < 0.0)


def _scan_roots(problem: BeamProblem, lo: float, hi: float, step: float) -> np.ndarray:
    """All sign changes of the determinant on [lo, hi] (grid of spacing <= step), polished."""
    from scipy.optimize import brentq    # here: scipy.optimize is 0.3 s to import

    grid, roots, brackets = _scan_grid(problem, lo, hi, step)
    f = lambda lam: _point_determinant(problem, lam)  # noqa: E731
    for i in brackets:
        roots.append(brentq(f, grid[i], grid[i + 1], xtol=_XTOL, rtol=_RTOL))
    return np.sort(roots)


def _scan_interval(fe: np.ndarray, round_off: np.ndarray, n: int, n_el: int):
    """(lower, upper, lo, hi): the bounds the first n roots must keep and the interval
    scanned, from the FE cross-check's roots ``fe`` (n + 1) and their round-off."""
    # Exact roots lie below the FE ones by the discretisation error, measured up to
    # 5e-3 (lam h)^4 (h = 1 / n_el; bound 5e-2), give or take the eigensolver's round-off;
    # and, the FE errors being far below the gaps, above the next lower FE root.
    upper = fe[:n] * (1 + round_off[:n])
    lower = fe[:n] * (1 - 5e-2 * (fe[:n] / n_el) ** 4 - round_off[:n])
    lower[1:] = np.maximum(lower[1:], fe[:n - 1] * (1 - round_off[:n - 1]))
    # Stay clear of beta = 0 (degenerate basis, a free hub's rigid mode) even where the
    # round-off bound of a very low FE root is loose, and of the (n+1)-th root.
    lo = max(0.5 * lower[0], 1e-2 * fe[0])
    return lower, upper, lo, min(upper[-1], 0.5 * (fe[n - 1] + fe[n]))


#: first attempts of :func:`_roots` done already for many problems at once
#: (:func:`presolve_roots`): (problem, n) -> (fe, round_off, roots), consumed by _roots
_PRESOLVED: dict = {}


def _roots(problem: BeamProblem, n: int) -> np.ndarray:
    """First n flexible beta L, cross-checked against the FE model; refine and retry on mismatch."""
    step, n_el = 0.02, 4 * n + 20
    presolved = _PRESOLVED.pop((problem, n), None)
    for _ in range(3):
        if presolved is not None:        # the first attempt, as computed by presolve_roots
            fe, round_off, roots = presolved
            presolved = None
            lower, upper, _, _ = _scan_interval(fe, round_off, n, n_el)
        else:
            fe, round_off = _fe_lambdas(problem, n + 1, n_el)
            lower, upper, lo, hi = _scan_interval(fe, round_off, n, n_el)
            roots = _scan_roots(problem, lo, hi, step)
        if len(roots) == n and np.all(roots <= upper) and np.all(roots > lower):
            return roots
        step, n_el = step / 10, 2 * n_el
    raise RuntimeError(
        f"beam_modes: the frequency determinant's roots ({len(roots)} found, beta L = {roots}) do "
        f"not match the first {n} flexible FE roots (beta L = {fe[:n]}) even on a grid of step "
        f"{step * 10:g}; close or degenerate roots? problem = {problem}")


def _kind(problem: BeamProblem) -> str:
    return ("clamped" if problem.root == "clamped"
            else "spring" if problem._has_spring else "hub")


def _points_matrices(kind: str, groups, lam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) boundary matrices at N points ``lam``, each of its own problem (``groups``:
    the six dimensionless groups, arrays (N,), of problems of one ``kind``), each bit for bit
    :func:`_point_matrix`'s: the same operations on the same values (a numpy scalar's ``**``
    is libm's ``pow``, an array's squares by a product: ``np.float_power`` where the point's
    is a scalar's)."""
    jh, jr, kj, mu, jp, st = groups
    bases = []
    for xi in (0.0, 1.0):
        bx = lam * xi
        c, s = np.cos(bx), np.sin(bx)
        decay, grow = np.exp(-bx), np.exp(lam * (xi - 1.0))
        values = []
        for k, (t0, t1) in enumerate(((c, s), (-s, c), (-c, -s), (s, -c))):
            bk, nbk = lam**k, np.float_power(-lam, float(k))
            values.append((bk * t0 / bk, bk * t1 / bk, nbk * decay / bk, bk * grow / bk))
        bases.append(values)
    phi0, phi1 = bases
    l2, l3 = lam**2, lam**3

    def row(a, b, phi_a, phi_b, c=0.0, phi_c=(0.0,) * 4):
        scale = np.abs(a) + np.abs(b) + np.abs(c)
        return [(a * x + b * y + c * z) / scale for x, y, z in zip(phi_a, phi_b, phi_c)]

    one = np.ones_like(lam)
    if kind == "clamped":
        root_row = list(phi0[1])
    elif kind == "spring":
        spring = 1.0 - jr * lam**4 / kj
        root_row = row(spring, (jh * spring + jr) * l3, phi0[2], phi0[1])
    else:
        root_row = row(one, jh * l3, phi0[2], phi0[1])
    rows = [list(phi0[0]), root_row, row(one, -jp * l3, phi1[2], phi1[1], -st * l2, phi1[0]),
            row(one, mu * lam, phi1[3], phi1[0], st * l2, phi1[1])]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _brent_many(f, xa: np.ndarray, xb: np.ndarray, maxiter: int = 100) -> np.ndarray:
    """scipy's ``brentq`` (its C code's arithmetic, step by step, xtol ``_XTOL``, rtol
    ``_RTOL``) on many brackets [xa, xb] at once, bit for bit the same roots: each bracket
    keeps its own state, and ``f(index, x)`` evaluates the functions of the brackets
    ``index`` at ``x`` in one call. Raises RuntimeError where a bracket does not converge
    (its caller then polishes one by one)."""
    xpre, xcur = np.array(xa, float), np.array(xb, float)
    count = len(xpre)
    fpre, fcur = f(np.arange(count), xpre), f(np.arange(count), xcur)
    root, done = np.full(count, np.nan), (fpre == 0) | (fcur == 0)
    root[fcur == 0] = xcur[fcur == 0]
    root[fpre == 0] = xpre[fpre == 0]
    if np.any(~done & (np.signbit(fpre) == np.signbit(fcur))):
        raise RuntimeError("_brent_many: a bracket without a sign change")
    xblk, fblk, spre, scur = (np.zeros(count) for _ in range(4))
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(maxiter):
            a = np.flatnonzero(~done)
            if a.size == 0:
                return root
            xp, xc, xk, fp, fc, fk = xpre[a], xcur[a], xblk[a], fpre[a], fcur[a], fblk[a]
            # a sign change between the last two: the bracket is (xpre, xcur)
            new = (fp != 0) & (fc != 0) & (np.signbit(fp) != np.signbit(fc))
            xk, fk = np.where(new, xp, xk), np.where(new, fp, fk)
            sp, sc = np.where(new, xc - xp, spre[a]), np.where(new, xc - xp, scur[a])
            swap = np.abs(fk) < np.abs(fc)
            xp, xc, xk = np.where(swap, xc, xp), np.where(swap, xk, xc), np.where(swap, xc, xk)
            fp, fc, fk = np.where(swap, fc, fp), np.where(swap, fk, fc), np.where(swap, fc, fk)
            delta = (_XTOL + _RTOL * np.abs(xc)) / 2
            sbis = (xk - xc) / 2
            converged = (fc == 0) | (np.abs(sbis) < delta)
            dpre, dblk = (fp - fc) / (xp - xc), (fk - fc) / (xk - xc)
            stry = np.where(xp == xk, -fc * (xc - xp) / (fc - fp),             # interpolate
                            -fc * (fk * dblk - fp * dpre) / (dblk * dpre * (fk - fp)))
            good = ((np.abs(sp) > delta) & (np.abs(fc) < np.abs(fp))
                    & (2 * np.abs(stry) < np.minimum(np.abs(sp), 3 * np.abs(sbis) - delta)))
            sp, sc = np.where(good, sc, sbis), np.where(good, stry, sbis)
            root[a[converged]] = xc[converged]
            done[a[converged]] = True
            go, idx = ~converged, a[~converged]
            xpre[idx], fpre[idx], xblk[idx], fblk[idx] = xc[go], fc[go], xk[go], fk[go]
            spre[idx], scur[idx] = sp[go], sc[go]
            xcur[idx] = np.where(np.abs(sc[go]) > delta[go], xc[go] + sc[go],
                                 xc[go] + np.where(sbis[go] > 0, delta[go], -delta[go]))
            if idx.size:
                fcur[idx] = f(idx, xcur[idx])
    if not np.all(done):
        raise RuntimeError("_brent_many: not converged")
    return root


def presolve_roots(pairs) -> list:
    """The first attempt of :func:`_roots` for many ``(problem, n)`` at once (their FE
    cross-checks and scans one by one, every bracket's polish together: :func:`_brent_many`
    on :func:`_points_matrices`), left for :func:`solve_modes` to use: the same roots, bit
    for bit, as each solved alone. Returns the keys added (for :func:`forget_presolved`);
    a problem whose scan cannot be done here is left to its own solve."""
    jobs = []
    for problem, n in dict.fromkeys(pairs):
        if (problem, n) in _PRESOLVED:
            continue
        try:
            n_el = 4 * n + 20
            fe, round_off = _fe_lambdas(problem, n + 1, n_el)
            _, _, lo, hi = _scan_interval(fe, round_off, n, n_el)
            grid, zeros, brackets = _scan_grid(problem, lo, hi, 0.02)
        except Exception:         # its own solve says what is wrong
            continue
        jobs.append((problem, n, fe, round_off, grid, zeros, brackets))
    polished = {}
    for kind in ("clamped", "hub", "spring"):
        rows = [(j, i) for j, job in enumerate(jobs) if _kind(job[0]) == kind for i in job[6]]
        if not rows:
            continue
        owner = np.array([j for j, _ in rows])
        groups = np.array([job[0]._groups for job in jobs])[owner].T
        xa = np.array([jobs[j][4][i] for j, i in rows])
        xb = np.array([jobs[j][4][i + 1] for j, i in rows])
        try:
            roots = _brent_many(
                lambda idx, x: np.linalg.det(_points_matrices(kind, groups[:, idx], x)), xa, xb)
        except (RuntimeError, FloatingPointError):
            continue              # these problems polish their roots on their own
        for (j, _), value in zip(rows, roots):
            polished.setdefault(j, []).append(value)
    added = []
    for j, (problem, n, fe, round_off, _, zeros, brackets) in enumerate(jobs):
        if len(brackets) and j not in polished:
            continue
        _PRESOLVED[(problem, n)] = (fe, round_off, np.sort(zeros + polished.get(j, [])))
        added.append((problem, n))
    return added


def forget_presolved(keys) -> None:
    """Drop what :func:`presolve_roots` added and no solve has used."""
    for key in keys:
        _PRESOLVED.pop(key, None)


@dataclass(frozen=True, eq=False)
class BeamModes:
    """First flexible modes of a BeamProblem, mass-normalised and sign-fixed.

    Attributes
    ----------
    problem : BeamProblem
    beta : ndarray, shape (n,)
        Wavenumbers [1/m].
    omega : ndarray, shape (n,)
        Angular frequencies [rad/s], ascending.
    coefficients : ndarray, shape (n, 4)
        (A, B, C, D) of the stable basis for each mode [kg^-1/2]: with unit generalised mass the
        modal coordinate q_i is in kg^1/2 m and w = sum_i w_i q_i in m.
    rotor_amplitude : ndarray, shape (n,)
        Rotor angle per unit modal coordinate [rad kg^-1/2 m^-1]: 0 for a clamped root, the root
        slope for a rigid joint (rotor and hub are one body), the rotor angle on the far side of
        the spring with a joint spring.

    Notes
    -----
    Normalisation: int rhoA w_i w_j dx + J_h w_i'(0) w_j'(0) + J_r r_i r_j + m_p w_i(L) w_j(L)
    + S (w_i(L) w_j'(L) + w_i'(L) w_j(L)) + J_t w_i'(L) w_j'(L) = delta_ij (hub and rotor terms
    only for the hub root, J_r only with a joint spring; S and J_t the payload's static moment
    and inertia about the tip). Sign: w_i(L) > 0, or w_i'(L) > 0 if the tip displacement is
    negligible.
    """

    problem: BeamProblem
    beta: np.ndarray
    omega: np.ndarray
    coefficients: np.ndarray
    rotor_amplitude: np.ndarray

    @property
    def frequency_hz(self) -> np.ndarray:
        """Natural frequencies [Hz]."""
        return self.omega / (2 * np.pi)

    @property
    def root_slope(self) -> np.ndarray:
        """Root slope w_i'(0), the hub angle per unit modal coordinate (0 if clamped)."""
        if self.problem.root == "clamped":
            return np.zeros_like(self.beta)
        return self.shape(0.0, 1)[:, 0]

    def shape(self, x, derivative: int = 0) -> np.ndarray:
        """Absolute mode shapes w_i(x) or their x-derivatives (0..3), shape (n, len(x)).

        Parameters
        ----------
        x : float or array_like
            Positions along the link [m], 0 <= x <= L.
        derivative : int
            Order of the x-derivative, 0..3 (units m^-derivative times those of w).
        """
        if derivative not in (0, 1, 2, 3):
            raise ValueError(f"derivative must be 0, 1, 2 or 3, got {derivative!r}")
        x = np.atleast_1d(np.asarray(x, float))
        phi = _basis(self.beta, x, self.problem.length, derivative)
        return np.einsum("nmk,nk->nm", phi, self.coefficients)

    def frame_shape(self, x, derivative: int = 0) -> np.ndarray:
        """Shapes seen in the frame clamped to the hub, v_i(x) = w_i(x) - x w_i'(0).

        v(0) = v'(0) = 0; identical to :meth:`shape` for a clamped root. Same arguments and
        shape as :meth:`shape`.
        """
        v = self.shape(x, derivative)
        if derivative <= 1 and self.problem.root == "hub":
            x = np.atleast_1d(np.asarray(x, float))
            v = v - self.root_slope[:, None] * (x if derivative == 0 else np.ones_like(x))
        return v


@lru_cache(maxsize=4)
def _legendre_nodes(order: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy's Gauss–Legendre nodes and weights on [-1, 1] (read-only; computed once: an
    eigenvalue problem, 0.6 ms a call, twice for every new parameter set)."""
    t, w = np.polynomial.legendre.leggauss(order)
    t.setflags(write=False)
    w.setflags(write=False)
    return t, w


def _gauss(length: float, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss–Legendre nodes and weights on [0, length], >= n_points points."""
    panels = max(1, -(-n_points // _GAUSS_ORDER))
    t, w = _legendre_nodes(_GAUSS_ORDER)
    h = length / panels
    x = (np.arange(panels)[:, None] + 0.5 * (t + 1.0)) * h
    return x.ravel(), np.tile(w * h / 2, panels)


@lru_cache(maxsize=128, typed=True)  # typed: 2.0 or True must not hit the entry for 2
def solve_modes(problem: BeamProblem, n: int) -> BeamModes:
    """First n flexible modes of the beam problem (the free hub's rigid mode is excluded).

    Parameters
    ----------
    problem : BeamProblem
    n : int
        Number of flexible modes, >= 1.

    Returns
    -------
    BeamModes
        Cached per (problem, n); its arrays are read-only.

    Raises
    ------
    RuntimeError
        If the determinant's roots cannot be reconciled with the FE cross-check.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"solve_modes: n must be an integer >= 1, got {n!r}")
    n = int(n)
    pb = problem
    L, rA = pb.length, pb.mass_per_length
    lam = _roots(pb, n)
    beta = lam / L
    omega = beta**2 * math.sqrt(pb.bending_stiffness / rA)
    coef = np.array([np.linalg.svd(_point_matrix(pb, l))[2][-1] for l in lam])

    def at(x, k):  # (n,) values of the k-th derivative at one point
        return np.einsum("nk,nk->n", _basis(beta, x, L, k), coef)

    theta = at(0.0, 1) if pb.root == "hub" else np.zeros(n)
    if pb._has_spring:
        # Rotor angle from the rotor equation, alpha = theta / s with s = 1 - J_r omega^2 / K, or
        # from the hub equation, -J_h omega^2 theta = K (alpha - theta) + EI w''(0), which stays
        # finite at s = 0 but cancels when |s| >> 1: take the one with the smaller round-off
        # (w^(k)(0) carries ~eps beta^k for unit coefficient vectors).
        K, Jh, EI = pb.joint_stiffness, pb.hub_inertia, pb.bending_stiffness
        s = 1.0 - pb.rotor_inertia * omega**2 / K
        from_hub = theta - (omega**2 * Jh * theta + EI * at(0.0, 2)) / K
        use_rotor = beta * K <= np.abs(s) * (Jh * omega**2 * beta + EI * beta**2)
        rotor = np.where(use_rotor, theta / np.where(use_rotor, s, 1.0), from_hub)
    else:
        rotor = theta.copy()
    # Enough Gauss panels to resolve w_i^2 for the highest mode (phase <= ~2 rad per panel).
    xq, wq = _gauss(L, _GAUSS_ORDER * max(16, int(math.ceil(lam[-1]))))
    w = np.einsum("nmk,nk->nm", _basis(beta, xq, L, 0), coef)
    wL, sL = at(L, 0), at(L, 1)
    mass = (rA * (w**2 @ wq) + pb.tip_mass * wL**2 + pb.tip_point_inertia * sL**2
            + 2.0 * pb.tip_static_moment * wL * sL
            + (pb.hub_inertia * theta**2 if pb.root == "hub" else 0.0)
            + pb.rotor_inertia * rotor**2 * pb._has_spring)
    # Tip slope decides only when the tip displacement is negligible against it.
    sign = np.where(np.abs(wL) > 1e-9 * L * np.abs(sL), np.sign(wL), np.sign(sL))
    scale = sign / np.sqrt(mass)
    rotor = rotor * scale if pb.root == "hub" else np.zeros(n)
    arrays = [beta, omega, coef * scale[:, None], rotor]
    for a in arrays:
        a.setflags(write=False)
    return BeamModes(pb, *arrays)


@dataclass(frozen=True, eq=False)
class ModalIntegrals:
    """Integrals of the hub-frame shapes v_i (see :meth:`BeamModes.frame_shape`).

    Attributes
    ----------
    With y_i = v_i(L) + e v_i'(L) the lateral shape of the payload's centre of mass and
    X = L + e its distance from the pivot (``tip_offset`` e, 0 for a payload at the tip):

    mass : ndarray (n, n)
        int rhoA v_i v_j dx + m_p y_i y_j + J_p v_i'(L) v_j'(L).
    mass_centrifugal : ndarray (n, n)
        int rhoA v_i v_j dx + m_p y_i y_j (the v^2 thetadot^2 term; no J_p).
    coupling : ndarray (n,)
        int rhoA x v_i dx + m_p X y_i + J_p v_i'(L).
    stiffness : ndarray (n, n)
        int EI v_i'' v_j'' dx.
    geometric_stiffness : ndarray (n, n)
        int N(x) v_i' v_j' dx + m_p X e v_i'(L) v_j'(L), N = rhoA (L^2 - x^2)/2 + m_p X, the
        centrifugal axial force per unit thetadot^2 (the last term: the centre's own
        foreshortening).
    link_inertia : float
        rhoA L^3/3 + m_p X^2 + J_p [kg m^2] about the pivot (no hub).
    tip_value, tip_slope : ndarray (n,)
        v_i(L) and v_i'(L).

    Units follow from the mode normalisation (one modal amplitude unit per mode).
    """

    mass: np.ndarray
    mass_centrifugal: np.ndarray
    coupling: np.ndarray
    stiffness: np.ndarray
    geometric_stiffness: np.ndarray
    link_inertia: float
    tip_value: np.ndarray
    tip_slope: np.ndarray


def modal_integrals(modes: BeamModes, n_points: int = 400) -> ModalIntegrals:
    """Modal integrals of the hub-frame shapes by composite Gauss–Legendre quadrature.

    Parameters
    ----------
    modes : BeamModes
    n_points : int
        Quadrature points, rounded up to whole 16-point panels; the default 400 integrates the
        products of the first ~12 modes to ~1e-13 relative.

    Returns
    -------
    ModalIntegrals
    """
    pb = modes.problem
    L, rA, mp, jp, e = pb.length, pb.mass_per_length, pb.tip_mass, pb.tip_inertia, pb.tip_offset
    x, wq = _gauss(L, n_points)
    v, dv, ddv = (modes.frame_shape(x, k) for k in range(3))
    vL, sL = modes.frame_shape(L, 0)[:, 0], modes.frame_shape(L, 1)[:, 0]
    # the payload's centre of mass sits at (X, Y) = (L + e, v_L + e v'_L) in the hub frame
    X, yc = L + e, vL + e * sL
    m_c = rA * (v * wq) @ v.T + mp * np.outer(yc, yc)
    axial = rA * (L**2 - x**2) / 2 + mp * X
    return ModalIntegrals(
        mass=m_c + jp * np.outer(sL, sL),
        mass_centrifugal=m_c,
        coupling=rA * v @ (wq * x) + mp * X * yc + jp * sL,
        stiffness=pb.bending_stiffness * (ddv * wq) @ ddv.T,
        # the centre's own foreshortening e (1 - cos v'_L) adds m_p X e v'_L^2
        geometric_stiffness=(dv * (wq * axial)) @ dv.T + mp * X * e * np.outer(sL, sL),
        link_inertia=rA * L**3 / 3 + mp * X**2 + jp,
        tip_value=vL,
        tip_slope=sL,
    )


def kelvin_voigt_coefficient(p) -> float:
    """Stiffness-proportional (Kelvin–Voigt) damping coefficient beta_KV = 2 zeta / omega_1 [s].

    zeta = ``p.damping_ratio`` is the damping ratio of the first flexible mode of
    ``BeamProblem.from_params(p, "hub")``, angular frequency omega_1; with stiffness-proportional
    damping every mode then has zeta_i = beta_KV omega_i / 2. Shared by all models.
    """
    omega_1 = solve_modes(BeamProblem.from_params(p, "hub"), 1).omega[0]
    return 2.0 * float(p.damping_ratio) / float(omega_1)
