"""Our CAN frame set for IMU increments (``rocketalign_imu.dbc``): encode, decode, pair.

One IMU sample is the *integral* of rate and specific force over one sample interval (angle
increment dtheta, velocity increment dv), as strapdown IMUs report them, so nothing between two
samples is lost to point sampling. Body axes x right, y forward, z up (the gateway's own).

* classic CAN: four 8-byte frames per sample, RA_IMU_X / _Y / _Z (dtheta and dv of one axis)
  and RA_IMU_TIME (sensor time at the end of the interval, 16-bit sample count, status);
* CAN FD: one 32-byte frame, RA_IMU_FD, same scaling.

Resolution (why 2^-33 rad and 2^-19 m/s). The paper's white noise is sigma = 0.005 deg/h per
sample for the gyros and 50 ug per sample for the accelerometers. At 100 Hz that is 2.42e-10 rad
and 4.90e-6 m/s per increment. A uniform quantiser of step q adds q/sqrt(12): 3.4e-11 rad
(0.14 sigma) and 5.5e-7 m/s (0.11 sigma), i.e. under 1 % more noise power-summed. The 32-bit
angle field then spans +-0.25 rad per sample (+-1432 deg/s at 100 Hz), the 20-bit classic
velocity field +-1 m/s per sample (+-10 g at 100 Hz; the FD field, 24 bits, +-160 g). The
trade-off: at 1 kHz the paper's per-sample sigma is 10x smaller and quantisation becomes
comparable to it per sample, while the ranges grow 10x. Because the encoder carries every
sample's rounding residual into the next one (first-order noise shaping), the *summed*
increments never differ from the true integral by more than q/2 (1e-5 arcsec, 1e-6 m/s), at
any rate and for any run length, and the quantisation noise left in the alignment's band
(< 1 Hz) is 20 dB or more below the paper's sensor noise even at 1 kHz.

Time. A sample's SensorTime is the end of its integration interval. The receiver gives the
core the mean rate dtheta/T and mean force dv/T at the middle of the interval, t_end - T/2,
where T is the sensor's sample interval measured from sample counts and sensor times over a
long baseline. The mean of a smoothly varying quantity over an interval equals its value at
the midpoint to second order, so the core's trapezoidal integration between midpoints sums
the increments exactly: over any span, the angle it integrates equals the sum of the dtheta
in it, apart from half an interval at the two ends, and nothing accumulates.

Decoding is the hot path: the bit positions come from the DBC (loaded once with cantools) and
each frame is decoded with one ``int.from_bytes`` and shifts, checked against cantools in the
tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np
from fastcrc import crc8, crc16

from ...align.aligner import ImuBatch

DBC_PATH = Path(__file__).with_name("rocketalign_imu.dbc")

ANGLE_STEP_RAD = 2.0**-33
VELOCITY_STEP_MPS = 2.0**-19
MAX_NODE_ID = 15  # node n uses the DBC's identifiers + (n - 1)
COUNT_MODULO = 1 << 16
TIME_MODULO = 1 << 32

KIND_X, KIND_Y, KIND_Z, KIND_TIME, KIND_FD = range(5)
CLASSIC_KINDS = (KIND_X, KIND_Y, KIND_Z, KIND_TIME)  # also their send order
MESSAGE_NAMES = {KIND_X: "RA_IMU_X", KIND_Y: "RA_IMU_Y", KIND_Z: "RA_IMU_Z", KIND_TIME: "RA_IMU_TIME", KIND_FD: "RA_IMU_FD"}
FLAG_GYRO_SATURATED, FLAG_ACCEL_SATURATED, FLAG_SENSOR_FAULT = 1, 2, 4


@lru_cache(maxsize=1)
def load_dbc():
    """The frame set as a cantools database (for users' tools, tests and the layout below)."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH))


@dataclass(frozen=True)
class _Field:
    start: int
    length: int
    signed: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def no_data(self) -> int:
        """The most negative value: a channel without data (NaN in, NaN out)."""
        return -(1 << (self.length - 1))

    @property
    def max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else self.mask


@dataclass(frozen=True)
class _Layout:
    frame_id: int  # for node 1
    length: int
    is_fd: bool
    fields: dict  # name -> _Field
    crc_bytes: int  # the CRC occupies data[0:crc_bytes]


def _signal_names(kind):
    axis = "XYZ"[kind] if kind in (KIND_X, KIND_Y, KIND_Z) else None
    if kind == KIND_FD:
        return {
            "crc": "CRC16", "count": "SampleCount", "time": "SensorTime", "gyro_sat": "GyroSaturated",
            "accel_sat": "AccelSaturated", "fault": "SensorFault",
            "da0": "DeltaAngleX", "da1": "DeltaAngleY", "da2": "DeltaAngleZ",
            "dv0": "DeltaVelocityX", "dv1": "DeltaVelocityY", "dv2": "DeltaVelocityZ",
        }
    if kind == KIND_TIME:
        return {
            "crc": "CRC", "counter": "SampleCounter", "count": "SampleCount", "time": "SensorTime",
            "gyro_sat": "GyroSaturated", "accel_sat": "AccelSaturated", "fault": "SensorFault",
        }
    return {"crc": "CRC", "counter": "SampleCounter", "da": f"DeltaAngle{axis}", "dv": f"DeltaVelocity{axis}"}


@lru_cache(maxsize=1)
def layouts() -> dict:
    """kind -> _Layout, read from the DBC (the one description of the frame set)."""
    db = load_dbc()
    out = {}
    for kind, name in MESSAGE_NAMES.items():
        msg = db.get_message_by_name(name)
        sigs = {s.name: s for s in msg.signals}
        fields = {}
        for key, sname in _signal_names(kind).items():
            s = sigs[sname]
            if s.byte_order != "little_endian":
                raise ValueError(f"{DBC_PATH.name}: {name}.{sname} must be little-endian")
            if key.startswith("da") and not math.isclose(s.scale, ANGLE_STEP_RAD, rel_tol=0, abs_tol=0):
                raise ValueError(f"{DBC_PATH.name}: {name}.{sname} scale {s.scale} != 2^-33 rad")
            if key.startswith("dv") and s.scale != VELOCITY_STEP_MPS:
                raise ValueError(f"{DBC_PATH.name}: {name}.{sname} scale {s.scale} != 2^-19 m/s")
            fields[key] = _Field(s.start, s.length, s.is_signed)
        crc = fields["crc"]
        out[kind] = _Layout(msg.frame_id, msg.length, bool(msg.is_fd), fields, (crc.start + crc.length) // 8)
    return out


def frame_id(kind: int, node_id: int = 1) -> int:
    if not 1 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"IMU node id must be 1..{MAX_NODE_ID}, got {node_id}")
    return layouts()[kind].frame_id + node_id - 1


@lru_cache(maxsize=None)
def _crc_init(kind: int, arbitration_id: int) -> int:
    """CRC state after the identifier bytes (the end-to-end 'data id')."""
    ident = arbitration_id.to_bytes(2, "little")
    return crc16.ibm_3740(ident) if kind == KIND_FD else crc8.autosar(ident)


def frame_crc(kind: int, arbitration_id: int, data) -> int:
    """End-to-end CRC of a frame over its identifier and the bytes after the CRC field."""
    skip = layouts()[kind].crc_bytes
    body = bytes(data[skip:])
    if kind == KIND_FD:
        return crc16.ibm_3740(body, _crc_init(kind, arbitration_id))
    return crc8.autosar(body, _crc_init(kind, arbitration_id))


def _put(value: int, f: _Field) -> int:
    return (value & f.mask) << f.start


def pack_frame(kind: int, arbitration_id: int, values: dict) -> bytes:
    """One frame from raw (integer) signal values; the CRC is computed here."""
    lay = layouts()[kind]
    v = 0
    for key, f in lay.fields.items():
        if key != "crc":
            v |= _put(int(values.get(key, 0)), f)
    data = bytearray(v.to_bytes(lay.length, "little"))
    crc = frame_crc(kind, arbitration_id, data)
    data[: lay.crc_bytes] = crc.to_bytes(lay.crc_bytes, "little")
    return bytes(data)


def unpack_frame(kind: int, data) -> dict:
    """Raw signal values of one frame (no checks): the slow, general path, for tests and tools."""
    lay = layouts()[kind]
    v = int.from_bytes(bytes(data), "little")
    out = {}
    for key, f in lay.fields.items():
        x = (v >> f.start) & f.mask
        if f.signed and x >> (f.length - 1):
            x -= 1 << f.length
        out[key] = x
    return out


# ---------------------------------------------------------------------------------- encoder
class IncrementQuantizer:
    """Rounds increments to integer steps, carrying each rounding residual into the next
    sample (so the running sum of what is sent stays within half a step of the true sum).

    A sample whose value is NaN sends ``no_data`` and leaves the residual alone; a value beyond
    the field's range is clipped, flagged, and its excess dropped (as a saturated sensor loses
    it), instead of leaking into the following samples."""

    def __init__(self, steps, max_counts, no_data):
        self.steps = np.asarray(steps, dtype=float)
        self.max_counts = np.asarray(max_counts, dtype=np.int64)
        self.no_data = np.asarray(no_data, dtype=np.int64)
        self.residual = np.zeros(self.steps.size)  # in steps, within [-0.5, 0.5]

    def __call__(self, x):
        """x (n, m) increments -> (counts (n, m) int64, saturated (n, m) bool)."""
        x = np.asarray(x, dtype=float) / self.steps
        n, m = x.shape
        valid = np.isfinite(x)
        counts = np.zeros((n, m), dtype=np.int64)
        sat = np.zeros((n, m), dtype=bool)
        for j in range(m):
            xv = np.where(valid[:, j], x[:, j], 0.0)
            s = self.residual[j] + np.cumsum(xv)
            while True:
                r = np.round(s)
                q = np.diff(np.concatenate([[0.0], r]))
                over = np.flatnonzero(np.abs(q) > self.max_counts[j])
                if over.size == 0:
                    break
                k = over[0]
                excess = q[k] - np.sign(q[k]) * self.max_counts[j]
                s[k:] -= excess  # the clipped part is lost, as in a saturated sensor
                sat[k, j] = True
            if n:
                self.residual[j] = s[-1] - r[-1]
            counts[:, j] = np.where(valid[:, j], q.astype(np.int64), self.no_data[j])
        return counts, sat


class ImuFrameEncoder:
    """Encodes IMU samples as frames of our set, as an increment-output IMU would.

    ``encode_rates`` takes the simulator's point samples (rate and force at t) and integrates
    each over the interval centred on its sample time (midpoint rule), stamped with the end of
    that interval; the receiver's midpoint time stamps then fall back on the simulator's grid.
    """

    def __init__(self, node_id: int = 1, fd: bool = False, first_count: int = 0):
        lay = layouts()
        self.fd = bool(fd)
        self.node_id = int(node_id)
        frame_id(KIND_X, self.node_id)  # validates the node id
        if self.fd:
            f = lay[KIND_FD].fields
            dv_field = f["dv0"]
        else:
            dv_field = lay[KIND_X].fields["dv"]
            f = lay[KIND_X].fields
        da_field = f["da0"] if self.fd else f["da"]
        self._quant = IncrementQuantizer(
            [ANGLE_STEP_RAD] * 3 + [VELOCITY_STEP_MPS] * 3,
            [da_field.max] * 3 + [dv_field.max] * 3,
            [da_field.no_data] * 3 + [dv_field.no_data] * 3,
        )
        self.count = int(first_count)
        self.ids = {k: frame_id(k, self.node_id) for k in (KIND_FD,) + CLASSIC_KINDS}

    def encode_rates(self, t, gyro, accel, interval_s, sensor_fault=None, counts=None):
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        t_end = np.asarray(t, dtype=float) + 0.5 * interval_s
        return self.encode_increments(t_end, gyro * interval_s, accel * interval_s, sensor_fault, counts)

    def encode_increments(self, t_end_s, dtheta, dv, sensor_fault=None, counts=None):
        """Frames of each sample, in send order: a list (one entry per sample) of lists of
        (arbitration_id, data). ``counts`` (optional) are the samples' own counts (a sensor's
        count runs on through samples that are not sent); default: consecutive."""
        t_end_s = np.asarray(t_end_s, dtype=float).reshape(-1)
        n = t_end_s.size
        q, sat = self._quant(np.hstack([np.asarray(dtheta, float).reshape(n, 3), np.asarray(dv, float).reshape(n, 3)]))
        t_us = np.round(t_end_s * 1e6).astype(np.int64) % TIME_MODULO
        if counts is None:
            counts = self.count + np.arange(n)
        counts = np.asarray(counts, dtype=np.int64)
        if n:
            self.count = int(counts[-1]) + 1
        fault = np.zeros(n, bool) if sensor_fault is None else np.asarray(sensor_fault, bool)
        gs = sat[:, :3].any(axis=1)
        as_ = sat[:, 3:].any(axis=1)
        out = []
        ids = self.ids
        for i in range(n):
            c = int(counts[i]) % COUNT_MODULO
            common = {"count": c, "counter": c & 0xF, "time": int(t_us[i]), "gyro_sat": int(gs[i]),
                      "accel_sat": int(as_[i]), "fault": int(fault[i])}
            qi = q[i]
            if self.fd:
                vals = dict(common, da0=qi[0], da1=qi[1], da2=qi[2], dv0=qi[3], dv1=qi[4], dv2=qi[5])
                out.append([(ids[KIND_FD], pack_frame(KIND_FD, ids[KIND_FD], vals))])
            else:
                frames = [
                    (ids[k], pack_frame(k, ids[k], {"counter": c & 0xF, "da": qi[k], "dv": qi[3 + k]}))
                    for k in (KIND_X, KIND_Y, KIND_Z)
                ]
                frames.append((ids[KIND_TIME], pack_frame(KIND_TIME, ids[KIND_TIME], common)))
                out.append(frames)
        return out


# ---------------------------------------------------------------------------- time assignment
class IncrementTimebase:
    """Turns increment samples (count, sensor end time, dtheta, dv) into the core's rate
    samples: mean rate and force over the interval, stamped at its middle.

    The interval T is measured, not configured: from the first two samples, then over the
    longest consistent baseline (sensor time / sample count since an anchor), so the stamps'
    1 us resolution does not become a scale-factor error. A sample whose time disagrees with
    the count by more than a quarter interval (a repeated or stepped-back stamp) keeps the
    measured T for its rates and its own stamp for its time, so the core sees, counts and drops
    the bad stamp exactly as from any other transport; three disagreeing samples in a row that
    agree among themselves mean the sensor's clock or rate really changed: re-anchor.
    """

    def __init__(self, interval_s: Optional[float] = None):
        self.nominal = interval_s if interval_s and interval_s > 0 else None
        self._fixed = self.nominal is not None
        self._anchor = None  # (count, t_end_us)
        self._last = None  # (count, t_end_us) of the previous sample
        self._bad = []  # recent disagreeing samples (count, t_end_us)
        self._held = []  # samples waiting for the first interval estimate
        self.t, self.rows = [], []
        self.interval_changes = 0

    def reset(self):
        """Continuity lost (counter resync, bus reopened): re-anchor on the next sample."""
        self._anchor = None
        self._last = None
        self._bad = []

    def push(self, count, t_us, incr):
        """incr: 6 floats (dtheta rad, dv m/s), NaN where unusable."""
        if self.nominal is None:
            self._held.append((count, t_us, incr))
            if len(self._held) >= 2:
                (c0, t0, _), (c1, t1, _) = self._held[-2], self._held[-1]
                if c1 > c0 and t1 > t0:
                    self.nominal = (t1 - t0) * 1e-6 / (c1 - c0)
                    self._anchor = (c0, t0)
                    held, self._held = self._held, []
                    for c, tt, inc in held:
                        self._emit(c, tt, inc)
                    self._last = (c1, t1)
                else:
                    self._held = self._held[-1:]
            return
        if self._anchor is None:
            self._anchor = (count, t_us)
        else:
            ca, ta = self._anchor
            pred = ta + (count - ca) * self.nominal * 1e6
            if abs(t_us - pred) <= 0.25 * self.nominal * 1e6:
                self._bad = []
                if not self._fixed and count - ca >= 1:
                    self.nominal = (t_us - ta) * 1e-6 / (count - ca)
            else:
                self._bad.append((count, t_us))
                if len(self._bad) >= 3:
                    (c0, t0), (c1, t1), (c2, t2) = self._bad[-3:]
                    d1, d2 = (t1 - t0) / max(c1 - c0, 1), (t2 - t1) / max(c2 - c1, 1)
                    if d1 > 0 and d2 > 0 and abs(d1 - d2) <= 0.25 * max(d1, d2):
                        # a real change of rate or clock: adopt it
                        if not self._fixed:
                            self.nominal = (t2 - t1) * 1e-6 / max(c2 - c1, 1)
                        self._anchor = (c1, t1)
                        self.interval_changes += 1
                        self._bad = []
        self._last = (count, t_us)
        self._emit(count, t_us, incr)

    def flush_held(self, default_interval_s: Optional[float] = None):
        """A run that ended before two samples arrived: emit with a default interval, if any."""
        if self._held and default_interval_s:
            self.nominal = default_interval_s
            held, self._held = self._held, []
            for c, tt, inc in held:
                self._emit(c, tt, inc)
        else:
            self._held = []

    def _emit(self, count, t_us, incr):
        T = self.nominal
        self.t.append(t_us * 1e-6 - 0.5 * T)
        self.rows.append([v / T for v in incr])

    def push_interval(self, t_us, interval_s, incr):
        """A sample that states its own integration interval (DroneCAN RawIMU)."""
        self.t.append(t_us * 1e-6 - 0.5 * interval_s)
        self.rows.append([v / interval_s for v in incr])

    def push_point(self, t_us, rates):
        """A point sample (rate and force at t), for sensors that send no increments."""
        self.t.append(t_us * 1e-6)
        self.rows.append(list(rates))

    def take(self) -> Optional[ImuBatch]:
        if not self.t:
            return None
        rows = np.array(self.rows, dtype=float)
        b = ImuBatch(np.array(self.t), rows[:, :3], rows[:, 3:])
        self.t, self.rows = [], []
        return b


# ---------------------------------------------------------------------------------- decoder
DECODER_COUNTER_NAMES = (
    "frames_in", "frames_used", "unknown_id", "other_node", "other_format", "bad_length", "bad_crc",
    "bad_counter", "remote_frames", "error_frames", "duplicate_frames", "reordered_frames", "late_frames",
    "samples_out", "samples_missing", "frames_missing", "incomplete_samples", "saturated_samples",
    "sensor_fault_samples", "no_data_fields", "counter_resyncs", "interval_changes",
)

# the 4-bit counter places a frame within [newest - _BEHIND, newest + 15 - _BEHIND]
_BEHIND = 4
# a sample count this far ahead of the expected one, or more than _LATE_MAX behind it (CAN
# does not reorder deeper than a frame or two), is a restart of the sensor's counter
_RESYNC = 1024
_LATE_MAX = 8


class _Slot:
    """The frames of one classic sample collected so far."""

    __slots__ = ("n", "mask", "frames", "parts", "t_us", "flags")

    def __init__(self, n):
        self.n = n  # absolute sample number
        self.mask = 0
        self.frames = {}  # kind -> data (for duplicate detection)
        self.parts = [0, 0, 0, 0, 0, 0]  # raw counts: da x,y,z, dv x,y,z
        self.t_us = None
        self.flags = 0


class FrameDecoderBase:
    """What the frame decoders (ours, DroneCAN's) share: python-can Messages in, counted
    unknown identifiers, events out."""

    counters: dict
    unknown_ids: dict
    events: list

    def feed_message(self, msg) -> None:
        """A python-can Message (from a bus or a log)."""
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return
        if msg.is_remote_frame:
            self.counters["remote_frames"] += 1
            return
        self.feed(msg.arbitration_id, msg.data, msg.is_extended_id)

    def feed(self, arbitration_id: int, data, is_extended: bool = False) -> None:
        raise NotImplementedError

    def _unknown(self, arbitration_id: int, is_extended: bool) -> None:
        self.counters["unknown_id"] += 1
        key = f"{arbitration_id:08X}x" if is_extended else f"{arbitration_id:03X}"
        if key in self.unknown_ids or len(self.unknown_ids) < 64:
            self.unknown_ids[key] = self.unknown_ids.get(key, 0) + 1

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev


class DbcImuDecoder(FrameDecoderBase):
    """Frames of our set from one IMU node -> ImuBatch, with every irregularity counted.

    Frames of one sample are paired by their sample counter. Each frame gets a sequence number
    (sample number x 4 + frame kind: the send order), so a frame arriving after a later one is
    counted as reordered; a repeat of a frame already seen is a duplicate (dropped); a frame
    whose sample was already given to the core, or given up, is late (dropped). Samples go to
    the core strictly in order. A complete sample waits at most ``reorder_window_frames``
    further frames for an older incomplete one; then the older one is declared missing and the
    frames it lacked are counted. The 16-bit count of the TIME (or FD) frame is authoritative:
    it resolves drop-outs longer than the 4-bit counter can span.

    ``node_id`` 0 locks on to the first node whose frame passes its CRC; frames of other nodes
    are counted (``other_node``) and ignored, likewise frames of the other format (classic vs
    FD) once one has been seen from the locked node.
    """

    format_name = "dbc"

    def __init__(self, node_id: int = 0, reorder_window_frames: int = 1, interval_s: Optional[float] = None):
        lay = layouts()
        self.counters = dict.fromkeys(DECODER_COUNTER_NAMES, 0)
        self.unknown_ids: dict = {}
        self.node_id = int(node_id) or None
        self.locked_fd: Optional[bool] = None
        self.window = max(int(reorder_window_frames), 0)
        self.timebase = IncrementTimebase(interval_s)
        self.events: list = []
        self._ids = {}  # arbitration id -> (kind, node, length, CRC state after the id)
        for kind, l in lay.items():
            for node in range(1, MAX_NODE_ID + 1):
                fid = l.frame_id + node - 1
                self._ids[fid] = (kind, node, l.length, _crc_init(kind, fid))
        self._slots: dict = {}  # counter nibble -> _Slot (classic)
        self._pending: dict = {}  # sample number -> complete sample not yet given to the core
        self._frames_of: dict = {}  # sample number -> frames received (for the missing count)
        self._done: dict = {}  # recently finished sample numbers -> {kind: data} (duplicates)
        self._based = False  # an authoritative (16-bit) count has been seen
        self._next: Optional[int] = None  # next sample number to give to the core
        self._newest: Optional[int] = None  # newest sample number seen
        self._max_seq = -1
        self._fcount = 0  # frames accepted (the reorder window's clock)
        self._hold_start = 0
        self._last_t_raw = None
        self._last_t = None
        self._build_unpackers()

    # ------------------------------------------------------------------ frame level
    def _build_unpackers(self):
        lay = layouts()
        fx = lay[KIND_X].fields
        fcnt, fda, fdv = fx["counter"], fx["da"], fx["dv"]
        for k in (KIND_Y, KIND_Z):  # the axis frames share one layout; the decoder relies on it
            f = lay[k].fields
            if (f["counter"], f["da"], f["dv"]) != (fcnt, fda, fdv):
                raise ValueError(f"{DBC_PATH.name}: the axis frames must share one layout")
        ft = lay[KIND_TIME].fields
        if ft["counter"] != fcnt:
            raise ValueError(f"{DBC_PATH.name}: the counter must sit at one place in all classic frames")
        ff = lay[KIND_FD].fields
        self._u_nib = (fcnt.start, fcnt.mask)
        self._u_axis = (fda.start, fda.mask, fda.length, fdv.start, fdv.mask, fdv.length)
        self._u_time = tuple((ft[k].start, ft[k].mask) for k in ("count", "time", "gyro_sat", "accel_sat", "fault"))
        self._u_fd = tuple((ff[k].start, ff[k].mask) for k in ("count", "time", "gyro_sat", "accel_sat", "fault"))
        self._u_fd_incr = tuple((ff[k].start, ff[k].mask, ff[k].length) for k in ("da0", "da1", "da2", "dv0", "dv1", "dv2"))
        self._no_data_classic = (fda.no_data,) * 3 + (fdv.no_data,) * 3
        self._no_data_fd = tuple(ff[k].no_data for k in ("da0", "da1", "da2", "dv0", "dv1", "dv2"))

    def feed(self, arbitration_id: int, data, is_extended: bool = False) -> None:
        c = self.counters
        c["frames_in"] += 1
        hit = None if is_extended else self._ids.get(arbitration_id)
        if hit is None:
            self._unknown(arbitration_id, is_extended)
            return
        kind, node, length, crc0 = hit
        if len(data) != length:
            c["bad_length"] += 1
            return
        if node != self.node_id and self.node_id is not None:
            c["other_node"] += 1
            return
        if kind == KIND_FD:
            ok = crc16.ibm_3740(data[2:], crc0) == (data[0] | data[1] << 8)
        else:
            ok = crc8.autosar(data[1:], crc0) == data[0]
        if not ok:
            c["bad_crc"] += 1
            return
        if self.node_id is None:
            self.node_id = node
            self.events.append(("info", f"locked on to IMU node {node}"))
        is_fd = kind == KIND_FD
        if self.locked_fd is not is_fd:
            if self.locked_fd is None:
                self.locked_fd = is_fd
            else:
                c["other_format"] += 1
                return
        data = bytes(data)  # kept for duplicate checks: must not change under us
        v = int.from_bytes(data, "little")
        if is_fd:
            self._feed_fd(v, data)
        else:
            self._feed_classic(kind, v, data)
        while self._pending and self._fcount - self._hold_start >= self.window:
            self._release(force=True)

    def _flags(self, v, u):
        (sg, mg), (sa, ma), (sf, mf) = u
        return ((v >> sg) & mg) | ((v >> sa) & ma) << 1 | ((v >> sf) & mf) << 2

    def _feed_fd(self, v, data):
        (sc, mc), (st, mt) = self._u_fd[:2]
        n = self._from_count((v >> sc) & mc, None)
        self._fcount += 1
        if n > self._max_seq and (self._next is None or n >= self._next):
            self._max_seq = n  # in order: cannot be a duplicate or late
        elif self._seen_before(n, KIND_FD, data, n):
            return
        parts = []
        for s, m, l in self._u_fd_incr:
            x = (v >> s) & m
            parts.append(x - ((x >> (l - 1)) << l))
        self.counters["frames_used"] += 1
        self._frames_of[n] = 1
        self._complete(n, ((v >> st) & mt, parts, self._flags(v, self._u_fd[2:]), self._no_data_fd, {KIND_FD: data}))

    def _feed_classic(self, kind, v, data):
        c = self.counters
        nib = (v >> self._u_nib[0]) & self._u_nib[1]
        if kind == KIND_TIME:
            (sc, mc), (st, mt) = self._u_time[:2]
            count16 = (v >> sc) & mc
            if count16 & 0xF != nib:
                c["bad_counter"] += 1
                return
            n = self._from_count(count16, nib)
        else:
            n = self._from_nibble(nib)
        self._fcount += 1
        seq = n * 4 + kind
        if seq > self._max_seq and (self._next is None or n >= self._next):
            self._max_seq = seq  # in order: cannot be a duplicate or late
        elif self._seen_before(n, kind, data, seq):
            return
        slot = self._slots.get(nib)
        if slot is not None and slot.n != n:
            # a slot 16 samples old that never completed; its frames stay counted in _frames_of
            del self._slots[nib]
            slot = None
        if slot is None:
            slot = self._slots[nib] = _Slot(n)
        elif kind in slot.frames:  # same sample and kind, other content: keep the first
            c["bad_counter"] += 1
            return
        slot.frames[kind] = data
        slot.mask |= 1 << kind
        c["frames_used"] += 1
        self._frames_of[n] = self._frames_of.get(n, 0) + 1
        if kind == KIND_TIME:
            slot.t_us = (v >> self._u_time[1][0]) & self._u_time[1][1]
            slot.flags = self._flags(v, self._u_time[2:])
        else:
            sa, ma, la, sv, mv, lv = self._u_axis
            a = (v >> sa) & ma
            d = (v >> sv) & mv
            slot.parts[kind] = a - ((a >> (la - 1)) << la)
            slot.parts[3 + kind] = d - ((d >> (lv - 1)) << lv)
        if slot.mask == 0b1111:
            del self._slots[nib]
            self._complete(n, (slot.t_us, slot.parts, slot.flags, self._no_data_classic, slot.frames))

    # ------------------------------------------------------------------ sample numbers
    def _map_nibble(self, nib):
        if self._newest is None:
            return nib
        d = (nib - self._newest) % 16
        if d >= 16 - _BEHIND:
            d -= 16
        return self._newest + d

    def _from_nibble(self, nib):
        n = self._map_nibble(nib)
        if self._newest is None or n > self._newest:
            self._newest = n
        return n

    def _from_count(self, count16, nib):
        """Absolute sample number from a 16-bit count (authoritative)."""
        if not self._based:
            self._based = True
            n = count16
            if nib is not None and self._newest is not None:
                self._shift(n - self._map_nibble(nib))  # provisional numbers from the nibbles
        else:
            d = (count16 - self._newest) % COUNT_MODULO
            if d >= COUNT_MODULO // 2:
                d -= COUNT_MODULO
            n = self._newest + d
            if self._next is not None and not (self._next - _LATE_MAX <= n <= self._next + _RESYNC):
                self._resync(n, nib)
            elif nib is not None:
                n_nib = self._map_nibble(nib)
                if n_nib != n:
                    # a drop-out longer than the nibble spans: the frames collected for this
                    # nibble belong to this sample
                    slot = self._slots.get(nib)
                    if slot is not None and slot.n == n_nib:
                        slot.n = n
                        self._frames_of[n] = self._frames_of.pop(n_nib, 0)
        if self._newest is None or n > self._newest:
            self._newest = n
        return n

    def _shift(self, off):
        if not off:
            return
        for s in self._slots.values():
            s.n += off
        self._frames_of = {k + off: v for k, v in self._frames_of.items()}
        self._pending = {k + off: v for k, v in self._pending.items()}
        self._done = {k + off: v for k, v in self._done.items()}
        self._newest += off
        if self._max_seq >= 0:
            self._max_seq += off * (1 if self.locked_fd else 4)
        if self._next is not None:
            self._next += off

    def _resync(self, n, nib=None):
        """The sensor's counter restarted (or jumped): start the sequence afresh. The frames just
        collected under this frame's counter nibble belong to this sample (send order)."""
        self.counters["counter_resyncs"] += 1
        self.events.append(("fault", f"IMU sample count jumped to {n % COUNT_MODULO}: resynchronised"))
        while self._pending:
            self._release(force=True)
        keep = self._slots.get(nib) if nib is not None else None
        self._slots.clear()
        if keep is not None:
            keep.n = n
            self._slots[nib] = keep
        self._frames_of.clear()
        self._done.clear()
        self._next = None
        self._newest = n
        self._max_seq = -1
        if keep is not None:
            self._frames_of[n] = len(keep.frames)
        self.timebase.reset()

    # ------------------------------------------------------------------ sequencing
    def _seen_before(self, n, kind, data, seq) -> bool:
        """Reordered / duplicate / late bookkeeping; True if the frame is to be dropped."""
        c = self.counters
        if seq < self._max_seq:
            c["reordered_frames"] += 1
        else:
            self._max_seq = seq
        if self._next is not None and n < self._next:
            prev = self._done.get(n)
            if prev is not None and prev.get(kind) == data:
                c["duplicate_frames"] += 1
            else:
                c["late_frames"] += 1
            return True
        p = self._pending.get(n)
        if p is not None:
            if p[4].get(kind) == data:
                c["duplicate_frames"] += 1
                return True
            if kind in p[4]:
                c["bad_counter"] += 1
                return True
        slot = self._slots.get(n & 0xF)
        if slot is not None and slot.n == n and slot.frames.get(kind) == data:
            c["duplicate_frames"] += 1
            return True
        return False

    def _complete(self, n, sample):
        if self._next is None:
            self._next = n
        if not self._pending:
            self._hold_start = self._fcount
        self._pending[n] = sample
        self._release()

    def _release(self, force=False):
        """Give the core every sample that is next in line; with ``force``, declare the gaps
        before held samples missing first."""
        pending = self._pending
        while pending:
            if self._next in pending:
                self._out(self._next, pending.pop(self._next))
                self._next += 1
                continue
            if not force:
                return
            first = min(pending)
            for m in range(self._next, first):
                self._give_up(m)
            self._next = first
            # only the gap that has waited is given up; a later one gets its own window
            force = False
            self._hold_start = self._fcount

    def _give_up(self, n):
        """Sample n will not be completed: count it and the frames it lacked."""
        c = self.counters
        got = self._frames_of.pop(n, 0)
        if got:
            c["incomplete_samples"] += 1
        c["samples_missing"] += 1
        c["frames_missing"] += max((1 if self.locked_fd else 4) - got, 0)
        slot = self._slots.get(n & 0xF)
        if slot is not None and slot.n == n:
            del self._slots[n & 0xF]
            self._done[n] = slot.frames
        self._trim_done(n)

    def _trim_done(self, n):
        if len(self._done) > 64:
            for k in [k for k in self._done if k < n - 32]:
                del self._done[k]

    def _out(self, n, sample):
        t_raw, parts, flags, no_data, frames = sample
        c = self.counters
        self._frames_of.pop(n, None)
        self._done[n] = frames
        self._trim_done(n)
        c["samples_out"] += 1
        # unwrap the 32-bit sensor time against the previous sample (a step back stays back)
        if self._last_t is None:
            t = t_raw
        else:
            d = (t_raw - self._last_t_raw) % TIME_MODULO
            if d >= TIME_MODULO // 2:
                d -= TIME_MODULO
            t = self._last_t + d
        self._last_t_raw, self._last_t = t_raw, t
        a, v = ANGLE_STEP_RAD, VELOCITY_STEP_MPS
        incr = [parts[0] * a, parts[1] * a, parts[2] * a, parts[3] * v, parts[4] * v, parts[5] * v]
        nan = float("nan")
        for i in range(6):
            if parts[i] == no_data[i]:
                incr[i] = nan
                c["no_data_fields"] += 1
        if flags:
            if flags & FLAG_SENSOR_FAULT:
                c["sensor_fault_samples"] += 1
                incr = [nan] * 6
            if flags & (FLAG_GYRO_SATURATED | FLAG_ACCEL_SATURATED):
                c["saturated_samples"] += 1
                if flags & FLAG_GYRO_SATURATED:
                    incr[:3] = [nan] * 3
                if flags & FLAG_ACCEL_SATURATED:
                    incr[3:] = [nan] * 3
        self.timebase.push(n, t, incr)

    # ------------------------------------------------------------------ output
    def flush(self, end_of_stream: bool = False) -> None:
        """The stream went quiet (or ended): release held samples, give up incomplete ones."""
        while self._pending:
            self._release(force=True)
        if self._slots:
            ns = [s.n for s in self._slots.values()]
            lo = self._next if self._next is not None else min(ns)
            hi = max(ns)
            for m in [m for m in ns if m < lo]:  # cannot happen in order; counted all the same
                self._give_up(m)
            if hi >= lo:
                for m in range(lo, hi + 1):
                    self._give_up(m)
                self._next = hi + 1
            self._slots.clear()
        if end_of_stream:
            self.timebase.flush_held()

    def take(self) -> Optional[ImuBatch]:
        """Samples given to the core since the last call, as one batch (or None)."""
        self.counters["interval_changes"] = self.timebase.interval_changes
        return self.timebase.take()

    def holding(self) -> bool:
        """Samples are held back (waiting for a reordered frame or the first interval)."""
        return bool(self._pending or self._slots or self.timebase._held)

    def report(self) -> dict:
        out = dict(self.counters)
        out["interval_changes"] = self.timebase.interval_changes
        out["node_id"] = self.node_id or 0
        out["format"] = "dbc-fd" if self.locked_fd else "dbc"
        out["interval_s"] = self.timebase.nominal
        if self.unknown_ids:
            out["unknown_ids"] = dict(self.unknown_ids)
        return out


def make_decoder(can_format: str, node_id: int = 0, reorder_window_frames: int = 1, interval_s=None):
    """The frame decoder of a format name: "dbc" / "dbc-fd" (our frame set, classic or FD,
    recognised by identifier) or "dronecan" (uavcan.equipment.ahrs.RawIMU)."""
    fmt = (can_format or "dbc").lower()
    if fmt in ("dbc", "dbc-fd"):
        return DbcImuDecoder(node_id, reorder_window_frames, interval_s)
    if fmt == "dronecan":
        from .dronecan_imu import DroneCanImuDecoder

        return DroneCanImuDecoder(node_id, interval_s=interval_s)
    raise ValueError(f"unknown CAN format {can_format!r}; known: dbc, dbc-fd, dronecan")
