"""The linear plant a model gives about rest (the contract's ``linear_plant`` hook).

:class:`SecondOrderPlant` is data: the model's M, C, K, its input and its outputs' rows.
:func:`flm_exu.linearize` turns it into a python-control StateSpace. It lives here, below
both the models and :mod:`flm_exu.control`, so that neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..outputs import OUTPUT_INFO, derive, linear_combination

__all__ = ["SecondOrderPlant", "ArmPlant", "ArmEquilibrium", "derived_rows", "rigid_modes_first"]


def derived_rows(rows: dict, params) -> dict:
    """``rows`` (output name → (c_q, c_v, c_a)) with the derived outputs of
    :mod:`flm_exu.outputs` added: each of the three rows is the output's linear combination
    of its names' rows (:func:`flm_exu.outputs.linear_combination`)."""
    def combine(coefficients, triples):
        return tuple(linear_combination(coefficients, {n: t[k] for n, t in triples.items()})
                     for k in range(3))

    return derive(rows, params, combine)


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
        arrays. A model lists the measured outputs it can give; the derived ones
        (``endpoint``, declared in :mod:`flm_exu.outputs`) are added from them when
        ``params`` is given (:func:`derived_rows`).
    coordinates : tuple of str
        Names of the n coordinates (the state names are these and ``<name>_dot``).
    model : str
        The model's name.
    notes : str
        What the plant leaves out or assumes (one line, for reports).
    params : LinkParams or None
        The physical system, for the coefficients of the derived outputs (endpoint's L);
        None: no derived output is added.
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    input: np.ndarray
    outputs: dict
    coordinates: tuple
    model: str
    notes: str = field(default="")
    params: Any = field(default=None)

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
            if name not in OUTPUT_INFO:
                raise ValueError(f"{owner}.outputs: {name!r} is not an output; valid: "
                                 f"{', '.join(OUTPUT_INFO)}")
            parts = tuple(np.asarray(c, dtype=float).ravel() for c in triple)
            if len(parts) != 3 or any(c.shape != (n,) or not np.all(np.isfinite(c))
                                      for c in parts):
                raise ValueError(f"{owner}.outputs[{name!r}] must be three rows (c_q, c_v, "
                                 f"c_a) of {n} finite values")
            rows[name] = parts
        if self.params is not None:
            rows = derived_rows(rows, self.params)
        for name, a in arrays.items():
            object.__setattr__(self, name, a)
        object.__setattr__(self, "input", b)
        object.__setattr__(self, "outputs", rows)
        object.__setattr__(self, "coordinates", tuple(map(str, self.coordinates)))

    @classmethod
    def from_constrained(cls, mass, damping, stiffness, constraints, input, outputs, *,
                         model: str, notes: str = "", tolerance: float = 1e-10, params=None):
        """Eliminate linear constraints G q = 0 (e.g. from Exudyn's joints) by projection.

        q = T r with T an orthonormal basis of the null space of G (``scipy.linalg.null_space``,
        singular values below ``tolerance`` × the largest count as zero, so redundant
        constraints are harmless); M, C, K → TᵀMT, TᵀCT, TᵀKT, b → Tᵀb and each output row
        c → cT. The reduced coordinates are named ``r_1`` … ``r_m``. The derived outputs
        (with ``params``) are made on q, before the projection, as a model's own rows would be.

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
        params : LinkParams or None
            As for the class.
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
        outputs = {name: tuple(np.asarray(c, dtype=float) for c in triple)
                   for name, triple in dict(outputs).items()}
        if params is not None:
            outputs = derived_rows(outputs, params)
        rows = {name: tuple(c @ T for c in triple) for name, triple in outputs.items()}
        return cls(mass=project(mass), damping=project(damping), stiffness=project(stiffness),
                   input=T.T @ np.asarray(input, dtype=float), outputs=rows,
                   coordinates=tuple(f"r_{i + 1}" for i in range(T.shape[1])), model=model,
                   notes=notes, params=params)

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


@dataclass(frozen=True, eq=False)
class ArmEquilibrium:
    """The static equilibrium an arm's linear plant is taken about (SI units).

    Attributes
    ----------
    configuration : ndarray (n,)
        Joint angles qᵢ [rad] (relative, as ``ArmParams.joint_angles``).
    holding_torque : ndarray (n,)
        The constant motor torques uᵢ that hold it [N m] (motor side, as the drives give
        them; the plant's inputs are deviations from these); 0 without gravity.
    joint_torque : ndarray (n,)
        Gᵢ uᵢ, the torques at the joints [N m]: for rigid links the gravity torques g(q) of
        :func:`flm_exu.arm.rigid_dynamics`.
    tip_deflection : ndarray (n,)
        Each link's static tip deflection in its hub's frame [m] (the plant's
        ``tip_deflection_i`` outputs are deviations from it).
    root_strain : ndarray (n,)
        Each link's static bending strain at its clamp [-].
    stations, deflection : list of ndarray
        Per link, positions along it [m] and the static deflection there [m].
    gravity : float or None
        g [m/s²] of the arm (None: a horizontal plane, the equilibrium is rest).
    rotor_angle : ndarray (n,) or None
        Each joint's rotor, the gearbox output's angle in its housing [rad] (joint side):
        qᵢ at a rigid joint, qᵢ + Gᵢ uᵢ / K_s at a sprung one (its spring carries the
        holding torque).
    """

    configuration: np.ndarray
    holding_torque: np.ndarray
    joint_torque: np.ndarray
    tip_deflection: np.ndarray
    root_strain: np.ndarray
    stations: list
    deflection: list
    gravity: float | None = None
    rotor_angle: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ArmPlant:
    """An arm linearised about a static equilibrium: M q̈ + C q̇ + K q = B u (u the n motor
    torques' deviations [N m]), outputs y = c_q · q + c_v · q̇ + c_a · q̈ (the arm outputs,
    :data:`flm_exu.outputs.ARM_OUTPUT_KINDS`, as deviations from the equilibrium).

    Attributes
    ----------
    mass, damping, stiffness : ndarray (N, N)
        Constraints eliminated; K includes gravity's stiffness about the equilibrium.
    input : ndarray (N, n)
        Generalised force of a unit motor torque at each joint.
    outputs : dict
        Arm output name → (c_q, c_v, c_a), three (N,) rows.
    coordinates : tuple of str
    model, notes : str
    equilibrium : ArmEquilibrium
    mass_normalised : bool
        Whether the first-order form is on mass-normalised coordinates x = Lᵀq (M = L Lᵀ):
        the Exudyn arms set it (their FE coordinates' M spans many decades: eigenvalues of
        the form on q, with M⁻¹K, lost the slow poles under gravity at fine meshes, an ANCF
        arm's pendulum pole 0.134 Hz → 0.043 Hz at 32 elements, while the generalised
        problem (K, M) held it at every mesh); the ``amm`` arm keeps its physical q.
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    input: np.ndarray
    outputs: dict
    coordinates: tuple
    model: str
    notes: str = ""
    equilibrium: Any = None
    mass_normalised: bool = False

    def state_names(self) -> list:
        """The first-order form's state names: the coordinates and their ``_dot``, or, on
        mass-normalised coordinates, ``x_k`` and ``x_k_dot``."""
        names = ([f"x_{k + 1}" for k in range(len(self.coordinates))]
                 if self.mass_normalised else list(self.coordinates))
        return names + [f"{c}_dot" for c in names]

    def state_space_matrices(self, outputs) -> tuple[np.ndarray, ...]:
        """(A, B, C, D) of the first-order form x = [q, q̇] (or, :attr:`mass_normalised`,
        [Lᵀq, Lᵀq̇]) for the named outputs."""
        M, Cd, K = (np.asarray(a, float) for a in (self.mass, self.damping, self.stiffness))
        n = M.shape[0]
        b = np.asarray(self.input, float)
        if self.mass_normalised:
            from scipy.linalg import cholesky, solve_triangular

            L = cholesky(0.5 * (M + M.T), lower=True)

            def congruent(X):                       # L⁻¹ X L⁻ᵀ
                Y = solve_triangular(L, X, lower=True)
                return solve_triangular(L, Y.T, lower=True).T

            S, Cs = congruent(K), congruent(Cd)
            bs = solve_triangular(L, b, lower=True)
            A = np.block([[np.zeros((n, n)), np.eye(n)], [-S, -Cs]])
            B = np.vstack([np.zeros_like(bs), bs])
            rows, feed = [], []
            for name in outputs:
                cq, cv, ca = (np.asarray(c, float) for c in self.outputs[name])
                # y = c_q q + c_v q̇ + c_a q̈ with q = L⁻ᵀ x
                cq, cv, ca = (solve_triangular(L, c, lower=True, trans="T")
                              for c in (cq, cv, ca))
                rows.append(np.concatenate([cq - ca @ S, cv - ca @ Cs]))
                feed.append(ca @ bs)
            return A, B, np.array(rows), np.array(feed)
        sol = np.linalg.solve(M, np.column_stack([K, Cd, b]))
        MinvK, MinvC, Minvb = sol[:, :n], sol[:, n:2 * n], sol[:, 2 * n:]
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-MinvK, -MinvC]])
        B = np.vstack([np.zeros_like(Minvb), Minvb])
        rows, feed = [], []
        for name in outputs:
            cq, cv, ca = (np.asarray(c, float) for c in self.outputs[name])
            rows.append(np.concatenate([cq - ca @ MinvK, cv - ca @ MinvC]))
            feed.append(ca @ Minvb)
        return A, B, np.array(rows), np.array(feed)


def rigid_modes_first(mass, damping, stiffness, input, outputs: dict, n_rigid: int,
                      names_prefix: str = "r") -> tuple:
    """The arm's plant on coordinates whose first ``n_rigid`` are its rigid motions (the
    free joints' zero-stiffness modes, M-orthonormal), their stiffness rows and columns set
    exactly to zero: the round-off of an assembled K (‖K r‖ ~ 1e-12 ‖K‖) would otherwise
    split the 2 n poles at 0 into pairs ±√(round-off) (as the single link's
    ``_rigid_mode_first``). Returns (M, C, K, B, outputs, coordinates), or the inputs
    unchanged when K has fewer than ``n_rigid`` zero modes (≤ 1e-9 of its largest)."""
    import scipy.linalg as sl

    M, Cd, K = (np.asarray(a, float) for a in (mass, damping, stiffness))
    values, vectors = sl.eigh(0.5 * (K + K.T), 0.5 * (M + M.T))
    order = np.argsort(np.abs(values))
    scale = float(np.max(np.abs(values)))
    rigid = order[:n_rigid]
    names = tuple(f"{names_prefix}_{i + 1}" for i in range(M.shape[0]))
    if n_rigid == 0 or np.any(np.abs(values[rigid]) > 1e-9 * scale):
        return M, Cd, K, np.asarray(input, float), outputs, names
    rest = np.setdiff1d(np.arange(len(values)), rigid)
    T = np.column_stack([vectors[:, rigid], vectors[:, rest]])
    K2, M2, C2 = T.T @ K @ T, T.T @ M @ T, T.T @ Cd @ T
    K2[:n_rigid, :] = 0.0
    K2[:, :n_rigid] = 0.0
    big = float(np.max(np.abs(C2), initial=0.0))
    noise = np.abs(C2) <= 1e-10 * big
    noise[n_rigid:, n_rigid:] = False
    C2[noise] = 0.0
    M2, K2, C2 = (0.5 * (a + a.T) for a in (M2, K2, C2))
    rows = {name: tuple(np.asarray(c, float) @ T for c in triple)
            for name, triple in outputs.items()}
    coordinates = tuple(f"rigid_{i + 1}" for i in range(n_rigid)) + tuple(
        f"{names_prefix}_{i + 1}" for i in range(len(rest)))
    return M2, C2, K2, T.T @ np.asarray(input, float), rows, coordinates


def refuse_sag(owner: str, setting: str, max_deflection: float | None, sags, segments,
               why: str) -> None:
    """Refuse an arm's equilibrium whose link i sags beyond ``max_deflection`` Lᵢ (the
    model's deflection range), naming the link, the setting (``"CMSSettings.max_deflection"``)
    and ``why`` (the model's reason and what to use instead). None: no bound."""
    if max_deflection is None:
        return
    for i, (sag, s) in enumerate(zip(np.abs(np.asarray(sags, dtype=float)), segments)):
        if sag > max_deflection * s.length:
            raise ValueError(f"{owner}: link {i + 1} sags {sag:.3g} m under gravity, beyond "
                             f"{setting} = {max_deflection:g} of its length {s.length:g} m "
                             f"{why}")
