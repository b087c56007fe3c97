r"""The assembled system linearised: about its initial state (:func:`linear_system`,
:func:`eigenfrequencies`), or about a loaded static equilibrium held by given inputs
(:func:`loaded_equilibrium`, :func:`loaded_linear_system`, :func:`output_rows`).

About a loaded equilibrium (under gravity) the constraints carry forces: the ODE2 rows of
the static residual (``MainSolverStatic.ComputeNewtonResidual``) are
R(q, λ) = f(q) − C_q(q)ᵀ λ (f the elements' forces and the loads; λ with Exudyn's sign),
and their tangent at fixed λ is

    K_t = −∂R/∂q = −∂f/∂q + ∂(C_qᵀ λ)/∂q.

Exudyn's ``ComputeLinearizedSystem`` gives only the elements' part, the ODE2 Jacobian
−∂f_internal/∂q: it leaves out the constraint forces' stiffness ∂(C_qᵀλ)/∂q (a pendulum's
m g d lives there: its rigid body's gravity load is constant in its node's coordinates, the
pin's reaction turns with it) and the loads' dependence on q (a force on a floating-frame
body's mesh point, whose generalised force Jᵀ F turns with the frame; measured: the ``cms``
arm's rotation rows carry 1.45 N m/rad that Exudyn's Jacobian lacks). The ANCF cable's own
nonlinear internal forces are in Exudyn's Jacobian at the deformed state (its prestress:
the FD of the residual with λ = 0 and the loads off equals it to 1.7e-10). So

    K_t = K_Exudyn(q₀) − ∂E/∂q (q₀),   E(q) = R(q, λ₀; loads on) − R(q, 0; loads off),

E by central differences (step 1e-6 in every coordinate: metres, radians, slopes, modal
amplitudes): E holds only the constraint forces and the loads, whose derivatives are of
order λ, so the differences' round-off (~1e-16 |f| / h) stays far below them; the two
residuals share the elements' forces bit for bit, which cancel exactly. Differencing the
whole residual instead moves the arm's flexible frequencies by ~1e-6 (its round-off on the
stiff axial rows), hence the split.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from .system import exu, quiet

__all__ = ["ode2_index", "linear_system", "eigenfrequencies", "StaticResidual",
           "LoadedEquilibrium", "loaded_equilibrium", "loaded_linear_system", "output_rows",
           "rotor_angles"]

#: central-difference step of the loaded linearisation, in every coordinate [m, rad, -]
_STEP = 1e-6


def ode2_index(mbs, node: int, coordinate: int = 0) -> int:
    """Index of a node's coordinate in the system's ODE2 vector (assembled system)."""
    return int(mbs.GetNodeODE2Index(node)) + int(coordinate)


def linear_system(mbs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The assembled system linearised about its initial state: M, C, K and the constraints.

    ``exudyn.solver.ComputeLinearizedSystem`` (the static solver's mass matrix and the ODE2
    Jacobians: K = −∂f/∂q, C = −∂f/∂q̇, so structural, bearing and spring damping are in C)
    with the constraint Jacobian, dense. The constraints are returned, not eliminated, so
    that a model can build its input and output rows on the full coordinates first
    (:meth:`flm_exu.control.SecondOrderPlant.from_constrained` then projects all of it).

    Returns
    -------
    M, C, K : ndarray (n, n)
        On the n ODE2 coordinates (displacements from the reference configuration).
    G : ndarray (n_c, n)
        Position-level constraint Jacobian (G q = 0 to first order); (0, n) without
        constraints.
    """
    from exudyn.solver import ComputeLinearizedSystem

    settings = exu.SimulationSettings()
    settings.linearSolver.solverType = exu.LinearSolverType.EXUdense
    with quiet():
        out = ComputeLinearizedSystem(mbs, settings, returnConstraintJacobian=True,
                                      autoAssemble=False)
    M, K, C = (np.asarray(a, dtype=float) for a in out[:3])
    n = M.shape[0]
    G = np.asarray(out[3], dtype=float).T if len(out) > 3 and np.size(out[3]) else \
        np.zeros((0, n))
    return M, C, K, G


def eigenfrequencies(mbs, drop_below: float) -> np.ndarray:
    """Undamped eigenfrequencies [Hz] of the assembled system about its initial state.

    ``ComputeODE2Eigenvalues`` (dense, constraints removed by the SVD nullspace projection);
    the rigid-body mode(s) are dropped by frequency: entries below ``drop_below`` [Hz] (use a
    fraction of the expected first flexible frequency, not "drop the first", since a system
    held by a constraint has no rigid mode).

    Returns
    -------
    ndarray
        Ascending frequencies above ``drop_below`` [Hz].
    """
    f, _ = mbs.ComputeODE2Eigenvalues(convert2Frequencies=True, useSparseSolver=False)
    f = np.sort(np.real(np.asarray(f, dtype=complex)))
    return f[f > drop_below]


class StaticResidual:
    """Exudyn's static residual and Jacobians of an assembled system at any state.

    A ``MainSolverStatic`` initialised once on ``mbs`` (no solve); each call sets the
    system's current ODE2 coordinates (displacements from the reference configuration) and
    algebraic coordinates (the constraints' λ) and evaluates there. Velocities stay zero
    (rest). The system's loads with a ``loadVector`` (gravity) can be switched off
    (:meth:`loads_off`); the drives' coordinate loads are left alone.

    Parameters
    ----------
    mbs : exudyn.MainSystem
        Assembled.
    """

    def __init__(self, mbs):
        self.mbs = mbs
        self.settings = exu.SimulationSettings()
        self.settings.linearSolver.solverType = exu.LinearSolverType.EXUdense
        # no solve: nothing to write (no solution file in the working directory)
        self.settings.staticSolver.verboseMode = 0
        self.settings.solution.file.write = False
        self.settings.solution.sensors.active = False
        self.solver = exu.MainSolverStatic()
        with quiet():
            self.solver.InitializeSolver(mbs, self.settings)
        self.n_ode2 = int(self.solver.GetODE2size())
        self.n_ae = int(self.solver.GetAEsize())
        if int(self.solver.GetODE1size()):
            raise ValueError("StaticResidual: the system has ODE1 coordinates (not built)")
        self._current = exu.ConfigurationType.Current
        self._loads = []
        for k in range(mbs.systemData.NumberOfLoads()):
            load = mbs.GetLoad(k)
            if "loadVector" in load:
                self._loads.append((k, [float(v) for v in load["loadVector"]]))

    def set_state(self, q, lam=None) -> None:
        """Set the current ODE2 coordinates q and algebraic coordinates λ (default 0)."""
        data = self.mbs.systemData
        data.SetODE2Coordinates(np.asarray(q, dtype=float), configuration=self._current)
        data.SetAECoordinates(np.zeros(self.n_ae) if lam is None else
                              np.asarray(lam, dtype=float), configuration=self._current)

    def residual(self, q, lam=None) -> np.ndarray:
        """[R(q, λ), g(q)]: the ODE2 rows (forces, loads and constraint forces) and the
        constraints' position-level values, (n_ode2 + n_ae,)."""
        self.set_state(q, lam)
        self.solver.ComputeNewtonResidual(self.mbs, self.settings)
        return np.array(self.solver.GetSystemResidual(), dtype=float)

    def matrices(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, K, G) at q, at rest: as :func:`linear_system` (K the elements' −∂f/∂q
        only, G the constraint Jacobian (n_ae, n_ode2)), about q instead of the reference."""
        N = self.n_ode2
        self.set_state(q)
        s, mbs = self.solver, self.mbs
        s.ComputeMassMatrix(mbs)
        M = np.array(s.GetSystemMassMatrix(), dtype=float)[:N, :N]
        s.ComputeJacobianODE2RHS(mbs, scalarFactor_ODE2=-1, scalarFactor_ODE2_t=0,
                                 scalarFactor_ODE1=0)
        if self.n_ae:
            s.ComputeJacobianAE(mbs, scalarFactor_ODE2=1., scalarFactor_ODE2_t=0.,
                                scalarFactor_ODE1=0., velocityLevel=False)
        jacobian = np.array(s.GetSystemJacobian(), dtype=float)
        # the algebraic rows, for Newton: ∂g/∂q and ∂g/∂λ (a GenericJoint's free axes are
        # equations λ = 0 there)
        self.algebraic = jacobian[N:, :].copy()
        K = jacobian[:N, :N].copy()
        G = jacobian[:N, N:].T.copy() if self.n_ae else np.zeros((0, N))
        s.ComputeJacobianODE2RHS(mbs, scalarFactor_ODE2=0, scalarFactor_ODE2_t=-1,
                                 scalarFactor_ODE1=0)
        C = np.array(s.GetSystemJacobian(), dtype=float)[:N, :N].copy()
        return M, C, K, G

    @contextlib.contextmanager
    def loads_off(self):
        """The loads with a ``loadVector`` (gravity) set to zero inside the block."""
        for k, _ in self._loads:
            self.mbs.SetLoadParameter(k, "loadVector", [0.0, 0.0, 0.0])
        try:
            yield
        finally:
            for k, vector in self._loads:
                self.mbs.SetLoadParameter(k, "loadVector", vector)

    def load_and_constraint_stiffness(self, q, lam, step: float = _STEP) -> np.ndarray:
        """−∂E/∂q at q (see the module): the stiffness of the constraint forces at fixed λ
        and of the loads, (n_ode2, n_ode2), by central differences of step ``step``."""
        N = self.n_ode2
        q = np.asarray(q, dtype=float)
        out = np.zeros((N, N))

        def E(x):
            on = self.residual(x, lam)[:N]
            with self.loads_off():
                off = self.residual(x)[:N]
            return on - off

        for j in range(N):
            e = np.zeros(N)
            e[j] = step
            out[:, j] = -(E(q + e) - E(q - e)) / (2 * step)
        return out


@dataclass(frozen=True)
class LoadedEquilibrium:
    """A static equilibrium held by constant inputs (:func:`loaded_equilibrium`).

    Attributes
    ----------
    coordinates : ndarray (n_ode2,)
        q₀, ODE2 displacements from the reference configuration [m, rad, -].
    multipliers : ndarray (n_ae,)
        λ₀, the constraints' algebraic coordinates (their reactions, Exudyn's units).
    inputs : ndarray (n_in,)
        u₀, the inputs that hold it (the columns of ``inputs``: motor torques [N m]).
    iterations : int
        Newton iterations taken.
    """

    coordinates: np.ndarray
    multipliers: np.ndarray
    inputs: np.ndarray
    iterations: int


def loaded_equilibrium(mbs, inputs: np.ndarray, held: np.ndarray, *, scale: float,
                       owner: str, max_iterations: int = 30) -> LoadedEquilibrium:
    r"""The static equilibrium of an assembled system under its loads with the coordinates
    combinations ``held`` kept at their reference values by the inputs.

    Newton's method on the unknowns (q, λ, u):

        R(q, λ) + B u = 0,   g(q) = 0,   S q = 0,

    B = ``inputs`` (the generalised forces of unit inputs, (n_ode2, n_in)), S = ``held``
    (n_in, n_ode2), from q = 0, λ = 0, u = 0, with the exact tangent
    [[−K_t, ∂R/∂λ, B], [∂g/∂q, ∂g/∂λ, 0], [S, 0, 0]] (K_t of :meth:`StaticResidual.matrices` and
    :meth:`StaticResidual.load_and_constraint_stiffness`): quadratic convergence, 2–4
    iterations for a sagging arm. Converged when the largest coordinate step is below
    1e-11 ``scale`` (the residuals' round-off, ~1e-8 N, moves q by less).

    Parameters
    ----------
    mbs : exudyn.MainSystem
        Assembled, at rest in its reference configuration.
    inputs, held : ndarray
        B and S as above (as many inputs as held combinations).
    scale : float
        A length of the system [m] (the arm's reach), for the convergence test.
    owner : str
        Named in the error.

    Raises
    ------
    RuntimeError
        When Newton's method does not converge (the held system has no nearby equilibrium:
        links too soft for their load).
    """
    state = StaticResidual(mbs)
    N, na = state.n_ode2, state.n_ae
    B = np.asarray(inputs, dtype=float).reshape(N, -1)
    S = np.asarray(held, dtype=float).reshape(-1, N)
    n_in = B.shape[1]
    q, lam, u = np.zeros(N), np.zeros(na), np.zeros(n_in)
    for iteration in range(1, max_iterations + 1):
        r = state.residual(q, lam)
        F = np.concatenate([r[:N] + B @ u, r[N:], S @ q])
        _, _, K, G = state.matrices(q)
        Kt = K + state.load_and_constraint_stiffness(q, lam)
        J = np.block([[-Kt, G.T, B],
                      [state.algebraic, np.zeros((na, n_in))],
                      [S, np.zeros((n_in, na)), np.zeros((n_in, n_in))]])
        dx = np.linalg.solve(J, -F)
        q, lam, u = q + dx[:N], lam + dx[N:N + na], u + dx[N + na:]
        if float(np.max(np.abs(dx[:N]))) <= 1e-11 * scale:
            break
    else:
        raise RuntimeError(f"{owner}: the static equilibrium did not converge in "
                           f"{max_iterations} Newton iterations (links too soft for their "
                           f"weight?)")
    state.set_state(q, lam)
    return LoadedEquilibrium(coordinates=q, multipliers=lam, inputs=u, iterations=iteration)


def loaded_linear_system(mbs, equilibrium: LoadedEquilibrium
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M, C, K_t, G) of an assembled system about a loaded static equilibrium (see the
    module): K_t with the constraint forces' and the loads' stiffness. Leaves the system's
    current state at the equilibrium (for :func:`output_rows`)."""
    state = StaticResidual(mbs)
    q, lam = equilibrium.coordinates, equilibrium.multipliers
    M, C, K, G = state.matrices(q)
    K = K + state.load_and_constraint_stiffness(q, lam)
    state.set_state(q, lam)
    return M, C, K, G


def output_rows(mbs, read, names, coordinates: np.ndarray, step: float = _STEP
                ) -> tuple[dict, dict]:
    """The outputs ``read(mbs) -> {name: value}`` (on the system's current state) at the
    ODE2 coordinates q₀ and their gradients there by central differences of ``step`` (the
    outputs as a run computes them, linearised about the equilibrium; ``step=None``: the
    values only, the rows empty).

    Returns
    -------
    values : dict
        name → y(q₀).
    rows : dict
        name → ∂y/∂q (n_ode2,).
    """
    data, current = mbs.systemData, exu.ConfigurationType.Current
    q0 = np.asarray(coordinates, dtype=float)

    def at(q):
        data.SetODE2Coordinates(q, configuration=current)
        y = read(mbs)
        return np.array([y[name] for name in names])

    N = len(q0)
    grad = np.zeros((len(names), N))
    for j in range(N if step is not None else 0):
        e = np.zeros(N)
        e[j] = step
        grad[:, j] = (at(q0 + e) - at(q0 - e)) / (2 * step)
    values = at(q0)
    return ({name: float(v) for name, v in zip(names, values)},
            {} if step is None else {name: grad[k] for k, name in enumerate(names)})


def rotor_angles(mbs, drives, joint_angles, coordinates: np.ndarray) -> np.ndarray:
    """Each joint's rotor, the gearbox output's angle in its housing [rad], at the ODE2
    coordinates q (displacements from the reference, as :class:`LoadedEquilibrium` has them):
    the joint angle qᵢ plus its spring's stretch, the rotor's displacement less the hub's
    (both start at 0 in a run: the spring relaxed); qᵢ at a joint without a spring.

    Parameters
    ----------
    mbs : exudyn.MainSystem
        Assembled.
    drives : sequence
        Per joint its drive train's parts (joint 1's ``DriveParts``, the others'
        ``JointParts``: ``rotor_node``, ``hub_node``, ``hub_coordinate``).
    joint_angles : sequence of float
        The joint angles qᵢ [rad] there.
    coordinates : ndarray (n_ode2,)
    """
    q = np.asarray(coordinates, dtype=float)
    out = np.array(joint_angles, dtype=float)
    for i, parts in enumerate(drives):
        if getattr(parts, "rotor_node", None) is not None:
            out[i] += (q[ode2_index(mbs, parts.rotor_node, 0)]
                       - q[ode2_index(mbs, parts.hub_node, parts.hub_coordinate)])
    return out
