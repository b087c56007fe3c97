"""The meshed, imported solid of the link: the brick grid or Netgen's tetrahedra, the payload.

A :class:`_Solid` is what every basis of one geometry, material and mesh shares (whatever
its number of modes and payload); this process keeps the last :data:`_SOLIDS_MAX` of them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...params import LinkParams
from .key import _key, basis_key_data
from .settings import CMSSettings, check_mesh_size, section


@dataclass
class _Solid:
    """A meshed, imported solid without the payload: what every basis of one geometry, material
    and mesh shares, whatever its number of modes and payload (``mass`` is the FE mass matrix
    before any payload was added)."""

    fem: Any
    mass: Any
    root: np.ndarray
    tip: np.ndarray
    weights: np.ndarray
    positions: np.ndarray
    mesh_size: float
    #: the slice width of the in-plane classification (:func:`_slice_means`): the brick
    #: grid's nodes lie on planes x = const, and half their smallest spacing gives each plane
    #: a slice of its own (no averaging along x: the modes of a coarse grid are classified as
    #: well as a fine one's); Netgen's nodes are scattered, slices of one mesh size there
    slice_width: float
    timings: dict
    #: the largest clamped eigensolution computed so far for each payload (mass, inertia, offset):
    #: (modes, eigenvalues) as :func:`_clamped_modes` returns them; a basis with fewer
    #: in-plane modes takes its first ones instead of solving again
    eigen: dict = field(default_factory=dict)
    #: K u from the elements' strains (:class:`flm_exu.models.cms.hexmesh.StiffnessOperator`, the
    #brick : grid), accurate where the assembled K's rounding is not (slender links); None for :
    #Netgen's mesh, whose element data stay inside Exudyn's import
    stiffness_product: Any = None
    #: (length, width, thickness) of the meshed box [m], for the eigensolver's errors
    geometry: tuple = (0.0, 0.0, 0.0)


#: solids meshed and imported in this process, by :func:`_solid_key` (most recent last);
#: a basis with another mode count or payload reuses its solid instead of meshing it again
#: (the paper study's 7 bases of one geometry, 12.2 s -> 2.7 s, reduced matrices equal to 1e-14)
_SOLIDS: dict[str, _Solid] = {}
#: how many solids :data:`_SOLIDS` keeps: the paper study meshes 8 solids and comes back to
#: its main one after 3 others; FE matrices of the paper's link 20 MB at h = 0.01 m (3k
#: nodes), 68 MB at 0.005 m
_SOLIDS_MAX = 4


def _solid_key(params: LinkParams, settings: CMSSettings) -> str:
    """What the mesh and the imported FE model depend on: the basis key without n_modes and
    the payload."""
    data = basis_key_data(params, settings)
    for name in ("n_modes", "payload_mass", "payload_inertia", "payload_offset"):
        del data[name]
    return _key(data)


def _solid(params: LinkParams, settings: CMSSettings) -> _Solid:
    """Mesh and import the link (NGsolve/Netgen → ``FEMinterface``), add the payload; from
    :data:`_SOLIDS` when this process already did it (``timings["solid"]`` says which), unless
    ``settings.use_cache`` is False."""
    if not settings.use_cache:          # "always mesh and reduce"
        solid = _mesh_and_import(params, settings)
        solid.timings["solid"] = "built"
        return solid
    key = _solid_key(params, settings)
    solid = _SOLIDS.pop(key, None)
    if solid is None:
        solid = _mesh_and_import(params, settings)
        reused = False
    else:
        reused = True
    _SOLIDS[key] = solid
    while len(_SOLIDS) > _SOLIDS_MAX:
        del _SOLIDS[next(iter(_SOLIDS))]
    solid.timings["solid"] = "reused" if reused else "built"
    return solid


def _mesh_and_import(params: LinkParams, settings: CMSSettings) -> _Solid:
    """Mesh the link (``settings.mesh``) and set up its ``FEMinterface`` (no payload)."""
    if settings.mesh == "tet":
        return _netgen_solid(params, settings)
    return _hex_solid(params, settings)


def _hex_solid(params: LinkParams, settings: CMSSettings) -> _Solid:
    """The structured grid of Lagrange bricks (:mod:`flm_exu.models.cms.hexmesh`) in a
    ``FEMinterface``: nodes, mass and stiffness matrices and the surface triangles, as
    ``ImportMeshFromNGsolve`` leaves them."""
    from exudyn.FEM import FEMinterface

    from . import hexmesh

    mesh_size = check_mesh_size(params, settings)
    width, thickness = section(params)
    start = time.perf_counter()
    grid = hexmesh.grid(params.length, thickness, width, mesh_size)
    timings = {"mesh": time.perf_counter() - start}
    start = time.perf_counter()
    box = hexmesh.assemble(grid, settings.element_order, params.youngs_modulus,
                            settings.poisson_ratio, params.density)
    fem = FEMinterface()
    fem.nodes = {"Position": box.positions}
    fem.massMatrix = box.mass
    fem.stiffnessMatrix = box.stiffness
    fem.surface = [{"Name": "meshSurface", "Trigs": box.triangles}]
    if len(box.triangles6):
        fem.surface[0]["Trigs6"] = box.triangles6
    fem.metaData["source"] = "flm_exu.models.cms.hexmesh"
    timings["import"] = time.perf_counter() - start
    node_spacing = float(np.min(np.diff(grid.x_edges))) / settings.element_order
    return _Solid(fem=fem, mass=fem.massMatrix.copy(), root=box.root, tip=box.tip,
                  weights=box.tip_weights, positions=box.positions, mesh_size=mesh_size,
                  slice_width=0.5 * node_spacing,
                  timings=timings, stiffness_product=box.stiffness_operator,
                  geometry=(params.length, width, thickness))


def _netgen_solid(params: LinkParams, settings: CMSSettings) -> _Solid:
    """Mesh the link with Netgen (10- or 4-node tetrahedra) and import it into a
    ``FEMinterface`` (no payload). This is the only function that imports ngsolve."""
    import ngsolve as ngs
    from netgen.occ import Box, OCCGeometry, Pnt, X
    from exudyn.FEM import FEMinterface

    mesh_size = check_mesh_size(params, settings)
    width, thickness = section(params)
    length = params.length
    timings = {}
    start = time.perf_counter()
    box = Box(Pnt(0.0, -thickness / 2, -width / 2), Pnt(length, thickness / 2, width / 2))
    box.faces.Min(X).name = "root"
    box.faces.Max(X).name = "tip"
    mesh = ngs.Mesh(OCCGeometry(box).GenerateMesh(maxh=mesh_size))
    timings["mesh"] = time.perf_counter() - start

    start = time.perf_counter()
    fem = FEMinterface()
    # one NGsolve thread: the assembly takes 0.1 s of CPU on one and 0.2-0.45 s on two
    # (the TaskManager's threads wait busily), and the study's other core is busy anyway;
    # no boundary node sets (a Python loop over every surface triangle per face, 0.2 s of
    # the paper link's 0.5 s import, 0.7 s at h = 0.005 m): the faces are found by position
    threads = ngs.GetNumThreads()
    ngs.SetNumThreads(1)
    try:
        fem.ImportMeshFromNGsolve(mesh, density=params.density,
                                  youngsModulus=params.youngs_modulus,
                                  poissonsRatio=settings.poisson_ratio,
                                  meshOrder=settings.element_order,
                                  createBoundaryNodeSets=False)
    finally:
        ngs.SetNumThreads(threads)
    positions = fem.GetNodePositionsAsArray()
    # the nodes of the planes x = 0 and x = L, ascending (FEMinterface.GetNodesInPlane's
    # test |(p - p0) . e_x| <= tol, without its Python loop over the nodes)
    tol = 1e-6 * length
    root = np.flatnonzero(np.abs(positions[:, 0] - 0.0) <= tol)
    tip = np.flatnonzero(np.abs(positions[:, 0] - length) <= tol)
    weights = np.asarray(fem.GetNodeWeightsFromSurfaceAreas(list(tip)), dtype=float)
    if len(root) < 3 or len(tip) < 3:  # pragma: no cover - netgen always meshes the faces
        raise RuntimeError(f"mesh has {len(root)} root and {len(tip)} tip nodes")
    timings["import"] = time.perf_counter() - start
    return _Solid(fem=fem, mass=fem.massMatrix.copy(), root=root, tip=tip, weights=weights,
                  positions=positions, mesh_size=mesh_size, slice_width=mesh_size,
                  geometry=(length, width, thickness),
                  timings=timings)


def _add_payload(solid: _Solid, params: LinkParams) -> None:
    """Set the solid's mass matrix to its own plus the payload's, a rigid body on the tip face.

    The body moves with the face's rigid motion: its centre with the face's mean
    displacement ū = wᵀu (area weights w, per direction) and its rotation about z with the
    face's least-squares rotation φ = gᵀu_x. Its mass enters as m w wᵀ on each direction's
    displacements, not lumped on the nodes: lumped, the mass also rode on the face's own
    deformation, and a heavy body on a wide thin face (the Quanser rig's 1.6 kg on a 76 mm x
    1.27 mm strip) gave spurious modes (the third in-plane mode 17 % low, the fourth 61 %).
    A centre e = ``payload_offset`` beyond the face moves by ū_y + e φ, so the kinetic energy
    ½ m (ū̇² + 2 e ū̇_y φ̇ + e² φ̇²) + ½ J_p φ̇² adds (J_p + m e²) g gᵀ and the coupling
    m e (w gᵀ + g wᵀ) between the y- and the x-displacements.
    """
    import scipy.sparse as sps

    fem, tip, weights, positions = solid.fem, solid.tip, solid.weights, solid.positions
    fem.massMatrix = solid.mass.copy()
    m, e = params.payload_mass, params.payload_offset
    rotary = params.payload_inertia + m * e**2
    if m > 0 or rotary > 0:
        x_dofs, y_dofs, z_dofs = 3 * tip, 3 * tip + 1, 3 * tip + 2
        n_dof = 3 * len(positions)
        blocks = []
        if m > 0:
            blocks += [(d, d, m * np.outer(weights, weights)) for d in (x_dofs, y_dofs, z_dofs)]
        if rotary > 0:
            # the face's rotation about z: least-squares fit of u_x = -(y - y_c) phi
            y = positions[tip, 1] - weights @ positions[tip, 1]
            g = -weights * y / float(weights @ y**2)
            blocks += [(x_dofs, x_dofs, rotary * np.outer(g, g))]
            if m * e > 0:
                blocks += [(y_dofs, x_dofs, m * e * np.outer(weights, g)),
                           (x_dofs, y_dofs, m * e * np.outer(g, weights))]
        added = sps.csr_matrix((n_dof, n_dof))
        for row_dofs, col_dofs, values in blocks:
            rows, cols = np.meshgrid(row_dofs, col_dofs, indexing="ij")
            added = added + sps.csr_matrix((values.ravel(), (rows.ravel(), cols.ravel())),
                                           shape=(n_dof, n_dof))
        fem.massMatrix = (sps.csr_matrix(fem.massMatrix) + added).tocsr()
