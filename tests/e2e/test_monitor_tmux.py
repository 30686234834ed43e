"""``rocketalign monitor`` in a real terminal: tmux runs it against the real gateway process and
the simulated IMU on loopback; the test reads the screen (capture-pane), presses keys (send-keys)
and checks that it quits cleanly and leaves the terminal as it found it."""

import re
import shutil
import socket
import subprocess
import sys
import time

import pytest

from rocketalign.config import Config
from rocketalign.gateway.process import GatewayProcess, stop_process
from rocketalign.sim.mavlink_imu import spawn_sim_imu

TMUX = shutil.which("tmux")
pytestmark = pytest.mark.skipif(TMUX is None, reason="tmux is not installed (apt-get install tmux; .ci/run does)")
COLS, ROWS = 120, 40


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Tmux:
    """A private tmux server (own socket) with one session running ``command``."""

    def __init__(self, tmp, command):
        self.sock = str(tmp / "tmux.sock")
        env = {"TERM": "xterm-256color", "PATH": "/usr/bin:/bin"}
        self.env = env
        self.run("new-session", "-d", "-s", "mon", "-x", str(COLS), "-y", str(ROWS), command)
        self.run("set-option", "-t", "mon", "remain-on-exit", "on")
        self.pane_pid = int(self.run("display-message", "-p", "-t", "mon", "#{pane_pid}").strip())

    def run(self, *args):
        out = subprocess.run([TMUX, "-S", self.sock, *args], capture_output=True, text=True, timeout=10, env=self.env)
        assert out.returncode == 0, out.stderr
        return out.stdout

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", "mon")

    def keys(self, *keys):
        self.run("send-keys", "-t", "mon", *keys)

    def pane_dead(self) -> bool:
        return self.run("display-message", "-p", "-t", "mon", "#{pane_dead}").strip() == "1"

    def wait(self, pred, timeout_s):
        end = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < end:
            text = self.screen()
            if pred(text):
                return text
            time.sleep(0.25)
        pytest.fail(f"screen never showed what was expected:\n{text}")

    def close(self):
        subprocess.run([TMUX, "-S", self.sock, "kill-server"], capture_output=True, timeout=10, env=self.env)


def braille(screen: str) -> int:
    """Plot cells drawn (Braille dots) on the screen."""
    return sum(0x2801 <= ord(ch) <= 0x28FF for ch in screen)


def monitor_command(tmp, endpoint, extra=""):
    # after the monitor: its exit status and the terminal's modes (cbreak/echo must be restored)
    return (f"{sys.executable} -m rocketalign monitor {endpoint} {extra}; echo rc=$? > {tmp}/rc; "
            f"stty -a > {tmp}/stty; tput rmcup >/dev/null 2>&1; true")


def test_monitor_live_view_keys_and_png(tmp_path):
    cfg = Config()
    cfg.align.coarse_duration_s = 20.0  # fine alignment (drift estimates) within ~3 s at 10x
    cfg.align.alignment_duration_s = 200.0
    cfg.save(tmp_path / "gw.toml")
    port = free_udp_port()
    png = tmp_path / "session.png"
    tm = Tmux(tmp_path, monitor_command(tmp_path, f"udpin:127.0.0.1:{port}", f"--png {png}"))
    sim = None
    try:
        tm.wait(lambda s: "rocketalign monitor" in s and "NO VEHICLE" in s, 20)
        with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{port}", "--quiet",
                             "--config", tmp_path / "gw.toml"], tmp_path) as gw:
            sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 900)
            screen = tm.wait(lambda s: "phase FINE" in s and "gyro °/h" in s and "align phase: fine" in s
                             and braille(s) > 20, 40)
            assert "link ok" in screen and "state CALIBRATING" in screen
            m = re.search(r"heading\s+(\d+\.\d{4})\s+([\d.]+)′", screen)
            assert m and abs(float(m.group(1)) - 330.0) < 1.0 and float(m.group(2)) > 0  # the paper pad, σ shown
            assert re.search(r"▶0\s+1/200#0\s+\d+", screen)  # the active source and its locked IMU
            assert "gyro ok" in screen and "IMU_FRESH" in screen
                # it refreshes: the IMU time on the screen moves, and the view says its own rate
            t1 = float(re.search(r"IMU t (\d+\.\d+) s", screen).group(1))
            time.sleep(1.0)
            screen2 = tm.screen()
            t2 = float(re.search(r"IMU t (\d+\.\d+) s", screen2).group(1))
            assert t2 > t1
            hz = float(re.search(r"view (\d+\.\d) Hz", screen2).group(1))
            assert hz >= 5.0, screen2
            stop_process(sim)
            sim = None
            tm.wait(lambda s: "LINK LOST" in s or "IMU 0 lost" in s, 10)  # a vanished IMU is shown, view goes on
            tm.keys("q")
            end = time.monotonic() + 15
            while not (tmp_path / "rc").exists() and time.monotonic() < end:
                time.sleep(0.1)
        assert (tmp_path / "rc").read_text().strip() == "rc=0"
        stty = (tmp_path / "stty").read_text()
        assert re.search(r"(^|\s)icanon(\s|$)", stty) and re.search(r"(^|\s)echo(\s|$)", stty)  # terminal restored
        assert png.exists() and png.stat().st_size > 10000
    finally:
        stop_process(sim)
        tm.close()


def test_monitor_quits_on_ctrl_c_without_a_vehicle(tmp_path):
    tm = Tmux(tmp_path, monitor_command(tmp_path, f"udpin:127.0.0.1:{free_udp_port()}"))
    try:
        tm.wait(lambda s: "NO VEHICLE" in s and "(no STATUSTEXT yet)" in s, 20)
        tm.keys("C-c")
        end = time.monotonic() + 10
        while not (tmp_path / "rc").exists() and time.monotonic() < end:
            time.sleep(0.1)
        assert (tmp_path / "rc").read_text().strip() == "rc=0"
        assert re.search(r"(^|\s)icanon(\s|$)", (tmp_path / "stty").read_text())
    finally:
        tm.close()
