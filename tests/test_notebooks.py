"""The example notebooks in ``examples/`` run from top to bottom, and are stored without outputs.

Each notebook is executed with nbclient in a temporary working directory, on a kernel that runs
this interpreter (a kernelspec written to a temporary Jupyter path, so that a user-level
``python3`` kernel elsewhere cannot be picked up instead). The notebooks use coarse settings:
each runs in a few seconds on the 2-core CI machine; the per-cell timeout only catches a hang.
The default run executes the tour (DEFAULT_NOTEBOOK); ``pytest -m slow`` the others, and
every notebook is checked to be stored without outputs.
"""

import json
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
KERNEL = "flm_exu_test"
CELL_TIMEOUT = 120.0          # s per cell: a hang, not a benchmark


def test_there_are_notebooks():
    names = {path.stem for path in NOTEBOOKS}
    assert {"tour", "parameter_exploration", DEFAULT_NOTEBOOK} <= names, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has stored outputs"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"


@pytest.fixture(scope="module")
def kernel_path(tmp_path_factory):
    """A Jupyter data directory holding one kernelspec that starts this interpreter."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "flm_exu tests", "language": "python"}))
    return root


#: the notebook run by default: the tour uses all three models, compare, the animation and
#: the validity messages. Each of the others runs in 5-6 s of CPU and 7-15 s of wall time
#: (a kernel of its own, every model's first call), so they run under ``-m slow``; what they
#: call is tested in the default run by its own tests (run_cases: test_study.py; linearize,
#: shape_input, Feedback: test_control.py, test_amm_features.py).
DEFAULT_NOTEBOOK = "tour"


@pytest.mark.parametrize("path", [
    path if path.stem == DEFAULT_NOTEBOOK else pytest.param(path, marks=pytest.mark.slow)
    for path in NOTEBOOKS], ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, kernel_path, tmp_path, monkeypatch):
    monkeypatch.setenv("JUPYTER_PATH", str(kernel_path))     # searched first for kernelspecs
    nb = nbformat.read(path, as_version=4)
    # one extra cell: which interpreter ran the notebook
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.executable, end='')"))
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name=KERNEL,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()          # raises CellExecutionError naming the cell and the traceback
    assert nb.cells[-1].outputs[0]["text"] == sys.executable
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert not errors, f"{path.name} cell {i}: {errors}"
            # an example succeeds: a run that fails its checks (simulate's ValidityWarning)
            # appears only where the notebook shows a failure on purpose, tagged so
            warned = any("ValidityWarning" in str(o.get("text", "")) for o in cell.outputs
                         if o.output_type == "stream")
            expected = "expects-validity-warning" in cell.metadata.get("tags", [])
            assert warned == expected, (
                f"{path.name} cell {i}: "
                + ("a run failed its checks: " + str(cell.outputs)[:600] if warned else
                   "tagged expects-validity-warning, but no run failed"))
