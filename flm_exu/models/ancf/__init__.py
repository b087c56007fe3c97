r"""Nonlinear ANCF cable finite-element model of the flexible link (``"ancf"``), in Exudyn.

The fully nonlinear reference of the study (the paper's LS-DYNA model): large rotation and
large deformation, axial and bending strain exact in the element's kinematics (so centrifugal
stiffening is in), no modal truncation.

Model (2D, x–y plane, no gravity)
---------------------------------
- Hub: ``NodeRigidBody2D`` + ``ObjectRigidBody2D`` of inertia I_h (+ G² I_r with a rigid joint),
  pinned at the origin by a ``RevoluteJoint2D``; its rotation coordinate (index 2) is θ.
- Drive train (rotor, joint spring, motor torque, bearing friction and damping, or a prescribed
  hub motion): :func:`flm_exu.models.exudyn_adapter.add_drive`, the same code as the ``cms`` model.
- Link: ``n_elements`` ``ObjectANCFCable2D`` (cubic Hermite position, nodal coordinates
  x, y, x', y'), root clamped to the hub by a ``GenericJoint`` with constrained axes
  [1,1,0,0,0,1] (position and in-plane rotation; more axes would be redundant).
- Structural damping: Kelvin–Voigt, ``bendingDamping = β EI``, ``axialDamping = β EA`` with
  β = :func:`flm_exu.models.beam_modes.kelvin_voigt_coefficient` — the same β as the AMM, so the first
  flexible mode decays with ζ₁ = ``damping_ratio`` and mode i with ζᵢ = β ωᵢ / 2 (checked with
  complex eigenvalues in the prototype: ζ = 0.0200, 0.0528, 0.0974 for ζ₁ = 0.02).
- Payload: a ``MassPoint2D`` on the tip node; with ``payload_inertia > 0`` a rigid body (mass
  and rotary inertia) clamped to the tip by a second ``GenericJoint``.

Energies
--------
No Python runs inside the time loop except one pre-step call (the torque sample): the sensors
store nodal coordinates and rates (C++), and the energies follow in numpy from the element's
own formulas (:func:`link_fields`: ε = |r'| − 1, κ = (r' × r'')/|r'|², axial terms on 4 Gauss
points and bending on 2 with the default reduced integration, 5 and 3 without, consistent mass), which reproduce Exudyn's ``KineticEnergy`` and
``PotentialEnergy`` element outputs to round-off (tested) at a third of the cost of calling
them per step. Kinetic: cables + ½ J_hub θ̇² + rotor + payload; strain: cables; joint:
½ K_s (θ − φ)². Dissipated: friction and bearing as the trapezoidal work of their torques
(:func:`flm_exu.models.exudyn_adapter.drive_histories`), structural damping from ε and κ at the Gauss points,
dD = Σ w β (EA Δε² + EI Δκ²) / Δt per step — the trapezoidal rule's own discrete dissipation of a
linear damper (Δq = Δt · mean rate).

Accuracy (measured, see tests/test_ancf.py)
-------------------------------------------
8 elements (the default) put the first three frequencies within 6e-4 of the frequency equation
(observed order 3.9–4.0, the Hermite element's h⁴; 16 elements: 4e-5); the bang-bang tip
history is within 6.5e-4 of its peak of the 32-element one. The step is the accuracy limit of
the time histories, not the mesh: see ``ANCFSettings.n_elements`` and ``ANCFSettings.dt``.
Against the AMM (4 modes, Table I, ζ₁ = 0.01): hub angle within 0.26 % of its peak, tip
deflection within 3.3 %; the tip difference is the centrifugal stiffening that the ANCF element
has and the AMM by default not (with ``geometric_stiffening=True``: 1.1 %, of which 0.4 % is
the time-step error of the default dt).

Validity
--------
Every run ends in :func:`flm_exu.checks.validity.finalize`: no deflection limit (the element is
geometrically exact), an energy residual within ``ANCFSettings.max_energy_residual`` (1 % of
the peak input work; the paper case leaves 3.3e-5). A run that fails (Newton, a non-finite
state, the residual) returns ``success=False``, a message with what to change, and the finite
part recorded before the failure.

Speed (``benchmarks/bench_ancf.py``): paper case at the defaults about 14 times real time on
one core; the cost grows about linearly with the number of elements. The defaults
(ρ∞ = 1 for a torque drive, 0.8 for a prescribed motion; the cable's
reduced integration, Newton tolerance 3e-3 of the force scale) solve 1.14–1.18 times faster
than the previous ones (ρ∞ = 0.8, full integration, 1e-3) at equal or better accuracy against
a converged run; the accuracy tables of :class:`ANCFSettings` were measured with the previous
ones.

Shape, sensors and control
------------------------------------------
- ``result.stations`` / ``deflection``: the cable's Hermite interpolation at
  ``ANCFSettings.n_stations`` stations, transverse in the hub frame (:func:`link_shape`);
  ``root_strain`` and ``tip_acceleration`` (:func:`link_sensors`, :data:`flm_exu.outputs.OUTPUTS`).
- A :class:`~flm_exu.drives.Feedback` drive reads all six outputs from the state at each sample
  instant (``_feedback_readers``) and holds the torque (zero-order hold, each sample's
  impulse exact, second order in dt: :func:`flm_exu.models.exudyn_adapter.add_drive`); its Newton
  tolerance falls to the 1e-6 N floor unless ``Feedback.saturation`` bounds the torque.
- Torque breakpoints may lie off the step grid (shaped inputs): the samples around them keep
  the torque's impulse and first moment (:func:`flm_exu.models.exudyn_adapter.projected_sample`).
- :func:`linear_plant`: Exudyn's own linearisation about rest, constraints eliminated, for
  :func:`flm_exu.linearize` (tests/test_exudyn_control.py).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from exudyn.beams import GenerateBeamElementsAlongLine
from exudyn.itemInterface import (Cable2D, CoordinateConstraint, Force, GenericJoint,
                                  MarkerBodyPosition, MarkerBodyRigid, MarkerNodeCoordinate,
                                  MarkerNodePosition, MassPoint2D, NodeRigidBody2D,
                                  ObjectRigidBody2D, RevoluteJoint2D, SensorNode, VCable2D,
                                  VGenericJoint)

from ... import _checks as C, _oneoff
from .. import exudyn_adapter as X
from ...checks import stiffening
from ..beam_modes import BeamProblem, kelvin_voigt_coefficient, solve_modes
from ...drives import Drive
from ...params import LinkParams
from ...results import EnergyRecord, SimulationResult
from ...checks.validity import (CompanionCheck, CompanionEstimate, ValidityLimits, compare_tips,
                       finalize)

__all__ = ["ANCFSettings", "ANCFModel", "LinkParts", "add_link", "build_model", "run_model",
           "link_fields", "link_history", "link_shape", "link_sensors",
           "exudyn_link_energies", "static_tip_displacement",
           "simulate", "natural_frequencies", "mode_shapes", "linear_plant", "memory_estimate",
           "SettingsTypeError"]

_INTEGRATORS = tuple(X.INTEGRATORS)
_NEWTON = ("auto", "modified", "full")
_MAX_ELEMENTS = 1024
# the aluminium link of Table I: where abs. tolerance 1e-6 N and modified Newton were measured
_EA_REF = 71e9 * 0.019 * 0.0032
# omega_1 dt above which modified Newton may accept a wrong step (measured in the rigid limit:
# E x 1e3, omega_1 dt = 2.7, fine; E x 1e4, omega_1 dt = 8.4, 3e-3 wrong without any error)
_MODIFIED_NEWTON_LIMIT = 1.0


#: the settings' wrong-type error (a TypeError and a ValueError), shared with the other models
SettingsTypeError = C.SettingsTypeError
_field = C.settings_field


@dataclass(frozen=True)
class ANCFSettings:
    """Numerical options of the ANCF model.

    Parameters
    ----------
    n_elements : int
        Number of ANCF cable elements, 1 ≤ n ≤ 1024. The default 8 puts f₁ … f₄ within
        2e-5, 1.2e-4, 5.8e-4, 2.2e-3 of the frequency equation (error ∝ h⁴), and the paper
        case's histories (ζ₁ = 0.01, step-converged, against 32 elements) within 4.5e-5 (hub
        angle) and 6.5e-4 (tip deflection) of their peaks: a fifth of the time-step error at
        the default ``dt``, so more elements buy nothing there (16 elements: 2.3e-6 and
        3.5e-5; undamped, 8 elements: 1.0e-3 and 1.5e-2, use 16 with a small dt).
    dt : float
        Fixed time step [s], > 0. Must divide a prescribed motion's breakpoints and a
        Feedback's sample time, and resolve the first flexible mode (see
        ``max_step_fraction``); t_end may be any (a t_end off the step grid ends with one
        shorter step, named in ``stats["last_step"]`` and the message: the run is the one to
        the next grid point stopped at t_end, :func:`flm_exu.models.exudyn_adapter.time_steps`); a torque's
        breakpoints may lie anywhere (the samples around
        them keep its impulse and first moment, :func:`flm_exu.models.exudyn_adapter.projected_sample`). The light hub lets the torque steps
        ring the 35–116 Hz modes, whose phase drifts by (ωΔt)²/12 per period, so the step sets
        the accuracy of the tip history. Paper case, 1 s bang-bang, 8 elements, largest error
        against 32 elements at dt = 2.5e-5 s, in % of the peak:

        ==========  ===================  ===================  ==================
        dt [s]      hub, ζ₁ = 0.01       tip, ζ₁ = 0.01       tip, undamped
        ==========  ===================  ===================  ==================
        2.5e-4      0.003                0.04                 0.6
        5e-4        0.025                0.35                 7.4
        1e-3        0.11                 1.6                  26
        ==========  ===================  ===================  ==================

        The default 5e-4 s is the largest step on the 1 ms output grid that keeps the damped
        paper case's tip within 0.5 % (the same step and accuracy as the ``cms`` model); for
        undamped or lightly damped tip histories use 2.5e-4 s or less.
    integrator : {"generalized_alpha", "trapezoidal"}
        Exudyn's generalized-α (``spectral_radius`` ρ∞) or ``TrapezoidalIndex2``
        (energy-conserving: use it when the energy balance is the point).
    spectral_radius : float or None
        ρ∞ of generalized-α, 0 ≤ ρ∞ ≤ 1 (1: no numerical dissipation). None (default):
        :meth:`resolved_spectral_radius`: 1.0 for a torque drive (with or without Coulomb
        friction), 0.8 for a prescribed hub motion.
        Measured against a converged run (16 elements, dt 5e-5 s; ``benchmarks/bench_ancf.py``
        section 4): without friction ρ∞ = 1 is as fast as 0.8 and as accurate or more (tip
        error damped 3.3e-3 against 3.5e-3 of the peak, undamped 7.0e-2 against 7.4e-2) and
        leaves a tenth of the energy residual (3e-6 against 3e-5). With stick/slip friction
        (exact stiction, :class:`flm_exu.models.exudyn_adapter._CoulombFriction`) ρ∞ = 1 too: against
        16 elements at dt 5e-5 s, ``paper_table1_full`` hub error 9.8e-4 against 1.2e-3 with
        0.8 (G = 3: 3.0e-4 against 3.1e-4), the same Newton iterations, residual 7e-7
        against 6e-5; on 300 random friction runs (4 elements) ρ∞ = 0.8 took up to 1.3 % of
        the input work out of the balance (the stick's rate jumps excite the rotor's stiff
        modes), ρ∞ = 1 at most 3e-4.
    relative_tolerance : float
        Newton relative tolerance, 0 < value ≤ 1e-2. The default 1e-8 costs ~8 % more Newton
        iterations than 1e-6, but 1e-6 let a stiff link (rigid limit, E × 1e6) converge to a
        wrong solution without any error.
    absolute_tolerance : float or None
        Newton absolute tolerance on the residual [N]; None: 3e-3 of the run's force scale
        (:func:`flm_exu.models.exudyn_adapter.newton_absolute_tolerance` with
        ``ANCF_NEWTON_FORCE_FRACTION``: the peak drive torque over L; with Coulomb friction a
        fixed 1e-6), at least 1e-6 and at least ten times the residual's round-off floor
        (:func:`residual_roundoff_floor`, EA ε_mach √(Σ i²) over the n nodes). Paper case: 1e-3 N, 3.16 Newton iterations per step against
        3.49 at 1e-3 of the scale (3.3e-4 N) and 4.88 at 1e-6 N, histories within 1.3e-5
        (hub) and 7.6e-5 (tip) of their peaks of the 1e-6 N run (the default dt's own error
        is 3.3e-3 of the tip peak).
    newton : {"auto", "modified", "full"}
        Modified Newton (Jacobian reused) or full Newton. "auto" takes full Newton when
        ω₁ dt > 1, i.e. the step does not resolve the first flexible mode (only possible with
        ``max_step_fraction=None``): for such stiff links modified Newton was seen to accept a
        wrong solution without any error (rigid limit E × 1e4: 3e-3 rad off).
    output_step : float or None
        Sampling interval of the result [s]: every max(1, round(output_step/dt))-th step (the
        same 1 ms grid as the other models by default), and the run's last step, at t_end;
        None: every step.
    max_step_fraction : float or None
        dt must not exceed this fraction of the first flexible period (from the beam's
        frequency equation), 0 < value ≤ 1; None switches the check off (e.g. a rigid-limit run
        that does not mean to resolve the link's vibration).
    stick_deflection : float
        Not used (accepted, > 0, so that settings written before still load): it was the
        bristle deflection of Exudyn's friction model, which friction no longer uses; the
        stick is now exact (:class:`flm_exu.models.exudyn_adapter._CoulombFriction`).
    reduced_integration : bool
        The cable's ``useReducedOrderIntegration`` (default True): axial work on 4 Gauss
        points and bending on 2 instead of 5 and 3 (the energies follow the element's own
        quadrature, :func:`gauss_points`, so the energy balance stays exact). Measured on four
        cases (damped, undamped, 0.2 kg payload, friction): 7-8 % less solve time, histories
        as accurate or more against the converged run (the reduced element is less stiff in
        bending, as the exact one is).
    max_energy_residual : float or None
        Largest |energy residual| of a valid run, as a fraction of its peak |input work|,
        0 < value ≤ 1; None switches the check off (:func:`flm_exu.checks.validity.finalize`). The
        default 0.01 is far above what the discretisation itself leaves at the defaults
        (paper case 3.3e-5: generalized-α's numerical dissipation of the high modes, the
        Newton tolerance and the O(dt²) error of the nonlinear elastic forces), so a run
        beyond it is one the step or the mesh does not resolve. Remedies: a smaller ``dt``,
        ``spectral_radius=1`` or ``integrator="trapezoidal"``, more ``n_elements``.
    n_stations : int
        Number of equally spaced stations, clamp and tip included, at which the result gives
        the link's ``deflection`` (:func:`flm_exu.results.default_stations`), 2 ≤ n ≤ 1e5;
        the cable's own Hermite interpolation between the nodes.
    max_mesh_error : float or None
        Largest estimated mesh error of the tip deflection, as a fraction of its peak,
        0 < value ≤ 10; None switches the check off. After each run a companion with half as
        many elements (2 for a 1-element mesh) runs the same case, and the tip's change d(t)
        bounds the error: e_n ≤ d/3 when the error falls at least 4-fold per halving (Hermite
        cubics: ∝ h⁴ in the asymptotic range). A run whose estimate d/3 (4d/3 against a finer
        companion) exceeds the bound fails from that time on, with advice to raise
        ``n_elements``: the energy balance cannot see a coarse mesh (a coarse cable is still a
        consistent conservative system). Measured d/3 against the error e from 64 elements,
        8 elements, in % of the tip peak: paper case 0.40 (e 0.07), undamped 7.7 (1.8), 0.2 kg
        payload 0.32 (0.04), 1.5 m link 2.4 (0.35), ±3 N m bang-bang 3.7 (1.3), ±10 N m 21
        (11), 8 m link 20 (15), a 0.8 mm thin strip 37 (47: before the asymptotic range the
        error falls only 3.4-fold; the check still fails the run). Cost: the companion run,
        about half the run's own (``stats["mesh_time"]``).
    max_phase_error : float or None
        Largest phase error [rad] the fixed step may leave in the first flexible mode over
        the run, 0 < value ≤ 10 (:func:`flm_exu.models.exudyn_adapter.phase_error`: the trapezoidal rule
        lengthens the period by (ω dt)²/12, and the lag grows while the mode rings); checked
        before anything is solved, with the largest valid dt in the message. The energy
        balance cannot see it (the trapezoidal rule conserves energy at any step). Default
        0.1; None switches the check off (as ``max_step_fraction=None`` does; also for a
        mode above the output's Nyquist frequency, whose phase the samples do not show). The
        same check as ``CMSSettings.max_phase_error``.
    """

    n_elements: int = 8
    dt: float = 5e-4
    integrator: str = "generalized_alpha"
    spectral_radius: float | None = None
    relative_tolerance: float = 1e-8
    absolute_tolerance: float | None = None
    newton: str = "auto"
    output_step: float | None = 1e-3
    max_step_fraction: float | None = 0.05
    stick_deflection: float = 1e-5
    max_energy_residual: float | None = 0.01
    reduced_integration: bool = True
    n_stations: int = 21
    max_mesh_error: float | None = 0.1
    max_phase_error: float | None = 0.1

    def __post_init__(self) -> None:
        owner = "ANCFSettings"

        def setv(name, check, optional=False, **limits):
            object.__setattr__(self, name, _field(check, owner, name, getattr(self, name),
                                                  optional=optional, **limits))

        setv("n_elements", C.integer, low=1, high=_MAX_ELEMENTS)
        setv("integrator", C.choice, options=_INTEGRATORS)
        setv("newton", C.choice, options=_NEWTON)
        positive = dict(low=0.0, low_open=True)
        setv("dt", C.real, unit="s", **positive)
        setv("spectral_radius", C.real, optional=True, low=0.0, high=1.0)
        setv("relative_tolerance", C.real, high=1e-2, **positive)
        setv("absolute_tolerance", C.real, optional=True, unit="N", **positive)
        setv("output_step", C.real, optional=True, unit="s", **positive)
        setv("max_step_fraction", C.real, optional=True, high=1.0, **positive)
        setv("stick_deflection", C.real, unit="rad", **positive)
        setv("max_energy_residual", C.real, optional=True, high=1.0, **positive)
        setv("reduced_integration", C.boolean)
        setv("n_stations", C.integer, low=2, high=100_000)
        setv("max_mesh_error", C.real, optional=True, high=10.0, **positive)
        setv("max_phase_error", C.real, optional=True, high=10.0, **positive)

    def validity_limits(self) -> ValidityLimits:
        """The validity range every run of this model is checked against (no deflection
        limit: the element is geometrically exact)."""
        return ValidityLimits(
            max_deflection=None, max_energy_residual=self.max_energy_residual,
            owner="ANCFSettings", range_advice="",
            residual_advice=("reduce ANCFSettings.dt, use spectral_radius=1 or "
                             "integrator='trapezoidal' (generalized-alpha with rho < 1 "
                             "dissipates the high modes numerically), or raise n_elements"),
            divergence_advice=("reduce ANCFSettings.dt, use full Newton (newton='full'), or "
                               "raise n_elements (Newton may fail on a strongly bent link "
                               "that the mesh resolves too coarsely); a drive this strong "
                               "may be beyond the link's strength"))

    def newton_tolerance(self, params: LinkParams, drive: Drive | None, t_end: float) -> float:
        """The absolute Newton tolerance used for a run of ``params`` under ``drive`` [N]."""
        if self.absolute_tolerance is not None:
            return float(self.absolute_tolerance)
        floor = residual_roundoff_floor(params, self.n_elements)
        return X.newton_absolute_tolerance(params, drive, t_end, self.dt, floor=10.0 * floor,
                                           fraction=X.ANCF_NEWTON_FORCE_FRACTION)

    def resolved_spectral_radius(self, params: LinkParams, drive: Drive | None = None
                                 ) -> float:
        """``spectral_radius``, or when None: 1.0 (no numerical dissipation) for a torque
        drive (with or without Coulomb friction), 0.8 for a prescribed hub motion
        (``drive.prescribed``).

        A prescribed motion is an index-3 constraint whose multiplier (the drive torque) is
        the integrator's least damped variable: with ρ∞ = 1 Kane's spin-up beam (8 m, 8
        elements, dt 1e-2 s) lost its energy balance at t = 10.5 s (residual 177 times the
        input work); with 0.8 (or 0.9) it succeeds, 0.11 % of the peak from the converged
        reference. On the paper link's spin-up the cost of 0.8 is nil (tip error 2.32e-4
        against 2.30e-4 of the peak at ρ∞ = 1, against dt/4).
        """
        if self.spectral_radius is not None:
            return self.spectral_radius
        if drive is not None and drive.prescribed:
            return 0.8
        return 1.0

    def modified_newton(self, params: LinkParams) -> bool:
        """Whether modified Newton is used for ``params``."""
        if self.newton != "auto":
            return self.newton == "modified"
        return 2.0 * math.pi * _first_frequency(params) * self.dt <= _MODIFIED_NEWTON_LIMIT


def residual_roundoff_floor(params: LinkParams, n_elements: int) -> float:
    """Round-off floor of the Newton residual's L2 norm for a link of ``n_elements`` [N].

    The cable elements compute the axial strain from the nodes' absolute positions (reference
    + displacement): at node i, a distance i·l_e from the hub, the positions carry a round-off
    of ε_mach i l_e, so the strain, a difference over l_e, carries ε_mach i and the nodal
    axial force EA ε_mach i, whatever the length, the density or the step. Over the n nodes
    the residual's L2 norm is then EA ε_mach √(Σ i²) = EA ε_mach √(n (n+1) (2n+1) / 6).

    Measured (the plateau Newton reaches on a link at rest with no input, full Newton, no
    tolerance; L = 1…20 m, n = 4…16, EA = 2.8e7…7.1e8 N, ρ = 271…27100 kg/m³, dt = 1e-4…2e-3
    s): 0.2 to 2.7 times this value (the 9 m aluminium link of 0.1 m square section at 8
    elements: 2.4e-6 to 3.6e-6 N against 2.06e-6), independent of ρ and L at fixed n. The
    rule used before, EA ε_mach n / L, fell below it for long links (1.4e-7 here, so its
    tenfold 1.4e-6 N was under the plateau: Newton never converged at rest).
    """
    n = int(n_elements)
    return params.axial_stiffness * np.finfo(float).eps * math.sqrt(n * (n + 1) * (2 * n + 1) / 6)


@dataclass
class LinkParts:
    """Items of the ANCF link created by :func:`add_link`.

    Attributes
    ----------
    cables : list of int
        ``ObjectANCFCable2D`` object numbers, root to tip.
    nodes : list of int
        ``NodePoint2DSlope1`` node numbers, root to tip (n_elements + 1).
    clamp : int
        The root ``GenericJoint``.
    element_length : float
        [m].
    """

    cables: list
    nodes: list
    clamp: int
    element_length: float
    reduced_integration: bool = False


def add_link(mbs, hub_rigid_marker: int, length: float, n_elements: int, *,
             mass_per_length: float, bending_stiffness: float, axial_stiffness: float,
             beta: float = 0.0, reduced_integration: bool = False) -> LinkParts:
    """Add the ANCF link along the x axis from the origin, clamped to a rigid-body marker.

    Parameters
    ----------
    mbs : exudyn.MainSystem
    hub_rigid_marker : int
        ``MarkerBodyRigid`` at the origin on the hub (the clamp's first marker).
    length : float
        Link length L [m].
    n_elements : int
        Number of ``ObjectANCFCable2D`` elements.
    mass_per_length, bending_stiffness, axial_stiffness : float
        ρA [kg/m], EI [N m²], EA [N].
    beta : float
        Kelvin–Voigt coefficient β [s]: bendingDamping = β EI, axialDamping = β EA.
    reduced_integration : bool
        The cable's ``useReducedOrderIntegration``: axial work on 4 Gauss points and bending
        on 2 instead of 5 and 3 (:func:`gauss_points`).

    Returns
    -------
    LinkParts
    """
    template = Cable2D(massPerLength=mass_per_length, bendingStiffness=bending_stiffness,
                       axialStiffness=axial_stiffness, bendingDamping=beta * bending_stiffness,
                       axialDamping=beta * axial_stiffness,
                       useReducedOrderIntegration=int(bool(reduced_integration)),
                       visualization=VCable2D(show=False))
    beam = GenerateBeamElementsAlongLine(mbs, positionStart=[0.0, 0.0, 0.0],
                                         positionEnd=[length, 0.0, 0.0],
                                         numberOfElements=int(n_elements), beamTemplate=template)
    cables, nodes = list(beam["elements"]), list(beam["nodes"])
    root = mbs.AddMarker(MarkerBodyRigid(bodyNumber=cables[0], localPosition=[0.0, 0.0, 0.0]))
    clamp = mbs.AddObject(GenericJoint(markerNumbers=[hub_rigid_marker, root],
                                       constrainedAxes=[1, 1, 0, 0, 0, 1],
                                       visualization=VGenericJoint(show=False)))
    return LinkParts(cables=cables, nodes=nodes, clamp=clamp,
                     element_length=length / n_elements,
                     reduced_integration=bool(reduced_integration))


def gauss_points(reduced_integration: bool) -> tuple[int, int]:
    """Gauss points of the cable's axial and bending work: (5, 3), or (4, 2) reduced
    (Exudyn's Gauss orders 9/5 and 7/3; checked against its ``PotentialEnergy`` to 1e-14)."""
    return (4, 2) if reduced_integration else (5, 3)


def static_tip_displacement(length: float, n_elements: int, *, bending_stiffness: float,
                            axial_stiffness: float, mass_per_length: float,
                            force: tuple[float, float], load_steps: int = 1,
                            absolute_tolerance: float = 1e-3) -> np.ndarray:
    """Static tip displacement of the link clamped to a fixed hub under a tip force [m].

    The same link and clamp as :func:`simulate` (:func:`add_link` on a hub body whose three
    coordinates are held), solved with Exudyn's static Newton solver; for validation against
    large-deflection references such as Exudyn's ``ANCFcantileverTest``.

    Parameters
    ----------
    length : float
        [m].
    n_elements : int
    bending_stiffness, axial_stiffness, mass_per_length : float
        EI [N m²], EA [N], ρA [kg/m].
    force : (float, float)
        Tip force (x, y) [N], inertial frame.
    load_steps : int
        Load increments of the static solver.
    absolute_tolerance : float
        Newton absolute tolerance [N].

    Returns
    -------
    ndarray
        (2,) tip displacement (x, y) relative to the undeformed tip [m].
    """
    SC, mbs, ground = X.new_system()
    hub_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[0.0, 0.0, 0.0]))
    hub = mbs.AddObject(ObjectRigidBody2D(nodeNumber=hub_node, mass=1.0, inertia=1.0))
    for c in range(3):
        mbs.AddObject(CoordinateConstraint(markerNumbers=[
            ground.coordinate_marker,
            mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=hub_node, coordinate=c))]))
    hub_rigid = mbs.AddMarker(MarkerBodyRigid(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))
    link = add_link(mbs, hub_rigid, length, n_elements, mass_per_length=mass_per_length,
                    bending_stiffness=bending_stiffness, axial_stiffness=axial_stiffness)
    tip = mbs.AddMarker(MarkerNodePosition(nodeNumber=link.nodes[-1]))
    mbs.AddLoad(Force(markerNumber=tip, loadVector=[float(force[0]), float(force[1]), 0.0]))
    mbs.Assemble()
    s = X.exu.SimulationSettings()
    s.staticSolver.verboseMode = 0
    s.solution.file.write = False
    s.staticSolver.newton.relativeTolerance = 1e-8
    s.staticSolver.newton.absoluteTolerance = float(absolute_tolerance)
    s.staticSolver.numberOfLoadSteps = int(load_steps)
    s.linearSolver.solverType = X.exu.LinearSolverType.EigenSparse
    try:
        with X.quiet():
            mbs.SolveStatic(s)
    except X.exu.SolverError as exc:
        raise RuntimeError(f"static solution did not converge ({exc}); raise load_steps or "
                           f"absolute_tolerance") from None
    u = mbs.GetNodeOutput(link.nodes[-1], X.OV.Displacement)
    return np.array([u[0], u[1]])


@dataclass
class ANCFModel:
    """An assembled ANCF system and its parts (from :func:`build_model`)."""

    SC: object
    mbs: object
    ground: X.Ground
    hub_node: int
    hub_inertia: float
    link: LinkParts
    drive: X.DriveParts
    payload: tuple          # (node or None, mass, inertia)
    beta: float
    sensors: dict


def build_model(params: LinkParams, settings: ANCFSettings, drive: Drive | None, *,
                linear: bool = False, torque_sampling: str = "grid",
                plant: bool = False) -> ANCFModel:
    """Build and assemble the Exudyn system of the ANCF model (what :func:`simulate` solves).

    ``linear=True`` leaves out damping, friction, the input and the sensors (for the
    linearised eigenfrequencies); ``plant=True`` keeps structural and bearing damping and
    leaves out friction, the input and the sensors (for :func:`linear_plant`).
    ``torque_sampling`` as in :func:`flm_exu.models.exudyn_adapter.add_drive` ("exact" only for runs with
    adaptive steps, such as benchmark baselines).
    """
    if plant:
        drive, linear = None, False
    p = params
    SC, mbs, ground = X.new_system()
    prescribed = drive is not None and drive.prescribed and not linear
    # an ideal prescribed drive bypasses the rotor (as the amm model does)
    J_hub = p.hub_inertia if prescribed else X.hub_body_inertia(p)
    hub_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[0.0, 0.0, 0.0]))
    hub = mbs.AddObject(ObjectRigidBody2D(nodeNumber=hub_node, mass=1.0, inertia=J_hub))
    mbs.AddObject(RevoluteJoint2D(markerNumbers=[
        ground.position_marker,
        mbs.AddMarker(MarkerBodyPosition(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))]))
    hub_rigid = mbs.AddMarker(MarkerBodyRigid(bodyNumber=hub, localPosition=[0.0, 0.0, 0.0]))
    beta = 0.0 if linear else kelvin_voigt_coefficient(p)
    link = add_link(mbs, hub_rigid, p.length, settings.n_elements,
                    mass_per_length=p.mass_per_length, bending_stiffness=p.bending_stiffness,
                    axial_stiffness=p.axial_stiffness, beta=beta,
                    reduced_integration=settings.reduced_integration)
    tip = link.nodes[-1]
    payload_node = None
    if p.payload_inertia > 0:
        payload_node = mbs.AddNode(NodeRigidBody2D(referenceCoordinates=[p.length, 0.0, 0.0]))
        body = mbs.AddObject(ObjectRigidBody2D(nodeNumber=payload_node, mass=p.payload_mass,
                                               inertia=p.payload_inertia))
        m_tip = mbs.AddMarker(MarkerBodyRigid(bodyNumber=link.cables[-1],
                                              localPosition=[link.element_length, 0.0, 0.0]))
        m_pay = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))
        mbs.AddObject(GenericJoint(markerNumbers=[m_tip, m_pay], constrainedAxes=[1, 1, 0, 0, 0, 1],
                                   visualization=VGenericJoint(show=False)))
    elif p.payload_mass > 0:
        mbs.AddObject(MassPoint2D(nodeNumber=tip, mass=p.payload_mass))
    readers = (_feedback_readers(mbs, link, hub_node, p)
               if drive is not None and drive.feedback and not linear else None)
    parts = X.add_drive(mbs, ground, hub_node, 2, p, drive,
                        settings.dt, linear=linear,
                        torque_sampling=torque_sampling, readers=readers,
                        owner="ANCFSettings.dt", plant=plant)
    model = ANCFModel(SC=SC, mbs=mbs, ground=ground, hub_node=hub_node, hub_inertia=J_hub,
                   link=link, drive=parts, payload=(payload_node, p.payload_mass,
                                                    p.payload_inertia),
                   beta=beta, sensors={})
    if not (linear or plant):
        _add_sensors(model)
    mbs.Assemble()
    return model


def _feedback_readers(mbs, link: LinkParts, hub_node: int, p: LinkParams) -> dict:
    """The link's outputs for a Feedback drive, read from the current state
    (:data:`flm_exu.outputs.OUTPUTS`; hub angle, rate and endpoint come from
    :func:`flm_exu.models.exudyn_adapter.feedback_readers`).

    - ``tip_deflection``: the tip node's position in the frame turning with the hub;
    - ``tip_acceleration``: the tip node's acceleration along the deformed normal
      (−y', x')/|r'| at the tip;
    - ``root_strain``: (thickness/2) κ(0), κ = (r' × r'')/|r'|² of the first element at the
      clamp (r'' from its Hermite shape functions).
    """
    OV, tip, root, nxt = X.OV, link.nodes[-1], link.nodes[0], link.nodes[1]
    ref = {n: np.asarray(mbs.GetNodeParameter(n, "referenceCoordinates"), dtype=float)
           for n in (tip, root, nxt)}
    le, half = link.element_length, 0.5 * p.thickness
    d2 = _hermite(np.array([0.0]), le, 2)[0]           # r''(0) weights of r0, r0', r1, r1'

    def coordinates(n):
        return ref[n] + np.asarray(mbs.GetNodeOutput(n, OV.Coordinates), dtype=float)

    def tip_deflection(mbs):
        theta = mbs.GetNodeOutput(hub_node, OV.Coordinates)[2]
        x, y = coordinates(tip)[:2]
        return -math.sin(theta) * x + math.cos(theta) * y

    def tip_acceleration(mbs):
        q = coordinates(tip)
        a = mbs.GetNodeOutput(tip, OV.Coordinates_tt)
        return (-q[3] * a[0] + q[2] * a[1]) / math.hypot(q[2], q[3])

    def root_strain(mbs):
        q0, q1 = coordinates(root), coordinates(nxt)
        r2 = d2[0] * q0[:2] + d2[1] * q0[2:] + d2[2] * q1[:2] + d2[3] * q1[2:]
        r1 = q0[2:]
        return half * (r1[0] * r2[1] - r1[1] * r2[0]) / (r1[0] ** 2 + r1[1] ** 2)

    return {"tip_deflection": tip_deflection, "tip_acceleration": tip_acceleration,
            "root_strain": root_strain}


def _add_sensors(model: ANCFModel) -> None:
    """Node sensors (C++, no Python per step): the energies follow in numpy afterwards.

    The tip position is the last node's (x, y) (``NodePoint2DSlope1``: position = reference +
    coordinates), so it needs no sensor of its own. (One ``SensorBody`` on an empty
    ``ObjectGenericODE2`` spanning all link nodes stores the same data in two sensors, but
    that object made every Jacobian ~2.5x as expensive: measured slower overall.)
    """
    mbs, link, OV = model.mbs, model.link, X.OV
    S = model.sensors
    S["nodes"] = [mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                             outputVariableType=OV.Coordinates))
                  for n in link.nodes]
    S["nodes_t"] = [mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                               outputVariableType=OV.Coordinates_t))
                    for n in link.nodes]
    # the tip's acceleration as the integrator solved it (for the accelerometer output)
    S["tip_tt"] = mbs.AddSensor(SensorNode(nodeNumber=link.nodes[-1], storeInternal=True,
                                             outputVariableType=OV.Coordinates_tt))
    if model.payload[0] is not None:
        S["payload_t"] = mbs.AddSensor(SensorNode(nodeNumber=model.payload[0],
                                                    storeInternal=True,
                                                    outputVariableType=OV.Coordinates_t))


def link_history(model: ANCFModel, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stored absolute nodal coordinates (x, y, x', y') and their rates of the link.

    Returns
    -------
    q, qd : ndarray
        (rows, n + 1, 4), root to tip; ``q[:, -1, :2]`` is the tip position [m].
    """
    mbs, nodes = model.mbs, model.link.nodes
    ref = np.array([mbs.GetNodeParameter(n, "referenceCoordinates") for n in nodes],
                   dtype=float)
    S = model.sensors
    q = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes"]], axis=1) + ref
    qd = np.stack([X.sensor_data(mbs, k, None, rows) for k in S["nodes_t"]], axis=1)
    return q, qd


def _hermite(x: np.ndarray, le: float, derivative: int) -> np.ndarray:
    """Cubic Hermite shape functions of ObjectANCFCable2D (and derivatives) at x, (len(x), 4).

    Order [position node 0, slope node 0, position node 1, slope node 1].
    """
    xi = np.asarray(x, dtype=float) / le
    if derivative == 0:
        s = [1 - 3 * xi**2 + 2 * xi**3, le * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3,
             le * (-xi**2 + xi**3)]
    elif derivative == 1:
        s = [(-6 * xi + 6 * xi**2) / le, 1 - 4 * xi + 3 * xi**2, (6 * xi - 6 * xi**2) / le,
             -2 * xi + 3 * xi**2]
    else:
        s = [(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le, (6 - 12 * xi) / le**2,
             (-2 + 6 * xi) / le]
    return np.stack(s, axis=-1)


def _gauss(n_points: int, le: float) -> tuple[np.ndarray, np.ndarray]:
    g, w = np.polynomial.legendre.leggauss(n_points)
    return (g + 1.0) * 0.5 * le, w * 0.5 * le


def link_fields(q_nodes: np.ndarray, qd_nodes: np.ndarray, le: float,
                reduced_integration: bool = False) -> dict:
    """Kinetic energy, axial strain and curvature of the cable elements from nodal coordinates.

    The formulas of Exudyn's ``ObjectANCFCable2D`` (checked against its ``StrainLocal``,
    ``CurvatureLocal``, ``KineticEnergy`` and ``PotentialEnergy`` outputs to round-off):
    ε = |r'| − 1, κ = (r' × r'') / |r'|², axial terms on 5 Gauss points, bending terms on 3,
    consistent mass (exact with 4 points).

    Parameters
    ----------
    q_nodes, qd_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates (x, y, x', y') and their rates.
    le : float
        Element length [m].
    reduced_integration : bool
        The elements' ``useReducedOrderIntegration`` (:func:`gauss_points`: 4 axial and 2
        bending points instead of 5 and 3).

    Returns
    -------
    dict
        ``ke_density`` (rows,) ∫ ½|ṙ|² dx [m³/s²] (times ρA: kinetic energy), ``eps``
        (rows, n, n_a) and ``eps_w`` (n_a,), ``kappa`` (rows, n, n_b) and ``kappa_w`` (n_b,):
        strains at the Gauss points and the Gauss weights [m].
    """
    q_nodes, qd_nodes = np.asarray(q_nodes, dtype=float), np.asarray(qd_nodes, dtype=float)
    rows, n = q_nodes.shape[0], q_nodes.shape[1] - 1
    # element coordinates [x0, y0, x0', y0', x1, y1, x1', y1'] as one contiguous (rows n, 8)
    # block, so that every field is a single matrix product with the shape functions
    qe = np.concatenate([q_nodes[:, :-1], q_nodes[:, 1:]], axis=2).reshape(rows * n, 8)
    qde = np.concatenate([qd_nodes[:, :-1], qd_nodes[:, 1:]], axis=2).reshape(rows * n, 8)

    def fields(q, shapes):
        # W (2 k, 8) @ q.T -> x and y components at the k points of each shape set, as
        # contiguous rows of length rows·n (fast element-wise arithmetic afterwards)
        k_all = sum(len(S) for S in shapes)
        W = np.zeros((2 * k_all, 8))
        col, out = 0, []
        for S in shapes:
            k = len(S)
            W[col:col + k, 0::2] = S
            W[col + k:col + 2 * k, 1::2] = S
            col += 2 * k
        r = W @ q.T
        col = 0
        for S in shapes:
            k = len(S)
            out.append((r[col:col + k], r[col + k:col + 2 * k]))
            col += 2 * k
        return out

    xm, wm = _gauss(4, le)
    ((vx, vy),) = fields(qde, [_hermite(xm, le, 0)])
    ke = 0.5 * (wm @ (vx * vx + vy * vy)).reshape(rows, n).sum(axis=1)
    n_axial, n_bending = gauss_points(reduced_integration)
    xa, wa = _gauss(n_axial, le)
    xb, wb = _gauss(n_bending, le)
    (ax, ay), (rx1, ry1), (rx2, ry2) = fields(qe, [_hermite(xa, le, 1), _hermite(xb, le, 1),
                                                   _hermite(xb, le, 2)])
    eps = np.sqrt(ax * ax + ay * ay) - 1.0
    kappa = (rx1 * ry2 - ry1 * rx2) / (rx1 * rx1 + ry1 * ry1)
    eps = np.ascontiguousarray(eps.T).reshape(rows, n, len(xa))
    kappa = np.ascontiguousarray(kappa.T).reshape(rows, n, len(xb))
    return {"ke_density": ke, "eps": eps, "eps_w": wa, "kappa": kappa, "kappa_w": wb}


def exudyn_link_energies(model: ANCFModel) -> tuple[float, float]:
    """Kinetic and strain energy of the cables at the system's current state, from Exudyn's
    own element outputs [J] (to check :func:`link_fields`)."""
    OV, kin, pot = X.OV, 0.0, 0.0
    for c in model.link.cables:
        kin += model.mbs.GetObjectOutputBody(c, OV.KineticEnergy, localPosition=[0.0, 0.0, 0.0])
        pot += model.mbs.GetObjectOutputBody(c, OV.PotentialEnergy,
                                             localPosition=[0.0, 0.0, 0.0])
    return kin, pot


@lru_cache(maxsize=64)
def _first_frequency(params: LinkParams) -> float:
    """First flexible frequency of the beam on the hub (frequency equation) [Hz]."""
    return float(solve_modes(BeamProblem.from_params(params, "hub"), 1).frequency_hz[0])


def _empty_result(params, settings, drive, message, wall=0.0, stats=None):
    z = np.zeros(0)
    energy = EnergyRecord(kinetic=z, strain=z, joint=z, dissipated=z, input_work=z)
    return SimulationResult(model="ancf", t=z, hub_angle=z, hub_rate=z, rotor_angle=z,
                            tip_deflection=z, tip_position=np.zeros((0, 2)), hub_torque=z,
                            energy=energy, success=False, message=message, wall_time=wall,
                            params=params, settings=settings, drive=drive.to_dict(),
                            stats=stats or {})


def simulate(params: LinkParams, drive: Drive, t_end: float,
             settings: ANCFSettings | None = None) -> SimulationResult:
    """Simulate the ANCF model from rest (use :func:`flm_exu.simulate` as the entry point).

    Parameters
    ----------
    params : LinkParams
        The physical system.
    drive : Drive
        Motor torque (any ``TorqueDrive``) or prescribed hub motion.
    t_end : float
        End time [s], > 0; a t_end off the step grid ends with one shorter step
        (``ANCFSettings.dt``). The result's last time is t_end.
    settings : ANCFSettings, optional

    Returns
    -------
    SimulationResult
        ``success`` False, with a message saying what to change, when Newton failed, the step
        count differs from the plan, a state is not finite or the energy residual exceeds
        ``settings.max_energy_residual``; the arrays then hold the finite, valid part of the
        run before the failure (:func:`flm_exu.checks.validity.finalize`). ``extra``
        holds ``friction_torque``, ``bearing_torque``, ``applied_torque`` [N m], the
        dissipation parts ``dissipated_friction``, ``dissipated_bearing``,
        ``dissipated_structural`` [J], and ``rotor_rate`` α̇ [rad/s].

    Raises
    ------
    ValueError
        When dt does not divide a prescribed motion's breakpoints or a Feedback's
        sample time, does not resolve the first flexible mode, or a Feedback asks for an
        output the model cannot give (checked before anything is solved). A Feedback
        controller's error (a non-finite or non-scalar torque) is raised from the run.
    """
    settings = settings or ANCFSettings()
    if not isinstance(settings, ANCFSettings):
        raise TypeError(f"settings must be ANCFSettings, got {type(settings).__name__}")
    start, one_off = time.perf_counter(), _oneoff.mark()
    p, dt = params, settings.dt
    f1 = _first_frequency(p) if settings.max_step_fraction is not None else None
    X.check_time_step("ANCFSettings.dt", dt, drive, t_end, f_max=f1,
                      steps_per_period=(1.0 / settings.max_step_fraction
                                        if f1 is not None else 20.0),
                      phase=X.phase_check(p, drive, dt, t_end, settings.output_step,
                                          settings.max_phase_error if f1 is not None else None,
                                          "ANCFSettings.max_phase_error"))
    if settings.output_step is not None and settings.output_step > t_end:
        raise ValueError(f"ANCFSettings.output_step = {settings.output_step:g} s exceeds "
                         f"t_end = {t_end:g} s")
    model = build_model(p, settings, drive)
    result = run_model(model, p, settings, drive, t_end)
    result.wall_time = time.perf_counter() - start
    limits = settings.validity_limits()
    full = result.__dict__.pop("_full_tip", None)      # every step's tip, for the mesh check
    if settings.max_mesh_error is not None and full is not None:
        # under feedback the companion replays the torque this run applied
        replay = (X.applied_torque_table(model.mbs, model.drive, full[0])
                  if drive.feedback else None)
        mesh = CompanionCheck(
            "mesh", settings.max_mesh_error,
            _mesh_estimate(p, settings,
                           stiffening.replayed_drive(drive, *(replay or (None, None))),
                           t_end, *full),
            "from the mesh (estimate: its change against a companion mesh of half as many "
            "elements, twice as many for one element)", "ANCFSettings.max_mesh_error",
            "the mesh does not resolve this run; raise ANCFSettings.n_elements (e.g. to "
            f"{min(2 * settings.n_elements, _MAX_ELEMENTS)}), or set max_mesh_error=None to "
            "accept this mesh")
        limits = replace(limits, companions=(mesh,))
    result = finalize(result, limits)
    result.wall_time = time.perf_counter() - start       # the checks included
    return _oneoff.split(result, one_off)       # first imports (Exudyn's) apart


def _mesh_estimate(params: LinkParams, settings: ANCFSettings, drive: Drive, t_end: float,
                   times: np.ndarray, tip: np.ndarray):
    """The mesh check of a run, for ``finalize``: a callable (t, tip, threshold) ->
    :class:`flm_exu.checks.validity.CompanionEstimate` comparing the run's tip at every step
    (``times``, ``tip``) with a companion of half as many elements (see
    ``ANCFSettings.max_mesh_error``)."""
    n = settings.n_elements
    other = n // 2 if n >= 2 else 2
    # e_n <= d/3 for an error that falls >= 4-fold per halving; against a finer companion
    # e_n <= d + e_2n <= d + e_n/4, i.e. e_n <= 4d/3
    factor = 1.0 / 3.0 if other < n else 4.0 / 3.0

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        # the tip history only: no checks of its own (a residual the run shares, e.g. of the
        # step, is the run's own finding, not the mesh's); a solver failure still ends it
        # sampled as the run, but at least every 1 ms (a coarse output would miss the peak)
        step = settings.output_step
        companion = replace(settings, n_elements=other, max_mesh_error=None,
                            output_step=None if step is None
                            else min(step, stiffening.COARSEST_OUTPUT),
                            max_energy_residual=None, max_phase_error=None)
        label = f"the {other}-element companion"
        try:
            coarse = simulate(params, drive, t_end, companion)
        except Exception as exc:    # noqa: BLE001  (an estimate must never break the run)
            return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                     f"{label} cannot run ({type(exc).__name__}: {exc})", 0.0)
        note = "" if coarse.success else f"{label} failed ({coarse.message[:160]})"
        grid = np.asarray(coarse.t, dtype=float)
        m = int(np.searchsorted(grid, float(t[-1]) + 1e-12, side="right"))
        wall = time.perf_counter() - start
        if m == 0:
            return CompanionEstimate(math.nan, None, wall, note, 0.0)
        valid_until = float(grid[m - 1]) if note else None
        checked = int(np.searchsorted(times, float(t[-1]) + 1e-12, side="right"))
        peak = float(np.max(np.abs(tip[:checked]), initial=0.0))
        # both on the step grid: the run's every-step tip at the companion's samples
        return compare_tips(grid[:m], np.interp(grid[:m], times, tip),
                            np.asarray(coarse.tip_deflection)[:m], peak, threshold,
                            factor=factor, wall_time=wall, note=note, valid_until=valid_until)

    return estimate


def run_model(model: ANCFModel, params: LinkParams, settings: ANCFSettings, drive: Drive,
              t_end: float) -> SimulationResult:
    """Solve a model from :func:`build_model` to ``t_end`` and collect the result.

    No validation of dt here (:func:`simulate` does it), and no validity check
    (:func:`simulate` ends with it); ``wall_time`` is the solve time. When the solver stops
    early the result holds the steps the sensors recorded before the failure, with
    ``success`` False and the solver's message.
    """
    p, dt = params, settings.dt
    whole, last = X.time_steps(dt, t_end)          # a t_end off the grid: one shorter step
    steps = whole + (1 if last else 0)
    atol = settings.newton_tolerance(p, drive, t_end)
    sim, solver = X.solver_settings(
        dt, t_end, integrator=settings.integrator, spectral_radius=settings.resolved_spectral_radius(p, drive),
        relative_tolerance=settings.relative_tolerance, absolute_tolerance=atol,
        modified_newton=settings.modified_newton(p),
        discontinuous_tolerance=1e-4 * max(p.gear_ratio * p.friction_torque, 1e-2))
    status = X.run_dynamic(model.mbs, sim, solver, owner="ANCFSettings",
                           drive_parts=model.drive, dt=dt)
    rows = steps + 1
    if not status.ok:       # the converged steps before the failure
        rows = min(rows, X.stored_rows(model.mbs, _all_sensors(model)))
    if rows == 0:
        return _empty_result(p, settings, drive, status.message, status.wall_time,
                             status.stats)
    result = _collect(model, p, settings, drive, rows, status, atol, t_end)
    result.wall_time = status.wall_time
    result.stats["solve_time"] = status.wall_time
    return result


def _all_sensors(model: ANCFModel) -> list:
    """Every sensor of the model (drive train and link)."""
    out = list(model.drive.sensors.values())
    for value in model.sensors.values():
        out += value if isinstance(value, list) else [value]
    return out


def _collect(model: ANCFModel, p: LinkParams, settings: ANCFSettings, drive: Drive, rows: int,
             status: X.RunStatus, absolute_tolerance: float, t_end: float) -> SimulationResult:
    """The result from the first ``rows`` stored sensor rows (steps + 1 for a full run; its
    last row at t_end, after a shorter step where t_end is off the grid)."""
    mbs, dt = model.mbs, settings.dt
    h = X.drive_histories(mbs, model.drive, rows)
    t = X.step_times(dt, t_end, rows)
    S = model.sensors
    q, qd = link_history(model, rows)
    pos = q[:, -1, :2].copy()
    theta = h["hub_angle"]
    tip_deflection = -np.sin(theta) * pos[:, 0] + np.cos(theta) * pos[:, 1]
    fields = link_fields(q, qd, model.link.element_length, model.link.reduced_integration)
    EA, EI = p.axial_stiffness, p.bending_stiffness
    strain = (0.5 * EA * (fields["eps"] ** 2 @ fields["eps_w"]).sum(axis=1)
              + 0.5 * EI * (fields["kappa"] ** 2 @ fields["kappa_w"]).sum(axis=1))
    kinetic = (p.mass_per_length * fields["ke_density"] + 0.5 * model.hub_inertia
               * h["hub_rate"] ** 2 + h["rotor_kinetic"])
    pay_node, m_p, J_p = model.payload
    if pay_node is not None:
        v = X.sensor_data(mbs, S["payload_t"], None, rows)
        kinetic = kinetic + 0.5 * m_p * (v[:, 0] ** 2 + v[:, 1] ** 2) + 0.5 * J_p * v[:, 2] ** 2
    elif m_p > 0:
        kinetic = kinetic + 0.5 * m_p * (qd[:, -1, 0] ** 2 + qd[:, -1, 1] ** 2)
    structural = np.zeros(rows)
    if model.beta > 0:
        # Kelvin-Voigt: the trapezoidal rule's discrete dissipation of a linear damper,
        # sum over Gauss points of w * beta * (EA d_eps^2 + EI d_kappa^2) / dt per step
        d_eps = (np.diff(fields["eps"], axis=0) ** 2 @ fields["eps_w"]).sum(axis=1)
        d_kap = (np.diff(fields["kappa"], axis=0) ** 2 @ fields["kappa_w"]).sum(axis=1)
        structural = np.concatenate([[0.0], np.cumsum(model.beta * (EA * d_eps + EI * d_kap)
                                                      / X.step_lengths(dt, t_end, rows))])
    dissipated = h["friction_dissipated"] + h["bearing_dissipated"] + structural
    series = dict(t=t, hub_angle=theta, hub_rate=h["hub_rate"], rotor_angle=h["rotor_angle"],
                  tip_deflection=tip_deflection, hub_torque=h["hub_torque"])
    extra = dict(friction_torque=h["friction_torque"], bearing_torque=h["bearing_torque"],
                 applied_torque=h["applied_torque"], rotor_rate=h["rotor_rate"],
                 dissipated_friction=h["friction_dissipated"],
                 dissipated_bearing=h["bearing_dissipated"], dissipated_structural=structural)
    energy = dict(kinetic=kinetic, strain=strain, joint=h["joint_energy"],
                  dissipated=dissipated, input_work=h["input_work"])
    full_tip = (t, tip_deflection)
    pick = np.arange(rows)
    if settings.output_step is not None:
        k = max(1, int(round(settings.output_step / dt)))
        pick = np.arange(0, rows, k)
        if status.ok and pick[-1] != rows - 1:
            pick = np.append(pick, rows - 1)          # the run's end, t_end, as the AMM's
        series = {key: v[pick] for key, v in series.items()}
        energy = {key: v[pick] for key, v in energy.items()}
        extra = {key: v[pick] for key, v in extra.items()}
        pos = pos[pick]
    stations, shape = link_shape(q[pick], theta[pick], model.link, p.length,
                                 settings.n_stations)
    shape[:, -1] = series["tip_deflection"]         # the same tip, bit for bit
    sensors = link_sensors(q[pick], X.sensor_data(mbs, S["tip_tt"], None, rows)[pick],
                           model.link, p.thickness)
    stats = dict(status.stats, n_elements=settings.n_elements, dt=dt,
                 integrator=settings.integrator,
                 absolute_tolerance=absolute_tolerance,
                 modified_newton=settings.modified_newton(p))
    # non-finite values (a diverged state) are cut off by validity.finalize in simulate
    result = SimulationResult(model="ancf", tip_position=pos, energy=EnergyRecord(**energy),
                              success=status.ok, message=status.message, params=p,
                              settings=settings,
                              drive=drive.to_dict(), stats=stats, extra=extra,
                              stations=stations, deflection=shape, **sensors, **series)
    result._full_tip = full_tip      # every step's tip, for simulate's mesh check
    return result


def _station_weights(stations: np.ndarray, n: int, le: float) -> np.ndarray:
    """Hermite weights of r(x) at ``stations`` on the flattened nodal coordinates.

    Returns W (2, n_x, (n + 1) 4): r_x = W[0] q, r_y = W[1] q for q the (n + 1) nodes'
    (x, y, x', y') in a row (NodePoint2DSlope1 order); the element of x = L is the last.
    """
    stations = np.asarray(stations, dtype=float)
    element = np.minimum((stations / le).astype(int), n - 1)
    local = stations - element * le
    S = _hermite(local, le, 0)                                  # (n_x, 4)
    W = np.zeros((2, len(stations), (n + 1) * 4))
    rows = np.arange(len(stations))
    for comp in (0, 1):
        for j, (node_shift, slot) in enumerate(((0, 0), (0, 2), (1, 0), (1, 2))):
            W[comp, rows, (element + node_shift) * 4 + slot + comp] = S[:, j]
    return W


def link_shape(q_nodes: np.ndarray, theta: np.ndarray, link: LinkParts, length: float,
               n_stations: int) -> tuple[np.ndarray, np.ndarray]:
    """The link's transverse deflection at equally spaced stations.

    The cable's cubic Hermite interpolation of the nodal coordinates gives r(x) at each
    station x; the deflection is its component along the hub frame's y axis,
    −sin θ r_x + cos θ r_y (the station's undeformed position (x, 0) has none), + in the
    sense of positive rotation. At the clamp it is the pivot's own displacement (0 to the
    constraint's tolerance: set to 0), at the tip the tip deflection.

    Parameters
    ----------
    q_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates (:func:`link_history`).
    theta : ndarray
        (rows,) hub angle [rad].
    link : LinkParts
    length : float
        L [m].
    n_stations : int

    Returns
    -------
    stations : ndarray (n_stations,)
        [m], 0 … L.
    deflection : ndarray (rows, n_stations)
        [m].
    """
    from ...results import default_stations

    stations = default_stations(length, n_stations)
    W = _station_weights(stations, q_nodes.shape[1] - 1, link.element_length)
    flat = q_nodes.reshape(len(q_nodes), -1)
    rx, ry = flat @ W[0].T, flat @ W[1].T
    deflection = -np.sin(theta)[:, None] * rx + np.cos(theta)[:, None] * ry
    deflection[:, 0] = 0.0               # the clamp is at the pivot
    return stations, deflection


def link_sensors(q_nodes: np.ndarray, tip_acceleration: np.ndarray, link: LinkParts,
                 thickness: float) -> dict[str, np.ndarray]:
    """The link's sensor histories (:data:`flm_exu.outputs.OUTPUTS`) from nodal coordinates.

    ``root_strain``: (thickness/2) κ(0), κ = (r' × r'')/|r'|² of the first element at the
    clamp (r'' from its Hermite shape functions), + in tension on the trailing surface;
    ``tip_acceleration``: the tip node's inertial acceleration (as the integrator solved
    it) along the deformed normal (−y', x')/|r'| at the tip [m/s²].

    Parameters
    ----------
    q_nodes : ndarray
        (rows, n + 1, 4) absolute nodal coordinates.
    tip_acceleration : ndarray
        (rows, 4) the tip node's coordinate accelerations (ẍ, ÿ, ẍ', ÿ').
    link : LinkParts
    thickness : float
        Distance between the link's surfaces in the plane of motion [m].
    """
    d2 = _hermite(np.array([0.0]), link.element_length, 2)[0]
    q0, q1 = q_nodes[:, 0], q_nodes[:, 1]
    r2 = d2[0] * q0[:, :2] + d2[1] * q0[:, 2:] + d2[2] * q1[:, :2] + d2[3] * q1[:, 2:]
    r1 = q0[:, 2:]
    kappa = (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]) / (r1[:, 0] ** 2 + r1[:, 1] ** 2)
    slope = q_nodes[:, -1, 2:]
    a = np.asarray(tip_acceleration, dtype=float)
    normal = (-slope[:, 1] * a[:, 0] + slope[:, 0] * a[:, 1]) / np.hypot(slope[:, 0],
                                                                       slope[:, 1])
    return {"root_strain": 0.5 * thickness * kappa, "tip_acceleration": normal}


def natural_frequencies(params: LinkParams, n: int = 4,
                        settings: ANCFSettings | None = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the ANCF model linearised about rest.

    Undamped, friction-free (slip-free rest), free hub; the rigid-body rotation is dropped
    by frequency. Exudyn's ``ComputeODE2Eigenvalues`` with the constraints projected out.
    """
    settings = settings or ANCFSettings()
    model = build_model(params, settings, None, linear=True)
    f = X.eigenfrequencies(model.mbs, drop_below=1e-2 * _first_frequency(params))
    if len(f) < n:
        raise ValueError(f"the ancf model with ANCFSettings.n_elements = {settings.n_elements} "
                         f"has {len(f)} flexible frequencies; ask for n <= {len(f)} or raise "
                         f"n_elements")
    return f[:n]


def mode_shapes(params: LinkParams, n: int = 4, settings: ANCFSettings | dict | None = None,
                stations=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ANCF model's first ``n`` flexible modes about rest: frequencies, hub angles, shapes.

    The undamped, friction-free system of :func:`natural_frequencies` (``build_model(...,
    linear=True)``) linearised by Exudyn (:func:`flm_exu.models.exudyn_adapter.linear_system`); the
    constraints (pivot, clamp, payload joint) are eliminated on an orthonormal basis T of the
    null space of their Jacobian, the eigenproblem Tᵀ K T y = ω² Tᵀ M T y solved, the
    rigid-body mode dropped by frequency (as :func:`natural_frequencies`) and each q = T y
    mapped to the hub-frame deflection with the cable's Hermite interpolation, linearised
    about the straight link: v(x) = Δr_y(x) − x θ (:func:`link_shape` to first order). Used
    by :func:`flm_exu.figures.mode_shapes`.

    Parameters
    ----------
    params : LinkParams
    n : int
        Number of flexible modes, ≥ 1.
    settings : ANCFSettings or dict, optional
        The mesh (``n_elements``, ``reduced_integration``); default :class:`ANCFSettings`.
    stations : array_like, optional
        Positions along the link [m], within [0, L]; default ``settings.n_stations``.

    Returns
    -------
    frequencies : ndarray (n,)
        [Hz], ascending (those of :func:`natural_frequencies`).
    hub_angles : ndarray (n,)
        Hub angle θ of each mode [rad per unit of its shape's scale].
    shapes : ndarray (n, n_x)
        Hub-frame deflection v(x) of each mode at ``stations`` [m, same scale], v(0) = 0.
    """
    from scipy.linalg import eigh, null_space

    from ..._checks import integer
    from ...results import default_stations

    if isinstance(settings, dict):
        settings = ANCFSettings(**settings)
    settings = settings or ANCFSettings()
    n = integer("mode_shapes", "n", n, low=1)
    p = params
    if stations is None:
        x = default_stations(p.length, settings.n_stations)
    else:
        x = np.asarray(stations, dtype=float)
        if x.ndim != 1 or not np.all(np.isfinite(x)) or np.any(x < 0) \
                or np.any(x > p.length * (1 + 1e-12)):
            raise ValueError(f"mode_shapes: stations must be positions in [0, L = "
                             f"{p.length:g}] m, got {stations!r}")
        x = np.minimum(x, p.length)
    model = build_model(p, settings, None, linear=True)
    mbs, link = model.mbs, model.link
    M, _, K, G = X.linear_system(mbs)
    T = null_space(G) if G.size else np.eye(M.shape[0])
    Mr, Kr = T.T @ M @ T, T.T @ K @ T
    # Exudyn's numerical Jacobian: asymmetric by differentiation noise only
    omega2, y = eigh(0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T))
    f = np.sqrt(np.clip(omega2, 0.0, None)) / (2 * np.pi)
    keep = f > 1e-2 * _first_frequency(p)
    f, q = f[keep], T @ y[:, keep]
    if len(f) < n:
        raise ValueError(f"the ancf model with ANCFSettings.n_elements = {settings.n_elements} "
                         f"has {len(f)} flexible frequencies; ask for n <= {len(f)} or raise "
                         f"n_elements")
    f, q = f[:n], q[:, :n]
    hub = q[X.ode2_index(mbs, model.hub_node, 2)]
    nodal = np.stack([q[[X.ode2_index(mbs, k, c) for c in range(4)]] for k in link.nodes])
    W = _station_weights(x, len(link.nodes) - 1, link.element_length)
    # (n_nodes, 4, n) -> (n, n_nodes*4); the straight link's r_x(x) = x adds -x sin θ ~ 0
    flat = np.moveaxis(nodal, -1, 0).reshape(n, -1)
    shapes = flat @ W[1].T - hub[:, None] * x[None, :]
    shapes[:, x == 0.0] = 0.0            # the clamp is at the pivot
    return f, hub, shapes


def linear_plant(params: LinkParams, settings: ANCFSettings | None = None):
    """The ANCF model linearised about rest, as a :class:`flm_exu.control.SecondOrderPlant`
    (use :func:`flm_exu.linearize` as the entry point).

    M, C, K and the joint constraints from Exudyn's own linearisation of the assembled system
    (:func:`flm_exu.models.exudyn_adapter.linear_system`: hub, rotor and joint spring, cables with their
    Kelvin–Voigt damping β K, bearing damping G² c_b, payload); the constraints (pivot, clamp,
    payload joint) are eliminated by :meth:`~flm_exu.control.SecondOrderPlant.from_constrained`.
    Coulomb friction is left out (not differentiable at rest); the centrifugal terms vanish
    there. Input: G on the drive coordinate (the rotor's with a joint spring, the hub's
    otherwise). Outputs, linearised on the nodal displacements (tip node y, hub angle θ):
    ``tip_deflection`` y_L − L θ, ``endpoint`` y_L, ``tip_acceleration`` ÿ_L,
    ``root_strain`` (thickness/2) y''(0) from the first element's Hermite shape functions,
    ``hub_angle``, ``hub_rate``.
    """
    from ...control import SecondOrderPlant

    settings = settings or ANCFSettings()
    p = params
    model = build_model(p, settings, None, plant=True)
    mbs, link, parts = model.mbs, model.link, model.drive
    M, Cd, K, G = X.linear_system(mbs)
    n = M.shape[0]

    def row(node, coordinate, value=1.0):
        r = np.zeros(n)
        r[X.ode2_index(mbs, node, coordinate)] = value
        return r

    zero = np.zeros(n)
    hub = row(model.hub_node, 2)
    tip_y = row(link.nodes[-1], 1)
    d2 = _hermite(np.array([0.0]), link.element_length, 2)[0]
    # y''(0) = d2 . [y0, y0', y1, y1'] (NodePoint2DSlope1 coordinates x, y, x', y')
    curvature = (row(link.nodes[0], 1, d2[0]) + row(link.nodes[0], 3, d2[1])
                 + row(link.nodes[1], 1, d2[2]) + row(link.nodes[1], 3, d2[3]))
    outputs = {"hub_angle": (hub, zero, zero), "hub_rate": (zero, hub, zero),
               "tip_deflection": (tip_y - p.length * hub, zero, zero),
               "endpoint": (tip_y, zero, zero), "tip_acceleration": (zero, zero, tip_y),
               "root_strain": (0.5 * p.thickness * curvature, zero, zero)}
    b = row(parts.drive_node, parts.drive_coordinate, p.gear_ratio)
    plant = SecondOrderPlant.from_constrained(
        M, Cd, K, G, b, outputs, model="ancf",
        notes=f"ancf, {settings.n_elements} elements, Exudyn's linearisation about rest, "
              f"friction left out")
    return _rigid_mode_first(plant)


def _rigid_mode_first(plant):
    """The plant on coordinates whose first is the rigid rotation about the pivot, with its
    stiffness row and column exactly zero.

    The assembled K holds the rigid rotation's zero stiffness only to round-off (‖K r‖ ~
    1e-12 ‖K‖, axial modes up to 1e6 rad/s), and the state matrix's double eigenvalue at 0 is
    defective: its round-off split it into a real pair ±8e-5 1/s on the paper case (±9e-3
    with a 0.2 kg payload), so the plant looked unstable. In coordinates (rigid rotation r,
    an M-orthogonal complement) the first row and column of K are round-off and set to
    zero: the poles at 0 are exact, as for the AMM and the CMS (whose hub angle is such a
    coordinate); every other pole, the damping (a bearing's G² c_b acts on r) and all
    transfer functions are unchanged.
    """
    import scipy.linalg as sl

    from ...control import SecondOrderPlant

    M, Cd, K = plant.mass, plant.damping, plant.stiffness
    values, vectors = sl.eigh(K, M)
    k = int(np.argmin(np.abs(values)))
    scale = float(np.max(np.abs(values)))
    if abs(values[k]) > 1e-9 * scale:            # no rigid mode (e.g. a clamped hub)
        return plant
    rigid = vectors[:, k]
    # an M-orthogonal complement of r: the other eigenvectors (M-orthonormal already)
    T = np.column_stack([rigid, np.delete(vectors, k, axis=1)])
    K2, M2, C2 = T.T @ K @ T, T.T @ M @ T, T.T @ Cd @ T
    K2[0, :] = K2[:, 0] = 0.0
    # C = β K + bearing: the rigid row's β K part is K's round-off too (the bearing's is not)
    noise = np.abs(C2[0]) <= 1e-10 * float(np.max(np.abs(C2), initial=0.0))
    C2[0, noise] = C2[noise, 0] = 0.0
    M2, K2, C2 = (0.5 * (a + a.T) for a in (M2, K2, C2))
    rows = {name: tuple(c @ T for c in triple) for name, triple in plant.outputs.items()}
    names = ("rigid_rotation",) + tuple(f"r_{i + 2}" for i in range(T.shape[1] - 1))
    return SecondOrderPlant(mass=M2, damping=C2, stiffness=K2, input=T.T @ plant.input,
                            outputs=rows, coordinates=names, model=plant.model,
                            notes=plant.notes)


#: what the registry's memory refusal advises (Exudyn keeps every step's sensor rows until
#: the run ends, whatever the output step)
MEMORY_ADVICE = ("shorten t_end or enlarge dt (Exudyn keeps every step until the run ends: "
                 "a coarser output step does not help)")


def memory_estimate(params: LinkParams, drive: Drive, t_end: float,
                    settings: ANCFSettings | dict | None = None) -> int:
    """Peak memory of the time histories of a run [bytes], without building the model.

    Exudyn stores every sensor row of every step (``storeInternal``; nodal coordinates and
    rates of the n + 1 link nodes, the drive-train sensors, each with its time column) until
    the run ends, and :func:`_collect` then holds copies of the nodal histories and the Gauss-
    point fields of all steps at once. The sum is linear in the number of steps; the fixed
    part (the system itself, a few MB) is not counted. For a registry or a command line to
    refuse a run that cannot fit (``t_end = 1e6`` s at the default dt is 2e9 steps).

    Parameters
    ----------
    params : LinkParams
    drive : Drive
    t_end : float
        End time [s].
    settings : ANCFSettings, dict of changes, or None

    Returns
    -------
    int
        Estimated peak bytes.
    """
    if settings is None:
        settings = ANCFSettings()
    elif isinstance(settings, dict):
        settings = ANCFSettings(**settings)
    rows = float(t_end) / settings.dt + 1.0
    n = settings.n_elements
    kind = "prescribed" if drive.prescribed else "torque"
    payload = 4 if params.payload_inertia > 0 else 0
    # Exudyn: 2 (n + 1) node sensors of 1 + 4 columns, payload rates, drive train
    stored = 8 * (10 * (n + 1) + 5 + payload) + X.sensor_row_bytes(kind, params)
    # post-processing, all steps at once: the sensor copies and q, qd (n + 1 nodes x 4),
    # the element coordinates (2 x 8 n), the shape-function products (30 n) and the strain
    # and curvature fields with their temporaries (about 32 n), the drive histories
    work = 8 * (18 * (n + 1) + 78 * n + 40 + 4 * settings.n_stations)
    return int(math.ceil(rows * (stored + work)))
