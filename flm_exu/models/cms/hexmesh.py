"""Structured hexahedral finite elements of the link's box: the ``"cms"`` model's default mesh.

The link is a box (0 ≤ x ≤ L, |y| ≤ t/2, |z| ≤ w/2). A structured grid of Lagrange bricks
(27-node quadratic, or 8-node trilinear) meshes it exactly, and every element of one length
has the same element matrices: they are computed once per distinct element length (Gauss–
Legendre, exact for the polynomial integrands of a brick) and scattered into the global
matrices. The paper's link (2.8k nodes) is assembled in about 0.1 s, where Netgen's mesh
and its import took about 0.9 s; numpy and scipy only.

Grid (:func:`grid`):

- along the link, elements of at most ``mesh_size``, and towards the clamped root a few
  layers that halve in length down to a quarter of the section's smaller side: the rigid root
  face stops the section's Poisson contraction, and the strain's boundary layer there sets
  the mesh error of a uniform grid (paper link, 90 elements: clamped f1 … f4 +0.08 / +0.08 /
  +0.09 / +0.11 % against a 4× finer grid; with the 4 root layers +0.011 / +0.018 / +0.029 /
  +0.045 %);
- across the section, elements of at most max(``mesh_size``, s/4) (s the section's larger
  side), and at least two across that side: with one, the Poisson clamp is not resolved.

The DOFs are x, y, z per node (Exudyn's ``FEMinterface`` order), nodes numbered with x
slowest, so the matrices are banded along the link. Beside the assembled K, the model
carries K's product from the element strains (:class:`StiffnessOperator`), which keeps the
accuracy that the rounding of the assembled K loses on slender links.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: root layers: the first element along the link is this fraction of the section's smaller side
ROOT_LAYER_FRACTION = 0.25


@dataclass
class BoxGrid:
    """Element edges of a structured box grid [m]."""

    x_edges: np.ndarray
    y_edges: np.ndarray
    z_edges: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """Elements along x, y, z."""
        return len(self.x_edges) - 1, len(self.y_edges) - 1, len(self.z_edges) - 1

    def n_nodes(self, order: int) -> int:
        nx, ny, nz = self.shape
        return (order * nx + 1) * (order * ny + 1) * (order * nz + 1)


@dataclass
class BoxModel:
    """The assembled box: node positions, sparse stiffness and mass matrices, surface."""

    positions: np.ndarray       # (n_nodes, 3) [m]
    stiffness: object           # scipy.sparse.csr_matrix (3 n_nodes)² [N/m]
    mass: object                # scipy.sparse.csr_matrix (3 n_nodes)² [kg]
    triangles: np.ndarray       # (n, 3) flat surface triangles, outward
    triangles6: np.ndarray      # (n, 6) quadratic surface triangles (order 2; else empty)
    tip_weights: np.ndarray     # weights of the tip face's nodes (ascending numbers), sum 1
    tip: np.ndarray             # the tip face's node numbers, ascending
    root: np.ndarray            # the root face's node numbers, ascending
    #: K u from the elements' strains, accurate for slender links (:class:`StiffnessOperator`)
    stiffness_operator: "StiffnessOperator | None" = None


class StiffnessOperator:
    r"""The product K u of the assembled stiffness, element by element from the strains.

    Why: the assembled K (float64) holds each entry to a rounding of ε |K_ij| (ε = 2.2e-16),
    and that breaks its null space of rigid rotations. A slender link's first modes are
    nearly rigid rotations of its sections (strains ~ t/L² against displacements ~ 1), so
    the rounding of K shifts their Rayleigh quotient by about ε (L/t)⁴ of itself, whatever
    solver uses K: for L = 8 m, t = 3.2 mm (ν = 0) clamped f1 came out +0.83 % by banded
    Cholesky, +0.61 % by SuperLU shift-invert, +0.84 % as the Rayleigh quotient uᵀ K u of
    either's vector (+2.3e-5 with this operator), and at t = 1 mm K is numerically
    indefinite. Here the element displacements less their mean (an exact null direction of
    every element, so the same product in exact arithmetic) give the displacement gradients
    at the Gauss points, the stresses σ = λ tr ε I + 2 μ ε, and the nodal forces ∫ σ ∇N:
    rounding enters the strains as ε |∇u| and the energy uᵀ K u relatively as
    ε |∇u| / |strain|, at most ~ ε (L/t)² (tests/test_hexmesh.py: pure bending with a rigid
    motion, 3e-14 of the energy at L/t = 8000 where uᵀ K u is off by 150 times it).
    Cost: one pass over the elements (paper link, 18 vectors: about 20 ms).
    """

    def __init__(self, connectivity: np.ndarray, element_type: np.ndarray,
                 gradients: list, weights: list, lam: float, mu: float, n_nodes: int):
        import scipy.sparse as sps

        self.n_nodes = n_nodes
        self.lam, self.mu = lam, mu
        # per element length: (elements, their node numbers, (3 q, n) gradient rows, weights)
        self.groups = []
        for k, (gradient, w) in enumerate(zip(gradients, weights)):
            elements = np.flatnonzero(element_type == k)
            if len(elements) == 0:
                continue
            rows = np.ascontiguousarray(gradient.transpose(0, 2, 1).reshape(-1,
                                                                            gradient.shape[1]))
            self.groups.append((connectivity[elements], rows, w))
        nodes = np.concatenate([g[0].ravel() for g in self.groups])
        # the scatter of the element forces onto the nodes (sums, as the assembly does)
        self.scatter = sps.csr_matrix((np.ones(len(nodes)), (nodes, np.arange(len(nodes)))),
                                      shape=(n_nodes, len(nodes)))

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """K u for u of shape (3 n_nodes,) or (3 n_nodes, m) (x, y, z per node)."""
        u = np.asarray(u, dtype=float)
        columns = u.reshape(self.n_nodes, 3, -1)
        m = columns.shape[2]
        forces = []
        for nodes, rows, w in self.groups:
            ue = columns[nodes]                                  # (e, n, 3, m)
            ue = ue - ue.mean(axis=1, keepdims=True)             # rigid translation: exact 0
            e, n = nodes.shape
            grad = (rows @ ue.reshape(e, n, 3 * m)).reshape(e, len(w), 3, 3, m)  # [k, j]
            strain = 0.5 * (grad + grad.transpose(0, 1, 3, 2, 4))
            stress = (2 * self.mu) * strain
            trace = strain[:, :, 0, 0] + strain[:, :, 1, 1] + strain[:, :, 2, 2]
            for i in range(3):
                stress[:, :, i, i] += self.lam * trace
            stress *= w[None, :, None, None, None]
            # f[n, j] = Σ_q Σ_k ∂_k N_n σ_kj
            forces.append((rows.T @ stress.reshape(e, 3 * len(w), 3 * m)).reshape(e * n, 3 * m))
        out = self.scatter @ np.concatenate(forces)
        return out.reshape(u.shape)


def grid(length: float, thickness: float, width: float, mesh_size: float) -> BoxGrid:
    """The element edges of the link's box for ``mesh_size`` [m] (module docstring)."""
    smaller, larger = min(thickness, width), max(thickness, width)
    layers = []
    size = ROOT_LAYER_FRACTION * smaller
    while size < mesh_size and sum(layers) + size < 0.25 * length:
        layers.append(size)
        size *= 2.0
    graded = float(sum(layers))
    n_rest = max(1, math.ceil((length - graded) / mesh_size - 1e-9))
    x_edges = np.concatenate([[0.0], np.cumsum(layers),
                              graded + (length - graded) * np.arange(1, n_rest + 1) / n_rest])
    x_edges[-1] = length
    across = max(mesh_size, 0.25 * larger)

    def edges(side: float) -> np.ndarray:
        n = max(math.ceil(side / across - 1e-9), 2 if side == larger else 1)
        return side * (np.arange(n + 1) / n - 0.5)

    return BoxGrid(x_edges=x_edges, y_edges=edges(thickness), z_edges=edges(width))


def _lagrange(order: int, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-D Lagrange shape functions on [-1, 1] (equally spaced nodes) and their derivatives
    at the points ``xi``: arrays (points, order + 1)."""
    if order == 1:
        return (np.stack([(1 - xi) / 2, (1 + xi) / 2], axis=-1),
                np.stack([-0.5 + 0 * xi, 0.5 + 0 * xi], axis=-1))
    return (np.stack([xi * (xi - 1) / 2, 1 - xi**2, xi * (xi + 1) / 2], axis=-1),
            np.stack([xi - 0.5, -2 * xi, xi + 0.5], axis=-1))


def _quadrature(sizes: tuple[float, float, float], order: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shape functions (q, n), their gradients (q, n, 3) [1/m] and the weights (q,) [m³] at
    the (order + 1)³ Gauss–Legendre points of a brick of edge lengths ``sizes`` [m]."""
    points, gauss_weights = np.polynomial.legendre.leggauss(order + 1)
    n, d = _lagrange(order, points)
    hx, hy, hz = sizes
    n_nodes = (order + 1) ** 3
    q = len(points) ** 3

    def product(fx, fy, fz):
        return np.einsum("pa,qb,rc->pqrabc", fx, fy, fz).reshape(q, n_nodes)

    shape = product(n, n, n)
    gradient = np.stack([product(d * 2 / hx, n, n), product(n, d * 2 / hy, n),
                         product(n, n, d * 2 / hz)], axis=-1)            # (q, node, k)
    weights = (np.einsum("p,q,r->pqr", gauss_weights, gauss_weights, gauss_weights).ravel()
               * hx * hy * hz / 8)
    return shape, gradient, weights


def _lame(youngs_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    lam = youngs_modulus * poisson_ratio / ((1 + poisson_ratio) * (1 - 2 * poisson_ratio))
    return lam, youngs_modulus / (2 * (1 + poisson_ratio))


def element_matrices(sizes: tuple[float, float, float], order: int, youngs_modulus: float,
                     poisson_ratio: float, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness [N/m] and consistent mass [kg] of one brick of edge lengths ``sizes`` [m]:
    (3 n, 3 n) with n = (order + 1)³ nodes, x fastest within a node's 3 DOFs, nodes in
    (a, b, c) order (a along x slowest). Gauss–Legendre with order + 1 points per direction
    integrates both exactly (polynomials of degree ≤ 2 order per direction)."""
    shape, gradient, weights = _quadrature(sizes, order)
    n_nodes = (order + 1) ** 3
    lam, mu = _lame(youngs_modulus, poisson_ratio)
    # K[n,i,m,j] = ∫ λ ∂_i N_n ∂_j N_m + μ (δ_ij ∇N_n·∇N_m + ∂_j N_n ∂_i N_m)
    weighted = gradient * weights[:, None, None]
    stiffness = lam * np.einsum("qni,qmj->nimj", weighted, gradient)
    stiffness += mu * np.einsum("qnj,qmi->nimj", weighted, gradient)
    stiffness += mu * np.einsum("qnk,qmk,ij->nimj", weighted, gradient, np.eye(3))
    mass = density * np.einsum("q,qn,qm,ij->nimj", weights, shape, shape, np.eye(3))
    return stiffness.reshape(3 * n_nodes, 3 * n_nodes), mass.reshape(3 * n_nodes, 3 * n_nodes)


def _node_coordinates(edges: np.ndarray, order: int) -> np.ndarray:
    if order == 1:
        return edges.copy()
    out = np.empty(2 * len(edges) - 1)
    out[0::2] = edges
    out[1::2] = 0.5 * (edges[1:] + edges[:-1])
    return out


def _face_weights(edges_u: np.ndarray, edges_v: np.ndarray, order: int) -> np.ndarray:
    """The integrals of the face's nodal shape functions (u slowest), normalised to sum 1:
    the consistent weights of a uniform load or of the face's mean value."""
    def line(edges):
        h = np.diff(edges)
        w = np.zeros(order * len(h) + 1)
        local = np.array([0.5, 0.5]) if order == 1 else np.array([1, 4, 1]) / 6.0
        for k in range(order + 1):
            w[k:k + order * len(h):order] += local[k] * h
        return w

    weights = np.outer(line(edges_u), line(edges_v)).ravel()
    return weights / weights.sum()


def _surface(node: np.ndarray, positions: np.ndarray, order: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Outward surface triangles of the box: flat (each element face split into 2 or 8) and,
    for order 2, 6-node ones (corners, then the mid nodes of edges 0-1, 1-2, 2-0)."""
    faces = [node[0], node[-1], node[:, 0], node[:, -1], node[:, :, 0], node[:, :, -1]]
    flat, curved = [], []
    for face in faces:
        s = order
        nu, nv = (face.shape[0] - 1) // s, (face.shape[1] - 1) // s
        iu, iv = np.meshgrid(np.arange(nu) * s, np.arange(nv) * s, indexing="ij")
        iu, iv = iu.ravel(), iv.ravel()
        if order == 1:
            a, b = face[iu, iv], face[iu + 1, iv]
            c, d = face[iu + 1, iv + 1], face[iu, iv + 1]
            flat += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
        else:
            g = [[face[iu + i, iv + j] for j in range(3)] for i in range(3)]
            # two 6-node triangles per face: (00, 20, 22) and (00, 22, 02)
            curved += [np.stack([g[0][0], g[2][0], g[2][2], g[1][0], g[2][1], g[1][1]], 1),
                       np.stack([g[0][0], g[2][2], g[0][2], g[1][1], g[1][2], g[0][1]], 1)]
            for i in range(2):
                for j in range(2):
                    a, b = g[i][j], g[i + 1][j]
                    c, d = g[i + 1][j + 1], g[i][j + 1]
                    flat += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    centre = positions.mean(axis=0)

    def outward(triangles: np.ndarray) -> np.ndarray:
        p0, p1, p2 = (positions[triangles[:, k]] for k in range(3))
        normal = np.cross(p1 - p0, p2 - p0)
        inward = np.einsum("ij,ij->i", normal, (p0 + p1 + p2) / 3 - centre) < 0
        out = triangles.copy()
        if triangles.shape[1] == 3:
            out[inward] = triangles[inward][:, [0, 2, 1]]
        else:       # swap corners 1, 2 and the mid nodes 0-1 ↔ 2-0
            out[inward] = triangles[inward][:, [0, 2, 1, 5, 4, 3]]
        return out

    triangles = outward(np.concatenate(flat))
    triangles6 = outward(np.concatenate(curved)) if curved else np.zeros((0, 6), dtype=int)
    return triangles, triangles6


def assemble(box: BoxGrid, order: int, youngs_modulus: float, poisson_ratio: float,
             density: float) -> BoxModel:
    """Assemble the stiffness and mass matrices of the grid ``box`` of Lagrange bricks of
    ``order`` (1 or 2)."""
    import scipy.sparse as sps

    x = _node_coordinates(box.x_edges, order)
    y = _node_coordinates(box.y_edges, order)
    z = _node_coordinates(box.z_edges, order)
    grid_x, grid_y, grid_z = np.meshgrid(x, y, z, indexing="ij")
    positions = np.stack([grid_x.ravel(), grid_y.ravel(), grid_z.ravel()], axis=1)
    node = np.arange(len(positions)).reshape(len(x), len(y), len(z))
    nx, ny, nz = box.shape
    ex, ey, ez = (e.ravel() for e in np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz),
                                                 indexing="ij"))
    local = np.arange(order + 1)
    connectivity = node[order * ex[:, None, None, None] + local[:, None, None],
                        order * ey[:, None, None, None] + local[None, :, None],
                        order * ez[:, None, None, None] + local[None, None, :]]
    n_local = 3 * (order + 1) ** 3
    dofs = (3 * connectivity.reshape(len(ex), -1, 1) + np.arange(3)).reshape(len(ex), n_local)
    # every element of one length has the same matrices (the section's grid is uniform)
    lengths, which = np.unique(np.round(np.diff(box.x_edges), 15), return_inverse=True)
    sizes_yz = (float(np.diff(box.y_edges)[0]), float(np.diff(box.z_edges)[0]))
    matrices = [element_matrices((float(h),) + sizes_yz, order, youngs_modulus,
                                 poisson_ratio, density) for h in lengths]
    per_element = which[ex]
    rows = np.repeat(dofs, n_local, axis=1).ravel()
    cols = np.tile(dofs, (1, n_local)).ravel()
    n_dof = 3 * len(positions)

    # K and M have the same pattern: one COO -> CSR conversion (sorting, summing the
    # duplicates) for both, as the real and imaginary parts of one complex matrix
    values = np.stack([(m[0] + 1j * m[1]).ravel() for m in matrices])[per_element].ravel()
    both = sps.csr_matrix((values, (rows, cols)), shape=(n_dof, n_dof))
    both.sum_duplicates()

    def part(data):
        return sps.csr_matrix((np.ascontiguousarray(data), both.indices.copy(),
                               both.indptr.copy()), shape=(n_dof, n_dof))

    triangles, triangles6 = _surface(node, positions, order)
    quadrature = [_quadrature((float(h),) + sizes_yz, order) for h in lengths]
    operator = StiffnessOperator(connectivity.reshape(len(ex), -1), per_element,
                                 [g for _, g, _ in quadrature], [w for _, _, w in quadrature],
                                 *_lame(youngs_modulus, poisson_ratio), len(positions))
    return BoxModel(positions=positions, stiffness=part(both.data.real),
                    mass=part(both.data.imag),
                    triangles=triangles, triangles6=triangles6,
                    tip_weights=_face_weights(box.y_edges, box.z_edges, order),
                    tip=node[-1].ravel().copy(), root=node[0].ravel().copy(),
                    stiffness_operator=operator)
