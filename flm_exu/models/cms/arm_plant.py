r"""The CMS arm linearised about its static equilibrium in a configuration (rest without
gravity; :func:`linear_arm_plant`) and that equilibrium (:func:`arm_equilibrium`).

Exudyn's own linearisation of the assembled chain
(:func:`flm_exu.models.exudyn_adapter.linear_system`: the reduced bodies with their
Kelvin–Voigt damping β K, hubs, rotors on their housings, the massless housings, bearing
damping), built as for a run in the configuration (:func:`flm_exu.models.cms.arm.build_arm`
with ``plant=True``: no friction, zero loads); the frames' planar coordinate constraints,
the pivots, the housings' clamps to the tip faces eliminated on the null space of their
Jacobian, and the free joints' rigid motions put first with exactly zero stiffness
(:func:`flm_exu.models.plant.rigid_modes_first`: 2n poles at 0, a sprung joint turning
with its rotor). Joint springs at any joint: the torque on the rotor (the joint drive's
``Node1D``), its reaction on the housing; friction left out (:func:`_plant_arm`).
As the ANCF arm's plant (:mod:`flm_exu.models.ancf.arm_plant`), on the same chain the runs
and :func:`flm_exu.models.cms.arm.arm_frequencies` (``natural_frequencies("cms", arm)``)
use: its undamped flexible poles are those frequencies (tests/test_arm_cms_control.py).

Outputs as rows on the coordinates, the same definitions as the run's histories and the
Feedback's readings (:func:`flm_exu.models.cms.arm.arm_reader`), which are linear in them:
qᵢ = frame i's rotation − housing i−1's (q₁ frame 1's), the tip face's centre in link i's
frame (its y row on link i's modal coordinates), the root strain (tᵢ/2) κ(0) · q (offered as
in the runs; the cms never vouches for it).

Under gravity, as the ANCF arm's (:mod:`flm_exu.models.ancf.arm_plant`): the static
equilibrium with the n joint angles held by the torques they need
(:func:`flm_exu.models.exudyn_adapter.loaded_equilibrium`, Newton's method on the chain's
static residual: the links sag in their modes, the frames turn with the tip faces' slopes)
and Exudyn's linearisation there with what it leaves out added
(:func:`flm_exu.models.exudyn_adapter.loaded_linear_system`: the stiffness of the
constraint forces, the pivots' forces and the clamps' moments, and of gravity's point
force on each body, whose generalised force turns with the frame and the modes; both by
central differences). The outputs are the run's own (:func:`flm_exu.models.cms.arm.arm_reader`)
differentiated at the equilibrium; no pole is set to 0. An offset payload is refused under
gravity, as the run refuses it (:func:`flm_exu.models.cms.arm.check_arm_run`). Validity
under gravity: the reduced bodies are linear in their deformation, so gravity's axial loads
do not stiffen them (a two-link arm of the Table I link sagging 6 % of its length: first
flexible frequency 14.8 Hz, the ANCF's 17.3 Hz); a plant whose stiffening estimate
(:func:`stiffening_estimate`) exceeds ``CMSSettings.max_stiffening_error`` is refused (its
equilibrium too: an axial load scales a beam-column's sag alike), so is a sag beyond
``max_deflection`` of a link's length.
"""

from __future__ import annotations

import numpy as np

from ...arm import ArmParams
from ...outputs import arm_outputs, parse_arm_output
from ..plant import ArmEquilibrium, ArmPlant, refuse_sag, rigid_modes_first
from .settings import CMSSettings, check_mesh_size

__all__ = ["linear_arm_plant", "arm_equilibrium"]

_OWNER = "the cms model of an arm"


def _refuse(arm: ArmParams, settings: CMSSettings, what: str) -> None:
    """Refuse, before anything is meshed, what the plant cannot be: an offset payload beyond
    segment 0 or under gravity (the run refuses it:
    :func:`flm_exu.models.cms.arm.check_arm_run`), a mesh that does not fit a segment."""
    for i, s in enumerate(arm.segments):
        if s.payload_offset > 0 and (i > 0 or arm.gravity is not None):
            where = ("its frame translates" if i > 0 else "gravity acts on its first moment")
            raise ValueError(f"ArmParams.segments[{i}].payload_offset = {s.payload_offset!r} "
                             f"m: {_OWNER} holds an offset payload only on segment 0 without "
                             f"gravity (here {where}, as the run refuses it); use "
                             f"payload_offset=0 for segment {i}, or the 'ancf' or 'amm' model")
        try:
            check_mesh_size(s, settings)
        except ValueError as exc:
            raise ValueError(f"ArmParams.segments[{i}]: {exc}") from None


def _plant_arm(arm: ArmParams) -> ArmParams:
    """The arm the plant is built of: Coulomb friction left out at every joint (not
    differentiable at rest; joint 1's drive leaves it out itself, the joints beyond would
    add their stick constraint)."""
    if all(s.friction_torque == 0 for s in arm.segments):
        return arm
    return arm.replace(segments=tuple(s.replace(friction_torque=0.0) for s in arm.segments))


def _inputs_and_rows(model, arm: ArmParams, settings: CMSSettings) -> tuple[np.ndarray, dict]:
    """B (the generalised forces of unit motor torques) and every arm output's rows on the
    ODE2 coordinates (linear in them, see the module)."""
    from .. import exudyn_adapter as ex
    from .arm import _HOUSING_COORDINATE, _face
    from .stations import station_operator
    from .system import HUB_COORDINATE

    mbs, n = model.mbs, arm.n_joints
    size = int(mbs.systemData.ODE2Size())

    def row(node, coordinate, value=1.0):
        r = np.zeros(size)
        r[ex.ode2_index(mbs, node, coordinate)] = value
        return r

    def modal_row(link, values):
        r = np.zeros(size)
        start = ex.ode2_index(mbs, link.modal, 0)
        r[start:start + len(values)] = values
        return r

    links = model.links
    angle = [row(links[0].frame, HUB_COORDINATE)]
    angle += [row(links[i].frame, HUB_COORDINATE) - row(links[i - 1].housing,
                                                         _HOUSING_COORDINATE)
              for i in range(1, n)]
    B = np.zeros((size, n))
    B[:, 0] = row(model.first.drive_node, model.first.drive_coordinate,
                  arm.segments[0].gear_ratio)
    for i in range(1, n):
        # the torque on the drive coordinate (the rotor with a joint spring, else frame i),
        # its reaction on housing i−1
        g, joint = arm.segments[i].gear_ratio, model.joints[i - 1]
        B[:, i] = (row(joint.drive_node, joint.drive_coordinate, g)
                   - row(joint.parent_node, joint.parent_coordinate, g))
    zero = np.zeros(size)
    outputs = {}
    for name in arm_outputs(n):
        kind, j = parse_arm_output(name)
        i = j - 1
        if kind == "joint_angle":
            outputs[name] = (angle[i], zero, zero)
        elif kind == "joint_rate":
            outputs[name] = (zero, angle[i], zero)
        elif kind == "tip_deflection":
            _, face = _face(links[i].basis)
            outputs[name] = (modal_row(links[i], np.asarray(face[1], dtype=float)), zero,
                             zero)
        else:                                               # root_strain
            shape = station_operator(links[i].basis, arm.segments[i], settings)
            outputs[name] = (modal_row(links[i], 0.5 * arm.segments[i].thickness
                                       * np.asarray(shape.curvature, dtype=float)),
                             zero, zero)
    return B, outputs


def _loaded(arm: ArmParams, settings: CMSSettings):
    """The chain under gravity at its static equilibrium: (model, B, rows, the adapter's
    LoadedEquilibrium, the ArmEquilibrium); the system's current state left there."""
    from .. import exudyn_adapter as ex
    from .arm import arm_reader, build_arm

    model = build_arm(arm, settings, None, plant=True)
    B, outputs = _inputs_and_rows(model, arm, settings)
    n = arm.n_joints
    held = np.array([outputs[f"joint_angle_{i + 1}"][0] for i in range(n)])
    state = ex.loaded_equilibrium(model.mbs, B, held,
                                  scale=sum(s.length for s in arm.segments), owner=_OWNER)
    # the tip and strain are linear in the modal coordinates (their rows stand); their
    # values at the sag from the run's own reader
    names = arm_outputs(n, ("tip_deflection", "root_strain"))
    values, _ = ex.output_rows(model.mbs, arm_reader(model, arm, names, settings), names,
                               state.coordinates, step=None)
    refuse_sag(_OWNER, "CMSSettings.max_deflection", settings.max_deflection,
               [values[f"tip_deflection_{i + 1}"] for i in range(n)], arm.segments,
               "(the reduced body is linear in its deformation); use the 'ancf' model "
               "(geometrically exact) or stiffer links")
    return model, B, outputs, state, _report(model, arm, settings, state, values)


def _check_stiffening(arm: ArmParams, settings: CMSSettings) -> None:
    """Refuse a plant under gravity whose missing stress stiffening moves its flexible
    frequencies beyond ``CMSSettings.max_stiffening_error`` (:func:`stiffening_estimate`)."""
    bound = settings.max_stiffening_error
    if arm.gravity is None or bound is None:
        return
    from ..amm.arm_plant import gravity_stiffening_estimate   # the amm's (numba on demand)

    estimate = gravity_stiffening_estimate(arm)
    if estimate > bound:
        raise ValueError(
            f"{_OWNER}: under gravity the links' axial loads stiffen (or, compressed, "
            f"soften) their bending, which the reduced bodies lack; estimated "
            f"{estimate:.3g} of the first flexible frequencies or of the sag (the amm arm "
            f"with and without geometric_stiffening), beyond "
            f"CMSSettings.max_stiffening_error = {bound:g}; use the 'ancf' model (its cables "
            f"carry the prestress), or max_stiffening_error=None to accept the linear body")


def _report(model, arm: ArmParams, settings: CMSSettings, state, values) -> ArmEquilibrium:
    """The ArmEquilibrium of the loaded chain: each link's sag at its stations from its
    modal coordinates (the run's shape operator)."""
    from .. import exudyn_adapter as ex
    from .stations import station_operator

    n = arm.n_joints
    gears = np.array([s.gear_ratio for s in arm.segments])
    stations, shapes = [], []
    for i, (p, link) in enumerate(zip(arm.segments, model.links)):
        shape = station_operator(link.basis, p, settings)
        start = ex.ode2_index(model.mbs, link.modal, 0)
        q = state.coordinates[start:start + shape.deflection.shape[1]]
        deflection = shape.deflection @ q + shape.offset
        deflection[-1] = values[f"tip_deflection_{i + 1}"]
        stations.append(np.asarray(shape.stations, dtype=float))
        shapes.append(deflection)
    return ArmEquilibrium(
        configuration=np.array(arm.joint_angles, dtype=float), holding_torque=state.inputs,
        joint_torque=gears * state.inputs,
        tip_deflection=np.array([values[f"tip_deflection_{i + 1}"] for i in range(n)]),
        root_strain=np.array([values[f"root_strain_{i + 1}"] for i in range(n)]),
        stations=stations, deflection=shapes, gravity=arm.gravity,
        rotor_angle=ex.rotor_angles(model.mbs, [model.first, *model.joints], arm.joint_angles,
                                    state.coordinates))


def linear_arm_plant(arm: ArmParams, settings: CMSSettings) -> ArmPlant:
    """The CMS arm linearised about its static equilibrium in ``arm.joint_angles`` (rest
    without gravity; see the module)."""
    from .. import exudyn_adapter as ex
    from .arm import build_arm

    arm = _plant_arm(arm)
    _refuse(arm, settings, "linear plant")
    _check_stiffening(arm, settings)
    if arm.gravity is None:
        model = build_arm(arm, settings, None, plant=True)
        B, outputs = _inputs_and_rows(model, arm, settings)
        M, C, K, G = ex.linear_system(model.mbs)
        equilibrium = _rest(arm, settings, [link.basis for link in model.links])
        free = arm.n_joints    # a sprung joint turns with its rotor: n rigid motions still
        about = "rest"
    else:
        model, B, outputs, state, equilibrium = _loaded(arm, settings)
        M, C, K, G = ex.loaded_linear_system(model.mbs, state)
        free = 0
        about = (f"the static equilibrium under gravity (Newton iterations: "
                 f"{state.iterations}; the constraint forces' and gravity's stiffness added)")
    T = _null_space(G, M.shape[0])
    project = lambda a: T.T @ a @ T  # noqa: E731
    rows = {name: tuple(r @ T for r in triple) for name, triple in outputs.items()}
    Mr, Cr, Kr, Br, rows, coordinates = rigid_modes_first(
        project(M), project(C), project(K), T.T @ B, rows, free)
    return ArmPlant(mass=Mr, damping=Cr, stiffness=Kr, input=Br, outputs=rows,
                    coordinates=coordinates, model="cms", mass_normalised=True,
                    notes=f"cms arm, {settings.n_modes} Craig-Bampton modes per link, "
                          f"Exudyn's linearisation about {about}, friction left out",
                    equilibrium=equilibrium)


def _null_space(G: np.ndarray, size: int) -> np.ndarray:
    from scipy.linalg import null_space

    return null_space(G, rcond=1e-10) if G.size else np.eye(size)


def _rest(arm: ArmParams, settings: CMSSettings, bases=None) -> ArmEquilibrium:
    from ...results import default_stations

    n = arm.n_joints
    stations = [default_stations(s.length, settings.n_stations) for s in arm.segments]
    return ArmEquilibrium(configuration=np.array(arm.joint_angles, dtype=float),
                          holding_torque=np.zeros(n), joint_torque=np.zeros(n),
                          tip_deflection=np.zeros(n), root_strain=np.zeros(n),
                          stations=stations, deflection=[np.zeros_like(x) for x in stations],
                          gravity=None, rotor_angle=np.array(arm.joint_angles, dtype=float))


def arm_equilibrium(arm: ArmParams, settings: CMSSettings) -> ArmEquilibrium:
    """The CMS arm's static equilibrium at rest in ``arm.joint_angles``: rest without
    gravity, under gravity the sagged chain and its holding torques (see the module)."""
    arm = _plant_arm(arm)
    _refuse(arm, settings, "equilibrium")
    # the sag lacks the same stiffening (a beam-column's axial load scales its deflection)
    _check_stiffening(arm, settings)
    if arm.gravity is None:
        return _rest(arm, settings)
    return _loaded(arm, settings)[-1]
