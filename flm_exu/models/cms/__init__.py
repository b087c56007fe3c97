r"""Floating-frame Craig–Bampton model of the flexible link (``"cms"``).

The paper's "linear FEM" curve: linear elasticity of the link in a frame that turns with the
hub, reduced to a few modes, with the full inertia coupling of the floating frame.

Model
-----
- **Mesh.** A 3D solid of the link's real rectangular section, x along the link
  (0 ≤ x ≤ L), y the bending direction (``thickness``), z the rotation axis (``width``);
  by default a structured grid of 27-node (second-order) bricks, graded towards the clamped
  root (:mod:`flm_exu.models.cms.hexmesh`, numpy/scipy), or Netgen's 10-node tetrahedra imported with
  ``exudyn.FEM.FEMinterface.ImportMeshFromNGsolve`` (``CMSSettings.mesh = "tet"``, the
  independent cross-check). For a parameter set given by ``area``
  and ``second_moment`` the rectangle is :attr:`LinkParams.section_rectangle`, which has
  exactly that A and I, so mass and bending stiffness are those of ``params``.
- **Material.** Isotropic linear elastic with E, ρ from ``params`` and Poisson's ratio ν from
  :class:`CMSSettings` (``LinkParams`` has none). A free prismatic bar bends with E (not
  E/(1−ν²)); ν acts only at the clamped root face, which stops the anticlastic (Poisson)
  deformation over about one width and stiffens the link by ≈ 0.2 % in frequency for the
  paper's strip. ``poisson_ratio = 0`` removes that effect and makes the solid an
  Euler–Bernoulli beam to ≈ 0.02 %.
- **Payload.** The point mass ``payload_mass`` is lumped on the tip face (area weights, so at
  the face centre); its rotary inertia ``payload_inertia`` is added to the FE mass matrix as
  the rank-one term J_p g gᵀ, with g·u the face rotation about z measured by the area-weighted
  least-squares fit of the x-displacements. Both enter the FE mass matrix *before* the
  reduction, so the modes include them.
- **Reduction.** Hurty–Craig–Bampton with the root face as one rigid (RBE2) interface. Its
  6 static modes are the rigid-body modes and are left out (the floating frame carries them),
  so the basis is fixed-interface eigenmodes: the first ``n_modes`` that bend in the plane
  of motion (out-of-plane bending, torsion and extension modes of the solid are dropped,
  planar motion does not excite them). The floating frame *is* the rigid root face,
  clamped to the hub.
- **Body.** ``ObjectFFRFreducedOrder`` on a rigid-body node with Rxyz rotation coordinates;
  x, y, z, rot_x, rot_y of that node are fixed by coordinate constraints (planar motion),
  rot_z is the hub angle θ. The hub inertia, rotor, joint spring, bearing friction and
  damping, the motor torque and prescribed motions act on that rotation coordinate through
  the shared module :mod:`flm_exu.models.exudyn_adapter`, as for the ANCF model.
- **Damping.** ``stiffnessProportionalDamping`` β = :func:`flm_exu.models.beam_modes.
  kelvin_voigt_coefficient` on the modal coordinates: the same Kelvin–Voigt β as the other
  models, so mode i has ζᵢ = β ωᵢ / 2.

Accuracy (paper's Table I link; tests/test_cms.py has the full tables)
---------------------------------------------------------------------
Defaults (the brick grid, elements L/90 = 0.01 m long here, 6 modes, ν = 0.33):
hub frequencies +0.008 / +0.145 / +0.260 / +0.234 % above the beam's frequency equation, of
which the Poisson clamp is +0.009 / +0.134 / +0.236 / +0.205 % and the mesh +0.002 / +0.014 /
+0.033 / +0.048 %; with ν = 0 the solid is the beam to 0.02 % (Netgen's tetrahedra at
maxh 0.01 m: +0.012 / +0.19 / +0.35 / +0.32 %, their mesh part up to 0.1 %). Bang-bang
against the AMM (4 modes): hub angle 0.05 %, tip deflection 0.7 % of the peak (ζ₁ = 0.01,
dt = 1e-4 s; 0.03 % / 0.4 % at the default dt = 5e-4 s, where part of the two models'
time-step errors cancel; on the tetrahedra 0.07 / 0.9 and 0.04 / 0.6 %). Energy balance
residual, of the input work: 1.7e-6 at dt = 1e-4 s; at the default 5e-4 s 6.4e-6 (rigid
joint and ``paper_table1_full``: friction, joint spring, bearing).

The link's shape, sensors and linear plant
--------------------------------------------------------
All from linear maps of the modal coordinates, derived once per basis
(:func:`station_operator`, 2 ms; 0.1 ms a run to apply):

- ``result.stations`` / ``deflection``: ``CMSSettings.n_stations`` (21) stations; the
  neutral-axis (y = z = 0) value of a quadratic least-squares fit of the mode vectors' u_y over
  the nodes of a slab one mesh size either side of each station; 0 at the clamp (the root
  face), the tip-face centre at L (exactly ``tip_deflection``). Paper case against the AMM's
  8 hub modes: 0.44 % of the tip peak at the tip, less inward.
- ``root_strain`` (thickness/2) κ(0) with κ(0) = M(0)/EI, M(0) the moment the modes' elastic
  forces put on the clamp (−ω² of ``mXRefTildePsi``'s z row, :func:`_root_curvature`). The
  solid's own strain at the clamp is not used: the clamped root face stops the Poisson
  contraction and disturbs it over about a width. Quasi-static strain of a slow torque: the
  rigid-body inertial load's to 1.4e-5; against the AMM (8 modes) 1.0 % of the peak.
- ``tip_acceleration``: :func:`flm_exu.control.tip_normal_acceleration`, with θ̈ and q̈ the
  second-order central differences of the every-step rates (not the solver's accelerations,
  which oscillate after torque jumps with ρ∞ = 1) and ψ the tip face's rotation; against the
  AMM 3.5 % of the peak at the torque steps (where the differences spread the jump), 1.6 %
  elsewhere.
- :func:`linear_plant` for :func:`flm_exu.linearize`: Exudyn's ``ComputeLinearizedSystem`` of
  the assembled body at rest, the planar frame coordinates dropped, bearing damping added,
  friction left out (2-6 ms with a cached basis). Poles = :func:`natural_frequencies` to 3e-8;
  the endpoint channel's RHP zero 66.225 rad/s (Hermite beam 65.707: the solid's +0.8 %;
  66.224 on the tetrahedra).
- :func:`mode_shapes` for :func:`flm_exu.figures.plot_mode_shapes`.

Known limit
-----------
The reduced matrices of ``ObjectFFRFreducedOrder`` are constant: the model is geometrically
linear in the floating frame. It has the full inertial (centrifugal and Coriolis) coupling of
the floating frame, but no geometric (centrifugal) stiffening; for fast spin-ups it is softer
than the ANCF model, like the AMM with ``geometric_stiffening=False``. As the hub rate nears
the first clamped frequency (20.7 rad/s for the paper's link) the effective stiffness
K − θ̇² M̃ vanishes and the deflection diverges: such runs are reported as failed
(``CMSSettings.max_deflection``, checked by :func:`flm_exu.checks.validity.finalize` before the
Newton failure that the divergence causes), use the ``ancf`` model for them.

Slender links: the assembled stiffness matrix holds its entries to their rounding, which
moves a slender link's first frequencies by about ε (L/t)⁴ of themselves (L = 8 m, t = 3.2 mm:
+2 % clamped f1). On the brick grid the eigenpairs are refined with K applied from the
element strains (:func:`_clamped_eigensolution`), accurate up to L/t = 1e4
(:data:`MAX_SLENDERNESS`; Netgen's tetrahedra, assembled K only: 1e3); beyond, the link is
refused with a ValueError.

Mode cache
----------
A basis takes about half a second for the paper's link (the paper study's 12 bases: 8 grids
and 9 eigensolves, about 6 s of CPU; on Netgen's meshes 13 s, mostly meshing and import, see
:func:`_mesh_and_import`; the study runner can build them in a worker,
:func:`preparation`); the reduced body (``ObjectFFRFreducedOrderInterface``
data), the tip-face node list and weights and the clamped eigenvalues are kept in one ``.npz``
file per basis in ``CMSSettings.cache_dir``. Its name is a SHA-256 of everything that
determines the basis (geometry, E, ρ, ν, payload, mesh kind and size, element order,
n_modes, node type, cache format, flm_exu / exudyn / ngsolve versions). Files are written atomically
(temporary file + rename) with the permissions the umask gives. Nothing in them needs
unpickling: plain numeric and string arrays, sparse matrices as CSR parts, the rest as JSON;
they are read with ``allow_pickle=False`` and the reduced body is rebuilt from the arrays
(not with Exudyn's ``LoadFromFile``, which unpickles), so a file planted in the cache folder
cannot run code. On loading, the stored key, array shapes and a checksum of the arrays are
verified; a stale, damaged or pickle-bearing file is reported with a warning, rebuilt and
replaced, never used. A file that cannot be opened at all (another user's, on a shared
cache) is left alone and this user's basis is written beside it under a name of its own; a
cache folder that cannot be written keeps the basis in memory for the process, with a
warning. ngsolve is imported only when a basis has to be built on Netgen's mesh. Within one process a basis that was
verified (or written) is kept in memory (up to 8) and reused while its file is byte for byte
unchanged (a CRC of the file, ~1 ms, instead of ~20 ms to load, verify and rebuild the body).

Speed (paper case, 1 s bang-bang, cached basis, one core)
--------------------------------------------------------
Real-time factor (best of 3 on a quiet machine; a busy one gives up to 40 % less; run
benchmarks/bench_cms.py): default dt = 5e-4 s 16.5 (the former code at this step: 9.8);
dt = 1e-4 s 3.3 (former code, then the default: 2.1); dt = 1e-3 s 29 (former: 19). What a
step costs is Exudyn's Newton loop (FFRF mass matrix and right-hand side ≈ 75 % of the solve,
≈ 28 µs per step); what was cut around it:

- one recording path for every drive: C++ sensors written every step (tip marker,
  modal coordinates and rates, the drive train's), no Python in the time loop but the torque
  sample of the pre-step function; the every-step work integrals (input work, friction,
  bearing and structural dissipation) are the trapezoidal rule's discrete work, so the
  energy balance stays exact, and the energies are evaluated at the output times only, in
  numpy from the reduced matrices (:func:`_energies`, equal to Exudyn's own outputs to
  round-off, tests/test_cms.py), and so is the tip position (:func:`_tip_positions`, the
  tip-face marker's weighted sum applied to the modal coordinates: a marker sensor costs
  3-4 µs a step). It replaced a Python pre-step recorder of all coordinates (frictionless
  torque runs) and a Python energy sensor (friction, prescribed motion), with results equal
  to 1.4e-14; CPU time of a 1 s run (min of 5, 3 rounds): paper case 44 → 38.5 ms, at
  dt = 1e-4 s 199 → 184 ms, stick/slip friction 77.5 → 58 ms, spin-up 112 → 92 ms;
- the Newton relative tolerance is 1e-5 without friction (2.7 instead of 3.4 iterations per
  step, see :class:`CMSSettings`);
- the linear solver is EXUdense (≈ 20 coordinates with a dense FFRF block; −10 % against
  EigenSparse, identical results) up to 30 modes;
- the default step is 5e-4 s (accuracy table at :class:`CMSSettings`).

Cheaper still, not the default: fewer modes (at dt = 5e-4 s, 6 modes run 1.25× and 4 modes
1.6× as fast as 8, with tip errors of 0.40 % and 0.33 % against the 8-mode dt = 2.5e-5 s run;
their frequencies are in tests/test_cms.py), or dt = 1e-3 s (RTF ≈ 29, tip error 1.6 %).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
import json
import math
import os
import time
import warnings
import zlib
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ... import _checks as C, _oneoff
from ..._files import check_npz_sizes, default_cache_dir
from ..beam_modes import kelvin_voigt_coefficient
from ...drives import Drive
from ...params import LinkParams
from ...results import EnergyRecord, SimulationResult, save_npz_atomic
from ...checks.validity import ValidityLimits, finalize

__all__ = ["CMSSettings", "ModeBasis", "CacheWarning", "SettingsTypeError", "simulate",
           "natural_frequencies", "mode_basis", "cache_path", "default_cache_dir",
           "memory_estimate", "mode_shapes", "station_operator", "ShapeOperator",
           "linear_plant"]

#: version of the cache file layout and of the code that builds the basis; bump on changes
CACHE_FORMAT = 8   # 8: eigenpairs refined with the element-strain K product; 7: the brick grid
#: rotation parametrisation of the floating frame node (stored in the cached body)
NODE_TYPE = "NodeType.RotationRxyz"
_INTEGRATORS = ("generalized_alpha", "trapezoidal")
MESHES = ("hex", "tet")
#: up to this many modes the linear solver is EXUdense, above EigenSparse
_DENSE_MAX_MODES = 30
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
        least a quarter of the larger section side (the paper link's 0.01 m: 2.8k nodes, clamped f1 … f4 within 0.02 … 0.04 % of a 4×
        finer grid, the basis in about 0.6 s; Kane, Ryan & Banerjee's 8 m beam: 2.9k nodes,
        f1, f2 within 3e-5 of the beam's frequency equation); for ``"tet"`` L/90 at most
        0.55 of the width (two elements across it) unless the thickness is larger, within
        [s/4, s] (the paper link's 0.01 m: 3k nodes, frequencies within 0.005 % (f1) …
        0.10 % (f4) of a 0.0032 m mesh).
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
        ``stats["last_step"]`` and the message, :func:`flm_exu.models.exudyn_adapter.time_steps`). The
        light hub lets the torque steps excite the 35–116 Hz modes, and the trapezoidal period
        error then dominates. Paper case, 1 s bang-bang, error against dt = 2.5e-5 s in % of
        the peak:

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
        the run's force scale (:func:`flm_exu.models.exudyn_adapter.newton_absolute_tolerance`: the peak
        drive torque over L, at least 1e-6; with Coulomb friction a fixed 1e-6; paper case
        3.3e-4). Against 1e-6 on the paper case: 14 % fewer Newton iterations, histories
        within 1e-5 of their peaks.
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
        the run, 0 < value ≤ 10 (:func:`flm_exu.models.exudyn_adapter.phase_error`: the trapezoidal rule
        lengthens the period by (ω dt)²/12, and the lag grows while the mode rings); checked
        before anything is solved, with the largest valid dt in the message. The energy
        balance cannot see it (the trapezoidal rule conserves energy at any step). Default
        0.1; None switches the check off (also for a mode above the output's Nyquist
        frequency, whose phase the samples do not show).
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


# ------------------------------------------------------------------------------------------
# Mode basis: mesh, reduction, cache
# ------------------------------------------------------------------------------------------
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


@functools.lru_cache(maxsize=None)
def _version(name: str) -> str:
    # importlib.metadata scans the environment (~1 ms per call): once per process
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "-"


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


def basis_key_data(params: LinkParams, settings: CMSSettings) -> dict[str, Any]:
    """Everything that determines the mode basis (the cache key is its SHA-256)."""
    width, thickness = section(params)
    return {"cache_format": CACHE_FORMAT, "node_type": NODE_TYPE,
            "length": params.length, "width": width, "thickness": thickness,
            "youngs_modulus": params.youngs_modulus, "density": params.density,
            "poisson_ratio": settings.poisson_ratio,
            "payload_mass": params.payload_mass, "payload_inertia": params.payload_inertia,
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
    #: the largest clamped eigensolution computed so far for each payload (mass, inertia):
    #: (modes, eigenvalues) as :func:`_clamped_modes` returns them; a basis with fewer
    #: in-plane modes takes its first ones instead of solving again
    eigen: dict = field(default_factory=dict)
    #: K u from the elements' strains (:class:`flm_exu.models.cms.hexmesh.StiffnessOperator`, the brick
    #: grid), accurate where the assembled K's rounding is not (slender links); None for
    #: Netgen's mesh, whose element data stay inside Exudyn's import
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
    for name in ("n_modes", "payload_mass", "payload_inertia"):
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
    """Set the solid's mass matrix to its own plus the payload's mass and rotary inertia on
    the tip face (area-weighted)."""
    import scipy.sparse as sps

    fem, tip, weights, positions = solid.fem, solid.tip, solid.weights, solid.positions
    fem.massMatrix = solid.mass.copy()
    if params.payload_mass > 0:
        for node, w in zip(tip, weights):
            fem.AddNodeMass(int(node), params.payload_mass * w)
    if params.payload_inertia > 0:
        # the face's rotation about z: least-squares fit of u_x = -(y - y_c) phi over the face
        y = positions[tip, 1] - weights @ positions[tip, 1]
        g = -weights * y / float(weights @ y**2)
        dofs = 3 * tip
        n_dof = 3 * len(positions)
        rows, cols = np.meshgrid(dofs, dofs, indexing="ij")
        added = sps.csr_matrix((params.payload_inertia * np.outer(g, g).ravel(),
                                (rows.ravel(), cols.ravel())), shape=(n_dof, n_dof))
        fem.massMatrix = (sps.csr_matrix(fem.massMatrix) + added).tocsr()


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
    payload = (params.payload_mass, params.payload_inertia)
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


# ------------------------------------------------------------------------------------------
# The multibody system
# ------------------------------------------------------------------------------------------
@dataclass
class _Body:
    """Item numbers of the CMS body on its frame node."""

    body: int
    frame_node: int
    modal_node: int
    hub: int | None
    tip_marker: int
    constraints: list
    n_modes: int
    hub_inertia: float = 0.0


#: index of the hub rotation (rot_z) among the Rxyz frame node's 6 coordinates
HUB_COORDINATE = 5
#: mass of the hub's rigid body [kg] (only its inertia acts: the translations are fixed)
_HUB_MASS = 1e-3


def _add_body(mbs, ground, basis: ModeBasis, params: LinkParams, beta: float) -> _Body:
    """The reduced body with its frame clamped to the hub: planar, turning about z."""
    from exudyn.itemInterface import (CoordinateConstraint, MarkerNodeCoordinate,
                                      MarkerSuperElementPosition, ObjectRigidBody)
    from .. import exudyn_adapter as ex

    items = basis.interface.AddObjectFFRFreducedOrder(
        mbs, positionRef=[0.0, 0.0, 0.0], initialVelocity=[0.0, 0.0, 0.0],
        initialAngularVelocity=[0.0, 0.0, 0.0], massProportionalDamping=0.0,
        stiffnessProportionalDamping=float(beta), gravity=[0.0, 0.0, 0.0])
    body, frame, modal = (items["oFFRFreducedOrder"], items["nRigidBody"],
                          items["nGenericODE2"])
    # planar motion: x, y, z, rot_x, rot_y of the frame node fixed; rot_z is the hub angle
    constraints = []
    for i in range(HUB_COORDINATE):
        marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=frame, coordinate=i))
        constraints.append(mbs.AddObject(CoordinateConstraint(
            markerNumbers=[ground.coordinate_marker, marker])))
    inertia = ex.hub_body_inertia(params)
    hub = None
    if inertia > 0:
        # the hub is a rigid body on the same node: its inertia adds to the frame's
        # (the mass only acts on constrained translations)
        hub = mbs.AddObject(ObjectRigidBody(nodeNumber=frame, mass=_HUB_MASS,
                                            inertia=[inertia, inertia, inertia, 0.0, 0.0, 0.0]))
    tip = mbs.AddMarker(MarkerSuperElementPosition(
        bodyNumber=body, meshNodeNumbers=[int(i) for i in basis.tip_nodes],
        weightingFactors=[float(w) for w in basis.tip_weights]))
    return _Body(body=body, frame_node=frame, modal_node=modal, hub=hub, tip_marker=tip,
                 constraints=constraints, n_modes=int(basis.interface.nModes),
                 hub_inertia=float(inertia))


def _first_in_plane(basis: ModeBasis) -> float:
    f = basis.clamped_frequencies[basis.in_plane]
    return float(f[0]) if f.size else float(basis.clamped_frequencies[0])



def _tip_positions(basis: ModeBasis, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Global position of the tip-face centre (rows, 3) [m]: what the tip marker
    (``MarkerSuperElementPosition``, the area-weighted mean of the face's mesh nodes) gives.

    Node i is at A(θ)(x̄ᵢ + Ψᵢ q) (the frame's origin is fixed at the pivot and only its z
    rotation is free, A = R_z(θ)), so the weighted mean is A(θ)(x̄_w + Ψ_w q) with the weighted
    reference position and mode rows of the face (checked against the marker to round-off,
    tests/test_cms.py).
    """
    interface, nodes, w = basis.interface, basis.tip_nodes, basis.tip_weights
    rows = (3 * np.asarray(nodes)[:, None] + np.arange(3)).ravel()
    x_ref = np.asarray(interface.xRef)[rows].reshape(-1, 3)
    modes = np.asarray(interface.modeBasis)[rows].reshape(len(nodes), 3, -1)
    local = w @ x_ref + q @ np.einsum("i,ijk->jk", w, modes).T
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1],
                     local[:, 2]], axis=1)


# ------------------------------------------------------------------------------------------
# The link's shape and the sensors from the modal coordinates
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ShapeOperator:
    """Linear maps from the modal coordinates q (m,) to the link's shape and sensors, derived
    once per basis from its FE mode vectors (:func:`station_operator`).

    Attributes
    ----------
    stations : ndarray (n_x,)
        Positions along the link [m].
    deflection : ndarray (n_x, m)
        Neutral-axis transverse deflection per unit modal coordinate [m]: v(x_k) =
        ``deflection[k] @ q + offset[k]``.
    offset : ndarray (n_x,)
        Reference-position offset: 0, except at the tip station, where it is the tip face's
        weighted mean reference y (≈ 1e-19 m) so that the last column equals
        ``tip_deflection`` to round-off.
    tip : ndarray (m,)
        Tip deflection per unit q: the tip-face centre, area-weighted (as ``tip_deflection``).
    tip_slope : ndarray (m,)
        Tip-face rotation about z per unit q [rad]: the area-weighted least-squares fit of
        u_x = −(y − y_c) ψ over the face (ψ = v'(L) of the beam).
    curvature : ndarray (m,)
        Beam curvature at the clamp κ(0) = M(0)/EI per unit q [1/m], from the root moment
        (:func:`_root_curvature`).
    """

    stations: np.ndarray
    deflection: np.ndarray
    offset: np.ndarray
    tip: np.ndarray
    tip_slope: np.ndarray
    curvature: np.ndarray


#: station operators of this process, by (basis key, mesh size, stations): (the reduced body
#: they were derived from, the operator); most recent last
_OPERATORS: dict = {}
_OPERATORS_MAX = 16


def _section_value_weights(positions: np.ndarray, x_k: float, half_width: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Nodes of the slab |x − x_k| ≤ half_width and the weights w of the least-squares value
    at (x_k, 0, 0) of u ≈ c₀ + c₁ dx + c₂ dx² + c₃ y + c₄ z + c₅ y² + c₆ z²: c₀ = w · u.

    The linear and quadratic terms in y, z take out the section's Poisson (anticlastic) and
    any torsion-like variation, so c₀ is the value on the neutral axis; dx, dx² the slope and
    curvature across the slab. A term is used only where the slab's nodes resolve it (three
    distinct coordinates for a square, two for a linear term): 8-node bricks have two node
    planes across the thickness (y² dropped: c₀ is the mean of the two faces, the exact
    mid-plane value of the elements' linear variation) and a slab of one element length
    may hold two node planes along x (dx² dropped).
    """
    x = positions[:, 0]
    for grow in (1.0, 1.5, 2.0, 3.0, 5.0):        # a slab with too few nodes is widened
        sel = np.flatnonzero(np.abs(x - x_k) <= grow * half_width)
        dx, y, z = x[sel] - x_k, positions[sel, 1], positions[sel, 2]
        columns = [np.ones_like(dx)]
        for values in (dx, y, z):
            levels = len(np.unique(np.round(values, 12)))
            if levels >= 2:
                columns.append(values)
            if levels >= 3:
                columns.append(values**2)
        A = np.column_stack(columns)
        if len(sel) >= 3 * A.shape[1] and np.linalg.matrix_rank(A) == A.shape[1]:
            return sel, np.linalg.pinv(A)[0]
    raise RuntimeError(f"no usable mesh slab at x = {x_k:g} m")  # pragma: no cover


def _root_curvature(basis: ModeBasis, params: LinkParams) -> np.ndarray:
    r"""Beam curvature at the clamp of each mode, κᵢ = Mᵢ/EI [1/m per unit modal coordinate],
    from the bending moment Mᵢ the mode's elastic forces put on the clamp.

    The solid's own strain at the clamp is not the beam's: the clamped root face stops the
    section's Poisson contraction, which disturbs the strain there over about one width. The
    root moment is free of that: the elastic forces of mode i on the free nodes are
    K Ψᵢ = ωᵢ² M Ψᵢ (the clamped eigenproblem), and the clamp holds their moment about z, so

        Mᵢ = −ωᵢ² (x̄̃ᵀ M Ψᵢ)_z = −ωᵢ² ``mXRefTildePsi[2, i]``,

    exact statics of the FE model (the payload's mass and rotary inertia are in M), one
    number per mode from the reduced body. For a beam mode this is EI vᵢ''(0) exactly (the
    AMM's definition). Checked (tests/test_cms_features.py): the quasi-static strain of a
    slow torque is the rigid-body inertial load's to 2e-5 (Table I, 50 g payload, 12 modes);
    a fit of the neutral-axis deflection away from the root by the clamped Euler–Bernoulli
    solution (:func:`_root_curvature_fit`) gives 0.7 % less for mode 1 with ν = 0.33 (the
    Poisson clamp stiffens the root: the far field looks clamped a little further out) and
    the same to 4e-5 with ν = 0.
    """
    omega2 = (2 * np.pi * np.asarray(basis.clamped_frequencies)) ** 2
    moment = -omega2 * np.asarray(basis.interface.mXRefTildePsi)[2]
    return moment / params.bending_stiffness


def _root_curvature_fit(basis: ModeBasis, params: LinkParams, clamped: bool = True
                        ) -> np.ndarray:
    r"""v''(0) of each mode from its neutral-axis deflection away from the clamp [1/m per unit q]
    (an independent check of :func:`_root_curvature`).

    u_y of every mesh node with 2 w ≤ x ≤ L − w (w the larger section side) is fitted (least
    squares) by the Euler–Bernoulli solution of the mode, β⁴ = ω² ρA/EI with ω its clamped
    frequency, in a basis that stays well conditioned at large βL: with ``clamped``, the one
    that satisfies v(0) = v'(0) = 0,
    v = a (e^{−βx} − cos βx + sin βx) + b (e^{−β(L−x)} − e^{−βL}(cos βx + sin βx)),
    v''(0) = 2β²(a + b e^{−βL}); else all four, c₁ cos βx + c₂ sin βx + c₃ e^{−βx} +
    c₄ e^{−β(L−x)}, v''(0) = β²(−c₁ + c₃ + c₄ e^{−βL}).
    """
    L = params.length
    positions = np.asarray(basis.interface.xRef).reshape(-1, 3)
    x = positions[:, 0]
    side = max(section(params))
    sel = (x >= 2.0 * side) & (x <= L - side)
    xx = x[sel]
    uy = np.asarray(basis.interface.modeBasis)[1::3][sel]
    omega = 2 * np.pi * np.asarray(basis.clamped_frequencies)
    betas = (omega**2 * params.mass_per_length / params.bending_stiffness) ** 0.25
    out = np.zeros(len(betas))
    for i, beta in enumerate(betas):
        far = math.exp(-beta * L)
        if clamped:
            f1 = np.exp(-beta * xx) - np.cos(beta * xx) + np.sin(beta * xx)
            f2 = np.exp(-beta * (L - xx)) - far * (np.cos(beta * xx) + np.sin(beta * xx))
            (a, b), *_ = np.linalg.lstsq(np.column_stack([f1, f2]), uy[:, i], rcond=None)
            out[i] = 2.0 * beta**2 * (a + b * far)
        else:
            A = np.column_stack([np.cos(beta * xx), np.sin(beta * xx), np.exp(-beta * xx),
                                 np.exp(-beta * (L - xx))])
            c, *_ = np.linalg.lstsq(A, uy[:, i], rcond=None)
            out[i] = beta**2 * (-c[0] + c[2] + c[3] * far)
    return out


def station_operator(basis: ModeBasis, params: LinkParams, settings: CMSSettings,
                     stations=None) -> ShapeOperator:
    """The maps from modal coordinates to the link's shape and sensors (once per basis).

    Parameters
    ----------
    basis : ModeBasis
    params : LinkParams
    settings : CMSSettings
        ``n_stations`` (when ``stations`` is None) and the mesh size (the slab width).
    stations : array_like, optional
        Positions along the link [m], in [0, L]; default
        ``default_stations(L, settings.n_stations)``.

    Returns
    -------
    ShapeOperator

    Notes
    -----
    Station 0 (the clamp, x = 0) is the root face, which the fixed-interface modes do not
    move: its row is 0. Station L is the tip face's area-weighted centre, the same point
    (and the same weighted sum) as ``tip_deflection``. Every station in between is the
    neutral-axis value (y = z = 0) of a least-squares fit of the mode vectors' u_y over the
    nodes of the slab |x − x_k| ≤ h (h the mesh size; quadratic in x, y and z,
    :func:`_section_value_weights`): a cross-section's nodes interpolated on its centroid.
    """
    from ...results import default_stations

    L = params.length
    stations = (default_stations(L, settings.n_stations) if stations is None
                else np.asarray(stations, dtype=float))
    h = settings.resolved_mesh_size(params)
    # the key names the basis, but the signs of its mode vectors are those of one eigensolve:
    # an entry is used only for the very interface it was derived from
    key = (basis.key, h, stations.tobytes())
    entry = _OPERATORS.pop(key, None)
    found = entry[1] if entry is not None and entry[0] is basis.interface else None
    if found is None:
        interface = basis.interface
        positions = np.asarray(interface.xRef).reshape(-1, 3)
        modes = np.asarray(interface.modeBasis)
        uy, ux = modes[1::3], modes[0::3]
        m = modes.shape[1]
        tip_nodes, w = np.asarray(basis.tip_nodes), np.asarray(basis.tip_weights)
        tip = w @ uy[tip_nodes]
        y = positions[tip_nodes, 1] - w @ positions[tip_nodes, 1]
        g = -w * y / float(w @ y**2)
        rows, offset = np.zeros((len(stations), m)), np.zeros(len(stations))
        for k, x_k in enumerate(stations):
            if x_k <= 1e-12 * L:
                continue                                  # the clamped root face
            if x_k >= L * (1 - 1e-12):
                rows[k], offset[k] = tip, w @ positions[tip_nodes, 1]
                continue
            sel, weights = _section_value_weights(positions, float(x_k), h)
            rows[k] = weights @ uy[sel]
        found = ShapeOperator(stations=stations, deflection=rows, offset=offset, tip=tip,
                              tip_slope=g @ ux[tip_nodes],
                              curvature=_root_curvature(basis, params))
    _OPERATORS[key] = (basis.interface, found)
    while len(_OPERATORS) > _OPERATORS_MAX:
        del _OPERATORS[next(iter(_OPERATORS))]
    return found


def _time_derivative(values: np.ndarray, dt) -> np.ndarray:
    """d/dt of every-step histories (rows = steps): second-order central differences inside,
    second-order one-sided at the ends (first order with 2 rows, 0 with 1); ``dt`` the step
    [s] or the rows' times (a last, shorter step)."""
    if len(values) < 2:
        return np.zeros_like(values)
    return np.gradient(values, dt, axis=0, edge_order=2 if len(values) > 2 else 1)


def _energies(b: "_Body", interface, q: np.ndarray, qt: np.ndarray,
              frame_velocity: np.ndarray) -> np.ndarray:
    """Kinetic energy of the body, its strain energy and the hub's kinetic energy at the
    given states, as columns (rows, 3).

    ``q``, ``qt`` (rows, m) modal coordinates and rates, ``frame_velocity`` (rows, 6) the frame
    node's velocities (translations, then the Rxyz angle rates; the hub rate is the last).
    What Exudyn's ``KineticEnergy`` / ``PotentialEnergy`` outputs of the two objects give,
    evaluated on all rows at once (checked against them to 1e-12, tests/test_cms.py):
    the floating body in its frame, r = x̄ + Ψq, v = ω × r + Ψq̇ with ω = θ̇ e_z (rot_x, rot_y
    and the translations are fixed), T = ½ θ̇² J(q) − θ̇ c(q)·q̇ + ½ q̇ᵀ M_ΨΨ q̇ with
    J(q) = Θ̄_zz + 2 q·(x̄̃ᵀMΨ̃)_z + qᵀ(Ψ̃ᵀMΨ̃)_zz q and c(q) = (x̄̃ᵀMΨ)_z + qᵀ(Ψ̃ᵀMΨ)_z, from the
    reduced matrices of ``ObjectFFRFreducedOrderInterface``; strain energy ½ qᵀ K q; hub
    ½ (m |v|² + J_h |ψ̇|²) (isotropic J_h).
    """
    rate = frame_velocity[:, HUB_COORDINATE]
    a = np.asarray(interface.mXRefTildePsiTilde)[2, 2::3]
    bb = np.asarray(interface.mPsiTildePsiTilde)[2::3, 2::3]
    inertia = (float(np.asarray(interface.inertiaLocal)[2, 2]) + 2.0 * q @ a
               + np.einsum("ij,jk,ik->i", q, bb, q))
    coupling = np.asarray(interface.mXRefTildePsi)[2] + q @ np.asarray(interface.mPsiTildePsi)[2::3]
    out = np.zeros((len(q), 3))
    out[:, 0] = (0.5 * rate**2 * inertia - rate * np.sum(coupling * qt, axis=1)
                 + 0.5 * np.einsum("ij,jk,ik->i", qt, np.asarray(interface.massMatrixReduced),
                                   qt))
    out[:, 1] = 0.5 * np.einsum("ij,jk,ik->i", q, np.asarray(interface.stiffnessMatrixReduced),
                                q)
    if b.hub is not None:
        v = frame_velocity
        out[:, 2] = 0.5 * (_HUB_MASS * np.sum(v[:, :3]**2, axis=1)
                           + b.hub_inertia * np.sum(v[:, 3:]**2, axis=1))
    return out


@dataclass
class CMSModel:
    """An assembled CMS system and its parts (from :func:`build_model`)."""

    SC: Any
    mbs: Any
    basis: ModeBasis
    body: _Body
    drive: Any              # flm_exu.models.exudyn_adapter.DriveParts
    beta: float
    sensors: dict


def build_model(params: LinkParams, settings: CMSSettings, drive: Drive,
                basis: ModeBasis | None = None) -> CMSModel:
    """Build and assemble the Exudyn system of a run (what :func:`simulate` solves).

    Recording: C++ sensors only, written every step (the modal coordinates and rates, and
    the drive train's sensors from :func:`flm_exu.models.exudyn_adapter.add_drive`); the tip position and
    the energies follow in numpy (:func:`_tip_positions`, :func:`_energies`). A sensor on the
    tip-face marker would cost 3-4 µs a step (a weighted sum over the face's nodes), 15-20 %
    of a step at dt = 1e-4 s; the same sum on the modal coordinates afterwards costs nothing.
    The work integrals (input, bearing, friction, structural damping) need every step: the
    trapezoidal rule balances the discrete work Σ ½(F_k + F_{k+1})(q_{k+1} − q_k) exactly.
    """
    from exudyn.itemInterface import SensorNode
    from .. import exudyn_adapter as ex

    basis = basis if basis is not None else mode_basis(params, settings)
    beta = kelvin_voigt_coefficient(params)
    SC, mbs, ground = ex.new_system()
    b = _add_body(mbs, ground, basis, params, beta)
    readers = (_feedback_readers(b, basis, params, settings)
               if drive is not None and drive.feedback else None)
    parts = ex.add_drive(mbs, ground, b.frame_node, HUB_COORDINATE, params, drive, settings.dt,
                         readers=readers, owner="CMSSettings.dt")
    sensors = {}
    for name, kind in (("q", ex.OV.Coordinates), ("q_t", ex.OV.Coordinates_t)):
        sensors[name] = mbs.AddSensor(SensorNode(nodeNumber=b.modal_node, storeInternal=True,
                                                 outputVariableType=kind))
    mbs.Assemble()
    return CMSModel(SC=SC, mbs=mbs, basis=basis, body=b, drive=parts, beta=beta,
                    sensors=sensors)


def _feedback_readers(b: _Body, basis: ModeBasis, params: LinkParams,
                      settings: CMSSettings) -> dict:
    """The link's outputs for a :class:`~flm_exu.drives.Feedback` drive, read from the current
    state with the maps of :func:`station_operator` (hub angle, rate and endpoint come from
    :func:`flm_exu.models.exudyn_adapter.feedback_readers`):

    - ``tip_deflection``: the tip row on q (+ the face's reference offset), as the result's;
    - ``root_strain``: (thickness/2) κ(0) · q, as the result's;
    - ``tip_acceleration``: :func:`flm_exu.control.tip_normal_acceleration` with the solver's
      accelerations θ̈, q̈ at the sample instant (those solved with the torque held before;
      the result's own history uses differences of the rates instead, see :func:`_sensors`).
    """
    from .. import exudyn_adapter as ex
    from ...control import tip_normal_acceleration

    shape = station_operator(basis, params, settings)
    OV, node, frame, c = ex.OV, b.modal_node, b.frame_node, HUB_COORDINATE
    tip, slope, offset = shape.tip, shape.tip_slope, float(shape.offset[-1])
    strain = 0.5 * params.thickness * shape.curvature
    L = params.length

    def modal(mbs, kind):
        return np.asarray(mbs.GetNodeOutput(node, kind), dtype=float)

    def tip_deflection(mbs):
        return float(modal(mbs, OV.Coordinates) @ tip) + offset

    def root_strain(mbs):
        return float(modal(mbs, OV.Coordinates) @ strain)

    def tip_acceleration(mbs):
        q = modal(mbs, OV.Coordinates)
        rate = mbs.GetNodeOutput(frame, OV.Coordinates_t)[c]
        acc = mbs.GetNodeOutput(frame, OV.Coordinates_tt)[c]
        return float(tip_normal_acceleration(L, rate, acc, q @ tip + offset,
                                             modal(mbs, OV.Coordinates_t) @ tip,
                                             modal(mbs, OV.Coordinates_tt) @ tip, q @ slope))

    return {"tip_deflection": tip_deflection, "tip_acceleration": tip_acceleration,
            "root_strain": root_strain}


def run_model(model: CMSModel, params: LinkParams, settings: CMSSettings, drive: Drive,
              t_end: float):
    """Solve a model from :func:`build_model` to ``t_end``.

    Returns the :class:`flm_exu.models.exudyn_adapter.RunStatus` (its ``stats`` with the Newton tolerances
    used) and the number of valid step rows (all steps + 1, or the rows stored before a
    solver failure).
    """
    from .. import exudyn_adapter as ex

    dt = settings.dt
    rtol = settings.newton_relative_tolerance(params)
    atol = settings.newton_absolute_tolerance(params, drive, t_end)
    sim, solver_type = ex.solver_settings(
        dt, t_end, integrator=settings.integrator,
        spectral_radius=settings.spectral_radius,
        relative_tolerance=rtol, absolute_tolerance=atol,
        modified_newton=settings.newton == "modified",
        # 6 + n_modes + (rotor, tie) + 5-6 constraint coordinates: with the dense FFRF
        # block, EXUdense is faster (paper case: -10 % solve time, identical results)
        sparse=settings.n_modes > _DENSE_MAX_MODES)
    status = ex.run_dynamic(model.mbs, sim, solver_type, owner="CMSSettings",
                            drive_parts=model.drive, dt=dt)
    status.stats = dict(status.stats, relative_tolerance=rtol, absolute_tolerance=atol)
    whole, last = ex.time_steps(dt, t_end)          # a t_end off the grid: one shorter step
    rows = whole + (2 if last else 1)
    if not status.ok:   # keep the valid part of the run: the rows stored before it
        rows = max(1, ex.stored_rows(model.mbs, [*model.sensors.values(),
                                                 *model.drive.sensors.values()]))
    return status, rows


def _output_rows(rows: int, settings: CMSSettings, complete: bool) -> np.ndarray:
    """Step rows on the output grid (and the last step of a complete run)."""
    every = (1 if settings.output_step is None
             else max(1, int(round(settings.output_step / settings.dt))))
    pick = np.arange(0, rows, every)
    return np.append(pick, rows - 1) if complete and pick[-1] != rows - 1 else pick


def _collect(model: CMSModel, params: LinkParams, settings: CMSSettings, drive: Drive,
             status, rows: int, t_end: float | None = None) -> SimulationResult:
    """The result from the first ``rows`` stored sensor rows (steps + 1 for a full run; its
    last row at t_end, after a shorter step where t_end is off the grid; None: on it)."""
    from .. import exudyn_adapter as ex

    mbs, b, S, basis = model.mbs, model.body, model.sensors, model.basis
    t_end = (rows - 1) * settings.dt if t_end is None else t_end
    times = ex.step_times(settings.dt, t_end, rows)
    # a last shorter step: differences on the actual times (numpy's non-uniform formula)
    spacing = settings.dt if not ex.time_steps(settings.dt, t_end)[1] else times
    hist = ex.drive_histories(mbs, model.drive, rows)
    q_all = ex.sensor_data(mbs, S["q"], None, rows)
    qt_all = ex.sensor_data(mbs, S["q_t"], None, rows)
    # structural damping: work of the modal damping forces beta K q_dot, trapezoidal in q
    damping_force = model.beta * qt_all @ basis.interface.stiffnessMatrixReduced
    structural = np.concatenate([[0.0], np.cumsum(
        0.5 * np.sum((damping_force[1:] + damping_force[:-1]) * np.diff(q_all, axis=0),
                     axis=1))])
    pick = _output_rows(rows, settings, status.ok)
    # accelerations for the tip accelerometer: differences of the every-step rates
    # (second-order central; see _sensors)
    qtt = _time_derivative(qt_all, spacing)[pick]
    hub_acceleration = _time_derivative(hist["hub_rate"], spacing)[pick]
    hist = {k: v[pick] for k, v in hist.items()}
    q, qt = q_all[pick], qt_all[pick]
    theta = hist["hub_angle"]
    tip = _tip_positions(basis, q, theta)
    frame_velocity = ex.sensor_data(mbs, model.drive.sensors["hub_t"], None, rows)[pick]
    en = _energies(b, basis.interface, q, qt, frame_velocity)
    deflection = -np.sin(theta) * tip[:, 0] + np.cos(theta) * tip[:, 1]   # frame origin: pivot
    energy = EnergyRecord(kinetic=en[:, 0] + en[:, 2] + hist["rotor_kinetic"], strain=en[:, 1],
                          joint=hist["joint_energy"],
                          dissipated=(hist["friction_dissipated"] + hist["bearing_dissipated"]
                                      + structural[pick]),
                          input_work=hist["input_work"])
    stats = dict(status.stats, dt=settings.dt, basis_source=basis.source,
                 basis_time=basis.build_time,
                 mesh_nodes=basis.n_nodes, n_modes=settings.n_modes,
                 kelvin_voigt_beta=model.beta, solve_time=status.wall_time)
    shape = station_operator(basis, params, settings)
    sensors = _sensors(shape, params, q, qt, qtt, hist["hub_rate"], hub_acceleration)
    message = status.message
    if basis.source == "built":
        message += f"; mode basis built in {basis.build_time:.2f} s"
    return SimulationResult(
        model="cms", t=times[pick], hub_angle=theta, hub_rate=hist["hub_rate"],
        rotor_angle=hist["rotor_angle"], tip_deflection=deflection,
        tip_position=tip[:, :2], hub_torque=hist["hub_torque"], energy=energy,
        success=status.ok, message=message, params=params, settings=settings,
        drive=drive.to_dict(), stats=stats, stations=shape.stations,
        deflection=q @ shape.deflection.T + shape.offset, **sensors,
        extra={"modal_coordinates": q, "tip_z": tip[:, 2],
               "applied_torque": hist["applied_torque"],
               "friction_torque": hist["friction_torque"]})


def _sensors(shape: ShapeOperator, params: LinkParams, q, qt, qtt, hub_rate,
             hub_acceleration) -> dict:
    """``root_strain`` and ``tip_acceleration`` (:data:`flm_exu.outputs.OUTPUTS`) of the rows.

    - root strain (thickness/2) κ(0), κ = ``shape.curvature`` · q = M(0)/EI the beam
      curvature of the moment at the clamp (:func:`_root_curvature`): the axial strain of the
      −y (trailing) surface, + in tension;
    - tip acceleration: :func:`flm_exu.control.tip_normal_acceleration` with v, v̇, v̈ the tip
      row applied to q, q̇, q̈, ψ the tip face's rotation, θ̇ recorded; θ̈ and q̈ are the
      second-order central differences of the every-step rates θ̇, q̇ (error O(dt²) where the
      motion is smooth; across a torque step the difference is the step's mean, so a jump of
      the acceleration is spread over two steps). Not the solver's accelerations: with
      ρ∞ = 1 (the trapezoidal rule) those keep an undamped step-to-step oscillation after
      every torque jump.
    """
    from ...control import tip_normal_acceleration

    tip_offset = shape.offset[-1] if shape.stations[-1] >= params.length * (1 - 1e-12) else 0.0
    return {"root_strain": 0.5 * params.thickness * (q @ shape.curvature),
            "tip_acceleration": tip_normal_acceleration(
                params.length, hub_rate, hub_acceleration, q @ shape.tip + tip_offset,
                qt @ shape.tip, qtt @ shape.tip, q @ shape.tip_slope)}


def simulate(params: LinkParams, drive: Drive, t_end: float,
             settings: CMSSettings | None = None) -> SimulationResult:
    """Simulate the CMS model from rest (use :func:`flm_exu.simulate` as the entry point).

    Parameters
    ----------
    params : LinkParams
        The physical system.
    drive : Drive
        Motor torque or prescribed hub motion; a motion's breakpoints must lie on the step
        grid.
    t_end : float
        End time [s], > 0; a t_end off the step grid ends with one shorter step
        (``CMSSettings.dt``). The result's last time is t_end.
    settings : CMSSettings, optional

    Returns
    -------
    SimulationResult
        ``extra`` holds the modal coordinates ``modal_coordinates`` (N, n_modes), the
        out-of-plane tip displacement ``tip_z`` [m], the applied (motor) torque and the
        friction torque [N m]; ``stats`` the solver counters and how the basis was obtained
        (``basis_source`` "built"/"cache", ``basis_time`` [s], ``mesh_nodes``). A solver
        failure, a tip deflection beyond ``settings.max_deflection`` of L, an estimated
        stiffening error beyond ``settings.max_stiffening_error`` or an energy residual beyond
        ``settings.max_energy_residual`` gives ``success=False``, a message saying what left
        the range (the range first: a diverging run is reported for leaving it, not for the
        Newton failure that follows) and which setting to change, and the finite, valid part
        of the run before it (:func:`flm_exu.checks.validity.finalize`).
    """
    from .. import exudyn_adapter as ex
    from ...checks import stiffening

    settings = settings or CMSSettings()
    start, one_off = time.perf_counter(), _oneoff.mark()
    ex.check_time_step("CMSSettings.dt", settings.dt, drive, t_end,
                       phase=ex.phase_check(params, drive, settings.dt, t_end,
                                            settings.output_step, settings.max_phase_error,
                                            "CMSSettings.max_phase_error"))
    model = build_model(params, settings, drive)
    status, rows = run_model(model, params, settings, drive, t_end)
    result = _collect(model, params, settings, drive, status, rows, t_end)
    # under feedback the stiffening companions replay the torque this run applied
    replay = (ex.applied_torque_table(model.mbs, model.drive,
                                      ex.step_times(settings.dt, t_end, rows))
              if drive.feedback else None)
    companion_drive = stiffening.replayed_drive(drive, *(replay or (None, None)))
    result = finalize(result, _validity_limits(settings, model.basis, result.hub_rate, params,
                                               companion_drive, t_end))
    result.wall_time = time.perf_counter() - start       # the checks included (as amm, ancf)
    # one-off: a basis built for this run (mode_basis counts it), first imports, numba
    return _oneoff.split(result, one_off)


def _validity_limits(settings: CMSSettings, basis: ModeBasis, hub_rate, params: LinkParams,
                     drive: Drive, t_end: float) -> ValidityLimits:
    """The model's validity range, with advice that names this run's hub rate."""
    from ...checks import stiffening

    def stiffening_estimate(t, tip, threshold):
        return stiffening.estimate(params, drive, t_end, t, threshold=threshold)

    rate = np.abs(np.asarray(hub_rate, dtype=float))
    rate = rate[np.isfinite(rate)]
    omega_c = 2 * np.pi * _first_in_plane(basis)
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual, owner="CMSSettings",
        range_advice=(f"the floating-frame body has constant reduced matrices (no geometric "
                      f"stiffening) and softens as the hub rate (max "
                      f"{float(np.max(rate, initial=0.0)):.3g} rad/s) approaches the first "
                      f"clamped frequency {omega_c:.3g} rad/s. Use the 'ancf' model or a "
                      f"gentler drive (raise CMSSettings.max_deflection only to accept the "
                      f"linear result)"),
        residual_advice=("reduce CMSSettings.dt, use spectral_radius=1 or "
                         "integrator='trapezoidal', or raise n_modes"),
        divergence_advice=("reduce CMSSettings.dt or use full Newton (newton='full'); a "
                           "diverging floating-frame body has usually left its range first "
                           "(max_deflection)"),
        max_stiffening_error=settings.max_stiffening_error,
        stiffening_estimate=stiffening_estimate,
        stiffening_advice=("the floating-frame body has constant reduced matrices; use the "
                           "'ancf' model (geometrically exact) for this tip history, or set "
                           "CMSSettings.max_stiffening_error=None to accept the linear result "
                           "(hub angles stay accurate)"))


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
    ex.add_drive(mbs, ground, b.frame_node, HUB_COORDINATE, params, None, settings.dt,
                 linear=True)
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
    :func:`flm_exu.figures.mode_shapes` / ``plot_mode_shapes``.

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
    if isinstance(settings, dict):
        settings = CMSSettings(**settings)
    freqs, hub, modal, basis, settings = _rest_modes(params, n, settings)
    shape = station_operator(basis, params, settings, stations)
    return freqs, hub, modal @ shape.deflection.T


def linear_plant(params: LinkParams, settings: CMSSettings | None = None):
    """The CMS model linearised about rest, for :func:`flm_exu.linearize`.

    The assembled system of a run (reduced body with its stiffness-proportional β, hub and
    the rotor G²I_r in the hub body or, with a joint spring, on its own node; bearing damping
    G² c_b on the drive coordinate; payload in the basis; ``add_drive(plant=True)``) is
    linearised by Exudyn's ``ComputeLinearizedSystem`` at rest
    (:func:`flm_exu.models.exudyn_adapter.linear_system`; zero coordinates and velocities: the centrifugal
    and Coriolis terms vanish). The 5 planar constraints fix the frame node's x, y, z, rot_x,
    rot_y: they are eliminated by dropping those coordinates (the null space of coordinate
    constraints), leaving q = [φ (rotor, joint spring only), θ, q₁ … q_m].
    **Coulomb friction is left out** (no linearisation at rest). K from Exudyn's numerical
    Jacobian is symmetrised (its asymmetry is differentiation noise, 1e-10 of its largest
    entry). Outputs (:data:`flm_exu.outputs.OUTPUTS`): the tip deflection and the tip slope
    of :func:`station_operator`, the root strain (thickness/2) κ(0) from its beam-curvature
    moment (:func:`_root_curvature`), the endpoint L θ + v(L), the tip acceleration L θ̈ + v̈(L).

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
    from ...control import SecondOrderPlant

    settings = settings or CMSSettings()
    basis = mode_basis(params, settings)
    beta = kelvin_voigt_coefficient(params)
    SC, mbs, ground = ex.new_system()
    b = _add_body(mbs, ground, basis, params, beta)
    parts = ex.add_drive(mbs, ground, b.frame_node, HUB_COORDINATE, params, None, settings.dt,
                         plant=True)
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
    endpoint = params.length * theta + tip
    outputs = {"hub_angle": (theta, zero, zero), "hub_rate": (zero, theta, zero),
               "tip_deflection": (tip, zero, zero), "endpoint": (endpoint, zero, zero),
               "tip_acceleration": (zero, zero, endpoint), "root_strain": (strain, zero, zero)}
    return SecondOrderPlant(mass=0.5 * (M + M.T), damping=D, stiffness=K, input=u,
                            outputs=outputs, coordinates=tuple(names), model="cms",
                            notes=f"cms, {m} Craig-Bampton modes, {basis.n_nodes} nodes, about "
                                  f"rest, friction left out")


#: what the registry's memory refusal advises (Exudyn keeps every step's sensor rows until
#: the run ends, whatever the output step)
MEMORY_ADVICE = ("shorten t_end or enlarge dt (Exudyn keeps every step until the run ends: "
                 "a coarser output step does not help)")


def memory_estimate(params: LinkParams, drive: Drive, t_end: float,
                    settings: CMSSettings | dict | None = None) -> int:
    """Peak memory of the time histories of a run [bytes], without building anything.

    Every run writes its sensors (tip, modal coordinates and rates, drive train) at every
    step; Exudyn keeps all rows until the run ends, and the post-processing then holds copies,
    the every-step work integrals and differenced rates, and the link's shape at the output
    times (``n_stations`` per row). The sum is linear in the number of steps; the fixed
    part (the mode basis, a few MB for the default mesh) is not counted. For a registry or a
    command line to refuse a run that cannot fit.

    Parameters
    ----------
    params : LinkParams
    drive : Drive
    t_end : float
        End time [s].
    settings : CMSSettings, dict of changes, or None

    Returns
    -------
    int
        Estimated peak bytes.
    """
    from .. import exudyn_adapter as ex

    if settings is None:
        settings = CMSSettings()
    elif isinstance(settings, dict):
        settings = CMSSettings(**settings)
    steps = float(t_end) / settings.dt
    m = settings.n_modes
    kind = "prescribed" if drive.prescribed else "torque"
    drive_bytes = ex.sensor_row_bytes(kind, params, hub_coordinates=6)
    # every-step sensors: tip (1 + 3), q and q_t (1 + m each), drive train; post-processing
    # copies them (x 2) and adds the damping-force work terms (4 m) and the differenced
    # rates of the accelerometer (m + 1)
    stored = 8 * (4 + 2 * (1 + m)) + drive_bytes
    every = (1 if settings.output_step is None
             else max(1, int(round(settings.output_step / settings.dt))))
    # output rows: the link's shape (n_stations) and the two sensors
    shape = 8 * (settings.n_stations + 2) * (steps / every + 2)
    return int(math.ceil((steps + 1) * (2 * stored + 8 * (5 * m + 13)) + shape))
