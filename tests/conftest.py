"""Shared test set-up: the repository root and tests/ on sys.path, one torch thread per xdist worker."""

import os
import sys

# Under pytest-xdist each worker is one process per core: one torch thread each, or the workers'
# threads fight over the cores (the overfit tests took 2-4x as long). Set before torch is imported.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)
