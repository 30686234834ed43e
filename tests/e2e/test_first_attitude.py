"""Attitude from the first second: the real gateway and the simulated IMU at the sensor's own
pace; the first ATTITUDE leaves within 1 s of the first IMU sample and the attitude streams run
at 50 Hz from then on, with the health bits and the status saying how good it is."""

import math
import select
import socket
import threading
import time

import pytest

from rocketalign.align.levelling import UNKNOWN_HEADING_SIGMA_RAD
from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process

ml = dialect.load()


class FirstDatagramRelay:
    """A loopback UDP relay between the simulated IMU and the gateway that notes when the
    first IMU datagram was sent (its arrival here, microseconds later)."""

    def __init__(self, to_port: int, run_s: float = 20.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.to = ("127.0.0.1", to_port)
        self.first_at = None
        self.stop = threading.Event()
        self.end = time.monotonic() + run_s  # bounded whatever happens
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set() and time.monotonic() < self.end:
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            data, _ = self.sock.recvfrom(65536)
            if self.first_at is None:
                self.first_at = time.monotonic()
            self.sock.sendto(data, self.to)

    def close(self):
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("first")
    cfg = Config()
    cfg.align = align_config_for(preset("paper"))  # no nominal heading configured
    cfg.save(tmp / "gateway.toml")
    cl = MavlinkClient("udpin:127.0.0.1:0")
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                         "--config", tmp / "gateway.toml", "--quiet"], tmp)
    relay = FirstDatagramRelay(gw.port())
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{relay.port}", "--speed", 1, "--duration", "60")
    try:
        yield {"cl": cl, "relay": relay}
    finally:
        stop_process(sim)
        relay.close()
        gw.stop()
        cl.close()


def test_first_attitude_within_1_s_of_the_first_sample_then_50_hz(rig):
    cl, relay = rig["cl"], rig["relay"]
    arrivals = []

    def attitude(m):
        if m.get_type() == "ATTITUDE":
            arrivals.append(time.monotonic())

    status = []
    end = time.monotonic() + 15.0
    while time.monotonic() < end and (not arrivals or arrivals[-1] - arrivals[0] < 3.0):
        for m in cl.poll(0.05):
            attitude(m)
            if m.get_type() in ("ROCKETALIGN_ALIGN_STATUS", "SYS_STATUS"):
                status.append(m)
    assert relay.first_at is not None, "the simulated IMU sent nothing"
    assert arrivals, "no ATTITUDE within 15 s"
    latency = arrivals[0] - relay.first_at
    print(f"first ATTITUDE {latency * 1000:.0f} ms after the first IMU sample; {(len(arrivals) - 1) / (arrivals[-1] - arrivals[0]):.1f} Hz")
    assert latency <= 1.0, f"first ATTITUDE {latency:.3f} s after the first IMU sample"
    # 50 Hz from then on (the sensor's pace is real time here)
    span = arrivals[-1] - arrivals[0]
    assert span >= 3.0 and 45.0 <= (len(arrivals) - 1) / span <= 55.0
    assert max(b - a for a, b in zip(arrivals, arrivals[1:])) < 0.1
    # nothing is known of the heading yet (no prior configured, no coarse fit before 10 s):
    # the status says so, and the AHRS is not reported healthy
    align = [m for m in status if m.get_type() == "ROCKETALIGN_ALIGN_STATUS" and m.flags & ml.ROCKETALIGN_STATUS_ATTITUDE_VALID]
    assert align, "no ROCKETALIGN_ALIGN_STATUS with a valid attitude"
    a = align[-1]
    assert a.flags & ml.ROCKETALIGN_STATUS_HEADING_UNOBSERVABLE
    assert a.attitude_sigma[2] == pytest.approx(UNKNOWN_HEADING_SIGMA_RAD, rel=1e-6)
    assert 0.0 < a.attitude_sigma[0] < math.radians(60.0 / 3600.0)  # the tilt is good already
    sys_status = [m for m in status if m.get_type() == "SYS_STATUS"]
    assert sys_status and not sys_status[-1].onboard_control_sensors_health & ml.MAV_SYS_STATUS_AHRS
    assert sys_status[-1].onboard_control_sensors_health & ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL
