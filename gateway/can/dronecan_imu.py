"""DroneCAN ``uavcan.equipment.ahrs.RawIMU`` (data type 1003) in and out, so a DroneCAN IMU node
works with the gateway unchanged.

RawIMU carries float32 integrals over ``integration_interval`` (rad, m/s) and float16 latest
samples, in body FRD (x forward, y right, z down); the one frame conversion
(:func:`rocketalign.align.frames.frd_to_rfu`) turns them into the gateway's axes. Times: the
``timestamp`` (us) is taken as the end of the integration interval, and the core gets the mean
rate integral/interval at its middle, as for our own frame set (:mod:`.can_frames`). A node
that sends no integrals (interval <= 0) gives point samples at the timestamp; one that sends
timestamp 0 ("unknown") gets its times rebuilt from the integration intervals.

The ``dronecan`` package provides the data type (id, signature, DSDL) and, in the simulated
node, the real :class:`dronecan.node.Node` (NodeStatus, GetNodeInfo, transfer ids). Its own
python-can driver does not work with python-can 4.x on SocketCAN and virtual buses
(``flush_tx_buffer()`` raises NotImplementedError, ``bitrate`` is required, receive timeouts are
taken as milliseconds), so the node talks through :class:`DroneCanDriver`, a driver over a
python-can bus this project opens itself. Receiving is a hot path: transfers are reassembled
here (tail byte, toggle, transfer CRC seeded with the type's signature) and the payload is
unpacked with one precompiled struct, checked against dronecan's own decoder in the tests.
"""

from __future__ import annotations

import math
import struct
import time
from functools import lru_cache
from typing import Optional

import dronecan
import numpy as np
from dronecan.driver.common import AbstractDriver, CANFrame
from fastcrc import crc16

from ...align.frames import frd_to_rfu, rfu_to_frd
from ..imu_source import source_event
from .decoder import FrameDecoderBase
from .sampler import IncrementSampler

RAW_IMU_DTID = 1003
NODE_STATUS_DTID = 341
RAW_IMU_PRIORITY = 8  # 0 highest .. 31 lowest: IMU data is urgent
# timestamp (uint56), integration_interval, rate_gyro_latest[3] (f16), rate_gyro_integral[3],
# accelerometer_latest[3] (f16), accelerometer_integral[3]; then the covariance (ignored)
_RAW_IMU = struct.Struct("<7sf3e3f3e3f")
_RAW_IMU_PACK = struct.Struct("<7sf3H3f3H3f")  # float16 fields as bits from dronecan's converter

COUNTER_NAMES = (
    "frames_in", "frames_used", "unknown_ids", "foreign_imu", "other_messages", "service_frames",
    "anonymous_frames", "node_status", "remote_frames", "error_frames", "bad_length", "transfer_errors",
    "orphan_frames", "duplicate_frames", "incomplete_transfers", "crc_errors", "bad_payload",
    "duplicate_transfers", "samples_out", "samples_missing", "timestamp_unknown", "point_samples",
)


@lru_cache(maxsize=1)
def raw_imu_type():
    """(dronecan RawIMU class, data type id, transfer CRC seed) from the dronecan package."""
    cls = dronecan.uavcan.equipment.ahrs.RawIMU
    dt = dronecan.get_dronecan_data_type(cls())
    if dt.default_dtid != RAW_IMU_DTID:
        raise RuntimeError(f"dronecan RawIMU has data type id {dt.default_dtid}, expected {RAW_IMU_DTID}")
    return cls, dt.default_dtid, dt.base_crc


def unpack_raw_imu(payload: bytes):
    """(timestamp_us, interval_s, gyro_latest FRD, gyro_integral FRD, accel_latest FRD,
    accel_integral FRD) from a RawIMU payload; ValueError if it is too short."""
    if len(payload) < _RAW_IMU.size:
        raise ValueError(f"RawIMU payload of {len(payload)} bytes, need {_RAW_IMU.size}")
    v = _RAW_IMU.unpack_from(payload)
    return int.from_bytes(v[0], "little"), v[1], v[2:5], v[5:8], v[8:11], v[11:14]


class _Transfer:
    __slots__ = ("tid", "toggle", "buf", "last", "nframes")

    def __init__(self, tid):
        self.tid = tid
        self.toggle = 0
        self.buf = bytearray()
        self.last = None
        self.nframes = 0


class DroneCanImuDecoder(FrameDecoderBase):
    """CAN frames -> RawIMU samples of one node -> ImuBatch, everything irregular counted.

    Transfers are keyed by source node and 5-bit transfer id, so the last frame of one transfer
    may arrive after the first of the next. A frame identical to the previous frame of its
    transfer is a duplicate and skipped; any other break of the toggle sequence, a missing
    start, or a failed transfer CRC discards the transfer (as DroneCAN defines it). Missing
    samples are counted from the time stamps (or transfer ids when times are unknown).
    """

    format_name = "dronecan"

    def __init__(self, node_id: int = 0, interval_s: Optional[float] = None):
        _, self._dtid, self._crc_seed = raw_imu_type()
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self.unknown_id_counts: dict = {}
        self.node_id = int(node_id) or None
        if self.node_id is not None and not 1 <= self.node_id <= 127:
            raise ValueError(f"DroneCAN node id must be 1..127, got {node_id}")
        self.nodes: dict = {}  # node id -> {"raw_imu": n, "node_status": n, "health": h, "mode": m}
        self.timebase = IncrementSampler(interval_s)
        self.events: list = []
        self._active: dict = {}  # transfer id -> _Transfer (locked node)
        self._last_done = None  # (tid, payload) of the last completed transfer
        self._last_t = None
        self._last_tid = None
        self._last_interval = None
        self._frame_time_s = None  # receive time of the frame being decoded (bus or log clock)

    def feed_message(self, msg) -> None:
        self._frame_time_s = msg.timestamp
        super().feed_message(msg)

    def _note(self, node, key):
        d = self.nodes.setdefault(node, {"raw_imu": 0, "node_status": 0})
        d[key] = d.get(key, 0) + 1
        return d

    def feed(self, arbitration_id: int, data, is_extended: bool = True) -> None:
        c = self.counters
        c["frames_in"] += 1
        if not is_extended:
            self._unknown(arbitration_id, False)
            return
        if not data:
            c["bad_length"] += 1
            return
        src = arbitration_id & 0x7F
        if arbitration_id & 0x80:
            c["service_frames"] += 1
            return
        if src == 0:
            c["anonymous_frames"] += 1
            return
        dtid = (arbitration_id >> 8) & 0xFFFF
        if dtid != self._dtid:
            if dtid == NODE_STATUS_DTID:
                c["node_status"] += 1
                d = self._note(src, "node_status")
                if len(data) >= 8 and data[-1] & 0xC0 == 0xC0:  # single-frame NodeStatus
                    d["health"] = data[4] >> 6
                    d["mode"] = (data[4] >> 3) & 0x7
            else:
                c["other_messages"] += 1
            return
        if self.node_id is None:
            self.node_id = src
            self.events.append(source_event("info", f"locked on to DroneCAN IMU node {src}"))
        if src != self.node_id:
            c["foreign_imu"] += 1
            self._note(src, "raw_imu_frames_ignored")
            return
        data = bytes(data)
        tail = data[-1]
        tid = tail & 0x1F
        sot, eot, toggle = tail & 0x80, tail & 0x40, tail & 0x20
        act = self._active
        if sot:
            if tid in act:
                cur = act[tid]
                if cur.nframes == 1 and cur.last == data:
                    c["duplicate_frames"] += 1
                    return
                c["incomplete_transfers"] += 1
            if toggle:
                c["transfer_errors"] += 1
                act.pop(tid, None)
                return
            if eot and self._repeats_last(tid, data):
                c["duplicate_frames"] += 1  # a single-frame transfer sent twice
                return
            tr = act[tid] = _Transfer(tid)
        else:
            tr = act.get(tid)
            if tr is None:
                if self._repeats_last(tid, data):
                    c["duplicate_frames"] += 1
                else:
                    c["orphan_frames"] += 1
                return
            if data == tr.last:
                c["duplicate_frames"] += 1
                return
            if bool(toggle) != bool(tr.toggle):
                c["transfer_errors"] += 1
                del act[tid]
                return
        c["frames_used"] += 1
        tr.buf += data[:-1]
        tr.last = data
        tr.nframes += 1
        tr.toggle ^= 0x20
        if not eot:
            return
        del act[tid]
        # transfers older than this one by two or more ids will not complete
        for k in [k for k in act if 2 <= (tid - k) % 32 <= 16]:
            del act[k]
            c["incomplete_transfers"] += 1
        payload = bytes(tr.buf)
        if tr.nframes > 1:
            crc = payload[0] | payload[1] << 8
            payload = payload[2:]
            if crc16.ibm_3740(payload, self._crc_seed) != crc:
                c["crc_errors"] += 1
                return
        self._last_done = (tid, data)
        self._sample(tid, payload)

    def _repeats_last(self, tid, data):
        """The frame repeats the final frame of the last completed transfer."""
        return self._last_done is not None and self._last_done == (tid, data)

    def _sample(self, tid, payload):
        c = self.counters
        try:
            t_us, interval, g_latest, g_int, a_latest, a_int = unpack_raw_imu(payload)
        except ValueError:
            c["bad_payload"] += 1
            return
        self._note(self.node_id, "raw_imu")
        if not interval == interval or abs(interval) > 10.0:  # NaN or absurd: no usable increments
            interval = 0.0
        if t_us == 0:
            c["timestamp_unknown"] += 1
            step = interval if interval > 0 else (self._last_interval or 0.0)
            gap = (tid - self._last_tid) % 32 if self._last_tid is not None else 1
            if self._last_t is not None:
                t_us = self._last_t + round(step * 1e6) * max(gap, 1)
            else:
                # the first one: the frame's own receive time (a log's time stamp, the bus's on
                # a live bus), never this computer's clock - the same log gives the same result
                ft = self._frame_time_s
                t_us = round(ft * 1e6) if ft is not None and math.isfinite(ft) and ft > 0 else 0
        # missing samples: from the time stamps when they and the interval are known
        if self._last_t is not None:
            if interval > 0 and t_us > self._last_t:
                miss = round((t_us - self._last_t) * 1e-6 / interval) - 1
            else:
                miss = ((tid - self._last_tid) % 32) - 1
            if miss > 0:
                c["samples_missing"] += miss
            elif t_us == self._last_t and tid == self._last_tid:
                c["duplicate_transfers"] += 1
                return
        self._last_t, self._last_tid = t_us, tid
        c["samples_out"] += 1
        if interval > 0:
            self._last_interval = interval
            incr = list(frd_to_rfu(g_int)) + list(frd_to_rfu(a_int))
            self.timebase.push_interval(t_us, interval, incr)
        else:
            c["point_samples"] += 1
            self.timebase.push_point(t_us, list(frd_to_rfu(g_latest)) + list(frd_to_rfu(a_latest)))

    def flush(self, end_of_stream: bool = False) -> None:
        if end_of_stream and self._active:
            self.counters["incomplete_transfers"] += len(self._active)
            self._active.clear()

    def take(self):
        return self.timebase.take()

    def holding(self) -> bool:
        return False

    def status(self) -> dict:
        out = dict(self.counters)
        out["node_id"] = self.node_id or 0
        out["format"] = "dronecan"
        if self.nodes:
            out["nodes"] = {str(k): v for k, v in self.nodes.items()}
        if self.unknown_id_counts:
            out["unknown_id_counts"] = dict(self.unknown_id_counts)
        return out


# ------------------------------------------------------------------------------ sending side
class DroneCanDriver(AbstractDriver):
    """A dronecan driver over a python-can bus opened by this project (see the module doc).

    Frames the node sends are collected in :attr:`outbox` (so that they can go through the
    fault injector before the bus); ``receive`` reads the bus in seconds, as Node.spin passes."""

    def __init__(self, bus=None):
        super().__init__()
        self.bus = bus
        self.outbox: list = []

    def send_frame(self, frame):
        self.outbox.append((frame.id, bytes(frame.data), bool(frame.extended), bool(frame.canfd)))
        self._tx_hook(frame)

    def receive(self, timeout=None):
        if self.bus is None:
            return None
        try:
            msg = self.bus.recv(timeout=timeout)
        except Exception:  # a bus fault is the sender's business; the node just sees no frame
            return None
        if msg is None or msg.is_error_frame or not msg.is_extended_id:
            return None
        frame = CANFrame(msg.arbitration_id, bytes(msg.data), True, ts_monotonic=time.monotonic(),
                         ts_real=time.time(), canfd=msg.is_fd)
        self._rx_hook(frame)
        return frame

    def close(self):
        pass

    def take(self):
        out, self.outbox = self.outbox, []
        return out


class RawImuNode:
    """A DroneCAN IMU node: a real dronecan Node (NodeStatus, GetNodeInfo) that sends RawIMU.

    ``encode`` turns the simulator's point samples into one RawIMU per sample: integrals over
    the interval centred on the sample, stamped with its end (as :mod:`.can_frames` does), each
    float32 rounding residual carried into the next sample. The payload is packed with one
    struct and framed here (dronecan's own packing takes ~0.4 ms per message); both are checked
    bit for bit against dronecan's ``Transfer(payload=RawIMU(...)).to_frames()`` in the tests.
    Frames the node sends on its own (NodeStatus, responses) come from :meth:`service`.
    """

    def __init__(self, node_id: int = 42, bus=None, fd: bool = False, name: str = "rocketalign.sim.imu"):
        if not 1 <= int(node_id) <= 127:
            raise ValueError(f"DroneCAN node id must be 1..127, got {node_id}")
        _, self._dtid, self._crc_seed = raw_imu_type()
        self.node_id = int(node_id)
        self.driver = DroneCanDriver(bus)
        info = dronecan.uavcan.protocol.GetNodeInfo.Response()
        info.name = name
        self.node = dronecan.node.Node(self.driver, node_id=self.node_id, send_canfd=bool(fd))
        self.node.node_info = info
        self.node.mode = dronecan.uavcan.protocol.NodeStatus().MODE_OPERATIONAL
        self.node.health = dronecan.uavcan.protocol.NodeStatus().HEALTH_OK
        self.fd = bool(fd)
        self.transfer_id = 0
        self.arbitration_id = (RAW_IMU_PRIORITY << 24) | (self._dtid << 8) | self.node_id
        self._residual = np.zeros(6)

    def encode(self, t, gyro, accel, interval_s):
        t = np.asarray(t, dtype=float).reshape(-1)
        g = rfu_to_frd(np.asarray(gyro, dtype=float).reshape(-1, 3))
        a = rfu_to_frd(np.asarray(accel, dtype=float).reshape(-1, 3))
        incr = np.hstack([g, a]) * interval_s
        # float32 rounding with the residual carried (a NaN sample leaves the residual alone)
        sent = np.empty_like(incr)
        r = self._residual
        for i in range(t.size):
            x = incr[i] + r
            sent[i] = x.astype(np.float32)
            r = np.where(np.isfinite(x), x - sent[i], r)
        self._residual = r
        t_us = np.round((t + 0.5 * interval_s) * 1e6).astype(np.int64)
        out = []
        for i in range(t.size):
            payload = pack_raw_imu(int(t_us[i]), interval_s, g[i], sent[i, :3], a[i], sent[i, 3:], self.fd)
            out.append(self.frames(payload))
        return out

    def frames(self, payload: bytes):
        """One transfer of ``payload`` as (arbitration_id, data) frames; advances the transfer id."""
        tid = self.transfer_id
        self.transfer_id = (tid + 1) & 0x1F
        return [(self.arbitration_id, d) for d in transfer_frames(payload, tid, self._crc_seed, self.fd)]

    def service(self):
        """Run the node's own duties (NodeStatus once a second, requests): frames to send."""
        self.node.spin(0)
        return [(fid, data) for fid, data, _ext, _fd in self.driver.take()]

    def close(self):
        self.node.close()


def pack_raw_imu(t_us, interval_s, gyro_latest, gyro_integral, accel_latest, accel_integral, fd=False) -> bytes:
    """RawIMU payload with an empty covariance (tail array optimisation on classic CAN; on CAN
    FD the array's 6-bit length, zero, takes one more byte)."""
    f16 = dronecan.transport.f16_from_f32
    p = _RAW_IMU_PACK.pack(
        int(t_us).to_bytes(7, "little"), interval_s, *[f16(_f16(v)) for v in gyro_latest], *gyro_integral,
        *[f16(_f16(v)) for v in accel_latest], *accel_integral,
    )
    return p + b"\x00" if fd else p


def transfer_frames(payload: bytes, transfer_id: int, crc_seed: int, fd: bool = False):
    """DroneCAN framing: payload (+ transfer CRC when multi-frame) in 7- (or 63-) byte pieces,
    each with its tail byte (start, end, toggle, transfer id)."""
    if fd:
        if len(payload) > 63:
            raise ValueError("multi-frame CAN FD transfers are not needed for RawIMU")
        # pad so that payload + tail is a valid CAN FD length
        n = len(payload) + 1
        size = next(L for L in (8, 12, 16, 20, 24, 32, 48, 64) if L >= n) if n > 8 else n
        return [payload + bytes(size - n) + bytes([0xC0 | (transfer_id & 0x1F)])]
    if len(payload) <= 7:
        return [payload + bytes([0xC0 | (transfer_id & 0x1F)])]
    crc = crc16.ibm_3740(payload, crc_seed)
    body = bytes([crc & 0xFF, crc >> 8]) + payload
    out = []
    toggle = 0
    for k in range(0, len(body), 7):
        tail = (0x80 if k == 0 else 0) | (0x40 if k + 7 >= len(body) else 0) | toggle | (transfer_id & 0x1F)
        out.append(body[k:k + 7] + bytes([tail]))
        toggle ^= 0x20
    return out


def _f16(v):
    """A value float16 can hold (the latest-sample fields are float16; clip, keep NaN)."""
    v = float(v)
    if v != v:
        return v
    return max(-65504.0, min(65504.0, v))
