"""The assembled system linearised about its initial state: matrices and eigenfrequencies."""

from __future__ import annotations

import numpy as np

from .system import exu, quiet

__all__ = ["ode2_index", "linear_system", "eigenfrequencies"]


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
