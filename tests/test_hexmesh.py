"""The structured brick grid of the CMS model (flm_exu.models.cms.hexmesh): exactness checks of the
assembled matrices against closed forms of linear elasticity on a box.

Every reference value is exact for the element (Lagrange bricks represent these fields
exactly and Gauss-Legendre with order + 1 points integrates their matrices exactly), so the
tolerances are round-off: of the matrices' scale, or for an energy uᵀ K u its cancellation
bound, a few eps |u|ᵀ |K| |u| (the big rigid-like parts of a bending field cancel).
"""

import numpy as np
import pytest

from flm_exu.models.cms import hexmesh as hm

L, T, W = 0.9, 0.0032, 0.019           # the paper link's box [m]
E, NU, RHO = 71e9, 0.33, 2710.0


@pytest.fixture(scope="module", params=[1, 2], ids=["8-node", "27-node"])
def box(request):
    grid = hm.grid(L, T, W, 0.05)
    return request.param, grid, hm.assemble(grid, request.param, E, NU, RHO)


def _field(positions, function):
    return np.array([function(*p) for p in positions]).ravel()


def _energy(model, u):
    """½ uᵀ K u and its round-off bound: the summation's, a few eps |u|ᵀ |K| |u|, plus the
    element matrices' own rounding (sums over the Gauss points, 1e-14 of the value)."""
    value = 0.5 * u @ (model.stiffness @ u)
    eps = np.finfo(float).eps
    bound = 8 * eps * (np.abs(u) @ (abs(model.stiffness) @ np.abs(u))) + 1e-14 * abs(value)
    return value, bound


def test_grid_follows_its_rules():
    grid = hm.grid(L, T, W, 0.01)
    dx = np.diff(grid.x_edges)
    assert grid.x_edges[0] == 0 and grid.x_edges[-1] == pytest.approx(L, rel=1e-15)
    assert dx[0] == pytest.approx(0.25 * T)                 # root layer: a quarter of t
    assert np.all(dx[1:4] / dx[:3] == pytest.approx(2.0))   # halving towards the root
    assert np.all(dx <= 0.01 + 1e-15)
    assert grid.shape[1:] == (1, 2)                         # one across t, two across w
    assert grid.n_nodes(2) == 2805


def test_mass_matrix_carries_the_box_mass(box):
    """u = e_k everywhere: uᵀ M u = ρ V for each direction."""
    _, _, model = box
    for k in range(3):
        u = np.zeros(model.mass.shape[0])
        u[k::3] = 1.0
        assert u @ (model.mass @ u) == pytest.approx(RHO * L * T * W, rel=1e-12)


def test_rigid_motions_are_free_of_strain(box):
    """Translations and infinitesimal rotations lie in the null space of K."""
    _, _, model = box
    scale = abs(model.stiffness).max()
    fields = [lambda x, y, z: (1, 0, 0), lambda x, y, z: (0, 1, 0), lambda x, y, z: (0, 0, 1),
              lambda x, y, z: (-y, x, 0), lambda x, y, z: (0, -z, y), lambda x, y, z: (z, 0, -x)]
    for f in fields:
        u = _field(model.positions, f)
        assert np.abs(model.stiffness @ u).max() < 1e-12 * scale * np.abs(u).max()


def test_uniform_strain_energy_is_exact(box):
    """Patch test: u = (ε x, 0, 0) stores ½ λ+2μ ε² V (uniaxial strain), and a shear
    u = (γ y, 0, 0) stores ½ μ γ² V."""
    _, _, model = box
    lam = E * NU / ((1 + NU) * (1 - 2 * NU))
    mu = E / (2 * (1 + NU))
    volume = L * T * W
    u = _field(model.positions, lambda x, y, z: (1e-3 * x, 0, 0))
    value, bound = _energy(model, u)
    assert abs(value - 0.5 * (lam + 2 * mu) * 1e-6 * volume) <= bound
    u = _field(model.positions, lambda x, y, z: (1e-3 * y, 0, 0))
    value, bound = _energy(model, u)
    assert abs(value - 0.5 * mu * 1e-6 * volume) <= bound


def test_pure_bending_is_exact_for_quadratic_bricks():
    """Saint-Venant's pure bending of a free prism (Timoshenko & Goodier, Theory of
    Elasticity, §102): u = (-κ x y, κ (x² + ν (y² - z²)) / 2, ν κ y z), uniaxial stress
    σ_xx = -E κ y. The field is quadratic, so 27-node bricks hold it exactly: the strain
    energy is ½ E I κ² L with I = w t³ / 12."""
    grid = hm.grid(L, T, W, 0.05)
    model = hm.assemble(grid, 2, E, NU, RHO)
    kappa = 0.1
    u = _field(model.positions, lambda x, y, z: (-kappa * x * y,
                                                 0.5 * kappa * (x * x + NU * (y * y - z * z)),
                                                 NU * kappa * y * z))
    second_moment = W * T**3 / 12
    value, bound = _energy(model, u)
    exact = 0.5 * E * second_moment * kappa**2 * L
    assert abs(value - exact) <= bound < 1e-3 * exact      # measured 5.3e-6, bound 5.4e-4
    # sharper: an exact solution without body forces and with traction-free sides leaves no
    # nodal force off the end faces (K u = 0 there, to the round-off of the product)
    forces = (model.stiffness @ u).reshape(-1, 3)
    scale = (abs(model.stiffness) @ np.abs(u)).reshape(-1, 3)
    inside = (model.positions[:, 0] > 0) & (model.positions[:, 0] < L)
    assert np.all(np.abs(forces[inside]) <= 64 * np.finfo(float).eps * scale[inside])


def test_surface_is_closed_and_outward(box):
    """The flat triangles cover the box surface once, with outward normals: Σ n dA = 0 and
    the divergence theorem gives the volume (∮ x n_x dA = V)."""
    _, _, model = box
    p = model.positions
    for triangles in (model.triangles, model.triangles6[:, :3]):
        if len(triangles) == 0:
            continue
        a, b, c = (p[triangles[:, k]] for k in range(3))
        area_vectors = 0.5 * np.cross(b - a, c - a)
        assert np.abs(area_vectors.sum(axis=0)).max() < 1e-12
        centres = (a + b + c) / 3
        assert np.sum(centres[:, 0] * area_vectors[:, 0]) == pytest.approx(L * T * W,
                                                                            rel=1e-12)
        assert np.abs(area_vectors).sum() == pytest.approx(2 * (L * T + L * W + T * W),
                                                           rel=1e-12)


def test_tip_weights_give_the_face_mean(box):
    """Consistent weights (the integrals of the face's shape functions): positive, sum 1,
    exact for the face mean of the fields of the element (linear for 8-node bricks, the
    trapezoidal rule; quadratic for 27-node ones, Simpson's)."""
    order, _, model = box
    w = model.tip_weights
    y, z = model.positions[model.tip, 1], model.positions[model.tip, 2]
    assert np.all(w > 0) and w.sum() == pytest.approx(1.0, rel=1e-14)
    assert np.all(model.positions[model.tip, 0] == pytest.approx(L))
    assert w @ (y + 2 * z) == pytest.approx(0.0, abs=1e-15)
    assert w @ (y * z) == pytest.approx(0.0, abs=1e-15)
    if order == 2:
        assert w @ (y * y) == pytest.approx(T**2 / 12, rel=1e-12)
        assert w @ (z * z) == pytest.approx(W**2 / 12, rel=1e-12)
    assert np.all(model.positions[model.root, 0] == 0.0)


def test_stiffness_operator_is_the_assembled_product(box):
    """StiffnessOperator (K u from the element strains) is the assembled K applied to u: the
    same bilinear form, so equal to round-off for any u (measured 5.6e-16 of the largest
    force), for one vector and for a block."""
    _, _, model = box
    u = np.random.default_rng(1).standard_normal((model.stiffness.shape[0], 3))
    expected = model.stiffness @ u
    scale = np.abs(expected).max()
    assert np.abs(model.stiffness_operator(u) - expected).max() < 1e-13 * scale
    assert np.abs(model.stiffness_operator(u[:, 0]) - expected[:, 0]).max() < 1e-13 * scale


@pytest.mark.parametrize("length, thickness", [(0.9, 0.0032), (8.0, 0.0032), (8.0, 0.001)])
def test_stiffness_operator_keeps_the_bending_energy_of_slender_links(length, thickness):
    """Why the CMS eigensolver refines with the operator: Saint-Venant's pure bending (exact
    for 27-node bricks, above) with a rigid translation and rotation of the size of a slender
    link's first mode added (tip deflection ~ 1, slope ~ 1/L). The rigid part stores no
    energy, but the assembled K holds each entry only to ε |K_ij|, and that rounding breaks
    the null space of rotations: uᵀ K u misses ½ E I κ² L by about ε (L/t)⁴ of it (measured
    +2e-4 at L/t = 281, +0.75 at 2500, -150 at 8000). The operator takes the element's mean
    translation out and works on the strains: the rounding enters as ε |∇u| / |strain|,
    ~ ε (L/t)² (measured 3e-14 … 2e-14)."""
    width, nu = W, NU
    grid = hm.grid(length, thickness, width, length / 90)
    model = hm.assemble(grid, 2, E, nu, RHO)
    kappa, slope = 1.0 / length**2, 1.0 / length
    u = _field(model.positions,
               lambda x, y, z: (-kappa * x * y - slope * y,
                                0.5 * kappa * (x * x + nu * (y * y - z * z)) + slope * x + 1.0,
                                nu * kappa * y * z))
    exact = 0.5 * E * width * thickness**3 / 12 * kappa**2 * length
    operator = 0.5 * u @ model.stiffness_operator(u)
    assembled = 0.5 * u @ (model.stiffness @ u)
    assert abs(operator / exact - 1) < 1e-11
    if length / thickness > 1000:
        assert abs(assembled / exact - 1) > 1e-2          # the defect the operator avoids
