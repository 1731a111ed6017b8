"""flexpath benchmarks: ``python -m benchmarks [NAME ...] [--json FILE]`` from the repo root.

Importing this package pins the BLAS/OpenMP thread pools to one thread
(``OPENBLAS_NUM_THREADS=1`` …, unless already set in the environment) so that
solvers are compared on one core.  This only works if numpy is not imported
yet, which is the case for ``python -m benchmarks``; every benchmark result
records the thread setting in force (see :func:`environment`).
"""

from __future__ import annotations

import os
import sys

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_NUMPY_WAS_IMPORTED = "numpy" in sys.modules
for _var in _THREAD_VARS:
    os.environ.setdefault(_var, "1")


def environment() -> dict:
    """Versions and thread settings the benchmarks ran with (JSON-serialisable)."""
    import platform

    import numpy as np
    import scipy

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "blas_threads_env": {v: os.environ.get(v) for v in _THREAD_VARS},
        # False if numpy was imported before this package: the env vars had no effect.
        "blas_threads_env_effective": not _NUMPY_WAS_IMPORTED,
    }
