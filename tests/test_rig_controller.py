"""The rig's discrete controller block, u = C x + D v, x⁺ = A x + B v, as the models run it:
a LinearController whose inputs include a time-varying reference r(t)."""

from __future__ import annotations

import warnings

import control as ct
import numpy as np
import pytest

from flm_exu import Feedback, LinkParams, ValidityWarning, rig, simulate
from flm_exu.controllers import LinearController

#: the stage-1 LQG block's inputs v = [θ11, θ12, θ̇11, θ̇12, r, r, 0, 0] (the data's README)
LQG_INPUTS = ["hub_angle", "deflection_angle", None, None, "reference", "reference", None, None]


@pytest.fixture(scope="module")
def block():
    return rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat")


def test_the_block_runs_as_its_own_recursion_on_a_logged_run(block):
    """Fed a recorded run's θ11, θ12 and r every 10 ms, the controller gives the block's
    own recursion on v, to round-off."""
    (run,) = [r for r in rig.load_runs(rig.QUANSER_2DSFL / "stage1_lqg_steps")
              if r.name == "lqg_step_20deg_run01"]
    samples = np.arange(0, len(run.t), 5)              # 500 Hz logged, 100 Hz controller
    t = run.t[samples]
    reference = dict(zip(t, run.reference[samples]))
    ctrl = block.linear_controller(LQG_INPUTS, references={"reference": reference.__getitem__})
    x, want, got = np.zeros(4), [], []
    for k in samples:
        v = np.array([run.hub_angle[k], run.deflection_angle[k], run.hub_rate[k],
                      run.deflection_rate[k], run.reference[k], run.reference[k], 0, 0])
        want.append((block.C @ x + block.D @ v).item())
        x = block.A @ x + block.B @ v
        got.append(ctrl(run.t[k], {"hub_angle": run.hub_angle[k],
                                   "deflection_angle": run.deflection_angle[k]}))
    want = np.array(want)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.max(np.abs(want)))
    # the commanded current leaves the 0.6 A limit in the step's first samples: the rig clips
    assert np.max(np.abs(want)) > block.umax


def test_an_unused_input_must_be_unused(block):
    with pytest.raises(ValueError, match="input 4 is used by the block"):
        block.linear_controller(["hub_angle", "deflection_angle"] + [None] * 6)


def _pd_on_a_ramp(t):
    return 0.2 * min(t / 0.2, 1.0)


@pytest.mark.parametrize("model", ["amm", "ancf"])
def test_a_reference_input_runs_as_the_same_python_law(model):
    """A PD on a ramped reference, as a LinearController with a reference input and as a
    plain callable: the same run (the AMM calls a controller with references in Python,
    not in its compiled loop)."""
    p = LinkParams.from_preset("paper_table1")
    pd = ct.ss([], [], [], [[-2.0, -0.2, 2.0]], True,
               inputs=["hub_angle", "hub_rate", "target"], outputs=["torque"])
    ctrl = LinearController(pd, 1e-3, references={"target": _pd_on_a_ramp})
    assert ctrl.outputs == ("hub_angle", "hub_rate") and ctrl.references == ("target",)

    def plain(t, y):
        return -2.0 * y["hub_angle"] + -0.2 * y["hub_rate"] + 2.0 * _pd_on_a_ramp(t)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        runs = [simulate(model, p, Feedback(law, ("hub_angle", "hub_rate"), 1e-3), 0.3)
                for law in (ctrl, plain)]
    np.testing.assert_allclose(runs[0].hub_angle, runs[1].hub_angle, rtol=1e-9, atol=1e-13)
    assert runs[0].hub_angle[-1] > 0.05


def test_reference_inputs_are_checked():
    sys = ct.ss([], [], [], [[1.0, 1.0]], True, inputs=["hub_angle", "target"])
    with pytest.raises(ValueError, match="labelled 'target'.*give its signal in references"):
        LinearController(sys, 1e-3)
    with pytest.raises(ValueError, match=r"references\['hub_angle'\]: not an input .* not an "
                                         r"output"):
        LinearController(sys, 1e-3, references={"hub_angle": 0.0, "target": 0.0})
    with pytest.raises(TypeError, match=r"references\['target'\]"):
        LinearController(sys, 1e-3, references={"target": "ten"})
    with pytest.raises(ValueError, match="runs by its call"):
        LinearController(sys, 1e-3, references={"target": 0.1}).law()
    assert LinearController(sys, 1e-3, references={"target": 0.1})(0.0, {"hub_angle": 1.0}) \
        == pytest.approx(1.1)
