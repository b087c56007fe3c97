"""A result does not depend on which process computed it.

The study runner computes cases in its own process (BLAS with its default threads) or in
worker processes (one BLAS thread each), and resumes from its cache: a CMS frequency differed
by 1.6e-12 between a fresh run and a resumed or Dask one, because a multithreaded BLAS sums in
an order that depends on its thread count. The CMS basis is now built on one BLAS thread.
"""

import json
import os
import subprocess
import sys

SCRIPT = """
import json
from flm_exu import LinkParams, natural_frequencies
p = LinkParams.from_preset("paper_table1").replace(length=0.6)
print(json.dumps(natural_frequencies("cms", p, 3, {"mesh_size": 0.02}).tolist()))
"""


def _frequencies(tmp_path, threads: str, tag: str) -> list:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads,
               FLM_EXU_CACHE=str(tmp_path / tag))       # a fresh basis each time
    run = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_the_cms_basis_is_bitwise_the_same_on_any_blas_thread_count(tmp_path):
    one, two = _frequencies(tmp_path, "1", "a"), _frequencies(tmp_path, "2", "b")
    assert one == two          # exactly: the cache and the runner promise identical results
