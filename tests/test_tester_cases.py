"""The independent tester's five cases that came back as success beyond the 10 % contract.

Each was a default run (aluminium, E 71 GPa, ρ 2710 kg/m³; the paper link's other values)
against a converged ANCF (32 elements, dt 1e-4 s). Where each is now caught:

1. 0.554 m × 49.5 × 7.01 mm, hub 8.3e-6 kg m², payload 0.373 kg, ζ₁ 0.048,
   ``BangBang(0.232, 0.1, 0.1253, 0.1507)``, 4.3 s:
   - ``ancf``: hub 15.8 % off (its coasting drift): the Newton tolerance now keeps the
     residual's impulse small, and the momentum check fails a loose one
     (tests/test_momentum.py);
   - ``amm``: hub 7.7 %, tip 11.4 % with a truncation estimate of 0.083: now confirmed
     against a richer companion, 0.16 (below);
2. 1.988 m × 29.4 × 2.88 mm, hub 3.24e-5, no payload, ζ₁ 0.0026,
   ``BangBang(2.3, 0.1, 0.65, 1.2)``, 1.5 s, ``ancf``: hub 5.2 %, tip 12.7 %, mesh estimate
   0.093 (the tip reaches 1.42 L): the mesh check now confirms against 16 elements, 0.199;
3. 1.698 m × 18.6 × 5.02 mm, hub 1.11e-4, payload 0.251 kg, ζ₁ 0,
   ``BangBang(0.0872, 0.1, 0.404, 0.7081)``, 3.7 s, ``ancf``: hub 7.5 %, tip 11.2 %, mesh
   estimate 0.099: the step check, 0.48;
4. (the AMM half of case 1);
5. 1.88 m × 17.9 × 4.95 mm, payload 0.98 kg, ζ₁ 0.037, PD 280.1 (0.33 − θ) − 46.89 θ̇ every
   1 ms saturated at 1.04 N m, 4.8 s, ``ancf``: tip 81 % (34 % with the paper's hub) with a
   mesh estimate of 0.003: the companions now close the loop and the step check fails it
   (tests/test_closed_loop_companions.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, ValidityWarning, simulate

P = LinkParams.from_preset("paper_table1")
CASE1 = (P.replace(length=0.554, width=0.0495, thickness=0.00701, second_moment=None,
                   area=None, hub_inertia=8.3e-6, payload_mass=0.373, damping_ratio=0.048),
         BangBang(0.232, 0.1, 0.1253, 0.1507), 4.3)
CASE2 = (P.replace(length=1.988, width=0.0294, thickness=0.00288, second_moment=None,
                   area=None, hub_inertia=3.24e-5, damping_ratio=0.0026),
         BangBang(2.3, 0.1, 0.65, 1.2), 1.5)
CASE3 = (P.replace(length=1.698, width=0.0186, thickness=0.00502, second_moment=None,
                   area=None, hub_inertia=1.11e-4, payload_mass=0.251, damping_ratio=0.0),
         BangBang(0.0872, 0.1, 0.404, 0.7081), 3.7)
REFERENCE = {"n_elements": 32, "dt": 1e-4, "max_mesh_error": None, "max_step_error": None}


def _run(model, case, settings=None):
    params, drive, t_end = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        return simulate(model, params, drive, t_end, settings)


@pytest.mark.parametrize("model, case, check", [
    ("amm", CASE1, "truncation"),
    ("ancf", CASE2, "mesh"),
    # (the step check's cheap instances: tests/test_closed_loop_companions.py, test_ancf.py)
    pytest.param("ancf", CASE3, "step", marks=pytest.mark.slow),
], ids=["1-amm-truncation", "2-ancf-mesh", "3-ancf-step"])
def test_the_tester_case_now_fails_its_check(model, case, check):
    r = _run(model, case)
    assert not r.success and r.stats["failed_check"] == check, r.message
    assert r.stats[f"{check}_error"] > 0.1


@pytest.mark.slow
def test_the_amm_passes_case_1_with_the_modes_it_needs():
    """4 modes: hub 3.9 %, tip 5.7 % off the converged ANCF (the estimate 0.063 bounds the
    tip; 4/3 of the change alone said 0.055)."""
    r = _run("amm", CASE1, {"n_modes": 4})
    assert r.success and 0.057 <= r.stats["truncation_error"] < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("model, case", [("amm", CASE1), ("ancf", CASE2), ("ancf", CASE3)],
                         ids=["1-amm", "2-ancf", "3-ancf"])
def test_the_valid_part_holds_the_contract(model, case):
    """What the failed run still returns (before the check's first exceedance) is within
    the 10 % contract of the converged reference (with 0.02 for the reference's own error
    and the grids)."""
    r = _run(model, case)
    reference = _run("ancf", case, REFERENCE)
    for name in ("hub_angle", "tip_deflection"):
        ref = np.interp(r.t, reference.t, getattr(reference, name))
        peak = np.max(np.abs(getattr(reference, name)))
        assert np.max(np.abs(getattr(r, name) - ref)) <= 0.12 * peak, name
