"""The README's Python examples run as written and do what their comments say.

They are the first code a newcomer runs: each block is executed in order in one namespace, in a
temporary working directory (they write run.png and link.gif). A block that shows a failed run
on purpose says ``ValidityWarning`` in its text and must warn; every other block must not.
"""

import re
import warnings
from pathlib import Path

import pytest

from flm_exu import ValidityWarning

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_the_readme_has_examples():
    assert len(python_blocks()) >= 2


def test_the_readme_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, block in enumerate(python_blocks()):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ValidityWarning)
            exec(compile(block, f"README.md python block {i + 1}", "exec"), namespace)
        warned = [w for w in caught if issubclass(w.category, ValidityWarning)]
        if "ValidityWarning" in block:
            assert warned, f"block {i + 1} says a run fails, but none did"
        else:
            assert not warned, f"block {i + 1}: {warned[0].message}"
    assert (tmp_path / "run.png").stat().st_size > 0
    assert (tmp_path / "link.gif").stat().st_size > 0
    # the first example's claims: the paper case passes in every model
    table = namespace["c"].table()
    assert table["success"].all(), table
    assert namespace["r"].success       # the advice of the failed run was followed
