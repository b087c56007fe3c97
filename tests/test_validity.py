"""The shared validity rule (flm_exu.checks.validity): the energy bound's round-off floor."""

import numpy as np

from flm_exu import BangBang, LinkParams, SpinUp, simulate
from flm_exu.checks.validity import roundoff_energy

P = LinkParams.from_preset("paper_table1")


def test_round_off_sized_input_work_is_not_an_energy_failure():
    """A spin of 1e-14 rad/s puts 4.5e-30 J into the ANCF link, while the strain energy and
    Kelvin-Voigt dissipation computed from coordinates known to ~eps L carry 1.6e-21 J of
    round-off (measured): the run was failed with a residual of 1e8 of its input work before
    the floor. The floor stays eleven orders below the paper case's bound (1e-2 x 0.06 J)."""
    r = simulate("ancf", P, SpinUp(omega=1e-14, t_ramp=0.3), 0.3)
    assert r.success, r.message
    assert np.max(np.abs(r.energy_residual)) <= roundoff_energy(P, len(r.t))
    paper = simulate("amm", P, BangBang(), 1.0)
    assert roundoff_energy(P, len(paper.t)) < 1e-9 * 1e-2 * np.max(paper.energy.input_work)


def test_a_failed_run_cannot_pass_unnoticed():
    """simulate warns when a run fails its checks, and the result says how far it is valid:
    a script reading r.hub_angle[-1] without looking at success must not mistake the angle
    where the checks stopped it for the angle at t_end."""
    import warnings

    import pytest

    from flm_exu import ValidityWarning

    p = LinkParams.from_preset("paper_table1")
    with pytest.warns(ValidityWarning, match=r"valid until t = 0\.\d+ s of the 1 s asked for"):
        r = simulate("amm", p, BangBang(), 1.0, settings={"max_deflection": 0.01})
    assert not r.success and r.valid_until == r.t[-1] < 1.0
    assert f"FAILED, valid until {r.valid_until:g} s" in repr(r)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ValidityWarning)   # a valid run is silent
        ok = simulate("amm", p, BangBang(), 1.0)
    assert ok.success and ok.valid_until == 1.0 and "ok" in repr(ok)
