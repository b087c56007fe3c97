"""The clamped (fixed-interface) eigensolution of the meshed solid.

The factorisations of the interior stiffness (banded Cholesky or SuperLU, shifted where the
rounding of K makes it indefinite), the refinement of the eigenpairs with the element-strain
stiffness product (LOBPCG), the separation of a square section's degenerate bending pairs
into in- and out-of-plane directions, the in-plane classification, and
:func:`_clamped_modes`, which collects enough in-plane modes for a basis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...params import LinkParams
from .settings import _slenderness_message
from .solid import _Solid


def _slice_means(modes: np.ndarray, positions: np.ndarray, bin_width: float) -> np.ndarray:
    """u_y of each mode averaged over its slice x ∈ [k h, (k+1) h), at every node
    (n_nodes, n_modes): the part of the mode that moves cross-sections in y as a whole."""
    x = positions[:, 0]
    n_bins = max(1, int(np.ceil((x.max() - x.min()) / bin_width)))
    bins = np.minimum(((x - x.min()) / bin_width).astype(int), n_bins - 1)
    counts = np.bincount(bins, minlength=n_bins).astype(float)
    means = np.zeros((n_bins, modes.shape[1]))
    np.add.at(means, bins, modes[1::3, :])
    means /= np.maximum(counts, 1.0)[:, None]
    return means[bins]


def _in_plane_share(modes: np.ndarray, positions: np.ndarray, bin_width: float) -> np.ndarray:
    """Share of each mode's (Euclidean) displacement that is in-plane bending [-]: about 1 for
    in-plane bending, 0 for out-of-plane bending, torsion and extension, 0.5 for a 45° mix of
    the two bending directions (what the eigensolver returns for a square section)."""
    means = _slice_means(modes, positions, bin_width)
    return np.sum(means**2, axis=0) / np.sum(modes**2, axis=0)


def _classify_in_plane(modes: np.ndarray, positions: np.ndarray, bin_width: float
                       ) -> np.ndarray:
    """True for in-plane bending modes of the solid (the others: out-of-plane bending,
    torsion, extension).

    In-plane bending moves every cross-section in y as a whole: the mean of u_y over a slice
    x ∈ [k h, (k+1) h) carries most of the mode's displacement. Out-of-plane bending has
    u_y ≈ 0, torsion u_y = −z φ with zero slice mean, extension mostly u_x.
    """
    return _in_plane_share(modes, positions, bin_width) > 0.5


#: clamped eigenvalues closer than this (relative) form one cluster for :func:`_separate_planes`;
#: the mesh splits a square section's bending pairs by 3e-5 … 4e-3 (0.5 m × 2 × 2 mm at
#: h = 2 mm, 9 m × 0.1 × 0.1 m at h = 0.1 m, first 24 modes)
_CLUSTER_GAP = 0.03
#: a cluster is rotated only when that raises its best in-plane share by more than this
#: (well-separated modes, e.g. all of the paper's strip, are left exactly as computed); the
#: structured grid's square pairs are degenerate to the eigensolver's accuracy, and its
#: vectors of such a pair mix the planes by 1e-3 (9 m × 0.1 × 0.1 m link): any gain counts
_MIXED_GAIN = 1e-9


def _separate_planes(modes: np.ndarray, eigenvalues: np.ndarray, positions: np.ndarray,
                     bin_width: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Rotate each cluster of (near-)equal clamped eigenvalues to its in-plane and
    out-of-plane directions.

    For a square (or nearly square) section, in-plane and out-of-plane bending have equal
    frequencies; the eigensolver returns arbitrary combinations of each pair (about 45° on an
    unstructured mesh), which no classifier can call in-plane. Within a cluster of
    mass-orthonormal modes V with eigenvalues Λ, the orthogonal rotation C that diagonalises
    the in-plane content S = (P V)ᵀ (P V) (P: the slice mean of u_y, :func:`_slice_means`)
    gives mass-orthonormal directions of extreme in-plane content: exactly the in-plane and
    out-of-plane modes for a symmetric section. The in-plane and the other directions are
    then each re-diagonalised with Cᵀ Λ C (Rayleigh–Ritz in the cluster), so every vector
    keeps being mass-orthonormal and stiffness-orthogonal to the rest.

    Returns
    -------
    modes, eigenvalues : ndarray
        The modes with each mixed cluster replaced (in its columns, by ascending eigenvalue)
        and their Rayleigh quotients [1/s²]; unmixed clusters are left as they are.
    rotated : int
        How many clusters were rotated.
    """
    modes = np.array(modes, dtype=float)
    eigenvalues = np.array(eigenvalues, dtype=float)
    n = len(eigenvalues)
    rotated = 0
    start = 0
    while start < n:
        stop = start + 1
        while stop < n and (eigenvalues[stop] - eigenvalues[stop - 1]
                            <= _CLUSTER_GAP * abs(eigenvalues[stop - 1])):
            stop += 1
        if stop - start >= 2:
            cols = np.arange(start, stop)
            v = modes[:, cols]
            pv = _slice_means(v, positions, bin_width)
            share = np.sum(pv**2, axis=0) / np.sum(v**2, axis=0)
            _, c = np.linalg.eigh(pv.T @ pv)
            w = v @ c
            new_share = np.sum(_slice_means(w, positions, bin_width)**2, axis=0) \
                / np.sum(w**2, axis=0)
            if new_share.max() > share.max() + _MIXED_GAIN:
                lam = np.diag(eigenvalues[cols])
                groups = [new_share > 0.5, ~(new_share > 0.5)]
                vecs, vals = [], []
                for group in groups:
                    if group.any():
                        cg = c[:, group]
                        mu, d = np.linalg.eigh(cg.T @ lam @ cg)
                        vecs.append(v @ (cg @ d))
                        vals.append(mu)
                vecs = np.hstack(vecs)
                vals = np.concatenate(vals)
                order = np.argsort(vals, kind="stable")
                modes[:, cols] = vecs[:, order]
                eigenvalues[cols] = vals[order]
                rotated += 1
        start = stop
    return modes, eigenvalues, rotated


#: seed of the eigensolver's start vector: ARPACK's own (v0=None) continues a random
#: sequence across the calls of a process, so a basis would depend on what the process
#: computed before (1e-8 … 5e-7 in the eigenvalues, measured); a fixed start vector makes it
#: the same in every process (a study's worker and its parent)
_EIGEN_SEED = 20261220


class _EigenFailure(Exception):
    """The clamped eigenproblem could not be solved (the message says why);
    :func:`_clamped_modes` turns it into a ValueError that names the link's slenderness."""


def _clamped_eigensolution(fem, root: np.ndarray, n_eig: int, stiffness_product=None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The ``n_eig`` lowest fixed-interface (root face clamped) eigenmodes of the FE model.

    What ``FEMinterface.ComputeHurtyCraigBamptonModes`` (RBE2, sparse, one boundary, its
    rigid-body motion excluded) computes for this case: the eigenmodes of the interior
    block, ``eigsh(Kii, n_eig, Mii, sigma=0)``, zero on the root DOFs (its static modes are
    the 6 rigid-body modes and are left out). Here the interior block is factorised once
    (:func:`_factorise`: banded Cholesky where it is banded, the brick grid; else SuperLU's
    symmetric mode), and the start vector is fixed (:data:`_EIGEN_SEED`).

    The assembled K is exact only to its rounding, ε |K| (ε = 2.2e-16), which breaks its
    null space of rigid rotations; a slender link's low modes are nearly rigid rotations of
    its sections, and their eigenvalues move by about ε (L/t)⁴ of themselves whatever solver
    works on K (L = 8 m, t = 3.2 mm: clamped f1 +0.6 … +2 %; at t = 1 mm K is numerically
    indefinite and its Cholesky factorisation fails). With ``stiffness_product`` (K u from
    the element strains, :class:`flm_exu.models.cms.hexmesh.StiffnessOperator`, accurate to about
    ε (L/t)²) the factorisation is only the preconditioner: its eigenpairs are refined
    (:func:`_refined_eigenpairs`) to the eigenpairs of the accurate operator; where the
    factorisation fails it is taken of K + σ M with a small shift σ. Without it (Netgen's
    mesh) the factorisation's eigenpairs are the result, and an indefinite K is an error
    (:data:`MAX_SLENDERNESS` keeps the tetrahedra where the rounding is small). Measured,
    refined against K's own eigenpairs (the code before, and Exudyn's HCB): paper link f1
    −1.0e-7 (h = 0.018 m: −4.5e-6), f2 … f6 < 1.3e-7; L = 8 m: f1 −2.1 %, f2 −0.05 %.
    Cost (in one process): paper link 0.10 of the basis' 0.36 s, h = 0.005 m 0.9 of 2.5 s.

    Returns
    -------
    modes : ndarray, shape (3 n_nodes, n_eig)
        Mass-normalised mode vectors (x, y, z per node).
    eigenvalues : ndarray
        ω² [1/s²], ascending.

    Raises
    ------
    _EigenFailure
        When K (or K + σ M for every tried σ) cannot be factorised, the refinement does not
        converge, or an eigenvalue comes out ≤ 0.
    """
    stiffness = fem.GetStiffnessMatrix(sparse=True)
    mass = fem.GetMassMatrix(sparse=True)
    n_dof = stiffness.shape[0]
    clamped = (3 * np.asarray(root)[:, None] + np.arange(3)).ravel()
    interior = np.delete(np.arange(n_dof), clamped)
    k_ii = stiffness[interior, :][:, interior].tocsr()
    m_ii = mass[interior, :][:, interior].tocsr()
    v0 = np.random.default_rng(_EIGEN_SEED).uniform(-1.0, 1.0, k_ii.shape[0])
    refine = stiffness_product is not None
    factor = _factorise(k_ii, m_ii, shifts=refine)
    values, vectors = factor.eigenpairs(n_eig, v0)
    if refine:
        def product(v):
            full = np.zeros((n_dof, v.shape[1]))
            full[interior] = v
            return stiffness_product(full)[interior]

        values, vectors = _refined_eigenpairs(product, m_ii, factor.solve, vectors, n_eig)
    order = np.argsort(values, kind="stable")[:n_eig]
    values, vectors = values[order], vectors[:, order]
    if not np.all(values > 0):
        raise _EigenFailure(f"the stiffness matrix has eigenvalues <= 0 (lowest ω² = "
                            f"{values[0]:.3g} 1/s²) at its rounding")
    # a mode's sign is arbitrary and differs between solves of different size (a basis taken
    # from a larger solution, or solved on its own): fix it, largest component positive
    largest = np.abs(vectors).argmax(axis=0)
    vectors = vectors * np.where(vectors[largest, np.arange(n_eig)] < 0.0, -1.0, 1.0)
    modes = np.zeros((n_dof, n_eig))
    modes[interior, :] = vectors
    return modes, values


#: the banded Cholesky path of :func:`_factorise` is taken while bandwidth² × size stays below
#: this (the brick grid, numbered along the link: paper link 1.4e8, h = 0.005 m 1.5e9;
#: Netgen's numbering is not banded)
_BANDED_MAX_WORK = 4e9
#: shifts σ / λ̂ tried when K does not factorise (λ̂ = max Kᵢᵢ/Mᵢᵢ, about the mesh's highest
#: ω²): the rounding of K perturbs its eigenvalues by about ε λ̂, so a few ε λ̂ make
#: K + σ M positive definite (measured: the first, 1e-16 λ̂, for every link up to
#: L/t = 1e4 that needed one); beyond 1e-9 λ̂ K is not merely rounded
_SHIFTS = tuple(10.0 ** k for k in range(-16, -8))


@dataclass
class _Factor:
    """K + ``shift`` M factorised: ``solve(r)`` applies its inverse to r (n,) or (n, m);
    ``eigenpairs(k, v0)`` the k lowest eigenpairs of K x = λ M x through it (λ with the shift
    taken off, ascending; x mass-normalised)."""

    solve: Any
    eigenpairs: Any
    shift: float


def _factorise(k_ii, m_ii, shifts: bool) -> _Factor:
    """Factorise K (``k_ii``), or when it is not numerically positive definite and
    ``shifts``, K + σ M for the first σ of :data:`_SHIFTS` that is; _EigenFailure if none
    (or, without ``shifts``, K itself) is."""
    import scipy.sparse as sps

    bandwidth = max(int(np.max(np.abs(c.row - c.col), initial=0))
                    for c in (k_ii.tocoo(), m_ii.tocoo()))
    banded = bandwidth**2 * k_ii.shape[0] <= _BANDED_MAX_WORK
    scale = float(np.max(k_ii.diagonal() / m_ii.diagonal()))
    candidates = (0.0,) + (tuple(s * scale for s in _SHIFTS) if shifts else ())
    for shift in candidates:
        matrix = k_ii + shift * m_ii if shift else k_ii
        factor = (_banded_factor(sps.coo_matrix(matrix), m_ii, bandwidth, shift) if banded
                  else _sparse_factor(sps.csc_matrix(matrix), m_ii, shift))
        if factor is not None:
            return factor
    tried = (f"neither K nor K + σ M for σ up to {candidates[-1]:.2g} 1/s²" if shifts
             else "K")
    raise _EigenFailure(f"{tried} is numerically positive definite")


def _banded_factor(k_ii, m_ii, bandwidth: int, shift: float) -> _Factor | None:
    """K (or K + σ M) = C Cᵀ by LAPACK's banded Cholesky (None if not positive definite). Its
    eigenpairs: the largest eigenvalues 1/λ of the standard symmetric problem
    C⁻¹ M C⁻ᵀ y = y / λ, x = C⁻ᵀ y mass-normalised. Each iteration is one product with M and
    two banded triangular solves, without the M-inner products of the generalized
    shift-invert mode (paper link 0.25 against 0.42 s, h = 0.005 m 1.5 against 1.9 s)."""
    import scipy.linalg as la
    import scipy.sparse.linalg as sla
    from scipy.linalg.lapack import dtbtrs

    lower = k_ii.row >= k_ii.col
    band = np.zeros((bandwidth + 1, k_ii.shape[0]))
    band[k_ii.row[lower] - k_ii.col[lower], k_ii.col[lower]] = k_ii.data[lower]
    try:
        factor = la.cholesky_banded(band, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None

    def triangular(rhs, trans):
        x, info = dtbtrs(factor, rhs, uplo="L", trans=trans)
        if info != 0:  # pragma: no cover - the Cholesky factor has a positive diagonal
            raise _EigenFailure(f"banded triangular solve failed (LAPACK info {info})")
        return x

    def solve(rhs):
        columns = rhs.reshape(rhs.shape[0], -1)
        return triangular(triangular(columns, "N"), "T").reshape(rhs.shape)

    def eigenpairs(k, v0):
        def product(y):
            return triangular(m_ii @ triangular(y.reshape(-1, 1), "T"), "N").ravel()

        operator = sla.LinearOperator(m_ii.shape, matvec=product, dtype=float)
        inverse_values, ys = sla.eigsh(operator, k=k, which="LA", v0=v0)
        vectors = triangular(ys, "T")
        vectors /= np.sqrt(np.einsum("ij,ij->j", vectors, m_ii @ vectors))
        values = 1.0 / inverse_values - shift
        order = np.argsort(values, kind="stable")
        return values[order], vectors[:, order]

    return _Factor(solve=solve, eigenpairs=eigenpairs, shift=shift)


def _sparse_factor(k_ii, m_ii, shift: float) -> _Factor | None:
    """K by SuperLU (None if it is not positive definite), its eigenpairs by ARPACK's
    shift-invert mode about 0. K is symmetric positive definite: a symmetric ordering
    without pivoting (SuperLU's symmetric mode) fills less than its default COLAMD
    (Netgen's h = 0.005 m: 4.6 M against 7.8 M entries, factor 0.38 against 0.83 s), and
    then the pivots are those of K's LDLᵀ: all positive exactly when K is positive definite
    (Sylvester's law of inertia)."""
    import scipy.sparse.linalg as sla

    try:
        lu = sla.splu(k_ii, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
    except RuntimeError:                    # exactly singular
        return None
    if not (np.all(lu.perm_r == lu.perm_c) and np.all(lu.U.diagonal() > 0)):
        return None

    def solve(rhs):
        return lu.solve(np.asarray(rhs, dtype=float))

    def eigenpairs(k, v0):
        inverse = sla.LinearOperator(k_ii.shape, matvec=lu.solve, dtype=float)
        values, vectors = sla.eigsh(A=k_ii, k=k, M=m_ii, which="LM", sigma=0, mode="normal",
                                    OPinv=inverse, v0=v0)
        order = np.argsort(values, kind="stable")
        return values[order] - shift, vectors[:, order]

    return _Factor(solve=solve, eigenpairs=eigenpairs, shift=shift)


#: :func:`_refined_eigenpairs` stops when every wanted pair's relative residual r (see
#: there) is below the first bound (its ω² is then right to about r² ω² / (the distance to
#: the next ω²), 1e-12); where the residual's own rounding keeps it above that, at the
#: smallest residual reached once it stops falling, if that is below the second bound (ω²
#: right to ~1e-6 ω² / distance). That rounding grows with the slenderness (the shear
#: strain of a nearly rigid section rotation is the difference of two gradients ~ v/L, whose
#: rounding ε v/L acts against the small modal inertia force); measured for mode 1: paper
#: link 3e-6, L/t = 2500 1.4e-6, 8000 1.9e-4, 1e4 4e-5 … 3e-4, 3e4 1.5e-2 (not converged)
_REFINE_RESIDUAL, _REFINE_FLOOR = 1e-6, 1e-3
#: steps below the second bound that do not halve the residual before the refinement
#: stops, and at most this many steps in all (measured: paper link 2; L = 8 m: t = 3.2 mm 2,
#: t = 1 mm 3, L/t = 1e4 at L = 0.5 … 20 m 2-3)
_REFINE_PATIENCE, _REFINE_MAX_STEPS = 1, 60


def _refined_eigenpairs(product, m_ii, solve, vectors: np.ndarray, n_keep: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The lowest eigenpairs of A x = λ M x (A applied by ``product``) from approximate
    ones, ``vectors``, by LOBPCG (Knyazev 2001) with ``solve`` ≈ A⁻¹ as the preconditioner:
    each step the Rayleigh–Ritz pairs (θ, x) of the span of the current vectors, their
    preconditioned residuals solve(A x − θ M x) and the previous step's directions. The
    preconditioner is the factorised K (or K + σ M), whose error is its rounding: measured,
    the residual falls by 1e-2 … 1e-5 a step down to its own rounding floor.

    Converged when every one of the first ``n_keep`` pairs has a relative residual
    ‖A x − θ M x‖ / ‖θ M x‖ (norms weighted by the inverse of M's diagonal) below
    :data:`_REFINE_RESIDUAL`; else the pairs of the smallest residual reached, once it is
    below :data:`_REFINE_FLOOR` and a step has not halved it (:data:`_REFINE_PATIENCE`):
    beyond its rounding floor (paper link: 3e-6 for mode 1) LOBPCG's directions turn into
    noise and can even find "negative energies" of the rounding. Returns all the pairs (as
    many as ``vectors`` has columns), Ritz values ascending, vectors mass-orthonormal;
    _EigenFailure if the residual never gets below :data:`_REFINE_FLOOR`.
    """
    import scipy.linalg as la

    def symmetric(a):
        return 0.5 * (a + a.T)

    weight = 1.0 / m_ii.diagonal()[:, None]

    def m_orthonormal(block, m_block, a_block):
        """M-orthonormal combinations of a block M-orthogonal to v (tiny directions
        dropped: corrections at the rounding of a unit vector)."""
        gram, basis = la.eigh(symmetric(block.T @ m_block))
        keep = gram > 1e-24 * max(1.0, gram.max())
        basis = basis[:, keep] / np.sqrt(gram[keep])
        return block @ basis, m_block @ basis, a_block @ basis

    # mass-orthonormal start, then the Ritz pairs of its span
    mv = m_ii @ vectors
    chol = np.linalg.cholesky(symmetric(vectors.T @ mv))
    v = la.solve_triangular(chol, vectors.T, lower=True).T
    mv, av = m_ii @ v, product(v)
    theta, c = la.eigh(symmetric(v.T @ av), symmetric(v.T @ mv))
    v, mv, av = v @ c, mv @ c, av @ c
    k = v.shape[1]
    previous = None                                 # (p, M p, A p) of the last step
    best = (np.inf, theta, v)
    stalled = 0
    for _ in range(_REFINE_MAX_STEPS + 1):
        if theta[0] <= 0:                           # the rounding of A: noise, stop
            break
        r = av - mv * theta
        scale = np.sqrt(np.sum(weight * (mv * theta) ** 2, axis=0))
        residual = float(np.max(np.sqrt(np.sum(weight * r[:, :n_keep] ** 2, axis=0))
                                / scale[:n_keep]))
        if residual < _REFINE_FLOOR and residual > 0.5 * best[0]:
            stalled += 1                    # at the rounding floor: no more to gain
        if residual < best[0]:
            best = (residual, theta, v)
        if residual < _REFINE_RESIDUAL or stalled >= _REFINE_PATIENCE:
            break
        w = solve(r)
        block, a_block = w, product(w)
        if previous is not None:
            block = np.hstack([w, previous[0]])
            a_block = np.hstack([a_block, previous[2]])
        for _ in range(2):                  # M-orthogonal to v (twice: to the rounding)
            coefficients = mv.T @ block
            block = block - v @ coefficients
            a_block = a_block - av @ coefficients
        m_block = m_ii @ block
        block, m_block, a_block = m_orthonormal(block, m_block, a_block)
        if block.shape[1] == 0:
            break
        s, a_s, m_s = np.hstack([v, block]), np.hstack([av, a_block]), np.hstack([mv, m_block])
        new, c = la.eigh(symmetric(s.T @ a_s), symmetric(s.T @ m_s))
        theta, c = new[:k], c[:, :k]
        previous = (block @ c[k:], m_block @ c[k:], a_block @ c[k:])
        v, av, mv = s @ c, a_s @ c, m_s @ c
    residual, theta, v = best
    if residual >= _REFINE_FLOOR:
        raise _EigenFailure(f"the eigenpairs of the accurate stiffness product did not "
                            f"converge (relative residual {residual:.1e}): the rounding of "
                            f"the stiffness decides the first modes")
    return theta, v


def _clamped_modes(solid: _Solid, params: LinkParams, n: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Enough clamped eigenmodes of the solid (with its payload) for ``n`` in-plane modes.

    The solid's clamped spectrum mixes in-plane bending with out-of-plane bending, torsion
    and extension (about 9 of the first 15 are in-plane for the paper's strip): enough
    fixed-interface modes are computed, ceil(1.7 n) + 4, doubled until n of them are in-plane.
    The largest solution of each payload is kept with the solid (:attr:`_Solid.eigen`):
    a basis of this solid and payload with no more in-plane modes takes its first modes
    instead of solving again (the paper study's 2, 4, 6 and 8 modes are one solve), equal to
    a solve of its own to the eigensolver's tolerance.

    Returns the modes and eigenvalues (square sections' bending pairs turned in and out of
    the plane, :func:`_separate_planes`), the in-plane flags, the clusters rotated and the
    number of eigenmodes computed.
    """
    positions, slices = solid.positions, solid.slice_width
    payload = (params.payload_mass, params.payload_inertia, params.payload_offset)
    stored = solid.eigen.get(payload)
    if stored is not None and stored[2].sum() >= n:
        return stored
    n_eig = int(math.ceil(1.7 * n)) + 4
    for _ in range(4):
        try:
            modes, eigenvalues = _clamped_eigensolution(solid.fem, solid.root, n_eig,
                                                        solid.stiffness_product)
        except _EigenFailure as failure:
            length, width, thickness = solid.geometry
            raise ValueError(_slenderness_message(
                length, width, thickness, "hex" if solid.stiffness_product else "tet",
                str(failure))) from None
        # a square section's bending pairs come out mixed: turn them to in/out of plane
        modes, eigenvalues, rotated = _separate_planes(modes, eigenvalues, positions,
                                                       slices)
        in_plane = _classify_in_plane(modes, positions, slices)
        if in_plane.sum() >= n:
            break
        n_eig *= 2
    else:  # pragma: no cover - every solid has about as many in- as out-of-plane modes
        raise RuntimeError(
            f"only {int(in_plane.sum())} of {n_eig} clamped modes of the solid were "
            f"recognised as in-plane bending (in-plane shares "
            f"{np.array2string(_in_plane_share(modes, positions, slices)[:8], precision=2)}"
            f" …); this is a bug of the mode classification, please report it with the "
            f"LinkParams and CMSSettings")
    solution = (modes, eigenvalues, in_plane, rotated, n_eig)
    if stored is None or in_plane.sum() > stored[2].sum():
        solid.eigen[payload] = solution
    return solution
