"""The mode basis: the reduced floating-frame body, and its cache on disk.

A basis takes about half a second for the paper's link (the paper study's 12 bases: 8 grids
and 9 eigensolves, about 6 s of CPU; on Netgen's meshes 13 s, mostly meshing and import, see
:func:`flm_exu.models.cms.solid._mesh_and_import`; the study runner can build them in a
worker, :func:`preparation`); the reduced body (``ObjectFFRFreducedOrderInterface`` data),
the tip-face node list and weights and the clamped eigenvalues are kept in one ``.npz`` file
per basis in ``CMSSettings.cache_dir``. Its name is a SHA-256 of everything that determines
the basis (geometry, E, ρ, ν, payload, mesh kind and size, element order, n_modes, node
type, cache format, flm_exu / exudyn / ngsolve versions:
:func:`~flm_exu.models.cms.key.basis_key_data`). Files are written atomically (temporary
file + rename) with the permissions the umask gives. Nothing in them needs unpickling: plain
numeric and string arrays, sparse matrices as CSR parts, the rest as JSON; they are read
with ``allow_pickle=False`` and the reduced body is rebuilt from the arrays (not with
Exudyn's ``LoadFromFile``, which unpickles), so a file planted in the cache folder cannot
run code. On loading, the stored key, array shapes and a checksum of the arrays are
verified; a stale, damaged or pickle-bearing file is reported with a warning, rebuilt and
replaced, never used. A file that cannot be opened at all (another user's, on a shared
cache) is left alone and this user's basis is written beside it under a name of its own; a
cache folder that cannot be written keeps the basis in memory for the process, with a
warning. ngsolve is imported only when a basis has to be built on Netgen's mesh. Within one
process a basis that was verified (or written) is kept in memory (up to 8) and reused while
its file is byte for byte unchanged (a CRC of the file, ~1 ms, instead of ~20 ms to load,
verify and rebuild the body).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ... import _oneoff
from ..._files import check_npz_sizes
from ...params import LinkParams
from ...results import save_npz_atomic
from .eigen import _clamped_modes
from .key import NODE_TYPE, _key, basis_key_data, cache_path
from .settings import CacheWarning, CMSSettings, check_mesh_size, section
from .solid import _add_payload, _solid, _solid_key


@dataclass
class ModeBasis:
    """A reduced floating-frame body and what the model needs beside it.

    Attributes
    ----------
    interface : exudyn.FEM.ObjectFFRFreducedOrderInterface
        Reduced matrices of the body (node type ``NODE_TYPE``).
    tip_nodes : ndarray of int
        Mesh nodes on the tip face (x = L).
    tip_weights : ndarray
        Their area weights (sum 1): the weighted mean is the tip-face centre.
    clamped_frequencies : ndarray
        Fixed-interface (clamped-root) eigenfrequencies of the kept modes [Hz].
    in_plane : ndarray of bool
        Which modes bend in the plane of motion (all kept modes do; kept for checks).
    dropped_frequencies : ndarray
        Clamped frequencies of the out-of-plane, torsion and extension modes below the highest
        kept one, which were left out [Hz].
    n_nodes : int
        Mesh nodes.
    key : str
        Cache key (SHA-256 of :func:`basis_key_data`).
    source : str
        ``"built"`` or ``"cache"``.
    build_time : float
        Wall time to mesh and reduce, or to load [s].
    path : Path or None
        The cache file (None when the cache is off).
    timings : dict
        Wall times of the build steps (mesh, import, reduction, reduced_body) [s], and
        ``load`` [s] when read from the cache; ``solid`` "built", or "reused" when the mesh
        and FE import of another basis of this process with the same geometry, material and
        mesh size were used (mesh and import then 0; the payload is added to a copy of the
        solid's own mass matrix).
    """

    interface: Any
    tip_nodes: np.ndarray
    tip_weights: np.ndarray
    clamped_frequencies: np.ndarray
    in_plane: np.ndarray
    dropped_frequencies: np.ndarray
    n_nodes: int
    key: str
    source: str = "built"
    build_time: float = 0.0
    path: Path | None = None
    timings: dict = field(default_factory=dict)


def _skew_rows(v: np.ndarray) -> np.ndarray:
    """Exudyn's ``ComputeSkewMatrix`` without its Python loop over the nodes: for a vector of
    3 n components (or each column of a (3 n, m) matrix) the (3 n, 3) (or (3 n, 3 m)) stack of
    the nodes' 3 × 3 skew matrices, entry for entry the same."""
    v = np.asarray(v, dtype=float)
    columns = v[:, None] if v.ndim == 1 else v
    n_nodes, n_cols = columns.shape[0] // 3, columns.shape[1]
    x, y, z = (columns[k::3, :] for k in range(3))            # (n_nodes, m)
    zero = np.zeros_like(x)
    blocks = np.stack([np.stack([zero, -z, y], axis=-1),
                       np.stack([z, zero, -x], axis=-1),
                       np.stack([-y, x, zero], axis=-1)], axis=1)   # (n_nodes, 3, m, 3)
    return blocks.reshape(3 * n_nodes, 3 * n_cols)


def _reduced_body(fem, modes: np.ndarray, stiffness_product=None):
    """``ObjectFFRFreducedOrderInterface(fem, rigidBodyNodeType=NODE_TYPE)`` for the mode
    basis ``modes``: the same formulas and operations as Exudyn's constructor (so the same
    numbers), with the skew matrices of the reference positions and of the modes built by
    :func:`_skew_rows` instead of a Python loop over nodes and modes (0.27 of the paper link's
    0.45 s, 0.7 s at h = 0.005 m). tests/test_cms.py compares it with the constructor.

    With ``stiffness_product`` (K u from the element strains, the brick grid) the reduced
    stiffness is Ψᵀ (K Ψ) from it, not from the assembled K, whose rounding shifts a slender
    link's first modal stiffness by about ε (L/t)⁴ of itself (:func:`_clamped_eigensolution`;
    the reduced stiffness is then diagonal, the refined ω², to round-off)."""
    from exudyn.advancedUtilities import RoundMatrix

    stiffness = fem.GetStiffnessMatrix(sparse=True)
    mass = fem.GetMassMatrix(sparse=True)
    nodes = fem.GetNodePositionsAsArray()
    mass_reduced = modes.T @ mass @ modes
    if stiffness_product is None:
        stiffness_reduced = modes.T @ stiffness @ modes
    else:
        stiffness_reduced = modes.T @ stiffness_product(modes)
        stiffness_reduced = 0.5 * (stiffness_reduced + stiffness_reduced.T)
    RoundMatrix(mass_reduced, 1e-13 * abs(mass_reduced).max())
    RoundMatrix(stiffness_reduced, 1e-13 * abs(stiffness_reduced).max())
    n_modes, n_nodes, dim = modes.shape[1], len(nodes), len(nodes[0])
    n_rot = 3                                       # NODE_TYPE: Rxyz rotation parameters
    phit = np.kron(np.ones(n_nodes), np.eye(3)).T
    phit_m = phit.T @ mass
    x_ref = nodes.flatten()
    x_ref_tilde = _skew_rows(x_ref)
    mtt = phit_m @ phit
    total_mass = mtt[0, 0]
    psi_tilde = _skew_rows(modes)
    chi_u = 1.0 / total_mass * (phit_m @ x_ref)
    data = {"modeBasis": modes,
            "trigList": np.array(fem.GetSurfaceTriangles6() or fem.GetSurfaceTriangles()),
            "postProcessingModes": fem.postProcessingModes,
            "massMatrixReduced": mass_reduced, "stiffnessMatrixReduced": stiffness_reduced,
            "infoList": np.array([n_modes, n_nodes, dim, n_rot, dim + n_rot,
                                  dim + n_rot + n_modes]),
            "rigidBodyNodeType": NODE_TYPE, "xRef": x_ref,
            "inertiaLocal": x_ref_tilde.T @ mass @ x_ref_tilde,
            "Mtt": mtt, "totalMass": total_mass, "chiU": chi_u, "chiUtilde": _skew_rows(chi_u),
            "mPsiTildePsi": psi_tilde.T @ mass @ modes,
            "mPsiTildePsiTilde": psi_tilde.T @ mass @ psi_tilde,
            "mPhitTPsi": phit.T @ mass @ modes,
            "mPhitTPsiTilde": phit.T @ mass @ psi_tilde,
            "mXRefTildePsi": x_ref_tilde.T @ mass @ modes,
            "mXRefTildePsiTilde": x_ref_tilde.T @ mass @ psi_tilde}
    return _body_from_dictionary(data)


def _body_from_dictionary(data: dict):
    """The reduced body from its dictionary (``SetWithDictionary``) and the constant FFRF mass
    block, as Exudyn's constructor and ``LoadFromFile`` leave it."""
    from exudyn.FEM import ObjectFFRFreducedOrderInterface

    body = ObjectFFRFreducedOrderInterface()
    body.SetWithDictionary(dict(data, fileVersion=1))
    n_ffrf = int(body.nODE2FFRFreduced)
    body.massMatrixFFRFreduced = np.zeros((n_ffrf, n_ffrf))
    body.massMatrixFFRFreduced[0:3, 0:3] = body.Mtt
    body.massMatrixFFRFreduced[int(body.nODE2rigid):, int(body.nODE2rigid):] = \
        body.massMatrixReduced
    return body


def _build_basis(params: LinkParams, settings: CMSSettings) -> tuple[Any, dict]:
    """Mesh and import (or reuse this process's solid, :func:`_solid`), reduce (HCB) and
    build the reduced body.

    Returns the ``ObjectFFRFreducedOrderInterface`` and the model's extra arrays.

    Built on one BLAS thread: the order of a multithreaded BLAS's sums depends on its thread
    count, which moved the frequencies by ~1e-13 between the study's main process and its
    workers (one thread each), so that a resumed or Dask run differed from a fresh one. One
    thread is also what the small dense eigenproblems here run fastest on.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _build_basis_here(params, settings)


def _build_basis_here(params: LinkParams, settings: CMSSettings) -> tuple[Any, dict]:
    """:func:`_build_basis` in the calling thread pool's setting."""
    solid = _solid(params, settings)
    _add_payload(solid, params)
    tip, weights, positions = solid.tip, solid.weights, solid.positions
    reused = solid.timings["solid"] == "reused"
    timings = {"mesh": 0.0 if reused else solid.timings["mesh"],
               "import": 0.0 if reused else solid.timings["import"],
               "solid": solid.timings["solid"]}

    start = time.perf_counter()
    n = settings.n_modes
    modes, eigenvalues, in_plane, rotated, n_eig = _clamped_modes(solid, params, n)
    keep = np.flatnonzero(in_plane)[:n]
    kept_modes = np.ascontiguousarray(modes[:, keep])
    kept_eigenvalues = eigenvalues[keep]
    timings["reduction"] = time.perf_counter() - start
    timings["clamped_modes_computed"] = n_eig
    timings["clusters_rotated"] = rotated
    dropped = np.sqrt(eigenvalues[~in_plane]) / (2 * np.pi)

    start = time.perf_counter()
    body = _reduced_body(solid.fem, kept_modes, solid.stiffness_product)
    timings["reduced_body"] = time.perf_counter() - start
    extra = {"tip_nodes": tip.astype(np.int64), "tip_weights": weights,
             "clamped_frequencies": np.sqrt(kept_eigenvalues) / (2 * np.pi),
             "in_plane": np.ones(n, dtype=bool),
             "dropped_frequencies": dropped[dropped < _highest_kept_hz(eigenvalues, keep)],
             "n_nodes": np.array(len(positions)),
             "timings": np.array(json.dumps(timings))}
    return body, extra


_CHECKED = ("modeBasis", "massMatrixReduced", "stiffnessMatrixReduced", "xRef", "inertiaLocal",
            "mXRefTildePsi", "mPhitTPsi", "tip_nodes", "tip_weights", "clamped_frequencies",
            "dropped_frequencies")


def _highest_kept_hz(eigenvalues: np.ndarray, keep: np.ndarray) -> float:
    """Highest kept clamped frequency [Hz] (the dropped modes below it are recorded)."""
    return float(np.sqrt(eigenvalues[keep[-1]]) / (2 * np.pi))


def _checksum(data: dict) -> str:
    """SHA-256 over every entry of a cache file (names, shapes, dtypes and contents)."""
    digest = hashlib.sha256()
    for name in sorted(data):
        if name == "flm_checksum":
            continue
        array = np.asarray(data[name])
        if array.dtype.hasobject:
            raise ValueError(f"entry {name!r} is an object array")
        digest.update(f"{name}{array.shape}{array.dtype.kind}".encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def _plain_arrays(body: dict) -> tuple[dict, dict]:
    """The reduced body's dictionary as plain (non-object) arrays, and JSON metadata.

    Nothing in a cache file may need unpickling: sparse matrices are stored as their CSR
    data / indices / indptr / shape, the (empty) ``postProcessingModes`` dict as JSON, and
    any other entry that numpy would store as an object array is refused.
    """
    import scipy.sparse as sps

    arrays, meta = {}, {"sparse": [], "postProcessingModes": {}}
    for name, value in body.items():
        if name == "postProcessingModes":
            meta["postProcessingModes"] = json.loads(json.dumps(value or {}))
            continue
        if sps.issparse(value):
            csr = sps.csr_matrix(value)
            for part in ("data", "indices", "indptr"):
                arrays[f"{name}.{part}"] = np.asarray(getattr(csr, part))
            arrays[f"{name}.shape"] = np.asarray(csr.shape, dtype=np.int64)
            meta["sparse"].append(name)
            continue
        array = np.asarray(value if not isinstance(value, str) else str(value))
        if array.dtype.hasobject:
            raise ValueError(f"reduced-body entry {name!r} is not a plain array "
                             f"({type(value).__name__}); not cached")
        arrays[name] = array
    return arrays, meta


def _write_cache(path: Path, body: dict, extra: dict, key_data: dict) -> None:
    """Write one basis atomically (temporary file, then a rename), pickle-free."""
    data, meta = _plain_arrays(body)
    data["fileVersion"] = np.asarray(1)
    data["type"] = np.asarray("ObjectFFRFreducedOrderInterface")
    for name, value in extra.items():
        if name == "timings":
            meta["timings"] = json.loads(str(value))
            continue
        data[name] = np.asarray(value)
    data["flm_meta"] = np.asarray(json.dumps(meta, sort_keys=True))
    data["flm_key"] = np.asarray(json.dumps(key_data, sort_keys=True, default=repr))
    data["flm_checksum"] = np.asarray(_checksum(data))
    save_npz_atomic(path, data)


#: the reduced body's dictionary entries (``ObjectFFRFreducedOrderInterface.GetDictionary``)
_BODY_FIELDS = ("modeBasis", "trigList", "massMatrixReduced", "stiffnessMatrixReduced",
                "infoList", "rigidBodyNodeType", "xRef", "inertiaLocal", "Mtt", "totalMass",
                "chiU", "chiUtilde", "mPsiTildePsi", "mPsiTildePsiTilde", "mPhitTPsi",
                "mPhitTPsiTilde", "mXRefTildePsi", "mXRefTildePsiTilde")


def _read_cache(path: Path, key_data: dict, n_modes: int) -> tuple[Any, dict]:
    """Load and verify a cached basis; raise ValueError (or a zip/IO error) if it is not valid.

    Read with ``allow_pickle=False``: a file with object arrays (a planted pickle) raises
    instead of running code, and the reduced body is rebuilt from the plain arrays
    (``SetWithDictionary``), not with Exudyn's ``LoadFromFile``, which unpickles.
    """
    import stat

    import scipy.sparse as sps

    if not stat.S_ISREG(path.stat().st_mode):       # a FIFO would block the read for ever
        raise ValueError("not a regular file")
    # sizes before anything is decompressed (a basis file is stored uncompressed)
    check_npz_sizes(path, max_bytes=1 << 30, small_bytes=16 << 20)
    with np.load(path, allow_pickle=False) as npz:
        data = {name: npz[name] for name in npz.files}     # reads (and CRC-checks) every array
    stored_key = json.loads(str(data["flm_key"]))
    if stored_key != json.loads(json.dumps(key_data, sort_keys=True, default=repr)):
        raise ValueError("stored key differs from the requested basis (stale entry)")
    if str(data["flm_checksum"]) != _checksum(data):
        raise ValueError("checksum mismatch (damaged entry)")
    meta = json.loads(str(data["flm_meta"]))
    body_data = {}
    for name in _BODY_FIELDS:
        if name in meta["sparse"]:
            body_data[name] = sps.csr_matrix(
                (data[f"{name}.data"], data[f"{name}.indices"], data[f"{name}.indptr"]),
                shape=tuple(int(v) for v in data[f"{name}.shape"]))
        else:
            body_data[name] = data[name]
    modes = data["modeBasis"]
    n_nodes = int(data["n_nodes"])
    tip = data["tip_nodes"]
    shapes_ok = (modes.shape == (3 * n_nodes, n_modes)
                 and data["stiffnessMatrixReduced"].shape == (n_modes, n_modes)
                 and data["massMatrixReduced"].shape == (n_modes, n_modes)
                 and data["xRef"].shape == (3 * n_nodes,)
                 and tip.ndim == 1 and tip.shape == data["tip_weights"].shape
                 and tip.size > 0 and tip.min() >= 0 and tip.max() < n_nodes
                 and abs(float(np.sum(data["tip_weights"])) - 1.0) < 1e-9
                 and data["clamped_frequencies"].shape == (n_modes,)
                 and data["in_plane"].shape == (n_modes,)
                 and data["infoList"].shape == (6,)
                 and str(data["rigidBodyNodeType"]) == NODE_TYPE)
    if not shapes_ok:
        raise ValueError("array shapes do not match the requested basis")
    if not all(np.all(np.isfinite(data[name])) for name in _CHECKED):
        raise ValueError("non-finite values")
    body_data["rigidBodyNodeType"] = str(data["rigidBodyNodeType"])
    body_data["postProcessingModes"] = dict(meta["postProcessingModes"])
    body = _body_from_dictionary(body_data)
    data["timings"] = np.asarray(json.dumps(meta.get("timings", {})))
    return body, data


#: verified bases of this process, by cache file: (key, digest of the file's bytes, basis)
_LOADED: dict[str, tuple[str, str, ModeBasis]] = {}


def _file_digest(path: Path) -> str:
    data = path.read_bytes()
    return f"{len(data)}:{zlib.crc32(data):08x}:{zlib.adler32(data):08x}"


#: how many bases :data:`_LOADED` keeps (the oldest is dropped first)
_LOADED_MAX = 8


def _remember(basis: ModeBasis) -> None:
    """Keep a basis that was verified against (or written to) its cache file."""
    if basis.path is None:
        return
    _LOADED.pop(str(basis.path), None)
    try:
        _LOADED[str(basis.path)] = (basis.key, _file_digest(basis.path), basis)
    except OSError:
        return
    while len(_LOADED) > _LOADED_MAX:
        del _LOADED[next(iter(_LOADED))]


def _remembered(path: Path, key: str) -> ModeBasis | None:
    """The basis verified earlier in this process from ``path``, if the file is byte for byte
    the one that was verified (a hash of its bytes: ~1 ms, against ~20 ms to load, check and
    rebuild the reduced body)."""
    entry = _LOADED.get(str(path))
    if entry is None or entry[0] != key:
        return None
    try:
        same = _file_digest(path) == entry[1]
    except OSError:
        same = False
    if not same:
        del _LOADED[str(path)]
        return None
    return entry[2]


#: bases this process built but could not write (read-only cache folder), by cache file
_UNWRITTEN: dict[str, ModeBasis] = {}


def _readable(path: Path) -> bool:
    """Whether ``path`` can be opened for reading (another user's file may not be). Not a
    regular file (a FIFO, whose open would block): True, so that :func:`_read_cache` refuses
    it and the basis is rebuilt into its place."""
    import stat

    try:
        if not stat.S_ISREG(path.stat().st_mode):
            return True
        with open(path, "rb"):
            return True
    except OSError:
        return False


def _own_name(path: Path) -> Path:
    """This user's name for a cache entry whose shared file it cannot read."""
    uid = os.getuid() if hasattr(os, "getuid") else os.getpid()
    return path.with_name(f"{path.stem}.u{uid}{path.suffix}")


def _basis_from(body, data: dict, key: str, source: str, build_time: float,
                path: Path | None, timings: dict) -> ModeBasis:
    return ModeBasis(interface=body, tip_nodes=np.asarray(data["tip_nodes"]).astype(int),
                     tip_weights=np.asarray(data["tip_weights"]),
                     clamped_frequencies=np.asarray(data["clamped_frequencies"]),
                     in_plane=np.asarray(data["in_plane"]).astype(bool),
                     dropped_frequencies=np.asarray(data["dropped_frequencies"]),
                     n_nodes=int(data["n_nodes"]), key=key, source=source,
                     build_time=build_time, path=path, timings=timings)


def mode_basis(params: LinkParams, settings: CMSSettings) -> ModeBasis:
    """The reduced body of ``params`` / ``settings``, from the cache or freshly built.

    A cache entry whose content is not valid (damaged, stale key, checksum or shapes wrong,
    or object arrays that would need unpickling) is reported with a :class:`CacheWarning`,
    rebuilt and replaced atomically. A file that cannot even be opened (another user's, on a
    shared cache) is left alone: this user's basis goes to a name of its own beside it. A
    cache folder that cannot be written is reported with a warning; the basis is then kept
    in memory for the rest of the process (``source`` "memory").
    """
    check_mesh_size(params, settings)
    key_data = basis_key_data(params, settings)
    key = _key(key_data)
    path = cache_path(params, settings) if settings.use_cache else None
    if path is not None and path.exists() and not _readable(path):
        own = _own_name(path)
        warnings.warn(f"CMS mode cache {path} cannot be read (permissions); it is left alone "
                      f"and this user's copy is {own.name}", CacheWarning, stacklevel=2)
        path = own
    if path is not None and str(path) in _UNWRITTEN:
        return dataclasses.replace(_UNWRITTEN[str(path)], source="memory", build_time=0.0)
    if path is not None and path.exists():
        start = time.perf_counter()
        remembered = _remembered(path, key)
        if remembered is not None:
            return dataclasses.replace(remembered, source="cache",
                                       build_time=time.perf_counter() - start,
                                       timings=dict(remembered.timings,
                                                    load=time.perf_counter() - start))
        try:
            body, data = _read_cache(path, key_data, settings.n_modes)
        except Exception as exc:  # noqa: BLE001 - any failure means: do not use it
            warnings.warn(f"CMS mode cache {path} is not usable ({type(exc).__name__}: {exc}); "
                          f"rebuilding it", CacheWarning, stacklevel=2)
        else:
            basis = _basis_from(body, data, key, "cache", time.perf_counter() - start, path,
                                dict(json.loads(str(data["timings"])),
                                     load=time.perf_counter() - start))
            _remember(basis)
            return basis
    with _oneoff.counted():            # built and stored: a one-off cost of the run
        start = time.perf_counter()
        body, extra = _build_basis(params, settings)
        written = path
        if path is not None:
            try:
                _write_cache(path, body.GetDictionary(), extra, key_data)
            except (OSError, ValueError) as exc:   # a read-only or full cache must not stop
                warnings.warn(f"could not write the CMS mode cache {path} ({exc}); the basis "
                              f"is kept in memory for this process only (set "
                              f"CMSSettings.cache_dir or FLM_EXU_CACHE to a writable folder)",
                              CacheWarning, stacklevel=2)
                written = None
        basis = _basis_from(body, extra, key, "built", time.perf_counter() - start, written,
                            json.loads(str(extra["timings"])))
    if written is not None:
        _remember(basis)
    elif path is not None:
        _UNWRITTEN[str(path)] = basis
        while len(_UNWRITTEN) > _LOADED_MAX:
            del _UNWRITTEN[next(iter(_UNWRITTEN))]
    return basis


#: rough cost of building a basis from nothing, for the study runner's planning only
#: (:func:`preparation`), by mesh: fixed [s], per node [s], per node and mode [s], per node²
#: [s]. Measured on the 2-core machine of the paper study: the brick grid 0.41-0.65 s for the
#: paper link's 2.8k nodes, 2.6 s for 9.9k nodes (h = 0.005 m); Netgen 1.7 s for 3k nodes,
#: 4.1 s for 9.8k
_BUILD_COST = {"hex": (0.05, 1.2e-4, 1e-5, 1e-8), "tet": (0.3, 4e-4, 2e-5, 0.0)}


def _estimated_nodes(params: LinkParams, settings: CMSSettings) -> float:
    """Nodes of the mesh: exact for ``"hex"``; Netgen's (within about 30 % on the paper
    study's meshes) 3.5 L max(w, h) max(t, h) / h³ vertices, about 5 nodes per vertex for
    10-node tetrahedra."""
    width, thickness = section(params)
    h = settings.resolved_mesh_size(params)
    if settings.mesh == "hex":
        from . import hexmesh
        return float(hexmesh.grid(params.length, thickness, width, h)
                     .n_nodes(settings.element_order))
    vertices = 3.5 * params.length * max(width, h) * max(thickness, h) / h**3
    return vertices * (5.0 if settings.element_order == 2 else 1.0)


def preparation(params: LinkParams, settings: CMSSettings) -> dict | None:
    """The one-off work a run needs that another process can do beforehand (the study
    runner's hook, :mod:`flm_exu.study`): building the mode basis into the cache.

    Returns
    -------
    dict or None
        ``key`` (the basis' cache file name), ``group`` (bases of one group share a mesh and
        FE import, :func:`_solid_key`: one process should build them all) and ``cost`` (a
        rough estimate of the build [s]); None when the basis is in the cache already, the
        cache is off, or the mesh size does not fit (the run itself then says why).
    """
    if not settings.use_cache:
        return None
    try:
        check_mesh_size(params, settings)
        path = cache_path(params, settings)
    except ValueError:
        return None
    if path.exists():
        return None
    nodes = _estimated_nodes(params, settings)
    # more modes: a longer eigensolve (and the runner builds such a basis of a group first,
    # so that the others take its eigensolution)
    fixed, per_node, per_node_mode, per_node2 = _BUILD_COST[settings.mesh]
    cost = fixed + nodes * (per_node + per_node_mode * settings.n_modes) + per_node2 * nodes**2
    return {"key": path.name, "group": _solid_key(params, settings)[:32], "cost": cost}


def prepare(params: LinkParams, settings: CMSSettings) -> None:
    """Build the basis of ``params`` / ``settings`` into the cache (:func:`preparation`)."""
    mode_basis(params, settings)
