"""The numerical settings of the ``cms`` model and what they decide before any meshing.

:class:`CMSSettings` (every field checked, naming it and its valid range), the meshed
rectangle of a link (:func:`section`), the mesh size and the slenderness the meshes are
solved for (:func:`check_mesh_size`, :data:`MAX_SLENDERNESS`), and :class:`CacheWarning`.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

from ... import _checks as C
from ..._files import default_cache_dir
from ...drives import Drive
from ...params import LinkParams


_INTEGRATORS = ("generalized_alpha", "trapezoidal")
MESHES = ("hex", "tet")
#: default Newton relative tolerances (CMSSettings.relative_tolerance = None), see there
RELATIVE_TOLERANCE = 1e-5
RELATIVE_TOLERANCE_FRICTION = 1e-8
_MAX_MODES = 60
#: default mesh size: L / MESH_ELEMENTS_PER_LENGTH, at most MESH_WIDTH_FRACTION of the width
#: (two elements across it) unless the thickness is larger (CMSSettings.resolved_mesh_size)
MESH_ELEMENTS_PER_LENGTH = 90
MESH_WIDTH_FRACTION = 0.55
#: ``mesh="hex"``: the elements along the link number between these (CMSSettings.mesh_size)
HEX_MIN_ELEMENTS, HEX_MAX_ELEMENTS = 8, 2000


class CacheWarning(UserWarning):
    """A cached mode basis was stale or damaged and has been rebuilt."""


#: the settings' wrong-type error (a TypeError and a ValueError), shared with the other models
SettingsTypeError = C.SettingsTypeError
_field = C.settings_field


@dataclass(frozen=True)
class CMSSettings:
    """Numerical options of the Craig–Bampton floating-frame model.

    Parameters
    ----------
    mesh : {"hex", "tet"}
        The solid's mesh. ``"hex"`` (default): a structured grid of Lagrange bricks,
        27-node (``element_order`` 2) or 8-node, assembled by :mod:`flm_exu.models.cms.hexmesh`
        (numpy/scipy, 0.05-0.2 s for the paper link); ``"tet"``: Netgen's tetrahedral mesh
        imported with ``exudyn.FEM.FEMinterface.ImportMeshFromNGsolve`` (the mesh of earlier
        versions; 10-node or 4-node tetrahedra, about 2 s for the paper link), kept as an
        independent cross-check of the grid.
    mesh_size : float or None
        Element size [m]. ``"hex"``: the length of the elements along the link, in
        [L/2000, L/8] (towards the clamped root the grid adds layers that halve down to a
        quarter of the section's smaller side, :func:`flm_exu.models.cms.hexmesh.grid`); across the
        section the elements are at most max(mesh_size, s/4) (s the larger section side), at
        least two across s and one across the other side, which carries the linear bending
        strain exactly. ``"tet"``: Netgen's ``maxh``, between thickness/8 and the larger
        section side. None (default): :meth:`resolved_mesh_size`: for ``"hex"`` L/90, at
        least a quarter of the larger section side (the paper link's 0.01 m: 2.8k nodes, clamped f1
        … f4 within 0.02 … 0.04 % of a 4× finer grid, the basis in about 0.6 s; Kane, Ryan &
        Banerjee's 8 m beam: 2.9k nodes, f1, f2 within 3e-5 of the beam's frequency equation); for
        ``"tet"`` L/90 at most 0.55 of the width (two elements across it) unless the thickness is
        larger, within [s/4, s] (the paper link's 0.01 m: 3k nodes, frequencies within 0.005 % (f1)
        … 0.10 % (f4) of a 0.0032 m mesh).
    n_modes : int
        In-plane bending modes kept, 1 ≤ n ≤ 60: the first n fixed-interface (clamped-root)
        eigenmodes that bend in the plane of motion. The solid's out-of-plane bending, torsion
        and extension modes are computed too but left out: planar motion does not excite
        them (they only pick up mesh-asymmetry noise, 1e-5 of the in-plane motion).
        A square (or nearly square) section's degenerate bending pairs are turned to their
        in- and out-of-plane directions first (:func:`_separate_planes`).
        The default 6 reaches 280 Hz clamped on the paper's link. Its truncation error is
        2 % of the time-step error at the default ``dt``: paper case (1 s bang-bang,
        dt = 2.5e-5 s, against 12 modes) hub angle 3.7e-6, tip 5.4e-5 of their peaks with
        ζ₁ = 0.01 (undamped 5.8e-5, 8.6e-4); 4 modes: 6.0e-5, 8.2e-4; 8 modes: 5.4e-7,
        7.7e-6. The hub frequencies f₁ … f₄ move by < 3e-5 from 6 to 8 modes.
    poisson_ratio : float
        ν of the solid [-], 0 ≤ ν < 0.5. ``LinkParams`` has no ν; 0.33 is aluminium. ν = 0
        removes the ≈ 0.2 % stiffening of the clamped root face and makes the solid
        Euler–Bernoulli-like (the beam models' assumption).
    element_order : int
        2 (default: 27-node bricks or 10-node tetrahedra) or 1 (8-node bricks, 4-node
        tetrahedra). Linear elements lock in bending and are for tests of the machinery only.
    dt : float
        Time step [s], > 0; a prescribed motion's breakpoints and a Feedback's sample time
        must be multiples of it (a torque's breakpoints may lie anywhere, and t_end may be any:
        a t_end off the step grid ends with one shorter step, named in
        ``stats["last_step"]`` and the message, :func:`flm_exu.models.exudyn_adapter.time_steps`).
        The light hub lets the torque steps excite the 35–116 Hz modes, and the trapezoidal period
        error then dominates. Paper case, 1 s bang-bang, error against dt = 2.5e-5 s in % of the
        peak:

        ==========  =====================  =====================  ==================
        dt [s]      tip, ζ₁ = 0.01 (preset)  tip, undamped        hub angle, undamped
        ==========  =====================  =====================  ==================
        1e-4        0.015                  0.32                   0.02
        2.5e-4      0.10                   2.1                    0.14
        5e-4        0.40                   7.9                    0.54
        1e-3        1.6                    24                     1.7
        ==========  =====================  =====================  ==================

        (hub angle with ζ₁ = 0.01: 0.001 / 0.007 / 0.028 / 0.11 %). The default 5e-4 s is the
        largest step on the 1 ms output grid that keeps the damped paper case within 0.5 %
        (tip 0.40 %, hub angle 0.03 %, energy residual 6.3e-6 of the input work) at a
        real-time factor of about 22 (``benchmarks/bench_cms.py``, best of 7; 1e-4 s: about
        5). The error grows as dt² and is
        larger for lightly damped links: for undamped or lightly damped tip histories use
        1e-4 s (2.5e-4 s for ≈ 2 %); 1e-3 s is for hub angles only.
    output_step : float or None
        Sampling interval of the result [s], > 0: every round(output_step/dt)-th step (at
        least every step), and the run's last step, at t_end; None = every step.
    integrator : {"generalized_alpha", "trapezoidal"}
        Exudyn's implicit generalized-α, or its ``TrapezoidalIndex2`` (energy conserving).
    spectral_radius : float
        ρ∞ of generalized-α, 0 ≤ ρ∞ ≤ 1; 1 (default) is the trapezoidal rule without numerical
        damping, so the energy balance measures the model alone. Ignored for
        ``"trapezoidal"``.
    relative_tolerance : float or None
        Relative Newton tolerance (Exudyn's: relative to the step's initial residual).
        None (default): 1e-5, or 1e-8 when the link has Coulomb friction. Measured on the
        paper case against 1e-8: 2.7 instead of 3.4 Newton iterations per step (−15 % run
        time), tip history changed by 1e-6 of its peak, energy residual unchanged; with the
        stick/slip friction of ``paper_table1_full`` a loose tolerance moves the switch
        instants (tip 0.2–0.9 %, friction torque up to 0.6 % above T_f at 1e-5), hence 1e-8.
    absolute_tolerance : float or None
        Absolute Newton tolerance on the residual [N, N m], in (0, 1]; None (default): 1e-3 of
        the run's force scale (:func:`flm_exu.models.exudyn_adapter.newton_absolute_tolerance`: the
        peak drive torque over L, at least 1e-6; with Coulomb friction a fixed 1e-6; paper case
        3.3e-4). Against 1e-6 on the paper case: 14 % fewer Newton iterations, histories within 1e-5
        of their peaks.
    newton : {"modified", "full"}
        Modified Newton (Jacobian reused across steps; one factorisation for a whole
        frictionless run) or full Newton.
    max_deflection : float or None
        Largest tip deflection of a valid run, as a fraction of the length L [-], 0 < value
        ≤ 1; None switches the range check off. Beyond it the run is reported as failed
        (:func:`flm_exu.checks.validity.finalize`, which keeps the part before): the model is
        linear in the floating frame (no foreshortening, no geometric stiffening), so its
        error against the nonlinear beam grows as (w/L)²: for a cantilever under a tip load
        the linear tip deflection exceeds the elastica's by 1.0 % at w/L = 0.1, 4 % at 0.2
        (see ``AMMSettings.max_deflection``), and as the hub rate approaches the first clamped
        frequency it softens and diverges (see "Known limit"). The default 0.15 (about 2 %,
        the same bound as the ``amm`` model's) keeps the paper's cases valid with a margin
        (peak w/L 0.04 for the 0.9 m link, 0.106 for the 1.5 m link of its length study).
    max_stiffening_error : float or None
        Largest estimated tip-deflection error from the centrifugal stiffening this model
        lacks, as a fraction of the tip peak, 0 < value ≤ 1; None switches the check off.
        The estimate (:mod:`flm_exu.checks.stiffening`) runs the 4-mode AMM without and with its
        geometric stiffening on the same case (1.6 ms on the paper case, 4 % of its run;
        30-40 ms for new parameters, the mode shapes; numba's cached kernels load once per
        process) and errs on
        the safe side: it exceeds the true error against the converged ANCF beam by at most
        the stiffened AMM's own error (δ ≤ 0.035 of the peak for damped links with w/L < 0.09,
        up to 0.09 with a 0.2 kg payload or undamped) plus the CMS tip's gap to the AMM's
        (table in :mod:`flm_exu.checks.stiffening`). A run beyond it is ``success=False`` from the
        first time the estimate exceeds the bound: Table I link, the paper's bang-bang,
        L = 0.5 m: estimate 0.25 (true 0.22); the paper's 0.9 m: 0.042 (true 0.032); the
        undamped paper case: 0.34 (true 0.18 at dt = 1e-4 s). For hub angles alone (within
        6e-4 of the ANCF's at L = 0.5 m) switch it off. A case the
        AMM cannot run (a drive it does not take) records ``stats["stiffening_note"]`` and is
        not checked.
    max_energy_residual : float or None
        Largest |energy residual| of a valid run, as a fraction of its peak |input work|,
        0 < value ≤ 1; None switches the check off. The default 0.01 is far above what the
        discretisation leaves at the defaults (paper case 6.3e-6, the trapezoidal rule with
        the Newton tolerance), so a run beyond it is not resolved: use a smaller ``dt``,
        ``spectral_radius=1`` or ``integrator="trapezoidal"``, or more ``n_modes``.
    cache_dir : str or None
        Folder of the mode-basis cache; None = :func:`default_cache_dir` (``$FLM_EXU_CACHE`` or
        ``~/.cache/flm_exu``), evaluated when the basis is needed.
    use_cache : bool
        Read and write the cache (False: always mesh and reduce, write nothing). With the
        cache on, bases that differ only in ``n_modes`` or the payload also share one mesh
        and FE import per process (the last four solids are kept in memory), and a basis
        with no more in-plane modes than one already solved for the same solid and payload
        takes that eigensolution's first modes (:func:`_clamped_modes`).
    n_stations : int
        Number of stations of ``SimulationResult.deflection`` (2 ≤ n ≤ 10000), equally spaced
        from the clamp to the tip (:func:`flm_exu.results.default_stations`); default 21.
        Does not change the basis (the station operator is derived from it,
        :func:`station_operator`).
    max_phase_error : float or None
        Largest phase error [rad] the fixed step may leave in the first flexible mode over
        the run, 0 < value ≤ 10 (:func:`flm_exu.models.exudyn_adapter.phase_error`: the trapezoidal
        rule lengthens the period by (ω dt)²/12, and the lag grows while the mode rings); checked
        before anything is solved, with the largest valid dt in the message. The energy balance
        cannot see it (the trapezoidal rule conserves energy at any step). Default 0.1; None
        switches the check off (also for a mode above the output's Nyquist frequency, whose phase
        the samples do not show).
    max_step_error : float or None
        The largest estimated error of the time step, as a fraction of the tip's peak (and
        of each other output's, which then vouches for them), 0 < value ≤ 10; None switches
        the check off. After every run a companion runs the same case (under feedback the
        same loop) at twice the step and 0.6 of its change bounds the error; beyond the
        bound a companion at half the step decides at the observed rate
        (:mod:`flm_exu.checks.step`). Default 0.1. Cost: the companion, about half the run.
        The same check as ``ANCFSettings.max_step_error``.
    max_momentum_error : float or None
        Largest hub-angle drift the angular momentum balance's residual implies, as a
        fraction of the hub's travel, 0 < value ≤ 10; None switches the check off. A free
        hub's angular momentum about the pivot changes only by the torques on it, H(t) −
        H(0) = ∫τ dt; a Newton residual left in every step acts as a torque the energy
        balance cannot see (an independent tester's short bang-bang on a light hub, then 4 s
        coasting, drifted the hub by 16 % of its travel at a tolerance of 1.3e-3 N). The
        residual, integrated over the run and divided by the rigid inertia, is the hub's
        drift; default 0.01. The default Newton tolerance keeps it far below (the paper
        case: 8e-6); the advice is a tighter ``absolute_tolerance``.
    """

    mesh: str = "hex"
    mesh_size: float | None = None
    n_modes: int = 6
    poisson_ratio: float = 0.33
    element_order: int = 2
    dt: float = 5e-4
    output_step: float | None = 1e-3
    integrator: str = "generalized_alpha"
    spectral_radius: float = 1.0
    relative_tolerance: float | None = None
    absolute_tolerance: float | None = None
    newton: str = "modified"
    max_deflection: float | None = 0.15
    max_stiffening_error: float | None = 0.1
    max_energy_residual: float | None = 0.01
    cache_dir: str | None = None
    use_cache: bool = True
    n_stations: int = 21
    max_phase_error: float | None = 0.1
    max_step_error: float | None = 0.1
    max_momentum_error: float | None = 0.01

    def __post_init__(self) -> None:
        owner = "CMSSettings"

        def setv(name, check, optional=False, **limits):
            object.__setattr__(self, name, _field(check, owner, name, getattr(self, name),
                                                  optional=optional, **limits))

        positive = dict(low=0.0, low_open=True)
        setv("mesh", C.choice, options=MESHES)
        setv("mesh_size", C.real, optional=True, unit="m", **positive)
        setv("n_modes", C.integer, low=1, high=_MAX_MODES)
        setv("poisson_ratio", C.real, low=0.0, high=0.5, high_open=True)
        setv("element_order", C.integer, low=1, high=2)
        setv("dt", C.real, high=0.1, unit="s", **positive)
        setv("output_step", C.real, optional=True, unit="s", **positive)
        setv("integrator", C.choice, options=_INTEGRATORS)
        setv("spectral_radius", C.real, low=0.0, high=1.0)
        setv("relative_tolerance", C.real, optional=True, high=1e-2, **positive)
        setv("absolute_tolerance", C.real, optional=True, high=1.0, **positive)
        setv("newton", C.choice, options=("modified", "full"))
        setv("max_deflection", C.real, optional=True, high=1.0, **positive)
        setv("max_stiffening_error", C.real, optional=True, high=1.0, **positive)
        setv("max_energy_residual", C.real, optional=True, high=1.0, **positive)
        setv("use_cache", C.boolean)
        setv("n_stations", C.integer, low=2, high=10_000)
        setv("max_phase_error", C.real, optional=True, high=10.0, **positive)
        setv("max_step_error", C.real, optional=True, high=10.0, **positive)
        setv("max_momentum_error", C.real, optional=True, high=10.0, **positive)
        if self.cache_dir is not None and not isinstance(self.cache_dir, (str, os.PathLike)):
            raise SettingsTypeError(f"CMSSettings.cache_dir must be a path or None, got "
                                    f"{self.cache_dir!r} ({type(self.cache_dir).__name__})")
        if self.cache_dir is not None:
            object.__setattr__(self, "cache_dir", os.fspath(self.cache_dir))

    def resolved_mesh_size(self, params: LinkParams) -> float:
        """``mesh_size``, or when None the default for ``params`` [m].

        ``"hex"``: max(L/90, s/4) with s the larger side of the section: L/90 (to 4
        significant digits), elements along the link in proportion to its length, so that
        the modes' relative accuracy does not depend on L, but no shorter than the elements
        across the section (a stubby link: 0.3 m of 5 × 5 cm, 4k nodes in 4 s, f1 … f4 within
        0.07 % of a grid 3× finer along the link; L/90 gave 15k nodes and 24 s; 0.1 m of the
        paper's section 0.005 … 0.16 %); the grid resolves the section and the root itself
        (:func:`flm_exu.models.cms.hexmesh.grid`).

        ``"tet"``: h = min(L/90, max(0.55 w, t)), bounded to [s/4, s] with w, t the meshed
        section's width and thickness and s the larger of them:

        - L/90 as above (the paper link's 0.01 m);
        - at least two elements across the width (Netgen divides a side into
          ceil(side/maxh)): with one, the Poisson clamp of the root face is not resolved and
          the paper's 19 mm strip comes out stiff (measured, clamped f1 … f4 against the
          beam: 1.5 m link at h = 0.0167 m +0.18 / +0.38 / +0.73 / +1.2 %, at 0.0104 m
          +0.14 / +0.14 / +0.15 / +0.16 %; the 0.9 m link at 0.018 m up to +2.7 %);
        - one quadratic element across the thickness is enough (it carries the linear
          bending strain exactly): Kane, Ryan & Banerjee's 8 m beam (2 × 36.8 mm) at
          h = t = 0.0368 m is within 0.01 %;
        - not finer than a quarter of the section's larger side (short links), never coarser
          than the section (:func:`check_mesh_size`).
        """
        if self.mesh_size is not None:
            return self.mesh_size
        along = float(f"{params.length / MESH_ELEMENTS_PER_LENGTH:.4g}")
        width, thickness = section(params)
        largest = max(width, thickness)
        if self.mesh == "hex":
            # elements along the link no shorter than those across it (a stubby link: 0.3 m
            # of 5 × 5 cm, L/90 made 15k nodes and 24 s for what s/4 gives in 2 s)
            return max(along, 0.25 * largest)
        h = min(along, max(MESH_WIDTH_FRACTION * width, thickness))
        return min(max(h, 0.25 * largest), largest)

    def newton_relative_tolerance(self, params: LinkParams) -> float:
        """``relative_tolerance``, or when None the default for ``params``: 1e-8 with Coulomb
        friction (``friction_torque > 0``), 1e-5 without."""
        if self.relative_tolerance is not None:
            return self.relative_tolerance
        return RELATIVE_TOLERANCE_FRICTION if params.friction_torque > 0 else RELATIVE_TOLERANCE

    def newton_absolute_tolerance(self, params: LinkParams, drive: Drive | None,
                                  t_end: float) -> float:
        """``absolute_tolerance``, or when None 1e-3 of the run's force scale
        (:func:`flm_exu.models.exudyn_adapter.newton_absolute_tolerance`) [N, N m]."""
        if self.absolute_tolerance is not None:
            return self.absolute_tolerance
        from .. import exudyn_adapter as ex
        return ex.newton_absolute_tolerance(params, drive, t_end, self.dt)

    def resolved_cache_dir(self) -> Path:
        """The folder the CMS bases are stored in (``<cache_dir>/cms``)."""
        base = Path(self.cache_dir).expanduser() if self.cache_dir else default_cache_dir()
        return base / "cms"


def section(params: LinkParams) -> tuple[float, float]:
    """(width along z, thickness along y) of the meshed rectangle [m]: A and I of ``params``."""
    return params.section_rectangle


#: the most slender link (length over the section's smaller side) each mesh is solved for.
#: ``"hex"``: the eigenpairs are refined with the element-strain product of K
#: (:func:`_clamped_eigensolution`); measured at L/t = 1e4 for L = 0.5 … 20 m, ν = 0 and
#: 0.33, grids L/90 … L/1000: converged (ν = 0: f1 … f4 the same to 1e-8 for every L, the
#: grid's own +2.3e-5 … +7.1e-4 against the beam); at 2e4 and 3e4 with ν = 0.33 the
#: refinement stalls at its rounding floor (ValueError). ``"tet"``: the assembled K only,
#: whose rounding moves f1 by about 2.7e-4 (L/t / 2000)⁴ (measured +2.7e-4 at L/t = 2000,
#: 1e-5 at 1000 where the tetrahedra's mesh error dominates)
MAX_SLENDERNESS = {"hex": 1e4, "tet": 1e3}


def check_mesh_size(params: LinkParams, settings: CMSSettings) -> float:
    """The mesh size of ``params`` / ``settings`` [m] (:meth:`CMSSettings.resolved_mesh_size`);
    ValueError naming the valid range if it does not fit the link, if the link is more
    slender than :data:`MAX_SLENDERNESS` allows for the mesh, or if ``mesh="tet"`` lacks
    ngsolve (checked before any meshing)."""
    width, thickness = section(params)
    h = settings.resolved_mesh_size(params)
    if settings.mesh == "tet" and importlib.util.find_spec("ngsolve") is None:
        raise ValueError(
            "CMSSettings.mesh = 'tet' (Netgen's tetrahedra) needs ngsolve, which is not "
            "installed: pip install 'flm_exu[tet]' (or ngsolve); valid without it: "
            "mesh = 'hex', the default")
    slenderness = params.length / min(width, thickness)
    if slenderness > MAX_SLENDERNESS[settings.mesh]:
        raise ValueError(_slenderness_message(params.length, width, thickness, settings.mesh,
                                              "too slender for the mesh's eigensolver"))
    if settings.mesh == "hex":
        low, high = params.length / HEX_MAX_ELEMENTS, params.length / HEX_MIN_ELEMENTS
        if not low <= h <= high:
            raise ValueError(
                f"CMSSettings.mesh_size = {h:g} m is out of range for mesh='hex': the elements "
                f"along the link ({params.length:g} m) must number between "
                f"{HEX_MIN_ELEMENTS} and {HEX_MAX_ELEMENTS}; valid range is "
                f"[{low:g}, {high:g}] m (None, the default, is L/90)")
        return h
    if h > max(width, thickness):
        raise ValueError(
            f"CMSSettings.mesh_size = {h:g} m is out of range: it is larger "
            f"than the link's section ({width:g} m x {thickness:g} m); valid range is "
            f"(0, {max(width, thickness):g}] m (None, the default, scales it with the link)")
    if h < thickness / 8:
        raise ValueError(
            f"CMSSettings.mesh_size = {h:g} m is out of range: below a "
            f"eighth of the thickness ({thickness:g} m) the mesh would have millions of "
            f"nodes; valid range is [{thickness / 8:g}, {max(width, thickness):g}] m")
    return h


def _slenderness_message(length: float, width: float, thickness: float, mesh: str,
                         why: str) -> str:
    """The ValueError text for a link the cms model cannot solve for its slenderness."""
    side = min(width, thickness)
    name = "thickness" if thickness <= width else "width"
    if mesh == "tet":
        advice = (f"Netgen's tetrahedra (CMSSettings.mesh = 'tet') hold the stiffness only as "
                  f"the assembled matrix, whose rounding moves the first frequencies of a "
                  f"slender link: valid range for mesh = 'tet' is L / {name} <= "
                  f"{MAX_SLENDERNESS['tet']:g}; use mesh = 'hex' (the default, valid up to "
                  f"{MAX_SLENDERNESS['hex']:g})")
    elif length / side <= MAX_SLENDERNESS["hex"]:
        # within the slenderness range: the brick grid's eigensolver itself stalled (seen on
        # a 1 m link of 3.2 mm section under a 1 kg tip payload, square or not; Netgen's
        # tetrahedra solved it)
        advice = (f"the slenderness is within mesh = 'hex''s range (L / {name} <= "
                  f"{MAX_SLENDERNESS['hex']:g}), so it is this link's spectrum that the brick "
                  f"grid's eigensolver could not resolve; use CMSSettings.mesh = 'tet', or the "
                  f"'amm' and 'ancf' beam models, which have no such limit")
    else:
        advice = (f"valid range for mesh = 'hex' is L / {name} <= {MAX_SLENDERNESS['hex']:g} "
                  f"(LinkParams.length, or a thicker section); the 'amm' and 'ancf' beam "
                  f"models have no such limit")
    return (f"the cms model cannot solve this link: LinkParams.length / {name} = {length:g} m "
            f"/ {side:g} m = {length / side:.4g} ({why}); {advice}")
