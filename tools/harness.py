"""Child processes for the demo, the benchmarks and the tests: ``rocketalign gateway`` and
``rocketalign sim-imu`` started, waited for and stopped (by their own pid). Not product code:
the gateway itself never starts processes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional


def stop_process(proc, timeout_s: float = 10.0) -> Optional[int]:
    """End a child process we started: SIGTERM, then SIGKILL if it does not go."""
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return None if proc is None else proc.returncode


class GatewayProcess:
    """``rocketalign gateway`` as a child process (for the demo, benchmarks and tests).

    ``with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", ...]) as gw:`` starts it,
    waits until its links are bound (``gw.ready``: the endpoints actually in use, port 0
    resolved) and stops it (SIGTERM, then SIGKILL) at the end; ``gw.summary()`` is what it
    wrote with ``--json`` when it stopped.
    """

    def __init__(self, args, workdir=None, timeout_s: float = 30.0, output=None):
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="rocketalign-gw-")
            workdir = self._tmp.name
        self.workdir = Path(workdir)
        self.ready_path = self.workdir / f"ready-{id(self)}.json"
        self.summary_path = self.workdir / f"summary-{id(self)}.json"
        cmd = [sys.executable, "-m", "rocketalign", "gateway", *map(str, args),
               "--ready-file", str(self.ready_path), "--json", str(self.summary_path)]
        self.output = output if output is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=self.output, stderr=subprocess.PIPE)
        end = time.monotonic() + timeout_s
        while not self.ready_path.exists():
            if self.proc.poll() is not None or time.monotonic() > end:
                started = self.proc.poll() is None
                if started:  # still running: its stacks say where it waits (main.py's SIGUSR1)
                    self.proc.send_signal(signal.SIGUSR1)
                    time.sleep(1.0)
                self.stop()
                err = self.proc.stderr.read().decode(errors="replace")[-6000:]
                what = f"not ready after {timeout_s:.0f} s" if started else f"exited {self.proc.returncode}"
                raise RuntimeError(f"gateway did not start, {what} ({' '.join(cmd)}): {err}")
            time.sleep(0.02)
        self.ready = json.loads(self.ready_path.read_text())

    @property
    def pid(self) -> int:
        return self.proc.pid

    def port(self, kind: str = "imu", index: int = 0) -> int:
        return int(self.ready[kind][index].rsplit(":", 1)[1])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> Optional[int]:
        return stop_process(self.proc, timeout_s)

    def summary(self) -> dict:
        return json.loads(self.summary_path.read_text()) if self.summary_path.exists() else {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()


def spawn_sim_imu(endpoint: str, *options, output=None):
    """``rocketalign sim-imu --mavlink ENDPOINT OPTIONS...`` as a child process (demo, tests)."""
    cmd = [sys.executable, "-m", "rocketalign", "sim-imu", "--mavlink", endpoint, *map(str, options)]
    return subprocess.Popen(cmd, stdout=output if output is not None else subprocess.DEVNULL, stderr=subprocess.PIPE)
