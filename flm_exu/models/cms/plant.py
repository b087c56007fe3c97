"""The ``cms`` model about rest: its natural frequencies, mode shapes and linear plant.

- :func:`linear_plant` for :func:`flm_exu.linearize`: Exudyn's ``ComputeLinearizedSystem`` of
  the assembled body at rest, the planar frame coordinates dropped, bearing damping added,
  friction left out (2-6 ms with a cached basis). Poles = :func:`natural_frequencies` to 3e-8;
  the endpoint channel's RHP zero 66.225 rad/s (Hermite beam 65.707: the solid's +0.8 %;
  66.224 on the tetrahedra).
- :func:`mode_shapes` for :func:`flm_exu.shapes.plot_mode_shapes`.
"""

from __future__ import annotations

import numpy as np

from ..beam_modes import kelvin_voigt_coefficient
from ...params import LinkParams
from .basis import mode_basis
from .settings import CMSSettings
from .stations import station_operator
from .system import HUB_COORDINATE, _add_body, _first_in_plane, add_drive
from ..._checks import settings_instance


def _rest_modes(params: LinkParams, n: int, settings: CMSSettings | None):
    """The first ``n`` in-plane flexible modes of the assembled system about rest:
    (frequencies [Hz] (n,), hub-angle rows (n,), modal-coordinate rows (n, m), basis,
    settings). See :func:`natural_frequencies`."""
    from .. import exudyn_adapter as ex

    if settings is None:
        settings = CMSSettings(n_modes=max(CMSSettings().n_modes, 2 * n))
    basis = mode_basis(params, settings)
    SC, mbs, ground = ex.new_system()
    b = _add_body(mbs, ground, basis, params, 0.0)
    add_drive(mbs, ground, b, basis, params, settings, None, purpose="rest")
    mbs.Assemble()
    i0 = mbs.GetNodeODE2Index(b.frame_node)
    iq = mbs.GetNodeODE2Index(b.modal_node)
    fixed = list(range(i0, i0 + HUB_COORDINATE))
    # numberOfEigenvalues must be given: with 0 Exudyn 1.13.6 returns no eigenvectors when
    # constrainedCoordinates is used (it maps them back into an array of 0 columns)
    n_free = mbs.systemData.ODE2Size() - len(fixed)
    freq, vectors = mbs.ComputeODE2Eigenvalues(constrainedCoordinates=fixed,
                                               ignoreAlgebraicEquations=True,
                                               numberOfEigenvalues=n_free,
                                               convert2Frequencies=True)
    vectors = np.asarray(vectors)
    modal = vectors[iq:iq + b.n_modes, :]     # rows in the full coordinate space
    mass = np.diag(basis.interface.massMatrixReduced)
    energy = modal**2 * mass[:, None]
    share = energy[basis.in_plane].sum(axis=0) / np.maximum(energy.sum(axis=0), 1e-300)
    freq = np.real(np.asarray(freq))
    flexible = np.flatnonzero((freq > 0.5 * _first_in_plane(basis)) & (share > 0.5))
    order = flexible[np.argsort(freq[flexible])]
    if len(order) < n:
        raise ValueError(f"the cms model with CMSSettings.n_modes = {settings.n_modes} has "
                         f"{len(order)} in-plane flexible frequencies; ask for n <= "
                         f"{len(order)} or raise n_modes (about 3 of 4 modes are in-plane)")
    order = order[:n]
    return (freq[order], vectors[i0 + HUB_COORDINATE, order], modal[:, order].T, basis,
            settings)


def natural_frequencies(params: LinkParams, n: int = 4,
                        settings: CMSSettings | None = None) -> np.ndarray:
    """First ``n`` in-plane flexible natural frequencies [Hz], linearised about rest.

    The assembled system (body, hub, rotor and joint spring; no friction, no damping) is
    solved with the 5 planar constraints of the frame removed as fixed coordinates. The
    rigid-body mode of a free hub is dropped, and so are the out-of-plane and torsion modes
    of the solid (an eigenvector counts as in-plane when most of its modal kinetic energy is
    in in-plane clamped modes). Without settings the basis gets max(6, 2n) modes.
    """
    return _rest_modes(params, n, settings)[0]


def mode_shapes(params: LinkParams, n: int = 4, settings=None, stations=None):
    """The first ``n`` flexible mode shapes about rest, for
    :func:`flm_exu.shapes.mode_shapes` / ``plot_mode_shapes``.

    Parameters
    ----------
    params : LinkParams
    n : int
        Number of in-plane flexible modes.
    settings : CMSSettings, dict of changes, or None
        None: as :func:`natural_frequencies` (max(6, 2n) modes).
    stations : array_like, optional
        Positions along the link [m], in [0, L]; default ``settings.n_stations`` stations.

    Returns
    -------
    frequencies : ndarray (n,)
        [Hz], ascending (those of :func:`natural_frequencies`).
    hub_angles : ndarray (n,)
        The hub rotation of each mode [rad], on the scale of ``shapes``.
    shapes : ndarray (n, n_x)
        Neutral-axis deflection in the hub frame at ``stations`` [m]
        (:func:`station_operator`): 0 at the clamp, the tip-face centre at L.
    """
    if settings is not None:
        settings = settings_instance(CMSSettings, settings, "cms")
    freqs, hub, modal, basis, settings = _rest_modes(params, n, settings)
    shape = station_operator(basis, params, settings, stations)
    return freqs, hub, modal @ shape.deflection.T


def linear_plant(params: LinkParams, settings: CMSSettings | None = None):
    """The CMS model linearised about rest, for :func:`flm_exu.linearize`.

    The assembled system of a run (reduced body with its stiffness-proportional β, hub and the
    rotor G²I_r in the hub body or, with a joint spring, on its own node; bearing damping G²
    c_b on the drive coordinate; payload in the basis;
    :func:`~flm_exu.models.cms.system.add_drive` for the ``"plant"``) is linearised by
    Exudyn's ``ComputeLinearizedSystem`` at rest
    (:func:`flm_exu.models.exudyn_adapter.linear_system`; zero coordinates and velocities:
    the centrifugal and Coriolis terms vanish). The 5 planar constraints fix the frame
    node's x, y, z, rot_x, rot_y: they are eliminated by dropping those coordinates (the
    null space of coordinate constraints), leaving q = [φ (rotor, joint spring only), θ, q₁
    … q_m]. **Coulomb friction is left out** (no linearisation at rest). K from Exudyn's
    numerical Jacobian is symmetrised (its asymmetry is differentiation noise, 1e-10 of its
    largest entry). Outputs (:data:`flm_exu.outputs.OUTPUTS`): the tip deflection and the
    tip slope of :func:`station_operator`, the root strain (thickness/2) κ(0) from its
    beam-curvature moment (:func:`.stations._root_curvature`), the tip acceleration
    L θ̈ + v̈(L); the endpoint L θ + v(L) is derived (:mod:`flm_exu.outputs`).

    Parameters
    ----------
    params : LinkParams
    settings : CMSSettings or None
        The basis (mesh, n_modes, ν); ``dt`` and the solver settings do not matter.

    Returns
    -------
    flm_exu.control.SecondOrderPlant
    """
    from .. import exudyn_adapter as ex
    from ..plant import SecondOrderPlant

    settings = settings or CMSSettings()
    basis = mode_basis(params, settings)
    beta = kelvin_voigt_coefficient(params)
    SC, mbs, ground = ex.new_system()
    b = _add_body(mbs, ground, basis, params, beta)
    parts = add_drive(mbs, ground, b, basis, params, settings, None, purpose="plant")
    mbs.Assemble()
    M, D, K, constraints = ex.linear_system(mbs)
    i0 = mbs.GetNodeODE2Index(b.frame_node)
    iq = mbs.GetNodeODE2Index(b.modal_node)
    hub = i0 + HUB_COORDINATE
    m = b.n_modes
    keep, names = [], []
    if parts.rotor_node is not None:
        keep.append(mbs.GetNodeODE2Index(parts.rotor_node))
        names.append("phi")
    keep += [hub, *range(iq, iq + m)]
    names += ["theta"] + [f"q_{i + 1}" for i in range(m)]
    # the only constraints are the frame's coordinate constraints: nothing else may tie the
    # kept coordinates (else they would need SecondOrderPlant.from_constrained)
    if (len(keep) != mbs.systemData.ODE2Size() - HUB_COORDINATE
            or np.any(constraints[:, keep] != 0.0)):                # pragma: no cover
        raise RuntimeError("unexpected coordinates or constraints in the CMS system")
    sub = np.ix_(keep, keep)
    M, K, D = M[sub], K[sub], D[sub]
    K = 0.5 * (K + K.T)
    n = len(keep)
    G = params.gear_ratio
    drive = 0                              # the rotor with a joint spring, else the hub
    u = np.zeros(n)
    u[drive] = G
    h = names.index("theta")
    zero, theta = np.zeros(n), np.zeros(n)
    theta[h] = 1.0
    shape = station_operator(basis, params, settings)
    tip, strain = np.zeros(n), np.zeros(n)
    tip[h + 1:] = shape.tip
    strain[h + 1:] = 0.5 * params.thickness * shape.curvature
    # about rest the accelerometer reads L θ̈ + v̈(L); the endpoint is derived (flm_exu.outputs)
    outputs = {"hub_angle": (theta, zero, zero), "hub_rate": (zero, theta, zero),
               "tip_deflection": (tip, zero, zero),
               "tip_acceleration": (zero, zero, params.length * theta + tip),
               "root_strain": (strain, zero, zero)}
    return SecondOrderPlant(mass=0.5 * (M + M.T), damping=D, stiffness=K, input=u,
                            outputs=outputs, coordinates=tuple(names), model="cms",
                            notes=f"cms, {m} Craig-Bampton modes, {basis.n_nodes} nodes, about "
                                  f"rest, friction left out", params=params)
