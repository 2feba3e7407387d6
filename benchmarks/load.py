"""A busy machine for the benchmarks: other interpreters spinning numpy work.

``with busy(2): ...`` runs the block while two processes (BLAS on one thread
each) keep the CPUs busy with matrix products and memory-bound sums, as a farm
node, a laptop with a browser or our own batch workers do.  Shared by the
benchmarks that measure "with competing busy processes".
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time

#: What each competing process runs until it is terminated.
BUSY_CODE = """
import numpy as np
a = np.random.default_rng(0).random((192, 192))
b = np.ones(1 << 19)
while True:
    a @ a
    b *= 1.0000001
    b.sum()
"""


@contextlib.contextmanager
def busy(processes: int = 2):
    """``processes`` other interpreters spinning numpy work for the block's duration."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BUSY_CODE],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for _ in range(processes)
    ]
    try:
        time.sleep(1.5)  # numpy imported, spinning
        yield
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()
