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

import time
from typing import Optional

import numpy as np

from ...align.aligner import ImuBatch
from ...align.frames import FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN
from . import dialect
from ._highres_imu import HighresImuRows
from ..imu_source import ImuSource, source_event
from .codec import LinkPolicy, Packer, StreamDecoders, new_counters
from .link import open_link
from ..settings import GatewaySettings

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


class HighresImuDecoder:
    """HIGHRES_IMU messages -> samples of one IMU (seconds, rad/s and m/s^2, body RFU).

    The rows live in C (:class:`~._highres_imu.HighresImuRows`, :attr:`fast`): the codec's
    fast path checks and decodes plain frames straight into them (``fast.scan``,
    ``fast.scan_datagrams``), :meth:`add` puts in a message the general parser decoded, and
    :meth:`take_batch` turns what waits into one batch. Which IMU is locked on and what is
    reported about the others is decided here, in Python, once per IMU."""

    COUNTERS = ("samples", "foreign_imu", "incomplete", "seq_lost", "seq_reordered", "seq_repeats",
                "gyro_nonfinite", "accel_nonfinite")

    def __init__(self, settings: Optional[GatewaySettings] = None):
        s = settings or GatewaySettings()
        self.want = (s.imu_system_id, s.imu_component_id, s.imu_instance)
        self.msg_class = hri = dialect.load().MAVLink_highres_imu_message
        self.fast = HighresImuRows(hri.id, hri.unpacker.size, hri.crc_extra, FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN,
                                   bool(s.require_fields_updated), self._on_ident)
        self.foreign_imu = 0
        self.events: list = []  # Event (source_event) for the owner to report
        self._foreign: set = set()

    @property
    def locked(self) -> Optional[tuple]:
        """(system id, component id, HIGHRES_IMU id) of the IMU locked on, or None."""
        return self.fast.lock

    @property
    def counters(self) -> dict:
        c = self.fast.counters()
        c["foreign_imu"] = self.foreign_imu
        return {k: c[k] for k in self.COUNTERS}

    @property
    def rows(self) -> int:
        """Samples accepted so far (all batches)."""
        return self.fast.rows

    @property
    def waiting(self) -> int:
        """Samples decoded and not taken yet."""
        return self.fast.waiting

    def _accepts(self, ident) -> bool:
        ws, wc, wi = self.want
        return (not ws or ident[0] == ws) and (not wc or ident[1] == wc) and (wi < 0 or ident[2] == wi)

    def _lock(self, ident) -> bool:
        """A HIGHRES_IMU of an IMU other than the locked one: lock on to it (the first one that
        fits the configuration) or count it as foreign. True if it is now the locked IMU."""
        if self.fast.lock is None and self._accepts(ident):
            self.fast.lock = ident
            self.events.append(source_event("info", "IMU %d/%d id %d locked on" % ident))
            return True
        self.foreign_imu += 1
        if ident not in self._foreign and len(self._foreign) < MAX_REPORTED_FOREIGN:
            self._foreign.add(ident)
            self.events.append(source_event("fault", "2nd IMU %d/%d id %d ignored" % ident))
        return False

    def _on_ident(self, system_id: int, component_id: int, instance: int) -> bool:
        return self._lock((system_id, component_id, instance))

    def add(self, m) -> None:
        """A HIGHRES_IMU message the general parser decoded."""
        hdr = m._header
        ident = (hdr.srcSystem, hdr.srcComponent, m.id)
        if ident != self.fast.lock and not self._lock(ident):
            return
        self.fast.add(hdr.seq, m.fields_updated, m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro)

    def note_seq(self, seq: int) -> None:
        """Sequence number of a frame from the locked IMU (any message: they share the counter)."""
        self.fast.note_seq(seq)

    def note_other(self, m) -> None:
        hdr = m._header
        lock = self.fast.lock
        if lock is not None and hdr.srcSystem == lock[0] and hdr.srcComponent == lock[1]:
            self.fast.note_seq(hdr.seq)

    def take_batch(self) -> Optional[ImuBatch]:
        n = self.fast.waiting
        if not n:
            return None
        rows = np.empty((n, 7))  # t, gyro xyz, accel xyz (RFU), per sample
        self.fast.take(rows)
        return ImuBatch.from_rows(rows)


class MavlinkImuSource(ImuSource):
    """An IMU that sends HIGHRES_IMU over a MAVLink link (udpin/udpout/tcpin/tcp/serial)."""

    HEARTBEAT_S = 1.0

    def __init__(self, spec: str, settings=None):
        self.spec = spec
        self.settings = gateway_settings(settings)
        self.link = open_link(spec, self.settings)
        self.link.stamp_arrivals()  # (where it cannot, link.last_arrival stays None)
        self.ml = dialect.load()
        self.decoder_counters = new_counters()
        self.rejected_types: dict = {}
        self.policy = LinkPolicy(None, self.settings.policy_for(spec, imu=True), self.settings.accept_mavlink1)
        self.imu = HighresImuDecoder(self.settings)
        self.packer: Optional[Packer] = None
        self.tap_in = None
        self.tap_out = None
        self.streams = StreamDecoders(self.decoder_counters, self.policy, None, self.rejected_types,
                                      fast_imu=self.imu.fast)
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
        self.service(time.monotonic())
        self.poll()
        batch = self.imu.take_batch()
        return [] if batch is None else [batch]

    def take_polled(self) -> list:
        batch = self.imu.take_batch()
        return [] if batch is None else [batch]

    def poll(self) -> int:
        """Decode what the link has into the decoder's rows (no arrays are built per datagram);
        the number of samples waiting. The link's housekeeping is :meth:`service`'s, at the
        owner's pace (the gateway's: 20 Hz), not at every read: at kHz that is ~100 reads a second."""
        now = time.monotonic()
        self._tokens = min(OTHER_BURST, self._tokens + (now - self._tokens_t) * OTHER_CHUNKS_PER_S)
        self._tokens_t = now
        n = self.imu.waiting
        self._read_chunks()
        if self.imu.waiting > n:
            self.last_sample_mono = now
            # (the newest datagram read is the newest sample's, but for another stream's datagram
            # in between: then the stamp is later than the sample's arrival, never earlier)
            arr = self.link.last_arrival
            self.sample_arrival_mono = arr if arr is not None and now - 1.0 <= arr <= now else None
        return self.imu.waiting

    def _read_chunks(self) -> None:
        """Decode what the link has: all of the IMU's own stream, the others within budget."""
        streams, imu, link = self.streams, self.imu, self.link
        # (the IMU's own plain datagrams at the start of the read are decoded in it)
        chunks = streams.recv(link) if self._imu_sid is None else streams.recv_imu(link, self._imu_sid)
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
