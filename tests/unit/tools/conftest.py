"""A tlog of a real gateway run (shared by the logdump and plot tests): the gateway process and
the simulated IMU on loopback at 20x real time, with a 20 s coarse phase, until the fine
alignment (drift estimates, NAMED_VALUE_FLOAT/DEBUG_VECT copies) is in the log (~4 s)."""

import time

import pytest

from rocketalign.config import Config
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process

MAX_RUN_S = 45.0


@pytest.fixture(scope="session")
def gateway_tlog(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gateway_tlog")
    cfg = Config()
    cfg.align.coarse_duration_s = 20.0
    cfg.align.alignment_duration_s = 100.0
    cfg.save(tmp / "gw.toml")
    path = tmp / "run.tlog"
    gcs = MavlinkClient("udpin:127.0.0.1:0")
    sim = None
    try:
        with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{gcs.address.split(':', 1)[1]}",
                             "--config", tmp / "gw.toml", "--tlog", path, "--quiet"], tmp) as gw:
            sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 20, "--duration", 900)
            gcs.heartbeat()
            # until three drift estimates of the fine phase are in the log (not a fixed time: on a
            # busy machine the simulated IMU runs slower than 20x)
            fine = []
            gcs.on_message = lambda m, now: fine.append(m) if (
                m.get_type() == "ROCKETALIGN_DRIFT_ESTIMATE" and m.phase == 3) else None
            end = time.monotonic() + MAX_RUN_S
            while len(fine) < 3 and time.monotonic() < end:
                gcs.run_for(0.2)
            assert len(fine) >= 3, "the gateway did not reach its fine alignment in time"
    finally:
        stop_process(sim)
        gcs.close()
    assert path.exists() and path.stat().st_size > 10000
    return path
