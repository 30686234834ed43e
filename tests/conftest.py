import os

# small matrices: a multi-threaded BLAS only adds hand-offs (see tools/cli/main.py)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np
import pytest

from rocketalign.sim.imu import simulate
from rocketalign.sim.scenario import preset


@pytest.fixture(scope="session")
def paper_run_cache():
    """Simulated paper runs keyed by (preset, seed, yaw), shared across tests."""
    cache = {}

    def get(name="paper", seed=1, yaw=30.0, **over):
        key = (name, seed, yaw, tuple(sorted(over.items())))
        if key not in cache:
            sc = preset(name, yaw0_deg=yaw, **over)
            cache[key] = (sc, simulate(sc, seed))
        return cache[key]

    return get
