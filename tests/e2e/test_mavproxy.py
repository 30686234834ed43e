"""A third-party ground station, not ours: MAVProxy in non-interactive mode sees the vehicle,
its status texts and its attitude."""

import os
import re
import socket
import subprocess
import sys
import time

import pytest

from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process
from rocketalign.tools.bench.mavlink import find_mavproxy

MAVPROXY = find_mavproxy()
pytestmark = pytest.mark.skipif(
    MAVPROXY is None,
    reason="MAVProxy is not installed (pip install --no-deps mavproxy pyserial defusedxml pynmeagps; .ci/run does)")


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_mavproxy_sees_vehicle_and_attitude(tmp_path):
    port = free_udp_port()
    home = tmp_path / "home"
    home.mkdir()
    out = open(tmp_path / "mavproxy.out", "w")
    mp = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--non-interactive",
                           "--no-state", "--cmd=watch ATTITUDE_QUATERNION"], cwd=home, env=dict(os.environ, HOME=str(home)),
                          stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    sim = None
    try:
        with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{port}", "--quiet"], tmp_path) as gw:
            sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 900)
            text = ""
            end = time.monotonic() + 45
            while time.monotonic() < end:
                time.sleep(0.5)
                text = (tmp_path / "mavproxy.out").read_text(errors="replace")
                if ("Detected vehicle 1:1" in text and len(re.findall(r"ATTITUDE_QUATERNION \{", text)) >= 5
                        and len(re.findall(r"ATTITUDE_QUATERNION \{", text.split("AP: align phase: coarse", 1)[-1])) >= 5
                        and "AP: align phase: coarse" in text):  # (attitude comes from 0.5 s, coarse at 10 s)
                    break
            assert mp.poll() is None, text[-2000:]
    finally:
        stop_process(sim)
        stop_process(mp)
        out.close()
    assert "Detected vehicle 1:1" in text, text[-2000:]
    assert "AP: align phase: coarse" in text  # our STATUSTEXT, shown as MAVProxy shows an autopilot's
    # the heading is known from the coarse phase on (before it: yaw 0, flagged unknown)
    quats = re.findall(r"ATTITUDE_QUATERNION \{time_boot_ms : (\d+), q1 : ([-\d.e]+), q2 : ([-\d.e]+), "
                       r"q3 : ([-\d.e]+), q4 : ([-\d.e]+)", text.split("AP: align phase: coarse", 1)[1])
    assert len(quats) >= 5, text[-2000:]
    for _, *q in quats:
        w, x, y, z = map(float, q)
        assert abs(w * w + x * x + y * y + z * z - 1) < 1e-5
        # heading 330° on the paper pad: q ≈ (cos(-15°), 0, 0, sin(-15°)) in NED
        assert abs(w - 0.9659) < 0.01 and abs(z + 0.2588) < 0.03
