"""The simulated IMU endpoint on MAVLink: the simulator's samples as HIGHRES_IMU.

``rocketalign sim-imu --mavlink udpout:127.0.0.1:14560 [--speed 1]`` streams a scenario in real
time (``--speed 1``), faster (``--speed 20``) or as fast as the link takes it (``--speed 0``; over
TCP that is flow-controlled by the receiver, over UDP the receiver must keep up). It sends its
own HEARTBEAT at 1 Hz (component MAV_COMP_ID_IMU), body axes FRD, ``time_usec`` = the sensor
time, and applies :mod:`rocketalign.sim.faults` (NaN fields, a pause, repeated/backward stamps
to the samples; drop/duplicate/reorder/corrupt to the encoded frames).

It uses the gateway's own link layer and dialect, so every transport the gateway has is also
a transport the simulated IMU can use (udpin/udpout/tcpin/tcp/serial).
"""

from __future__ import annotations

import time
from typing import Optional

from ...align.frames import rfu_to_frd
from ...gateway.mavlink import dialect
from ...gateway.mavlink.codec import LinkPolicy, Packer, StreamDecoders
from ...sim.faults import FaultInjector, FaultSpec
from ...sim.imu import SimulatedImu

FIELDS_UPDATED = 0x3F  # x/y/z accel and gyro
MAX_FRAMES_PER_DATAGRAM = 16  # keeps a datagram under an Ethernet MTU


class MavlinkImuStreamer:
    """Encodes and paces samples onto a link. Usable in-process (tests, benchmarks)."""

    def __init__(self, link, system_id: int = 1, component_id: int = 200, instance: int = 0, signing=None,
                 max_frames_per_datagram: int = MAX_FRAMES_PER_DATAGRAM):
        self.ml = dialect.load()
        self.link = link
        self.packer = Packer(system_id, component_id, signing)
        # what the gateway sends us is decoded only so that a udpin link learns its peer (a link
        # admits a peer on its first valid frame, not on any datagram)
        self.streams = StreamDecoders(policy=LinkPolicy(signing, "permissive"))
        self.instance = instance
        self.max_frames = max(1, int(max_frames_per_datagram))
        self.frames_sent = 0
        self.datagrams = 0
        self.stop = False
        self._next_hb = 0.0
        self._out: list = []

    def heartbeat(self) -> bytes:
        ml = self.ml
        return self.packer.pack(self.packer.mav.heartbeat_encode(
            ml.MAV_TYPE_GENERIC, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE))

    def encode(self, t_s: float, gyro_frd, accel_frd) -> bytes:
        usec = max(0, int(round(t_s * 1e6)))
        a, g = accel_frd, gyro_frd
        msg = self.ml.MAVLink_highres_imu_message(usec, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0,
                                                  0.0, 0.0, 0.0, 0.0, FIELDS_UPDATED, self.instance)
        return self.packer.pack(msg)

    def _send(self, data: bytes, backpressure: bool) -> None:
        self.link.send(data)
        self.datagrams += 1
        if backpressure and self.link.pending_out() > 256 * 1024:
            self.link.flush(5.0)

    def flush(self, backpressure: bool = False) -> None:
        if self._out:
            self._send(b"".join(self._out), backpressure)
            self._out = []

    def queue(self, frames, backpressure: bool) -> None:
        for f in frames:
            self._out.append(f)
            self.frames_sent += 1
            if len(self._out) >= self.max_frames:
                self.flush(backpressure)

    def service(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.link.send(self.heartbeat())
        self.link.service(now)
        self.streams.read(self.link)  # drain what the gateway sends us (its heartbeats)

    def wait_peer(self, timeout_s: float) -> bool:
        """udpin/tcpin/tcp: wait until there is somebody to send to."""
        end = time.monotonic() + timeout_s
        while not self.link.connected():
            if time.monotonic() > end or self.stop:
                return False
            self.service()
            time.sleep(0.02)
        return True

    def stream(self, imu: SimulatedImu, faults: Optional[FaultSpec] = None, speed: float = 1.0,
               chunk_s: float = 0.1, stop_after_s: Optional[float] = None) -> dict:
        inj = FaultInjector(faults or FaultSpec())
        rate = imu.scenario.rate_hz
        n_chunk = max(1, int(round(rate * chunk_s)))
        flat_out = speed <= 0
        wall0 = None
        t_first = None
        due_prev = 0.0
        while not imu.done and not self.stop:
            ch = imu.next_chunk(n_chunk)
            t, g, a = inj.samples(ch.t, ch.gyro, ch.accel)
            if stop_after_s is not None and t.size and t[0] - imu.scenario.t0_s >= stop_after_s:
                break
            g = rfu_to_frd(g)
            a = rfu_to_frd(a)
            for k in range(t.size):
                tk = float(t[k])
                if t_first is None:
                    t_first, wall0 = tk, time.perf_counter()
                if not flat_out:
                    due = max(due_prev, wall0 + (tk - t_first) / speed)
                    due_prev = due
                    now = time.perf_counter()
                    if due > now:
                        self.flush()  # what is due goes out before we wait
                        self.service()
                        delay = due - time.perf_counter()
                        if delay > 0:
                            time.sleep(delay)
                self.queue(inj.frames([self.encode(tk, g[k], a[k])]), flat_out)
            if flat_out:
                self.flush(True)
                self.service()
        self.queue(inj.flush(), flat_out)
        self.flush(flat_out)
        self.link.flush(5.0)
        elapsed = 0.0 if wall0 is None else time.perf_counter() - wall0
        return {"frames": self.frames_sent, "datagrams": self.datagrams, "elapsed_s": elapsed,
                "faults": inj.counters.as_dict()}
