"""Several IMU sources: the documented failover rule, and a source without a descriptor (as a
CAN source may be) served through the gateway's pump thread."""

import socket
import threading
import time

import pytest

from rocketalign.align.aligner import ImuBatch
from rocketalign.align.frames import rfu_to_frd
from rocketalign.config import Config
from rocketalign.gateway import imu_source as base
from rocketalign.gateway.imu_source import ImuSource
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.loop import Gateway
from rocketalign.tools.harness import GatewayProcess
from rocketalign.sim.imu import SimulatedImu
from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for


class _Null:
    def send(self, data):
        pass


@pytest.mark.parametrize("mode", ["seamless", "restart"])
def test_failover_to_the_second_path(tmp_path, mode):
    """One IMU on two redundant paths; path 0 dies mid-run."""
    cfg = Config()
    cfg.align = align_config_for(preset("paper"))
    cfg.gateway.imu_failover = mode
    cfg.save(tmp_path / "gw.toml")
    cl = MavlinkClient("udpin:127.0.0.1:0")
    with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--imu", "udpin:127.0.0.1:0", "--gcs",
                         f"udpout:{cl.address.split(':', 1)[1]}", "--config", tmp_path / "gw.toml", "--quiet"],
                        tmp_path) as gw:
        ports = [gw.port("imu", 0), gw.port("imu", 1)]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sc = preset("paper", duration_s=40.0)
        ch = SimulatedImu(sc, 4).next_chunk(10 ** 6)
        enc = MavlinkImuStreamer(_Null())
        g, a = rfu_to_frd(ch.gyro), rfu_to_frd(ch.accel)
        cut = 2000  # path 0 goes quiet after 20 s of sensor time
        for k in range(ch.t.size):
            f = enc.encode(float(ch.t[k]), g[k], a[k])
            if k < cut:
                sock.sendto(f, ("127.0.0.1", ports[0]))
            sock.sendto(f, ("127.0.0.1", ports[1]))
            if k % 5 == 0:
                time.sleep(0.005)  # ~1000 samples/s: the 0.5 s IMU timeout is 5 s of sensor time
                cl.poll(0)
        sock.close()
        cl.run_for(0.5)
        _, st = cl.request_message(cl.ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS)
        gw.stop()
        summary = gw.summary()
    cl.close()
    texts = [t for _, t in cl.statustexts]
    assert any("IMU 0 silent: IMU 1" in t and "now active" in t for t in texts), texts
    assert summary["sources"][0]["samples"] == cut and summary["sources"][1]["samples"] == ch.t.size
    if mode == "seamless":
        # the second path continues the same clock: no gap, no restart, nothing fed twice
        assert st.restarts == 0 and st.gap_restarts == 0 and st.time_faults == 0
        assert st.samples_accepted == ch.t.size
    else:
        assert st.restarts == 1 and any("switched from 0 to 1" in t for t in texts)
    assert st.time_usec == 40_000_000 and cl.last["ATTITUDE_QUATERNION"].time_boot_ms == 40000


class ListSource(ImuSource):
    """A source with no descriptor, read by blocking ``read(timeout)`` like a python-can bus."""

    def __init__(self, spec, settings=None):
        self.spec = spec
        sc = preset("still", duration_s=30.0)
        ch = SimulatedImu(sc, 0).next_chunk(10 ** 6)
        self.batches = [ImuBatch(ch.t[i:i + 50], ch.gyro[i:i + 50], ch.accel[i:i + 50]) for i in range(0, ch.t.size, 50)]
        self.total = ch.t.size
        self.lock = threading.Lock()

    def read(self, timeout_s):
        time.sleep(0.002)
        with self.lock:
            return [self.batches.pop(0)] if self.batches else []

    def counters(self):
        return {"samples": self.total - 50 * len(self.batches)}


def test_a_source_without_a_descriptor_is_pumped(monkeypatch):
    monkeypatch.setitem(base.SOURCE_SCHEMES, "listtest", f"{__name__}:ListSource")
    gw = Gateway(Config(), ["listtest:"], ["udpin:127.0.0.1:0"])
    try:
        assert gw.inputs.pumps and gw.inputs.pumps[0].is_alive()
        end = time.monotonic() + 20
        while gw.aligner.counters["samples_accepted"] < gw.inputs.sources[0].total and time.monotonic() < end:
            gw.step(0.05)
        assert gw.aligner.counters["samples_accepted"] == gw.inputs.sources[0].total
        assert gw.aligner.phase == "coarse" and gw.solution().valid
    finally:
        gw.close()
    assert not gw.inputs.pumps[0].is_alive()
