"""Shared test set-up."""

import os

# Small dense eigenproblems run up to 50x slower with multithreaded OpenBLAS on a shared
# 2-core machine; the tests measure physics, not BLAS threading.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


import pytest  # noqa: E402

from flm_exu import LinkParams  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def amm_kernel_compiled():
    """The AMM's default kernel (the paper case's: torque drive, no friction, RK4) compiled
    into numba's on-disk cache before the first test, in each test process. The tests that
    start Python processes (the command line, the runner's workers and fault drivers, the
    notebooks' kernels) then load it instead of each compiling it at once from a cold cache
    (measured: ~30 s more CPU in a cold default run when test_runner_faults.py ran first)."""
    from flm_exu import BangBang, simulate

    simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 0.05)


@pytest.fixture(scope="session")
def table1():
    """Table I of the paper: rigid joint, no rotor, no friction, zeta_1 = 0.01."""
    return LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="session")
def full():
    """Table I with joint spring, rotor, Coulomb friction with stiction, bearing and structural
    damping all on."""
    return LinkParams.from_preset("paper_table1_full")


#: the modules that take longest (wall time: study runs, subprocesses and their sleeps),
#: collected first: pytest-xdist (pyproject's `-n 2 --dist loadgroup`, a group per file) hands out whole files in
#: collection order, so the long ones start at once and the two processes finish together on
#: the many short ones (alphabetical order ended on test_study.py and test_validation_study.py,
#: leaving one core idle for their last 20-40 s). Order only: no test depends on another.
LONGEST_FIRST = ("test_runner_faults.py", "test_study.py", "test_cms.py",
                 "test_validation_study.py", "test_newcomer.py", "test_cli.py",
                 "test_amm_validity.py", "test_control.py", "test_amm.py",
                 "test_companion_checks.py", "test_untrusted_files.py")


#: the files that compile the arms' numba kernels (the general arm RK4 alone takes ~30 s to
#: compile cold): one xdist group, so that one test process compiles them, not both at once
ARM_FILES = "test_arm"


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    # the arm group first: the longest (its kernels' compilation)
    items.sort(key=lambda item: -1 if item.path.name.startswith(ARM_FILES)
               else rank.get(item.path.name, len(rank)))     # stable
    # pyproject's `--dist loadgroup`: a whole file to one process (module fixtures built
    # once, as `loadfile` did), the arm files together
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("arm" if name.startswith(ARM_FILES) else name))
