r"""The AMM arm linearised about a static equilibrium (:func:`linear_arm_plant`), and that
equilibrium (:func:`arm_equilibrium`).

The arm's equations (:mod:`flm_exu.models.amm.arm`) are M(z) z̈ + h(z, ż) + K z + D ż =
B G u − ∂V/∂z, z = (q, δ), V gravity's potential. At rest in the configuration q₀ under
gravity the links sag to δ₀ and the joints need the torques u₀:

    K_δ δ₀ + ∂V/∂δ (q₀, δ₀) = 0,      Gᵢ u₀ᵢ = ∂V/∂qᵢ (q₀, δ₀)

(δ₀ by Newton's method from 0). A sprung joint (its rotor coordinate ψᵢ, the gearbox
output's turn in its housing: :class:`~flm_exu.models.amm.arm.ArmSystem`) passes the holding
torque through its spring, which V does not see (the rotor turns about its own axis):
K_s (ψ₀ᵢ − q₀ᵢ) = Gᵢ u₀ᵢ, so ψ₀ᵢ = q₀ᵢ + Gᵢ u₀ᵢ / K_s, the spring pre-loaded (a run starts
with it relaxed, ψ = q: at rest there only without gravity). About (z₀, u₀) the
velocity terms h, quadratic in ż, and M(z) z̈ vanish to first order, so

    M(z₀) Δz̈ + D Δż + (K + ∂²V/∂z²(z₀)) Δz = B G Δu

exactly: the linear plant is the model's own equations linearised, gravity's stiffness (the
pendulum terms and, with ``geometric_stiffening``, gravity's axial load on the links)
included. ∂V/∂z and ∂²V/∂z² by central differences of the compiled potential
(:func:`flm_exu.models.amm.arm_kernels._arm_rows`, all perturbed states in one call):
steps 1e-6 and 1e-4 (radians; for modal coordinates the same tip displacement over L),
relative errors ~1e-10 and ~1e-8. Without gravity V ≡ 0: the equilibrium is rest and the n
free joints give 2n poles at exactly 0.
"""

from __future__ import annotations

import numpy as np

from ...arm import ArmParams
from ...outputs import arm_outputs
from ...results import default_stations
from ..plant import ArmEquilibrium, ArmPlant, refuse_sag
from .arm import ArmSystem, build_arm_system, measurement_rows
from .arm_kernels import _arm_rows
from .settings import AMMSettings

__all__ = ["arm_equilibrium", "linear_arm_plant", "gravity_stiffening_estimate"]

_OWNER = "the amm model of an arm"
#: Newton iterations for the static sag (it converges in 1–3: V is nearly linear in δ)
_MAX_NEWTON = 20


def _potential(system: ArmSystem, Z: np.ndarray) -> np.ndarray:
    """Gravity's potential V [J] at each row of Z (k, N), at rest."""
    N = system.N
    Z = np.atleast_2d(Z)
    Y = np.zeros((len(Z), 2 * N + 2))
    Y[:, :N] = Z
    k = len(Z)
    kinetic, potential, end = np.zeros(k), np.zeros(k), np.zeros((k, 2))
    _arm_rows(Y, *system.kernel_args(), system.rotations, kinetic, potential, end,
              np.zeros((N, N)))
    return potential


def _steps(system: ArmSystem, base: float) -> np.ndarray:
    """Difference steps per coordinate: ``base`` [rad] for the joints, for link i's modal
    coordinate k the amplitude that moves its tip by ``base`` Lᵢ."""
    n, m = system.n, system.m
    h = np.full(system.N, base)
    for i in range(n):
        tip = np.abs(system.tip_value[i])
        h[n + i * m:n + (i + 1) * m] = base * system.lengths[i] / np.maximum(tip, 1e-12)
    return h


def _gradient(system: ArmSystem, z: np.ndarray) -> np.ndarray:
    h = _steps(system, 1e-6)
    E = np.diag(h)
    V = _potential(system, np.vstack([z + E, z - E]))
    N = system.N
    return (V[:N] - V[N:]) / (2 * h)


def _hessian(system: ArmSystem, z: np.ndarray) -> np.ndarray:
    N = system.N
    h = _steps(system, 1e-4)
    E = np.diag(h)
    rows = []
    for j in range(N):
        for k in range(N):
            for sj, sk in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                rows.append(z + sj * E[j] + sk * E[k])
    V = _potential(system, np.array(rows)).reshape(N, N, 4)
    H = (V[..., 0] - V[..., 1] - V[..., 2] + V[..., 3]) / (4 * np.outer(h, h))
    return 0.5 * (H + H.T)


def _stiffness(system: ArmSystem) -> np.ndarray:
    """The links' modal blocks and the joint springs K_s on (ψᵢ, qᵢ) [N m/rad, ...]."""
    return system.linear_matrices(system.start())[2]


def _equilibrium_state(system: ArmSystem) -> tuple[np.ndarray, np.ndarray, int]:
    """(z₀, holding motor torques u₀ [N m], Newton iterations) at rest in the start
    configuration."""
    n, N = system.n, system.N
    z = system.start()
    if system.gravity == 0.0:
        return z, np.zeros(n), 0
    K = _stiffness(system)
    flex = slice(n, N)
    iterations = 0
    for iterations in range(1, _MAX_NEWTON + 1):
        residual = (K @ z + _gradient(system, z))[flex]
        J = (K + _hessian(system, z))[flex, flex]
        step = np.linalg.solve(J, -residual)
        z[flex] += step
        scale = max(float(np.max(np.abs(z[flex]), initial=0.0)), 1e-300)
        if float(np.max(np.abs(step))) <= 1e-9 * scale:     # the differences: ~1e-10
            break
    else:
        raise RuntimeError(f"{_OWNER}: the static sag did not converge in {_MAX_NEWTON} "
                           f"Newton iterations (links too soft for their weight?)")
    g = _gradient(system, z)[:n]
    torque = g / system.gear
    for i, c in enumerate(system.joint_cols):
        if c >= n:                    # the spring carries G u: K_s (ψ − q) = ∂V/∂qᵢ
            z[c] = z[i] + g[i] / system.joint_par[i, 2]
    return z, torque, iterations


def _report(system: ArmSystem, z: np.ndarray, torque: np.ndarray,
            settings: AMMSettings) -> ArmEquilibrium:
    arm, n, m = system.params, system.n, system.m
    tips, strains, stations, shapes = [], [], [], []
    for i, p in enumerate(arm.segments):
        d = z[n + i * m:n + (i + 1) * m]
        x = default_stations(p.length, settings.n_stations)
        v = d @ system.modes[i].shape(x)
        v[0] = 0.0
        tip = float(d @ system.tip_value[i])
        v[-1] = tip
        tips.append(tip)
        strains.append(float(0.5 * p.thickness * (d @ system.modes[i].shape(0.0, 2)[:, 0])))
        stations.append(x)
        shapes.append(v)
    rotor = np.array([z[c] if c >= n else z[i] for i, c in enumerate(system.joint_cols)])
    return ArmEquilibrium(configuration=np.array(arm.joint_angles, dtype=float),
                          holding_torque=torque, joint_torque=system.gear * torque,
                          rotor_angle=rotor,
                          tip_deflection=np.array(tips), root_strain=np.array(strains),
                          stations=stations, deflection=shapes, gravity=arm.gravity)


def arm_equilibrium(arm: ArmParams, settings: AMMSettings) -> ArmEquilibrium:
    """The AMM arm's static equilibrium at rest in ``arm.joint_angles`` (see the module)."""
    system = build_arm_system(arm, settings)
    z, torque, _ = _equilibrium_state(system)
    report = _report(system, z, torque, settings)
    _check_sag(arm, settings, report)
    return report


def linear_arm_plant(arm: ArmParams, settings: AMMSettings) -> ArmPlant:
    """The AMM arm linearised about its static equilibrium in ``arm.joint_angles`` (see the
    module): coordinates ``q_1`` … ``q_n``, each link's modal ``delta_i_k`` and, for each
    sprung joint i, its rotor ``phi_i`` (the gearbox output's angle in its housing [rad], as
    the single link's ``phi``; the spring K_s on phi_i − q_i); inputs the n motor torques
    (Gᵢ on qᵢ, or on phi_i at a sprung joint); every arm output
    (:func:`flm_exu.outputs.arm_outputs`) as rows on them. Coulomb friction is left out (as
    the single link's plant)."""
    _check_stiffening(arm, settings)
    system = build_arm_system(arm, settings)
    n, m, N = system.n, system.m, system.N
    z, torque, iterations = _equilibrium_state(system)
    equilibrium = _report(system, z, torque, settings)
    _check_sag(arm, settings, equilibrium)
    K = _stiffness(system)
    if system.gravity != 0.0:
        K = K + _hessian(system, z)
    M, D, _ = system.linear_matrices(z)
    B = np.zeros((N, n))
    B[system.joint_cols, np.arange(n)] = system.gear       # on the rotor at a sprung joint
    names = arm_outputs(n)
    rows = measurement_rows(system, names)
    zero = np.zeros(N)
    outputs = {name: (row[:N], row[N:2 * N], zero) for name, row in zip(names, rows)}
    coordinates = tuple(f"q_{i + 1}" for i in range(n)) + tuple(
        f"delta_{i + 1}_{k + 1}" for i in range(n) for k in range(m)) + tuple(
        f"phi_{i + 1}" for i, c in enumerate(system.joint_cols) if c >= n)
    return ArmPlant(mass=M, damping=D, stiffness=K, input=B, outputs=outputs,
                    coordinates=coordinates, model="amm",
                    notes=f"amm arm, {m} clamped modes per link, about the static "
                          f"equilibrium (Newton iterations: {iterations}), friction left out",
                    equilibrium=equilibrium)


def gravity_stiffening_estimate(arm: ArmParams) -> float:
    """The relative error of a linear arm plant's flexible frequencies under gravity from the
    stress stiffening it lacks (the AMM without ``geometric_stiffening``, and the CMS's
    reduced bodies, are linear in the deformation: the axial loads that gravity puts on the
    links, their own weight and the arm beyond, do not stiffen their bending), estimated as
    the ``amm`` arm's plant (4 modes per link) with and without ``geometric_stiffening``:
    the largest relative change of its first n flexible frequencies (n the joints; the
    pendulum poles skipped).
    The cms tracks the unstiffened AMM under gravity to its mesh's gap
    (tests/test_arm_plants_gravity.py); the stiffened AMM tracks the ANCF (which carries
    the prestress) to ~1e-3 at sags of 1 % of the length. The joint springs are left out of
    the estimate (they carry no axial load).

    Returns
    -------
    float
        The estimate [-]; 0 without gravity.
    """
    from scipy.linalg import eigh

    if arm.gravity is None:
        return 0.0
    n = arm.n_joints
    rigid = arm.replace(segments=tuple(s.replace(joint_stiffness=None)
                                       for s in arm.segments))
    f, sag = [], []
    for stiffening in (False, True):
        plant = linear_arm_plant(rigid, AMMSettings(n_modes=4, geometric_stiffening=stiffening,
                                                   max_stiffening_error=None,
                                                   max_deflection=None, max_form_error=None))
        w2 = eigh(plant.stiffness, plant.mass, eigvals_only=True)
        f.append(np.sort(np.sqrt(np.abs(w2)))[n:2 * n])
        sag.append(np.asarray(plant.equilibrium.tip_deflection, dtype=float))
    # the sag too: near upright the links' compression softens them, which moves the static
    # sag ~2.7 times as much as f₁ (an adversarial tester's cms arm at q₁ = π/2 − 0.05: sag
    # 15 % off the ancf's, holding torques 2.5–3.5 %, f₁ 5.7 %)
    peak = float(np.max(np.abs(sag[1])))
    sag_change = float(np.max(np.abs(sag[1] - sag[0]))) / peak if peak > 0 else 0.0
    return max(float(np.max(np.abs(f[1] / f[0] - 1.0))), sag_change)


def _check_stiffening(arm: ArmParams, settings: AMMSettings) -> None:
    """Refuse a plant under gravity without ``geometric_stiffening`` whose missing stress
    stiffening moves its flexible frequencies beyond ``AMMSettings.max_stiffening_error``
    (:func:`gravity_stiffening_estimate`; measured: 30 % on the Table I arm at (0.3, −0.5))."""
    bound = settings.max_stiffening_error
    if arm.gravity is None or settings.geometric_stiffening or bound is None:
        return
    estimate = gravity_stiffening_estimate(arm)
    if estimate > bound:
        raise ValueError(
            f"{_OWNER}: under gravity the links' axial loads stiffen (or, compressed, soften) "
            f"their bending, which the plant without geometric_stiffening lacks; estimated "
            f"{estimate:.3g} of the first flexible frequencies or of the sag (with and "
            f"without it), beyond "
            f"AMMSettings.max_stiffening_error = {bound:g}; set geometric_stiffening=True, "
            f"or max_stiffening_error=None to accept the linear plant")


#: the plant's form error under gravity per squared sag slope ψ² = (sag / L)²: the stiffened
#: AMM arm's poles against the converged ANCF arm's (an adversarial tester's Table I arm,
#: 0.6 m carrying 0.2 kg, held horizontal, g = 8 … 12: f₁ 4.8 ψ², the third flexible pole
#: 9.8 … 11.1 ψ²), with a margin: the linear-in-deformation equations drop terms of ψ²
_FORM_SAG = 12.0


def _check_sag(arm: ArmParams, settings: AMMSettings, equilibrium: ArmEquilibrium) -> None:
    """Refuse an equilibrium (and its plant) whose links sag beyond ``max_deflection`` Lᵢ,
    or whose sag makes the plant's small-deformation form err beyond ``max_form_error``
    (estimate :data:`_FORM_SAG` ψ², ψ the largest sag over its link's length)."""
    if arm.gravity is None:
        return
    sags = np.abs(np.asarray(equilibrium.tip_deflection, dtype=float))
    lengths = np.array([s.length for s in arm.segments])
    refuse_sag(_OWNER, "AMMSettings.max_deflection", settings.max_deflection, sags,
               arm.segments, "(the model's deflection range); use the 'ancf' model "
               "(geometrically exact) or stiffer links")
    psi = float(np.max(sags / lengths))
    estimate = _FORM_SAG * psi**2
    if settings.max_form_error is not None and estimate > settings.max_form_error:
        i = int(np.argmax(sags / lengths))
        raise ValueError(
            f"{_OWNER}: link {i + 1} sags {sags[i]:.3g} m under gravity ({psi:.3g} of its "
            f"length): the plant's small-deformation form errs by about {estimate:.3g} on "
            f"its flexible poles ({_FORM_SAG:g} (sag/L)², measured against the ancf arm), "
            f"beyond AMMSettings.max_form_error = {settings.max_form_error:g}; use the "
            f"'ancf' model's plant (geometrically exact), stiffer links, or "
            f"max_form_error=None to accept it")
