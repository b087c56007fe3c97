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
  β = :func:`flm_exu.models.beam_modes.kelvin_voigt_coefficient` — the same β as the AMM, so the
  first flexible mode decays with ζ₁ = ``damping_ratio`` and mode i with ζᵢ = β ωᵢ / 2 (checked with
  complex eigenvalues in the prototype: ζ = 0.0200, 0.0528, 0.0974 for ζ₁ = 0.02).
- Payload: a ``MassPoint2D`` on the tip node; with ``payload_inertia > 0`` or
  ``payload_offset > 0`` a rigid body (mass and rotary inertia, its node at its centre of mass
  ``payload_offset`` beyond the tip) clamped to the tip cable's end by a second
  ``GenericJoint``.

Energies
--------
No Python runs inside the time loop except one pre-step call (the torque sample): the sensors
store nodal coordinates and rates (C++), and the energies follow in numpy from the element's
own formulas (:func:`link_fields`: ε = |r'| − 1, κ = (r' × r'')/|r'|², axial terms on 4 Gauss
points and bending on 2 with the default reduced integration, 5 and 3 without, consistent mass),
which reproduce Exudyn's ``KineticEnergy`` and ``PotentialEnergy`` element outputs to round-off
(tested) at a third of the cost of calling them per step. Kinetic: cables + ½ J_hub θ̇² + rotor +
payload; strain: cables; joint: ½ K_s (θ − φ)². Dissipated: friction and bearing as the trapezoidal
work of their torques (:func:`flm_exu.models.exudyn_adapter.drive_histories`), structural damping
from ε and κ at the Gauss points, dD = Σ w β (EA Δε² + EI Δκ²) / Δt per step — the trapezoidal
rule's own discrete dissipation of a linear damper (Δq = Δt · mean rate).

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
- A :class:`~flm_exu.drives.Feedback` drive reads every output from the state at each sample
  instant (``_feedback_readers``) and holds the torque (zero-order hold, each sample's
  impulse exact, second order in dt: :func:`flm_exu.models.exudyn_adapter.add_drive`); its Newton
  tolerance falls to the 1e-6 N floor unless ``Feedback.saturation`` bounds the torque.
- Torque breakpoints may lie off the step grid (shaped inputs): the samples around them keep
  the torque's impulse and first moment (:func:`flm_exu.models.exudyn_adapter.projected_sample`).
- :func:`linear_plant`: Exudyn's own linearisation about rest, constraints eliminated, for
  :func:`flm_exu.linearize` (tests/test_exudyn_control.py).

Modules
-------
:mod:`~.settings` (:class:`ANCFSettings`), :mod:`~.elements` (the cable elements in Exudyn
and their formulas in numpy), :mod:`~.system` (:func:`build_model`: the assembled system),
:mod:`~.collect` (:func:`run_model`: solve and collect), :mod:`~.checks` (the validity range
and the mesh check), :mod:`~.plant` (linearisation: frequencies, mode shapes, plant) and
:mod:`~.model` (:class:`~.model.ANCF`, the contract; :func:`simulate`; the memory estimate);
:mod:`~.arm` (the same model of a serial arm, :class:`~flm_exu.arm.ArmParams`: the chain,
its checks and its :class:`~flm_exu.arm_results.ArmResult`).
"""

from .settings import ANCFSettings, SettingsTypeError, residual_roundoff_floor
from .elements import (LinkParts, add_link, gauss_points, link_fields, link_sensors,
                       link_shape, static_tip_displacement)
from .system import ANCFModel, build_model, exudyn_link_energies, link_history
from .collect import ANCFPlan, RunOutcome, run_model
from .plant import linear_plant, mode_shapes, natural_frequencies
from .arm import ArmPlan, ArmSystem, build_arm, check_arm_run, run_arm
from .model import ANCF, MEMORY_ADVICE, memory_estimate, simulate

__all__ = ["ANCFSettings", "ANCFModel", "ANCFPlan", "RunOutcome", "ANCF", "LinkParts",
           "add_link", "build_model", "run_model", "gauss_points", "link_fields",
           "link_history", "link_shape", "link_sensors", "exudyn_link_energies",
           "static_tip_displacement", "residual_roundoff_floor", "simulate",
           "natural_frequencies", "mode_shapes", "linear_plant", "memory_estimate",
           "MEMORY_ADVICE", "SettingsTypeError", "ArmPlan", "ArmSystem", "build_arm",
           "check_arm_run", "run_arm"]
