"""Shared test set-up."""

import os

# Small dense eigenproblems run up to 50x slower with multithreaded OpenBLAS on a shared
# 2-core machine; the tests measure physics, not BLAS threading.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


import pytest  # noqa: E402

from flm_exu import LinkParams  # noqa: E402


@pytest.fixture(scope="session")
def table1():
    """Table I of the paper: rigid joint, no rotor, no friction, zeta_1 = 0.01."""
    return LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="session")
def full():
    """Table I with joint spring, rotor, Coulomb friction with stiction, bearing and structural
    damping all on."""
    return LinkParams.from_preset("paper_table1_full")
