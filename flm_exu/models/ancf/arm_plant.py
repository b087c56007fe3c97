r"""The ANCF arm linearised about its static equilibrium in a configuration (rest without
gravity; :func:`linear_arm_plant`), its
flexible frequencies (:func:`arm_frequencies`) and its equilibrium (:func:`arm_equilibrium`).

Exudyn's own linearisation of the assembled chain
(:func:`flm_exu.models.exudyn_adapter.linear_system`: the cables with their Kelvin–Voigt
damping β K, hubs, rotors on their housings, tip bodies, bearing damping), built as for a run
in the configuration (:func:`flm_exu.models.ancf.arm.build_arm` with ``plant=True``: no
friction, zero loads); the joints, clamps and tip-body constraints eliminated on the null
space of their Jacobian, and the n free joints' rigid motions put first with exactly zero
stiffness (:func:`flm_exu.models.plant.rigid_modes_first`: 2n poles at 0). Joint springs at
any joint: the torque on the rotor (the joint drive's ``Node1D``), its reaction on the
housing; friction left out (:func:`_plant_arm`).

Outputs as rows on the nodal coordinates, linearised about the straight links (link i
along φᵢ from its pivot Pᵢ): qᵢ = θᵢ − θ_{tip body i−1} (q₁ = θ₁); wᵢ(Lᵢ) = nᵢ · (Δr_tip −
ΔPᵢ) − Lᵢ Δθᵢ, nᵢ = (−sin φᵢ, cos φᵢ); the root strain (tᵢ/2) eᵢ × Δr''(0) (r'' of the first
element from its Hermite functions; r' = eᵢ, r'' = 0 at the reference). The same
definitions as the run's histories (:func:`flm_exu.models.ancf.arm.arm_reader`), to first
order.

Under gravity, about the static equilibrium held by the joint torques it needs
(:func:`flm_exu.models.exudyn_adapter.loaded_equilibrium`: Newton's method on the assembled
chain's static residual with the n joint angles held at the configuration, the holding
torques the n unknowns beside them; the cables sag, exactly as the nonlinear ANCF has them)
and Exudyn's linearisation there with what it leaves out added
(:func:`flm_exu.models.exudyn_adapter.loaded_linear_system`: the stiffness of the
constraint forces that hold the sagged arm, the pivots' forces and the clamps' moments,
∂(C_qᵀλ)/∂q by central differences; the prestressed cables' own stiffness is in Exudyn's
Jacobian at the deformed state). The outputs are then the run's own definitions
(:func:`flm_exu.models.ancf.arm.arm_reader`) differentiated at the equilibrium, and no
joint is free of stiffness (gravity's), so no pole is set to 0.
"""

from __future__ import annotations

import numpy as np

from .. import exudyn_adapter as X
from ...arm import ArmParams
from ...outputs import arm_outputs, parse_arm_output
from ..plant import ArmEquilibrium, ArmPlant, rigid_modes_first
from .arm import arm_reader, build_arm
from .elements import _hermite, link_shape
from .settings import ANCFSettings, _first_frequency

__all__ = ["linear_arm_plant", "arm_frequencies", "arm_equilibrium"]

_OWNER = "the ancf model of an arm"


def _plant_arm(arm: ArmParams) -> ArmParams:
    """The arm the plant is built of: Coulomb friction left out at every joint (not
    differentiable at rest; joint 1's drive leaves it out itself, the joints beyond would
    add their stick constraint)."""
    if all(s.friction_torque == 0 for s in arm.segments):
        return arm
    return arm.replace(segments=tuple(s.replace(friction_torque=0.0) for s in arm.segments))


def _inputs_and_rows(model, arm: ArmParams) -> tuple[np.ndarray, dict]:
    """B (the generalised forces of unit motor torques) and every arm output's rows on the
    ODE2 coordinates, linearised about the straight links."""
    mbs, n = model.mbs, arm.n_joints
    size = int(mbs.systemData.ODE2Size())

    def row(node, coordinate, value=1.0):
        r = np.zeros(size)
        r[X.ode2_index(mbs, node, coordinate)] = value
        return r

    parents = [None] + [model.tips[i][0] for i in range(n - 1)]
    B = np.zeros((size, n))
    B[:, 0] = row(model.first.drive_node, model.first.drive_coordinate,
                  arm.segments[0].gear_ratio)
    for i in range(1, n):
        # the torque on the drive coordinate (the rotor with a joint spring, else hub i),
        # its reaction on the housing
        g, joint = arm.segments[i].gear_ratio, model.joints[i - 1]
        B[:, i] = (row(joint.drive_node, joint.drive_coordinate, g)
                   - row(joint.parent_node, joint.parent_coordinate, g))
    zero = np.zeros(size)
    outputs = {}
    for name in arm_outputs(n):
        kind, j = parse_arm_output(name)
        i = j - 1
        phi = model.angles[i]
        c, s = np.cos(phi), np.sin(phi)
        angle = row(model.hubs[i], 2) - (zero if i == 0 else row(parents[i], 2))
        link = model.links[i]
        if kind == "joint_angle":
            outputs[name] = (angle, zero, zero)
        elif kind == "joint_rate":
            outputs[name] = (zero, angle, zero)
        elif kind == "tip_deflection":
            tip = link.nodes[-1]
            pivot = (zero if i == 0 else
                     -s * row(model.hubs[i], 0) + c * row(model.hubs[i], 1))
            r = (-s * row(tip, 0) + c * row(tip, 1) - pivot
                 - arm.segments[i].length * row(model.hubs[i], 2))
            outputs[name] = (r, zero, zero)
        else:
            w = _hermite(np.array([0.0]), link.element_length, 2)[0]
            k0, k1 = link.nodes[:2]
            r2 = [w[0] * row(k0, a) + w[1] * row(k0, 2 + a) + w[2] * row(k1, a)
                  + w[3] * row(k1, 2 + a) for a in (0, 1)]
            outputs[name] = (0.5 * arm.segments[i].thickness * (c * r2[1] - s * r2[0]),
                             zero, zero)
    return B, outputs


def _loaded(arm: ArmParams, settings: ANCFSettings):
    """The chain under gravity at its static equilibrium: (model, B, rows, the adapter's
    LoadedEquilibrium, the ArmEquilibrium); the system's current state left there."""
    model = build_arm(arm, settings, None, plant=True)
    B, outputs = _inputs_and_rows(model, arm)
    n = arm.n_joints
    held = np.array([outputs[f"joint_angle_{i + 1}"][0] for i in range(n)])
    state = X.loaded_equilibrium(model.mbs, B, held,
                                 scale=sum(s.length for s in arm.segments), owner=_OWNER)
    names = arm_outputs(n, ("tip_deflection", "root_strain"))
    values, grads = X.output_rows(model.mbs, arm_reader(model, arm, names), names,
                                  state.coordinates)
    zero = np.zeros_like(state.coordinates)
    for name in names:
        outputs[name] = (grads[name], zero, zero)
    return model, B, outputs, state, _report(model, arm, settings, state, values)


def _report(model, arm: ArmParams, settings: ANCFSettings, state, values) -> ArmEquilibrium:
    """The ArmEquilibrium of the loaded chain (its current state the equilibrium)."""
    mbs, OV = model.mbs, X.OV
    n = arm.n_joints
    gears = np.array([s.gear_ratio for s in arm.segments])
    stations, shapes = [], []
    for i, (p, link) in enumerate(zip(arm.segments, model.links)):
        hub = np.asarray(mbs.GetNodeParameter(model.hubs[i], "referenceCoordinates"), float) \
            + np.asarray(mbs.GetNodeOutput(model.hubs[i], OV.Coordinates), float)
        q = np.array([np.asarray(mbs.GetNodeParameter(k, "referenceCoordinates"), float)
                      + np.asarray(mbs.GetNodeOutput(k, OV.Coordinates), float)
                      for k in link.nodes])[None]
        q[:, :, :2] -= hub[:2]
        x, shape = link_shape(q, np.array([hub[2]]), link, p.length, settings.n_stations)
        shape = shape[0]
        shape[-1] = values[f"tip_deflection_{i + 1}"]
        stations.append(x)
        shapes.append(shape)
    return ArmEquilibrium(
        configuration=np.array(arm.joint_angles, dtype=float), holding_torque=state.inputs,
        joint_torque=gears * state.inputs,
        tip_deflection=np.array([values[f"tip_deflection_{i + 1}"] for i in range(n)]),
        root_strain=np.array([values[f"root_strain_{i + 1}"] for i in range(n)]),
        stations=stations, deflection=shapes, gravity=arm.gravity,
        rotor_angle=X.rotor_angles(mbs, [model.first, *model.joints], arm.joint_angles,
                                   state.coordinates))


def linear_arm_plant(arm: ArmParams, settings: ANCFSettings) -> ArmPlant:
    """The ANCF arm linearised about its static equilibrium in ``arm.joint_angles`` (rest
    without gravity; see the module). With a joint spring the torque acts on its rotor
    (the single link's convention); under gravity the spring carries the holding torque, its
    rotor at qᵢ + Gᵢ uᵢ / K_s (``equilibrium.rotor_angle``); friction is left out."""
    arm = _plant_arm(arm)
    n = arm.n_joints
    if arm.gravity is None:
        model = build_arm(arm, settings, None, plant=True)
        B, outputs = _inputs_and_rows(model, arm)
        M, C, K, G = X.linear_system(model.mbs)
        equilibrium, free, about = _rest(arm, settings), n, "rest"
    else:
        model, B, outputs, state, equilibrium = _loaded(arm, settings)
        M, C, K, G = X.loaded_linear_system(model.mbs, state)
        free = 0
        about = (f"the static equilibrium under gravity (Newton iterations: "
                 f"{state.iterations}; the constraint forces' stiffness added)")
    T = _null_space(G, M.shape[0])
    project = lambda a: T.T @ a @ T  # noqa: E731
    rows = {name: tuple(r @ T for r in triple) for name, triple in outputs.items()}
    Mr, Cr, Kr, Br, rows, coordinates = rigid_modes_first(
        project(M), project(C), project(K), T.T @ B, rows, free)
    return ArmPlant(mass=Mr, damping=Cr, stiffness=Kr, input=Br, outputs=rows,
                    coordinates=coordinates, model="ancf", mass_normalised=True,
                    notes=f"ancf arm, {settings.n_elements} elements per link, Exudyn's "
                          f"linearisation about {about}, friction left out",
                    equilibrium=equilibrium)


def _null_space(G: np.ndarray, size: int) -> np.ndarray:
    from scipy.linalg import null_space

    return null_space(G, rcond=1e-10) if G.size else np.eye(size)


def arm_frequencies(arm: ArmParams, n: int, settings: ANCFSettings | None) -> np.ndarray:
    """First ``n`` flexible frequencies [Hz] of the ANCF arm about rest in its
    ``joint_angles``, joints free, gravity and damping left out (Exudyn's
    ``ComputeODE2Eigenvalues`` with the constraints projected out; the n rigid motions
    dropped by frequency, below 1e-2 of the lowest segment's first frequency)."""
    settings = settings or ANCFSettings()
    model = build_arm(arm.replace(gravity=None), settings, None, plant=True)
    floor = 1e-2 * min(_first_frequency(s) for s in arm.segments)
    f = X.eigenfrequencies(model.mbs, drop_below=floor)
    if len(f) < n:
        raise ValueError(f"the ancf arm with ANCFSettings.n_elements = {settings.n_elements} "
                         f"has {len(f)} flexible frequencies; ask for n <= {len(f)} or raise "
                         f"n_elements")
    return f[:n]


def _rest(arm: ArmParams, settings: ANCFSettings) -> ArmEquilibrium:
    from ...results import default_stations

    n = arm.n_joints
    stations = [default_stations(s.length, settings.n_stations) for s in arm.segments]
    return ArmEquilibrium(configuration=np.array(arm.joint_angles, dtype=float),
                          holding_torque=np.zeros(n), joint_torque=np.zeros(n),
                          tip_deflection=np.zeros(n), root_strain=np.zeros(n),
                          stations=stations, deflection=[np.zeros_like(x) for x in stations],
                          gravity=None, rotor_angle=np.array(arm.joint_angles, dtype=float))


def arm_equilibrium(arm: ArmParams, settings: ANCFSettings) -> ArmEquilibrium:
    """The ANCF arm's static equilibrium at rest in ``arm.joint_angles``: rest without
    gravity, under gravity the sagged chain and its holding torques (see the module)."""
    arm = _plant_arm(arm)
    if arm.gravity is None:
        return _rest(arm, settings)
    return _loaded(arm, settings)[-1]
