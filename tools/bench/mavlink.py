"""``rocketalign bench-mavlink``: the gateway's speed figures, measured end to end on loopback.

1. For each rate (default 1000 and 2000 Hz): a sender process streams the paper scenario's
   samples as HIGHRES_IMU, one per datagram as an IMU bridge sends them, to a gateway process;
   a listener (this process) receives ATTITUDE_QUATERNION. The first 12 s are the core's
   warm-up (levelled attitude, before the i_b0 fit); the figures cover the ``--duration`` s
   (default 60) after it.
   Reported: messages lost (sent - taken by the gateway, and the kernel's drop count),
   IMU-to-ATTITUDE_QUATERNION latency p50/p99 (from the sample leaving the sender to the
   listener reading the attitude that includes it, and to that attitude's arrival at the
   listener's socket, the kernel's stamp; the attitude's ``time_boot_ms`` is the sample's
   sensor time), gateway CPU % of one core, CPU per message.
2. The same 1 kHz stream through MAVProxy forwarding it (``--master udpin --out udpout``) and,
   when ``mavlink-routerd`` is on PATH, through mavlink-router (C++): messages lost and CPU per
   message, printed beside the gateway's with the ratios.
   ``--soak S`` instead runs one 1 kHz stream of S s (600 for ten minutes) whose alignment
   completes half-way: latency p50/p99/p99.9, the worst 30 s windows, the latency at completion.
   ``--flood HZ`` adds the double flood of :mod:`.flood`.
3. A decoder fuzz: ``--fuzz N`` hostile inputs (default 1,000,000) through every input path of
   a real Gateway (IMU and ground-station decoders, HIGHRES_IMU decoding into the aligner,
   parameter and command handling), in two worker processes: with atheris (coverage-guided
   libFuzzer; ``pip install atheris``) when installed, else with hypothesis.

All traffic stays on 127.0.0.1; every loop is bounded; only processes started here are ended.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from ...gateway.imu_source import SO_TIMESTAMPNS
from ...gateway.settings import GatewaySettings

CLK_TCK = os.sysconf("SC_CLK_TCK")
# sensor seconds not measured: the first attitudes (levelling, from the first second) and the
# core's 10 s warm-up before the i_b0 fit; the figures are of the steady state after them
WARMUP_S = 12.0


def add_arguments(p):
    from ..cli.common import POSITIVE, number

    p.add_argument("--duration", type=POSITIVE, default=60.0, metavar="S", help="stream length per run (default 60)")
    p.add_argument("--rates", default="1000,2000", metavar="HZ,HZ", help="HIGHRES_IMU rates (default 1000,2000)")
    p.add_argument("--mavproxy", choices=("auto", "off"), default="auto",
                   help="also measure MAVProxy forwarding the first rate (default auto: when installed)")
    p.add_argument("--router", choices=("auto", "off"), default="auto",
                   help="also measure mavlink-router forwarding the first rate (default auto: when mavlink-routerd "
                        "is on PATH)")
    p.add_argument("--fuzz", type=int, default=1_000_000, metavar="N", help="decoder fuzz inputs (0: skip)")
    p.add_argument("--fuzz-workers", type=int, default=2)
    p.add_argument("--fuzz-engine", choices=("auto", "atheris", "hypothesis"), default="auto",
                   help="auto: atheris (coverage-guided) if installed, else hypothesis")
    p.add_argument("--soak", type=float, default=0.0, metavar="S",
                   help="instead: a 1 kHz soak of S s (600: ten minutes) whose alignment completes half-way; "
                        "latency p50/p99/p99.9, the worst 30 s window, the latency at completion")
    p.add_argument("--flood", type=float, default=0.0, metavar="HZ",
                   help="also: HZ random datagrams/s at the IMU port and at a GCS udpin port at once (20000)")
    p.add_argument("--repeat", type=number(1.0, 20.0), default=1, metavar="N",
                   help="gateway runs per rate; the run of median CPU is reported, with every run's figures "
                        "(a shared VM varies by 20 %% from run to run)")
    p.add_argument("--profile-loop", action="store_true",
                   help="instead: the gateway's loop in this process at each rate for --duration s: each wake-up's "
                        "CPU classed by what it did (read, push, out, edge), the CPU in the core, the outputs, the "
                        "reads, the batch take and the wait, and the gateway's own latency")
    p.add_argument("--skeleton", action="store_true",
                   help="with --profile-loop: also profile the loop without the alignment and its outputs (a prebuilt "
                        "attitude datagram, the samples dropped): what that work costs here, the bound on what "
                        "making it faster can save")
    p.add_argument("--hot-period", action="store_true",
                   help="instead: one output period's work at each rate on a warm cache, piece by piece (read, "
                        "push, solution, state, attitude, send; a block of edges), median over 300 periods: "
                        "whether a change removed work, without the run-to-run noise of a shared machine")
    p.add_argument("--alignment-update-s", type=number(0.0, 1.0), default=None, metavar="S",
                   help="the gateway's [gateway] alignment_update_s for these runs (default: the setting's "
                        "default; 0: every epoch edge)")
    p.add_argument("--json", metavar="OUT.json", help="write the figures as JSON")


# ---------------------------------------------------------------------------------- helpers
def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / CLK_TCK  # utime + stime


def udp_drops(port: int) -> int:
    """Datagrams the kernel dropped on the UDP sockets bound to ``port`` (receive buffer full)."""
    from ...gateway.mavlink.udp import udp_drops as drops

    return drops(port=port) or 0


def udp_bound(port: int) -> bool:
    """Some process has a UDP socket bound to ``port`` (IPv4)."""
    return any(int(ln.split()[1].rsplit(":", 1)[1], 16) == port
               for ln in Path("/proc/net/udp").read_text().splitlines()[1:])


def make_frames(rate_hz: float, duration_s: float):
    """The paper scenario at ``rate_hz`` as HIGHRES_IMU frames plus a HEARTBEAT each second."""
    from ..sim_imu.mavlink import MavlinkImuStreamer
    from ...sim.imu import SimulatedImu
    from ...sim.scenario import preset
    from ...align.frames import rfu_to_frd

    sc = preset("paper", rate_hz=rate_hz, duration_s=duration_s)
    ch = SimulatedImu(sc, 1).next_chunk(int(round(duration_s * rate_hz)))

    class _Null:
        def send(self, data):
            pass

    enc = MavlinkImuStreamer(_Null())
    g, a = rfu_to_frd(ch.gyro), rfu_to_frd(ch.accel)
    frames = [enc.encode(float(ch.t[k]), g[k], a[k]) for k in range(ch.t.size)]
    return sc, ch.t.copy(), frames, enc.heartbeat()


def _sender(addr, frames, heartbeat, rate_hz, send_times, start_evt, t_start):
    """Child process: one datagram per sample at ``rate_hz``, send times into shared memory."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    start_evt.wait(30)
    t0 = t_start.value
    dt = 1.0 / rate_hz
    per_hb = int(rate_hz)
    pc = time.perf_counter
    for k, fr in enumerate(frames):
        delay = t0 + k * dt - pc()
        if delay > 0:
            time.sleep(delay)  # no spinning: the sender must not eat the gateway's CPU
        send_times[k] = pc()
        try:
            s.sendto(fr, addr)
        except OSError:
            send_times[k] = float("nan")
        if k % per_hb == 0:
            s.sendto(heartbeat, addr)
    s.close()


def _stream(addr, frames, heartbeat, rate_hz, lead_s=0.5):
    """Start a sender process; returns (process, shared send-time array, start time)."""
    ctx = mp.get_context("fork")
    send_times = ctx.Array("d", len(frames), lock=False)
    evt = ctx.Event()
    t_start = ctx.Value("d", 0.0, lock=False)
    p = ctx.Process(target=_sender, args=(addr, frames, heartbeat, rate_hz, send_times, evt, t_start), daemon=True)
    p.start()
    t_start.value = time.perf_counter() + lead_s
    evt.set()
    return p, send_times, t_start.value


# ---------------------------------------------------------------------------------- gateway run
class StampedListener:
    """The benchmark's ground station: a UDP socket that keeps the kernel's receive stamp of
    every datagram (SO_TIMESTAMPNS), so that an attitude's latency is told both to its arrival
    at the listener and to this process reading it. On a two-core machine that also runs the
    sender and the gateway, the second adds this process's own wake-up, which is not the
    gateway's. ``on_message(msg, read_at, arrival)``: both on the ``time.perf_counter`` clock
    (arrival None if the kernel gave no stamp, or stamps only at the read).

    Linux turns receive stamping on lazily: when no socket on the machine wants stamps, the
    first one to ask has it switched on by a deferred kernel work item, and until then each
    datagram is stamped when it is *read* (``__sock_recv_timestamp`` stamps an unstamped skb).
    A fresh CI machine showed it (an arrival 50 ms late, equal to the read). So the listener
    probes itself until a datagram's stamp precedes its read, and says whether it got there."""


    def __init__(self, on_message):
        from ...gateway.mavlink import dialect

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.setblocking(False)
        self.mav = dialect.new_mavlink(255, 190)
        self.on_message = on_message
        self.stamps_at_arrival = self._await_arrival_stamps(2.0)

    def _await_arrival_stamps(self, timeout_s: float) -> bool:
        """Send this socket empty datagrams until the kernel stamps one on arrival (its stamp
        at least 1 ms before a read made 2 ms after the send); False after ``timeout_s``."""
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        end = time.monotonic() + timeout_s
        try:
            while time.monotonic() < end:
                tx.sendto(b"", self.sock.getsockname())
                time.sleep(0.002)
                arrival = read_at = None
                for _ in range(100):  # (this probe's datagram and any earlier one)
                    try:
                        data, anc, _, _ = self.sock.recvmsg(65536, 256)
                    except (BlockingIOError, InterruptedError):
                        break
                    read_at, arrival = time.time(), self._wall_stamp(anc)
                if arrival is not None and read_at - arrival >= 0.001:
                    return True
        finally:
            tx.close()
        return False

    def _wall_stamp(self, anc):
        for level, kind, cdata in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
                sec, ns = struct.unpack_from("qq", cdata)
                return sec + 1e-9 * ns
        return None

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def poll(self, timeout_s: float) -> None:
        select.select([self.sock], [], [], timeout_s)
        pc = time.perf_counter
        for _ in range(10_000):
            try:
                data, anc, _, _ = self.sock.recvmsg(65536, 256)
            except (BlockingIOError, InterruptedError):
                return
            read_at = pc()
            wall = self._wall_stamp(anc) if self.stamps_at_arrival else None
            arrival = None if wall is None else wall - (time.time() - pc())  # (to the perf_counter clock)
            for m in self.mav.parse_buffer(data) or []:
                self.on_message(m, read_at, arrival)

    def run_for(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            self.poll(min(0.05, max(end - time.perf_counter(), 0.0)))

    def close(self) -> None:
        self.sock.close()


def bench_gateway(rate_hz: float, duration_s: float, workdir: Path, align_s: float = 900.0,
                  alignment_update_s: Optional[float] = None) -> dict:
    from ...config import Config
    from ...gateway.mavlink import dialect
    from ..harness import GatewayProcess
    from ..cli.common import align_config_for

    # the attitude exists once the core has 10 s of data: measure from 1 s after it appears
    sc, t, frames, hb = make_frames(rate_hz, duration_s + WARMUP_S)
    cfg = Config()
    cfg.align = align_config_for(sc.replace(duration_s=align_s))
    if alignment_update_s is not None:
        cfg.gateway.alignment_update_s = alignment_update_s
    cfg_path = workdir / f"gw_{int(rate_hz)}.toml"
    cfg.save(cfg_path)
    q_recv, q_arrival, q_tms = [], [], []
    aq_cls = dialect.load().MAVLink_attitude_quaternion_message
    pc = time.perf_counter

    q_rates = []

    def on_msg(m, read_at, arrival):
        if type(m) is aq_cls:
            q_recv.append(read_at)
            q_arrival.append(math.nan if arrival is None else arrival)
            q_tms.append(m.time_boot_ms)
            q_rates.append((m.rollspeed, m.pitchspeed, m.yawspeed))

    lis = StampedListener(on_msg)
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{lis.port}",
                         "--config", cfg_path, "--quiet"], workdir)
    try:
        imu_port = gw.port()
        sender, send_times, t0 = _stream(("127.0.0.1", imu_port), frames, hb, rate_hz)
        w0 = cpu0 = None
        while sender.is_alive() and pc() < t0 + duration_s + WARMUP_S + 30:
            lis.poll(0.05)
            if w0 is None and q_recv and pc() >= t0 + WARMUP_S:
                cpu0, w0 = cpu_seconds(gw.pid), pc()
        cpu1, w1 = cpu_seconds(gw.pid), pc()
        lis.run_for(0.5)
        drops = udp_drops(imu_port)
        sender.join(5)
    finally:
        gw.stop()
        lis.close()
    if w0 is None:
        raise RuntimeError("no ATTITUDE_QUATERNION from the gateway")
    summary = gw.summary()
    src = (summary.get("sources") or [{}])[0]
    sent = int(np.isfinite(np.frombuffer(send_times, dtype=float)).sum())
    st = np.frombuffer(send_times, dtype=float)
    # latency: an attitude stamped time_boot_ms refers to the newest sample with that stamp;
    # the stamp of every sample as the gateway makes it (its time_usec, rounded to the ms as
    # Telemetry.time_boot_ms does). At 2 kHz a millisecond may hold two samples: the attitude's
    # body rates are the gyro of the sample it was carried to (FRD, as sent; no mounting here),
    # so the sample whose gyro they match is the one (sample-to-sample gyro steps are ~1e-5
    # rad/s, the drift removed from the rates ~1e-7)
    recv = np.asarray(q_recv)
    tms = np.asarray(q_tms, dtype=np.int64)
    sample_ms = np.array([int(round(round(x * 1e6) * 1e-6 * 1000.0)) for x in t], dtype=np.int64)
    k = np.searchsorted(sample_ms, tms, side="left")
    k[(k < sample_ms.size) & (sample_ms[np.minimum(k, sample_ms.size - 1)] != tms)] = -1
    gyro = np.array([struct.unpack_from("<3f", f, 10 + 20) for f in frames])
    rates = np.asarray(q_rates, dtype=float).reshape(-1, 3)
    two = (k >= 0) & (k + 1 < sample_ms.size)
    two[two] = sample_ms[k[two] + 1] == tms[two]
    if two.any():
        d0 = np.abs(rates[two] - gyro[k[two]]).sum(axis=1)
        d1 = np.abs(rates[two] - gyro[k[two] + 1]).sum(axis=1)
        k[np.flatnonzero(two)[d1 < d0]] += 1
    # (a check on the matching: the share of attitudes whose rates are their sample's gyro)
    hit = k >= 0
    matched = float(np.mean(np.abs(rates[hit] - gyro[k[hit]]).max(axis=1) < 1e-6)) if hit.any() else None
    # the stream's last sample is followed by none: the attitudes that go on after it (until the
    # IMU is declared lost) carry it and are not latencies of a fresh sample; they are left out
    last_k = int(np.flatnonzero(np.isfinite(st))[-1]) if np.isfinite(st).any() else -1
    ok = (k >= 0) & (k < last_k) & (recv >= w0) & (recv <= w1)
    lat = (recv[ok] - st[k[ok]]) * 1e3
    lat = lat[np.isfinite(lat)]
    arr = (np.asarray(q_arrival)[ok] - st[k[ok]]) * 1e3  # (to the attitude's arrival at the listener)
    arr = arr[np.isfinite(arr)]
    wall = w1 - w0
    taken = int(src.get("samples", 0))
    # the worst 30 s window, and the attitudes within 1 s of the alignment's completion (sensor time)
    rk = recv[ok][np.isfinite(recv[ok] - st[k[ok]])]
    windows = [float(lat[(rk >= a) & (rk < a + 30.0)].max()) for a in np.arange(w0, w1, 30.0)
               if ((rk >= a) & (rk < a + 30.0)).any()]
    ts = tms[ok][np.isfinite(recv[ok] - st[k[ok]])] * 1e-3 - t[0]
    at_done = lat[np.abs(ts - align_s) <= 1.0]
    in_window = int(((st >= w0) & (st <= w1)).sum())
    return {
        "rate_hz": rate_hz, "duration_s": duration_s, "sent": sent, "taken_by_gateway": taken,
        "lost": sent - taken, "kernel_drops": drops,
        "core_samples_missing": summary.get("solution", {}).get("counters", {}).get("samples_missing"),
        "seq_lost": src.get("seq_lost"),
        "attitude_messages": int(recv.size), "attitude_rate_hz": float(ok.sum() / wall), "window_s": wall,
        "rates_match_sample_share": matched,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "latency_ms_max": float(lat.max()) if lat.size else None,
        "latency_ms_p999": float(np.percentile(lat, 99.9)) if lat.size else None,
        "arrival_latency_ms_p50": float(np.percentile(arr, 50)) if arr.size else None,
        "arrival_latency_ms_p99": float(np.percentile(arr, 99)) if arr.size else None,
        "latency_ms_max_per_30s": windows,
        "latency_ms_max_at_completion": float(at_done.max()) if at_done.size else None,
        "phase_end": summary.get("solution", {}).get("phase"),
        # (its own figure: the newest sample's kernel arrival to the attitude's send, over its
        # last 500 outputs, and how many outputs in all it read with one wake-up)
        "gateway_own_latency": summary.get("attitude_latency"),
        "gateway_cpu_percent": 100.0 * (cpu1 - cpu0) / wall,
        "cpu_us_per_message": 1e6 * (cpu1 - cpu0) / max(in_window, 1),
    }


# ---------------------------------------------------------------------------------- MAVProxy run
def find_mavproxy():
    exe = shutil.which("mavproxy.py")
    if exe is None:
        cand = Path(sys.executable).with_name("mavproxy.py")
        exe = str(cand) if cand.exists() else None
    return exe


def bench_mavproxy(rate_hz: float, duration_s: float, workdir: Path) -> dict:
    exe = find_mavproxy()
    if exe is None:
        return {"skipped": "mavproxy.py not installed (pip install --no-deps mavproxy pyserial defusedxml pynmeagps)"}
    home = workdir / "mavproxy_home"
    home.mkdir(exist_ok=True)
    return bench_forwarder(
        lambda port, out: [sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", f"--out=udpout:127.0.0.1:{out}",
                           "--non-interactive", "--no-state", "--nowait"],
        rate_hz, duration_s, cwd=home, env=dict(os.environ, HOME=str(home)))


ROUTER_MISSING = ("mavlink-routerd not on PATH (Debian has no mavlink-router package: `apt-cache policy "
                  "mavlink-router` shows no candidate; build it from github.com/mavlink-router/mavlink-router: "
                  "git clone --recurse-submodules, meson setup build ., ninja -C build; then build/src on PATH)")


def bench_router(rate_hz: float, duration_s: float, workdir: Path) -> dict:
    """mavlink-router (C++) forwarding the same stream: UDP server endpoint in, UDP client out."""
    exe = shutil.which("mavlink-routerd")
    if exe is None:
        return {"skipped": ROUTER_MISSING}
    # its own configuration only: an installed router would also read /etc/mavlink-router's
    # main.conf and config.d (endpoints of its own); no TCP server, no statistics, no logs
    conf, conf_d = workdir / "router.conf", workdir / "router.conf.d"
    conf.write_text("[General]\nTcpServerPort = 0\nReportStats = false\n")
    conf_d.mkdir(exist_ok=True)
    return bench_forwarder(lambda port, out: [exe, "-c", str(conf), "-d", str(conf_d), "-e", f"127.0.0.1:{out}",
                                              f"127.0.0.1:{port}"], rate_hz, duration_s, cwd=workdir)


def bench_forwarder(command, rate_hz: float, duration_s: float, cwd=None, env=None) -> dict:
    """A MAVLink forwarder (``command(in_port, out_port)``) between the 1 kHz sender and a listener:
    messages lost and the forwarder's CPU per message."""
    from ...gateway.mavlink.client import MavlinkClient
    from ..harness import stop_process

    _, _, frames, hb = make_frames(rate_hz, duration_s)
    lis = MavlinkClient("udpin:127.0.0.1:0")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    proc = subprocess.Popen(command(port, int(lis.address.rsplit(":", 1)[1])), cwd=None if cwd is None else str(cwd),
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and not udp_bound(port):
            time.sleep(0.1)
        time.sleep(1.0)
        sender, send_times, t0 = _stream(("127.0.0.1", port), frames, hb, rate_hz)
        pc = time.perf_counter
        while pc() < t0:
            lis.poll(0.01)
        cpu0, w0 = cpu_seconds(proc.pid), pc()
        while sender.is_alive() and pc() < t0 + duration_s + 30:
            lis.poll(0.05)
        cpu1, w1 = cpu_seconds(proc.pid), pc()
        lis.run_for(1.0)
        sender.join(5)
        drops = udp_drops(port)
    finally:
        stop_process(proc)
        lis.close()
    got = lis.counts.get("HIGHRES_IMU", 0)
    sent = len(frames)
    return {"rate_hz": rate_hz, "sent": sent, "forwarded": got, "lost": sent - got, "kernel_drops": drops,
            "cpu_percent": 100.0 * (cpu1 - cpu0) / (w1 - w0), "cpu_us_per_message": 1e6 * (cpu1 - cpu0) / max(got, 1)}


# The I/O floor of the gateway's job in Python on this machine: a blocking recv per datagram and
# one datagram in N sent on (N = rate / 50: the attitude's rate), nothing decoded or computed.
# With a period (argv[4], ms): wake that often and read everything waiting instead, as the
# gateway reads between its outputs (the floor of its pattern, not of one wake per datagram).
_FLOOR_CODE = (
    "import select, socket, sys, time\n"
    "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(('127.0.0.1', int(sys.argv[1])))\n"
    "out = ('127.0.0.1', int(sys.argv[2])); every = int(sys.argv[3]); period = float(sys.argv[4]) / 1e3; n = 0\n"
    "s.settimeout(5.0)\n"
    "try:\n"
    "    while True:\n"
    "        if period:\n"
    "            time.sleep(period)\n"
    "            if not select.select([s], [], [], 5.0)[0]:\n"
    "                break\n"
    "            while True:\n"
    "                try:\n"
    "                    d = s.recv(2048, socket.MSG_DONTWAIT)\n"
    "                except BlockingIOError:\n"
    "                    break\n"
    "                n += 1\n"
    "                if n % every == 0:\n"
    "                    s.sendto(d, out)\n"
    "            continue\n"
    "        d = s.recv(2048)\n"
    "        n += 1\n"
    "        if n % every == 0:\n"
    "            s.sendto(d, out)\n"
    "except OSError:\n"
    "    pass\n"
)


def bench_python_floor(rate_hz: float, duration_s: float, out_hz: float = 50.0, period_ms: float = 0.0) -> dict:
    """CPU per message and latency of a bare Python process doing the gateway's I/O and nothing
    else, fed by the same sender: a blocking ``socket.recv`` per datagram, and every
    (rate / ``out_hz``)-th datagram sent on to a listener (this process) as the gateway sends its
    attitude. What any Python process pays here, now, to wake, read and answer; the issue's
    targets were set where the recv alone was ~8.5 µs: divide by it to compare machines. With
    ``period_ms``: wake that often and read all that waits (the gateway's own pattern)."""
    from ...gateway.mavlink.client import MavlinkClient
    from ..harness import stop_process

    _, t, frames, hb = make_frames(rate_hz, duration_s)
    lis = MavlinkClient("udpin:127.0.0.1:0")
    got = []
    hri = lis.ml.MAVLink_highres_imu_message
    pc = time.perf_counter
    lis.on_message = lambda m, _now: got.append((pc(), m.time_usec)) if type(m) is hri else None
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    every = max(1, int(round(rate_hz / out_hz)))
    proc = subprocess.Popen([sys.executable, "-c", _FLOOR_CODE, str(port), lis.address.rsplit(":", 1)[1], str(every),
                             str(period_ms)],
                            stdin=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end and not udp_bound(port):
            time.sleep(0.05)
        time.sleep(0.3)
        cpu0 = cpu_seconds(proc.pid)
        sender, send_times, t0 = _stream(("127.0.0.1", port), frames, hb, rate_hz)
        while sender.is_alive() and pc() < t0 + duration_s + 30:
            lis.poll(0.05)
        lis.run_for(0.3)
        cpu1 = cpu_seconds(proc.pid)
        drops = udp_drops(port)
    finally:
        stop_process(proc)
        lis.close()
    n = len(frames) + len(frames) // int(rate_hz)
    usec = np.array([int(round(x * 1e6)) for x in t])
    st = np.frombuffer(send_times, dtype=float)
    lat = np.array([r - st[k] for r, u in got for k in [int(np.searchsorted(usec, u))] if k < usec.size and usec[k] == u])
    lat = lat[np.isfinite(lat)] * 1e3
    return {"rate_hz": rate_hz, "period_ms": period_ms, "datagrams": n, "kernel_drops": drops,
            "cpu_us_per_message": 1e6 * (cpu1 - cpu0) / n,
            "sent_on": len(got), "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None}


# ---------------------------------------------------------------------------------- main
def run_bench(args) -> dict:
    rates = [float(x) for x in args.rates.split(",") if x]
    out = {"machine": {"cpus": os.cpu_count(), "load_avg_start": os.getloadavg()}, "gateway": [], "ok": True}
    upd = getattr(args, "alignment_update_s", None)
    out["alignment_update_s"] = GatewaySettings.alignment_update_s if upd is None else upd
    if getattr(args, "hot_period", False):
        from .hot_period import format_hot_period, hot_period

        for r in rates:
            out.setdefault("hot_period", []).append(res := hot_period(r))
            print(format_hot_period(res), flush=True)
        return out
    if getattr(args, "profile_loop", False):
        from .loop_profile import format_profile, profile_loop

        for r in rates:
            print(f"loop profile: HIGHRES_IMU at {r:g} Hz, {WARMUP_S:g} s of warm-up then {args.duration:g} s ...", flush=True)
            out.setdefault("loop_profile", []).append(res := profile_loop(r, args.duration, alignment_update_s=upd))
            print(format_profile(res), flush=True)
            if getattr(args, "skeleton", False):  # (right after: the machine's moment as alike as it gets)
                out["loop_profile"].append(sk := profile_loop(r, args.duration, alignment_update_s=upd, skeleton=True))
                print(format_profile(sk), flush=True)
                print(f"  the alignment and its outputs: {1.0 - sk['process_cpu_us_per_message'] / res['process_cpu_us_per_message']:.0%}"
                      f" of the loop's process CPU at {r:g} Hz", flush=True)
        out["machine"]["load_avg_end"] = os.getloadavg()
        return out
    if args.soak:
        with tempfile.TemporaryDirectory(prefix="rocketalign-soak-") as tmp:
            # the alignment completes half-way (sensor time from the first sample)
            print(f"soak: HIGHRES_IMU at 1000 Hz for {args.soak:g} s, alignment completes at "
                  f"{WARMUP_S + args.soak / 2:g} s ...", flush=True)
            res = bench_gateway(1000.0, args.soak, Path(tmp), align_s=WARMUP_S + args.soak / 2)
            out["soak"] = res
            print("  " + format_gateway(res), flush=True)
            print(f"  latency p99.9 {res['latency_ms_p999']:.2f} ms; worst 30 s windows "
                  f"{', '.join(f'{x:.1f}' for x in res['latency_ms_max_per_30s'])} ms; at completion "
                  f"{res['latency_ms_max_at_completion']} ms; phase at the end: {res['phase_end']}", flush=True)
        out["machine"]["load_avg_end"] = os.getloadavg()
        return out
    with tempfile.TemporaryDirectory(prefix="rocketalign-bench-") as tmp:
        work = Path(tmp)
        from .machine import cold_episode_probe, format_probe

        out["machine"]["cold_episode"] = probe = cold_episode_probe()
        print(f"this machine's caches: {format_probe(probe)}", flush=True)
        for r in rates:
            for period, key, what in ((0.0, "python_floor", "recv each datagram"),
                                      (20.0, "python_floor_20ms", "read all waiting every 20 ms")):
                print(f"bare Python floor ({what}, send one in {int(r / 50)} on; nothing else) at {r:g} Hz "
                      f"for 10 s ...", flush=True)
                f = bench_python_floor(r, 10.0, period_ms=period)
                out.setdefault(key, []).append(f)
                print(f"  {f['cpu_us_per_message']:.1f} µs/message, latency p50 {f['latency_ms_p50']:.2f} ms "
                      f"p99 {f['latency_ms_p99']:.2f} ms", flush=True)
        repeat = int(getattr(args, "repeat", 1) or 1)
        for r in rates:
            runs = []
            for i in range(repeat):
                print(f"gateway: HIGHRES_IMU at {r:g} Hz for {args.duration:g} s"
                      + (f" (run {i + 1} of {repeat})" if repeat > 1 else "") + " ...", flush=True)
                runs.append(bench_gateway(r, args.duration, work, alignment_update_s=upd))
                print("  " + format_gateway(runs[-1]), flush=True)
            res = sorted(runs, key=lambda x: x["cpu_us_per_message"])[(len(runs) - 1) // 2]
            if repeat > 1:
                res = dict(res, runs=[{k: x[k] for k in ("cpu_us_per_message", "latency_ms_p50", "latency_ms_p99", "lost")}
                                      for x in runs])
                cpu = [x["cpu_us_per_message"] for x in runs]
                print(f"  median of {repeat} runs: {format_gateway(res)}; CPU range {min(cpu):.1f}-{max(cpu):.1f} µs/message",
                      flush=True)
            out["gateway"].append(res)
        # (each forwarder on its own switch: --mavproxy off once skipped the router as well)
        if args.mavproxy != "off":
            print(f"MAVProxy forwarding {rates[0]:g} Hz for {args.duration:g} s ...", flush=True)
            out["mavproxy"] = bench_mavproxy(rates[0], args.duration, work)
            print("  " + json.dumps(out["mavproxy"]), flush=True)
        if getattr(args, "router", "auto") != "off":
            print(f"mavlink-router forwarding {rates[0]:g} Hz for {args.duration:g} s ...", flush=True)
            out["mavlink_router"] = bench_router(rates[0], args.duration, work)
            print("  " + json.dumps(out["mavlink_router"]), flush=True)
        if args.mavproxy != "off" or getattr(args, "router", "auto") != "off":
            print("  " + format_comparison(out), flush=True)
    if args.flood:
        from .flood import run_flood

        print(f"double flood: {args.flood:g} random datagrams/s at the IMU port and at a GCS udpin port, "
              f"1 kHz IMU ...", flush=True)
        res = run_flood(flood_hz=args.flood, flood_s=max(args.duration, 5.0))
        out["flood"] = res
        print(f"  attitude at the GCS {res['attitude_hz_mean']:.1f}/s (worst second {res['attitude_hz_worst_second']}), "
              f"IMU lost {res['imu_lost']} of {res['imu_sent']}, restarts {res['restarts']}, "
              f"gateway CPU {res['gateway_cpu_percent']:.0f}%, dropped unread at the GCS port "
              f"{res['gcs_link'].get('over_budget_dropped')}", flush=True)
    if args.fuzz:
        print(f"fuzz: {args.fuzz} inputs ({args.fuzz_engine}) in {args.fuzz_workers} processes ...", flush=True)
        from .fuzz import bench_fuzz

        res = bench_fuzz(args.fuzz, args.fuzz_workers, args.fuzz_engine)
        out["fuzz"] = res
        print(f"  {res['engine']}: {res['inputs']} inputs in {res['wall_s']:.0f} s ({res['inputs_per_s']:.0f}/s), "
              f"errors: {res['errors'] or 'none'}", flush=True)
        out["ok"] &= not res["errors"]
    out["machine"]["load_avg_end"] = os.getloadavg()
    return out


def format_comparison(out: dict) -> str:
    """CPU per message at the first rate, from one run: gateway, MAVProxy, mavlink-router, and ratios."""
    g = out["gateway"][0]["cpu_us_per_message"]
    parts = [f"CPU per message at {out['gateway'][0]['rate_hz']:g} Hz: gateway {g:.1f} µs (decode + align + outputs)"]
    for key, what in (("python_floor", "bare Python floor"), ("python_floor_20ms", "its 20 ms batched floor")):
        floor = (out.get(key) or [{}])[0].get("cpu_us_per_message")
        if floor:
            parts.append(f"{what} {floor:.1f} µs (gateway/floor = {g / floor:.2f})")
    for key, name in (("mavproxy", "MAVProxy"), ("mavlink_router", "mavlink-router")):
        r = out.get(key, {})
        if "cpu_us_per_message" in r:
            parts.append(f"{name} {r['cpu_us_per_message']:.1f} µs (gateway/{name} = {g / r['cpu_us_per_message']:.2f})")
        else:
            parts.append(f"{name} skipped: {r.get('skipped', 'not run')}")
    return "; ".join(parts)


def format_gateway(r: dict) -> str:
    p50, p99 = r["latency_ms_p50"], r["latency_ms_p99"]
    lat = "n/a" if p50 is None else f"p50 {p50:.2f} ms p99 {p99:.2f} ms (max {r['latency_ms_max']:.1f})"
    a50, a99 = r.get("arrival_latency_ms_p50"), r.get("arrival_latency_ms_p99")
    if a50 is not None:
        lat += f"; to its arrival at the listener p50 {a50:.2f} ms p99 {a99:.2f} ms"
    own = r.get("gateway_own_latency") or {}
    if own.get("p50_ms") is not None:
        lat += (f"; its own (arrival to send, last {own['outputs']}) p50 {own['p50_ms']:.2f} ms p99 {own['p99_ms']:.2f} ms, "
                f"{own['one_wake_outputs']} outputs with one wake-up")
    return (f"sent {r['sent']} lost {r['lost']} (kernel drops {r['kernel_drops']}), latency {lat}, "
            f"ATTITUDE_QUATERNION {r['attitude_rate_hz']:.1f} Hz, gateway CPU {r['gateway_cpu_percent']:.1f}% "
            f"({r['cpu_us_per_message']:.1f} µs/message)")
