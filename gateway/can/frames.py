"""Our CAN frame set for IMU increments (``rocketalign_imu.dbc``): identifiers, layouts from the
DBC, the end-to-end CRC, pack and unpack of one frame.

Classic CAN: four 8-byte frames per sample (RA_IMU_X / _Y / _Z: dtheta and dv of one axis;
RA_IMU_TIME: sensor time at the end of the interval, 16-bit sample count, status); CAN FD: one
32-byte frame, RA_IMU_FD. Why these resolutions and how time is assigned: README, "CAN".
The encoder is :mod:`.encoder`, the decoder :mod:`.dbc_decoder`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from fastcrc import crc8, crc16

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
def crc_init(kind: int, arbitration_id: int) -> int:
    """CRC state after the identifier bytes (the end-to-end 'data id')."""
    ident = arbitration_id.to_bytes(2, "little")
    return crc16.ibm_3740(ident) if kind == KIND_FD else crc8.autosar(ident)


def frame_crc(kind: int, arbitration_id: int, data) -> int:
    """End-to-end CRC of a frame over its identifier and the bytes after the CRC field."""
    skip = layouts()[kind].crc_bytes
    body = bytes(data[skip:])
    if kind == KIND_FD:
        return crc16.ibm_3740(body, crc_init(kind, arbitration_id))
    return crc8.autosar(body, crc_init(kind, arbitration_id))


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
