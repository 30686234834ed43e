"""``rocketalign monitor`` in a real terminal: tmux runs it against the real gateway process and
the simulated IMU on loopback; the test reads the screen (capture-pane), presses keys (send-keys)
and checks that it quits cleanly and leaves the terminal as it found it."""

import os
import re
import shutil
import subprocess
import sys
import time

import pytest

from rocketalign.config import Config
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process

TMUX = shutil.which("tmux")
pytestmark = pytest.mark.skipif(TMUX is None, reason="tmux is not installed (apt-get install tmux; .ci/run does)")
COLS, ROWS = 120, 40



class Tmux:
    """A private tmux server (own socket) with a session ``name`` running ``command``."""

    def __init__(self, tmp, command, name="mon"):
        self.sock = str(tmp / "tmux.sock")
        # the signing state of the monitor goes to the test's folder, never to the user's
        env = {"TERM": "xterm-256color", "PATH": "/usr/bin:/bin", "XDG_STATE_HOME": str(tmp / "state")}
        env.update({k: os.environ[k] for k in ("HOME", "XDG_CACHE_HOME") if k in os.environ})
        self.env = env
        self.open(name, command)

    def open(self, name, command):
        self.run("new-session", "-d", "-s", name, "-x", str(COLS), "-y", str(ROWS), command)

    def run(self, *args):
        out = subprocess.run([TMUX, "-S", self.sock, *args], capture_output=True, text=True, timeout=10, env=self.env)
        assert out.returncode == 0, out.stderr
        return out.stdout

    def screen(self, name="mon") -> str:
        return self.run("capture-pane", "-p", "-t", name)

    def keys(self, *keys, name="mon"):
        self.run("send-keys", "-t", name, *keys)

    def wait(self, pred, timeout_s, name="mon"):
        end = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < end:
            text = self.screen(name)
            if pred(text):
                return text
            time.sleep(0.25)
        pytest.fail(f"screen never showed what was expected:\n{text}")

    def close(self):
        subprocess.run([TMUX, "-S", self.sock, "kill-server"], capture_output=True, timeout=10, env=self.env)


def braille(screen: str) -> int:
    """Plot cells drawn (Braille dots) on the screen."""
    return sum(0x2801 <= ord(ch) <= 0x28FF for ch in screen)


def monitor_command(tmp, endpoint, extra="", tag=""):
    # after the monitor: its exit status and the terminal's modes (cbreak/echo must be restored)
    return (f"{sys.executable} -m rocketalign monitor {endpoint} {extra}; echo rc=$? > {tmp}/rc{tag}; "
            f"stty -a > {tmp}/stty{tag}; sleep 2")


def wait_file(path, timeout_s):
    end = time.monotonic() + timeout_s
    while not path.exists() and time.monotonic() < end:
        time.sleep(0.1)
    return path.read_text().strip() if path.exists() else None


def test_monitor_live_view_signed_keys_and_png(tmp_path, free_udp_port):
    """A signing gateway; the monitor with its passphrase shows everything, one with a wrong
    passphrase shows no vehicle and counts the rejected frames."""
    (tmp_path / "pass.txt").write_text("pad 39A console\n")
    (tmp_path / "wrong.txt").write_text("not the pad's\n")
    cfg = Config()
    cfg.align.coarse_duration_s = 20.0  # fine alignment (drift estimates) within ~3 s at 10x
    cfg.align.alignment_duration_s = 200.0
    cfg.gateway.signing_passphrase_file = str(tmp_path / "pass.txt")
    cfg.gateway.signing_state_file = str(tmp_path / "gw-signing.json")
    cfg.save(tmp_path / "gw.toml")
    port, port_bad = free_udp_port(), free_udp_port()
    png = tmp_path / "session.png"
    tm = Tmux(tmp_path, monitor_command(tmp_path, f"udpin:127.0.0.1:{port}",
                                        f"--png {png} --signing-passphrase-file {tmp_path / 'pass.txt'}"))
    tm.open("bad", monitor_command(tmp_path, f"udpin:127.0.0.1:{port_bad}",
                                   f"--signing-passphrase-file {tmp_path / 'wrong.txt'}", tag="-bad"))
    sim = None
    try:
        tm.wait(lambda s: "rocketalign monitor" in s and "NO VEHICLE" in s, 20)
        with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{port}",
                             "--gcs", f"udpout:127.0.0.1:{port_bad}", "--quiet", "--config", tmp_path / "gw.toml"],
                            tmp_path) as gw:
            sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 900)
            screen = tm.wait(lambda s: "phase FINE" in s and "gyro °/h" in s and "align phase: fine" in s
                             and braille(s) > 20, 40)
            assert "link ok" in screen and "state CALIBRATING" in screen
            m = re.search(r"heading\s+(\d+\.\d{4})\s+([\d.]+)′", screen)
            assert m and abs(float(m.group(1)) - 330.0) < 1.0 and float(m.group(2)) > 0  # the paper pad, σ shown
            assert re.search(r"▶0\s+1/200#0\s+\d+", screen)  # the active source and its locked IMU
            assert "gyro ok" in screen and "IMU_FRESH" in screen and "SIGNING" in screen
            bad = tm.screen("bad")
            assert "NO VEHICLE" in bad and not re.search(r" 0 unsigned/bad sig", bad), bad
            tm.keys("q", name="bad")
            assert wait_file(tmp_path / "rc-bad", 10) == "rc=0"
                # it refreshes: the IMU time on the screen moves, and the view says its own rate
            t1 = float(re.search(r"IMU t (\d+\.\d+) s", screen).group(1))
            time.sleep(1.0)
            screen2 = tm.screen()
            t2 = float(re.search(r"IMU t (\d+\.\d+) s", screen2).group(1))
            assert t2 > t1
            hz = float(re.search(r"view (\d+\.\d) Hz", screen2).group(1))
            assert hz >= 5.0, screen2
            # r, r: the alignment restarts (MAV_CMD_PREFLIGHT_CALIBRATION, ACKed), the plots start again
            tm.keys("r")
            tm.wait(lambda s: "press r again" in s, 5)
            tm.keys("r")
            screen = tm.wait(lambda s: "restart: ACCEPTED" in s and "alignments 2" in s
                             and "PREFLIGHT_CALIBRATION from 255/191" in s, 10)
            stop_process(sim)
            sim = None
            tm.wait(lambda s: "IMU 0 lost" in s and "state CRITICAL" in s, 10)  # a vanished IMU is shown, view goes on
            tm.keys("q")
            assert wait_file(tmp_path / "rc", 15) == "rc=0"
        stty = (tmp_path / "stty").read_text()
        assert re.search(r"(^|\s)icanon(\s|$)", stty) and re.search(r"(^|\s)echo(\s|$)", stty)  # terminal restored
        assert png.exists() and png.stat().st_size > 10000
    finally:
        stop_process(sim)
        tm.close()


def test_monitor_quits_on_ctrl_c_without_a_vehicle(tmp_path, free_udp_port):
    tm = Tmux(tmp_path, monitor_command(tmp_path, f"udpin:127.0.0.1:{free_udp_port()}"))
    try:
        tm.wait(lambda s: "NO VEHICLE" in s and "(no STATUSTEXT yet)" in s, 20)
        tm.keys("C-c")
        assert wait_file(tmp_path / "rc", 10) == "rc=0"
        assert re.search(r"(^|\s)icanon(\s|$)", (tmp_path / "stty").read_text())
    finally:
        tm.close()
