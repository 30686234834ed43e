"""The decoder of our frame set: frames in (any order within the reorder window, duplicates,
losses), samples out through the :class:`~.timebase.IncrementSampler`."""

from __future__ import annotations

from typing import Optional

from fastcrc import crc8, crc16

from ...align.imu_batch import ImuBatch
from ..imu_source import source_event
from .decoder import DECODER_COUNTER_NAMES, FrameDecoderBase
from .frames import (ANGLE_STEP_RAD, COUNT_MODULO, DBC_PATH, FLAG_ACCEL_SATURATED, FLAG_GYRO_SATURATED,
                     FLAG_SENSOR_FAULT, KIND_FD, KIND_TIME, KIND_X, KIND_Y, KIND_Z, MAX_NODE_ID, TIME_MODULO,
                     VELOCITY_STEP_MPS, crc_init, layouts)
from .sampler import IncrementSampler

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
    are counted (``foreign_imu``) and ignored, likewise frames of the other format (classic vs
    FD) once one has been seen from the locked node.
    """

    format_name = "dbc"

    def __init__(self, node_id: int = 0, reorder_window_frames: int = 1, interval_s: Optional[float] = None):
        lay = layouts()
        self.counters = dict.fromkeys(DECODER_COUNTER_NAMES, 0)
        self.unknown_id_counts: dict = {}
        self.node_id = int(node_id) or None
        self.locked_fd: Optional[bool] = None
        self.window = max(int(reorder_window_frames), 0)
        self.timebase = IncrementSampler(interval_s)
        self.events: list = []
        self._ids = {}  # arbitration id -> (kind, node, length, CRC state after the id)
        for kind, l in lay.items():
            for node in range(1, MAX_NODE_ID + 1):
                fid = l.frame_id + node - 1
                self._ids[fid] = (kind, node, l.length, crc_init(kind, fid))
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
            c["foreign_imu"] += 1
            return
        if kind == KIND_FD:
            ok = crc16.ibm_3740(data[2:], crc0) == (data[0] | data[1] << 8)
        else:
            ok = crc8.autosar(data[1:], crc0) == data[0]
        if not ok:
            c["crc_errors"] += 1
            return
        if self.node_id is None:
            self.node_id = node
            self.events.append(source_event("info", f"locked on to IMU node {node}"))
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
        self.events.append(source_event("fault", f"IMU sample count jumped to {n % COUNT_MODULO}: resynchronised"))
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

    def status(self) -> dict:
        out = dict(self.counters)
        out["interval_changes"] = self.timebase.interval_changes
        out["node_id"] = self.node_id or 0
        out["format"] = "dbc-fd" if self.locked_fd else "dbc"
        out["interval_s"] = self.timebase.nominal
        if self.unknown_id_counts:
            out["unknown_id_counts"] = dict(self.unknown_id_counts)
        return out
