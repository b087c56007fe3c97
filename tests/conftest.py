"""Shared test set-up."""

import os

# Small dense eigenproblems run up to 50x slower with multithreaded OpenBLAS on a shared
# 2-core machine; the tests measure physics, not BLAS threading.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
