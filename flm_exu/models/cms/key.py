"""What determines a mode basis: its key data, the key (a SHA-256) and its cache file.

The cache key data and format are part of the cache on disk: a change here (or a bump of
:data:`CACHE_FORMAT`) makes every stored basis stale (rebuilt with a warning).
"""

from __future__ import annotations

import functools
import hashlib
import json
from importlib import metadata
from pathlib import Path
from typing import Any

from ...params import LinkParams
from .settings import CMSSettings, section


#: version of the cache file layout and of the code that builds the basis; bump on changes
#: 9: the payload a rigid body on the face (its mass on the face's mean motion)
#: 8: eigenpairs refined with the element-strain K product; 7: the brick grid
CACHE_FORMAT = 9
#: rotation parametrisation of the floating frame node (stored in the cached body)
NODE_TYPE = "NodeType.RotationRxyz"


@functools.lru_cache(maxsize=None)
def _version(name: str) -> str:
    # importlib.metadata scans the environment (~1 ms per call): once per process
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "-"


def basis_key_data(params: LinkParams, settings: CMSSettings) -> dict[str, Any]:
    """Everything that determines the mode basis (the cache key is its SHA-256)."""
    width, thickness = section(params)
    return {"cache_format": CACHE_FORMAT, "node_type": NODE_TYPE,
            "length": params.length, "width": width, "thickness": thickness,
            "youngs_modulus": params.youngs_modulus, "density": params.density,
            "poisson_ratio": settings.poisson_ratio,
            "payload_mass": params.payload_mass, "payload_inertia": params.payload_inertia,
            "payload_offset": params.payload_offset,
            "mesh": settings.mesh, "mesh_size": settings.resolved_mesh_size(params),
            "element_order": settings.element_order,
            "n_modes": settings.n_modes,
            "versions": {name: _version(name) for name in ("flm_exu", "exudyn", "ngsolve")}}


def _key(data: dict[str, Any]) -> str:
    text = json.dumps(data, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_path(params: LinkParams, settings: CMSSettings) -> Path:
    """The cache file that holds (or will hold) the basis of ``params`` / ``settings``."""
    key = _key(basis_key_data(params, settings))
    return settings.resolved_cache_dir() / f"cms_{key[:32]}.npz"
