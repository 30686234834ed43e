"""The MAVLink IMU source: HIGHRES_IMU over any MAVLink link -> ImuBatch.

``MavlinkImuSource("udpin:127.0.0.1:14560", config)`` reads its link itself (no
``recv_match`` polling), decodes with the dialect's ``parse_buffer`` through
:class:`~rocketalign.gateway.mavlink.codec.FrameDecoder`, and returns the samples of ONE IMU:

* it locks on to the first IMU heard (system id, component id, HIGHRES_IMU ``id``), or the one
  configured (``imu_system_id``, ``imu_component_id``, ``imu_instance``); HIGHRES_IMU from any
  other IMU is counted (``foreign_imu``) and reported once per IMU, never mixed in;
* a HIGHRES_IMU whose ``fields_updated`` does not flag all gyro and accelerometer axes is
  counted (``incomplete``) and dropped;
* body FRD is turned into the core's RFU with :func:`rocketalign.align.frames.frd_to_rfu`, and
  ``time_usec`` into seconds of the IMU's own clock;
* sequence numbers of the locked IMU (all its messages share them) give ``seq_lost`` /
  ``seq_reordered`` / ``seq_repeats``;
* NaN/inf fields are passed on (the core drops and counts such rows), and counted per sensor
  here (``gyro_nonfinite``, ``accel_nonfinite``) so health can be told per sensor.

Time checks (repeats, backward stamps, gaps, clock resets) are the core's: one rule for every
transport. All samples decoded from one ``read`` go out as one batch.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Optional

import numpy as np

from ...align.aligner import ImuBatch
from ...align.frames import FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN
from . import dialect
from ..imu_source import ImuSource, source_event
from .codec import LinkPolicy, Packer, StreamDecoders, new_counters
from .link import open_link
from ..settings import GatewaySettings

FIELDS_GYRO_ACCEL = 0x3F  # HIGHRES_IMU_UPDATED_XACC .. _ZGYRO
# Chunks from streams (peers, connections) other than the one the locked IMU's samples come
# from are decoded at most at this rate (bursts up to OTHER_BURST); the rest is dropped
# undecoded and counted (over_budget): a flood at the IMU port costs a read per datagram, not
# a decode, and the IMU's own datagrams are always decoded.
OTHER_CHUNKS_PER_S = 2000.0
OTHER_BURST = 256.0
MAX_REPORTED_FOREIGN = 16


def gateway_settings(settings) -> GatewaySettings:
    """Accept the whole Config, a GatewaySettings, or None."""
    if settings is None:
        return GatewaySettings()
    return getattr(settings, "gateway", settings)


#: HIGHRES_IMU's payload as it is on the wire (little endian, fields in wire order)
HIGHRES_IMU_ROW = np.dtype({"names": ["time_usec", "acc", "gyro", "fields_updated", "id"],
                            "formats": ["<u8", ("<f4", 3), ("<f4", 3), "<u2", "u1"],
                            "offsets": [0, 8, 20, 60, 62], "itemsize": 63})
_PAYLOAD = 10  # MAVLink 2 header length: the payload starts here
_T_OFF = HIGHRES_IMU_ROW.fields["time_usec"][1]
_ACC_OFF = HIGHRES_IMU_ROW.fields["acc"][1]
assert HIGHRES_IMU_ROW.fields["gyro"][1] == _ACC_OFF + 12  # acc then gyro, six float32 in a row
# columns of the six (acc xyz, gyro xyz, FRD) that give gyro xyz then accel xyz in RFU
_GA_INDEX = np.array([3 + i for i in FRD_TO_RFU_INDEX] + list(FRD_TO_RFU_INDEX))
_GA_SIGN = np.array(FRD_TO_RFU_SIGN * 2)
# Up to this many rows a batch is converted in plain floats (a listen window's one or two
# samples at every output, a 50 Hz period's backlog at 1 kHz): numpy's per-call cost, paid cold
# there, is more than the work (20 rows cold: 140-146 us against 177-183 measured).
# The same conversions (float32 -> float64 is exact, the signs are +-1), so the same bits.
SMALL_BATCH_ROWS = 24
_T_ACC_GYRO = struct.Struct("<Q6f")  # time_usec, acc xyz, gyro xyz: the start of the payload
assert _T_OFF == 0 and _ACC_OFF == 8


class HighresImuDecoder:
    """HIGHRES_IMU messages -> samples of one IMU (seconds, rad/s and m/s^2, body RFU).

    Accepted payloads are copied as raw bytes into one preallocated block (:data:`HIGHRES_IMU_ROW`)
    and converted with numpy once per batch: :meth:`add_frame` takes a plain frame's bytes
    straight from the datagram (the codec's fast path), :meth:`add` a decoded message."""

    COUNTERS = ("samples", "foreign_imu", "incomplete", "seq_lost", "seq_reordered", "seq_repeats",
                "gyro_nonfinite", "accel_nonfinite")

    def __init__(self, settings: Optional[GatewaySettings] = None):
        s = settings or GatewaySettings()
        self.want = (s.imu_system_id, s.imu_component_id, s.imu_instance)
        self.require_fields = s.require_fields_updated
        self.locked = None  # (sysid, compid, instance)
        self._lock_sys = self._lock_comp = self._lock_id = -1
        self.counters = {k: 0 for k in self.COUNTERS}
        self.events: list = []  # Event (source_event) for the owner to report
        self._foreign: set = set()
        self._last_seq = None
        self.msg_class = dialect.load().MAVLink_highres_imu_message
        self._pack = self.msg_class.unpacker.pack_into
        self._row = HIGHRES_IMU_ROW.itemsize
        self._block = bytearray(self._row * 1024)
        self._zeros = bytes(self._row)
        self._n = 0
        self.rows = 0  # samples accepted so far (all batches)

    def _accepts(self, ident) -> bool:
        ws, wc, wi = self.want
        return (not ws or ident[0] == ws) and (not wc or ident[1] == wc) and (wi < 0 or ident[2] == wi)

    def _lock(self, ident) -> bool:
        """A HIGHRES_IMU of an IMU other than the locked one: lock on to it (the first one that
        fits the configuration) or count it as foreign. True if it is now the locked IMU."""
        if self.locked is None and self._accepts(ident):
            self.locked = ident
            self._lock_sys, self._lock_comp, self._lock_id = ident
            self.events.append(source_event("info", "IMU %d/%d id %d locked on" % ident))
            return True
        self.counters["foreign_imu"] += 1
        if ident not in self._foreign and len(self._foreign) < MAX_REPORTED_FOREIGN:
            self._foreign.add(ident)
            self.events.append(source_event("fault", "2nd IMU %d/%d id %d ignored" % ident))
        return False

    def _slot(self) -> int:
        """Byte offset of the next row in the block (the block doubles when full)."""
        off = self._n * self._row
        if off + self._row > len(self._block):
            self._block.extend(bytes(len(self._block)))
        self._n += 1
        self.rows += 1
        return off

    def add_frame(self, data, o: int, length: int) -> None:
        """A plain, CRC-checked HIGHRES_IMU frame at ``data[o:]`` with a ``length``-byte payload
        (MAVLink 2 drops trailing zero bytes: the missing ones are zero)."""
        p = o + _PAYLOAD
        inst = data[p + 62] if length > 62 else 0
        if data[o + 5] != self._lock_sys or data[o + 6] != self._lock_comp or inst != self._lock_id:
            if not self._lock((data[o + 5], data[o + 6], inst)):
                return
        self.note_seq(data[o + 4])
        if self.require_fields and ((data[p + 60] if length > 60 else 0) & FIELDS_GYRO_ACCEL) != FIELDS_GYRO_ACCEL:
            self.counters["incomplete"] += 1
            return
        off = self._slot()
        blk, row = self._block, self._row
        blk[off:off + length] = data[p:p + length]
        if length < row:
            blk[off + length:off + row] = self._zeros[length:]

    def add(self, m) -> None:
        hdr = m._header
        ident = (hdr.srcSystem, hdr.srcComponent, m.id)
        if ident != self.locked and not self._lock(ident):
            return
        self.note_seq(hdr.seq)
        if self.require_fields and (m.fields_updated & FIELDS_GYRO_ACCEL) != FIELDS_GYRO_ACCEL:
            self.counters["incomplete"] += 1
            return
        self._pack(self._block, self._slot(), m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro,
                   m.xmag, m.ymag, m.zmag, m.abs_pressure, m.diff_pressure, m.pressure_alt, m.temperature,
                   m.fields_updated, m.id)

    def note_seq(self, seq: int) -> None:
        """Sequence number of a frame from the locked IMU (any message: they share the counter)."""
        if self._last_seq is None:
            self._last_seq = seq
            return
        d = (seq - self._last_seq - 1) & 0xFF
        if d == 0:
            self._last_seq = seq
        elif d == 0xFF:
            self.counters["seq_repeats"] += 1
        elif d >= 128:  # behind the newest: it came late (its slot was counted lost)
            self.counters["seq_reordered"] += 1
            if self.counters["seq_lost"]:
                self.counters["seq_lost"] -= 1
        else:
            self.counters["seq_lost"] += d
            self._last_seq = seq

    def note_other(self, m) -> None:
        hdr = m._header
        if self.locked is not None and hdr.srcSystem == self.locked[0] and hdr.srcComponent == self.locked[1]:
            self.note_seq(hdr.seq)

    @property
    def waiting(self) -> int:
        """Samples decoded into the block and not taken yet."""
        return self._n

    def take_batch(self) -> Optional[ImuBatch]:
        n = self._n
        if not n:
            return None
        self._n = 0
        blk, row = self._block, self._row
        if n <= SMALL_BATCH_ROWS:
            return self._take_small(n)
        # strided views of the packed rows (no structured-array field copies): time_usec, and
        # acc + gyro as six float32 in wire order; FRD -> RFU and to float64 in one step
        # (frames.FRD_TO_RFU_*), gyro first; the views die here, so the block may grow again
        t = np.ndarray((n,), "<u8", blk, _T_OFF, (row,)) * 1e-6
        ga = np.ndarray((n, 6), "<f4", blk, _ACC_OFF, (row, 4))[:, _GA_INDEX] * _GA_SIGN
        self.counters["samples"] += n
        with np.errstate(invalid="ignore"):  # (inf - inf in the sum: a NaN, counted below)
            total = float(ga.sum())
        if not math.isfinite(total):
            bad = ~np.isfinite(ga)
            self.counters["gyro_nonfinite"] += int(bad[:, :3].any(axis=1).sum())
            self.counters["accel_nonfinite"] += int(bad[:, 3:].any(axis=1).sum())
        return ImuBatch(t, ga[:, :3], ga[:, 3:])

    def _take_small(self, n: int) -> ImuBatch:
        """:meth:`take_batch` of ``n`` <= SMALL_BATCH_ROWS rows, in plain floats."""
        unpack, blk, row = _T_ACC_GYRO.unpack_from, self._block, self._row
        (i0, i1, i2), (s0, s1, s2) = FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN
        ts, gyro, accel = [], [], []
        isfinite, c = math.isfinite, self.counters
        for k in range(n):
            tu, *v = unpack(blk, k * row)
            a, g = v[:3], v[3:]
            ts.append(tu * 1e-6)
            gyro.append((s0 * g[i0], s1 * g[i1], s2 * g[i2]))
            accel.append((s0 * a[i0], s1 * a[i1], s2 * a[i2]))
            if not all(map(isfinite, v)):
                c["gyro_nonfinite"] += not all(map(isfinite, g))
                c["accel_nonfinite"] += not all(map(isfinite, a))
        c["samples"] += n
        return ImuBatch(ts, gyro, accel)


class MavlinkImuSource(ImuSource):
    """An IMU that sends HIGHRES_IMU over a MAVLink link (udpin/udpout/tcpin/tcp/serial)."""

    HEARTBEAT_S = 1.0

    def __init__(self, spec: str, settings=None):
        self.spec = spec
        self.settings = gateway_settings(settings)
        self.link = open_link(spec, self.settings)
        self.ml = dialect.load()
        self.decoder_counters = new_counters()
        self.rejected_types: dict = {}
        self.policy = LinkPolicy(None, self.settings.policy_for(spec, imu=True), self.settings.accept_mavlink1)
        self.imu = HighresImuDecoder(self.settings)
        self.packer: Optional[Packer] = None
        self.tap_in = None
        self.tap_out = None
        self.streams = StreamDecoders(self.decoder_counters, self.policy, None, self.rejected_types,
                                      fast_imu=self.imu.add_frame)
        self._hri = self.ml.MAVLink_highres_imu_message
        self._hb = self.ml.MAVLink_heartbeat_message
        self.other_messages: dict = {}
        self.imu_heartbeats = 0
        self.last_sample_mono: Optional[float] = None
        self._next_hb = 0.0
        self._imu_sid = None  # the stream the locked IMU's samples come from
        self._tokens, self._tokens_t = OTHER_BURST, time.monotonic()
        self._heartbeat = None

    # ------------------------------------------------------------------ wiring
    def attach(self, packer: Optional[Packer] = None, signing=None, tap_in=None, tap_out=None,
               heartbeat=None) -> None:
        """Used by the gateway: share its packer (ids, sequence, signing), its tlog and its
        vehicle's HEARTBEAT (one component, one heartbeat: the same on every link)."""
        self.packer = packer
        self._heartbeat = heartbeat
        if signing is not None:
            self.policy.signing = signing
        self.tap_in, self.tap_out = tap_in, tap_out
        self.streams.set_tap(tap_in)

    def fileno(self) -> int:
        return self.link.fileno()

    @property
    def address(self) -> str:
        return self.link.address

    # ------------------------------------------------------------------ input
    def read(self, timeout_s: float = 0.0) -> list:
        self.link.wait(timeout_s)
        self.poll()
        batch = self.imu.take_batch()
        return [] if batch is None else [batch]

    def take_polled(self) -> list:
        batch = self.imu.take_batch()
        return [] if batch is None else [batch]

    def poll(self) -> int:
        """Decode what the link has into the decoder's block (the rows wait there as raw
        payloads: no arrays are built per datagram); the number of samples waiting."""
        now = time.monotonic()
        self.service(now)
        self._tokens = min(OTHER_BURST, self._tokens + (now - self._tokens_t) * OTHER_CHUNKS_PER_S)
        self._tokens_t = now
        n = self.imu.waiting
        self._read_chunks()
        if self.imu.waiting > n:
            self.last_sample_mono = now
        return self.imu.waiting

    def _read_chunks(self) -> None:
        """Decode what the link has: all of the IMU's own stream, the others within budget."""
        streams, imu, link = self.streams, self.imu, self.link
        chunks = streams.recv(link)
        i, end = 0, len(chunks)
        while i < end:
            if self._imu_sid is not None:  # the IMU's own plain datagrams: one loop (codec)
                i = streams.feed_plain(link, chunks, i, self._imu_sid)
                if i >= end:
                    break
            sid, data = chunks[i]
            i += 1
            if sid != self._imu_sid:
                if self._tokens < 1.0:
                    self.decoder_counters["over_budget"] += 1
                    continue
                self._tokens -= 1.0
            n = imu.rows
            self._take(streams.feed_from(link, sid, data))
            if imu.rows > n:
                self._imu_sid = sid

    def ingest(self, sid, data: bytes, datagram: bool) -> None:
        """Decode bytes of one stream of the link (what ``read`` does with what arrives)."""
        self._take(self.streams.feed(sid, data, datagram))

    def _take(self, msgs) -> None:
        hri, imu = self._hri, self.imu
        for m in msgs:
            if type(m) is hri:
                imu.add(m)
            else:
                imu.note_other(m)
                self._other(m)

    def _other(self, m):
        name = m.get_type()
        self.other_messages[name] = self.other_messages.get(name, 0) + 1
        if type(m) is self._hb:
            self.imu_heartbeats += 1

    def service(self, now: float) -> None:
        self.link.service(now)
        if now >= self._next_hb:
            # some IMU bridges stream only to a peer they have heard from (udpout/tcp from our side)
            self._next_hb = now + self.HEARTBEAT_S
            # It is the vehicle's own heartbeat (MAVLink: a component sends one heartbeat, the
            # same on all its links), so a tlog never holds two conflicting ones from one id.
            # Alone (no gateway attached), the source is no vehicle: it says only that it runs.
            if self.packer is None:
                self.packer = Packer(self.settings.system_id, self.settings.component_id)
            ml = self.ml
            if self._heartbeat is not None:
                msg = self._heartbeat()
            else:
                msg = self.packer.mav.heartbeat_encode(ml.MAV_TYPE_ROCKET, ml.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                       ml.MAV_STATE_ACTIVE)
            buf = self.packer.pack(msg)
            if self.tap_out is not None:
                self.tap_out(buf)
            self.link.send(buf)

    def drain_events(self) -> list:
        ev, self.imu.events = self.link.drain_events() + self.imu.events, []
        return ev

    # ------------------------------------------------------------------ status
    def age_s(self, now: Optional[float] = None) -> float:
        if self.last_sample_mono is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - self.last_sample_mono

    def healthy(self) -> bool:
        return self.age_s() <= self.settings.imu_timeout_s

    def counters(self) -> dict:
        out = dict(self.decoder_counters)
        out.update(self.imu.counters)
        out["imu_heartbeats"] = self.imu_heartbeats
        out["other_messages"] = sum(self.other_messages.values())
        out["rejected_types"] = dict(self.rejected_types)
        out["link"] = self.link.status()
        out["locked"] = None if self.imu.locked is None else list(self.imu.locked)
        return out

    def close(self) -> None:
        self.link.close()
