"""Telemetry logs (.tlog): every MAVLink frame in and out, each preceded by its receive/send
time as an 8-byte big-endian count of microseconds since the Unix epoch - the format MAVProxy
writes and pymavlink's ``mavlogdump.py`` reads.

:func:`read_imu_batches` is the reader behind ``rocketalign replay FILE.tlog``: it takes the
HIGHRES_IMU of one IMU out of a log (ours or any other tlog) with exactly the decoder the live
gateway uses, so a replay sees the samples the gateway saw.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path
from typing import Iterator, Optional

from ..mavlink.codec import MAGIC_V1, MAGIC_V2, FrameDecoder, LinkPolicy, frame_crc_ok, new_counters
from ..settings import GatewaySettings

_TS = struct.Struct(">Q")
BATCH_SAMPLES = 20000


FLUSH_S = 0.05  # buffered writers only: the most a kill -9 can lose of the running process's log


class TlogWriter:
    """Append frames with their wall-clock time.

    Durability: by default every record goes to the kernel as it is written (one write(2) of
    timestamp + frame, ~0.5 µs here; at 1 kHz about 0.1 % of a core), so a kill -9 loses
    nothing that was logged - the gateway logs a frame before it sends it, so whatever a ground
    station received is in the log, however the process was scheduled. ``buffer_bytes`` > 0
    buffers in the process instead, handed to the kernel every ``flush_s`` by :meth:`service`
    (the benchmark compares both). :meth:`sync` (at every phase change of the alignment) and
    :meth:`close` also fsync, so the log up to those moments survives a power cut; the sync of a
    phase change runs on a helper thread so the loop does not wait for the disk.

    The file (and its folder) is created at the first record, so a gateway that fails to start
    leaves nothing behind; that it can be created is checked at once.
    """

    def __init__(self, path, buffer_bytes: int = 0, flush_s: float = FLUSH_S):
        self.path = Path(path)
        self._check_writable()
        self._f = None
        self._closed = False
        self.buffer_bytes = int(buffer_bytes)
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self._sync_thread: Optional[threading.Thread] = None
        self.frames = 0
        self.bytes = 0
        self.errors = 0
        self.flushes = 0
        self.syncs = 0

    def _check_writable(self) -> None:
        p = self.path
        if p.is_dir():
            raise IsADirectoryError(f"--tlog {p}: is a folder")
        parent = p.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent if not p.exists() else p, os.W_OK):
            raise PermissionError(f"--tlog {p}: cannot write there")

    def _open(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=self.buffer_bytes)
        return self._f

    def write(self, frame: bytes, t_s: Optional[float] = None) -> None:
        f = self._f
        if f is None:
            if self._closed:
                return
            try:
                f = self._open()
            except OSError:
                self.errors += 1
                self._closed = True  # cannot be created: count once, keep aligning
                return
        t = time.time() if t_s is None else t_s
        try:
            f.write(_TS.pack(int(t * 1e6)) + bytes(frame))
        except (OSError, ValueError):
            self.errors += 1  # a full disk must not stop the alignment
            return
        self.frames += 1
        self.bytes += 8 + len(frame)

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
                self.flushes += 1
            except OSError:
                self.errors += 1

    def service(self, now: float) -> None:
        if self.buffer_bytes and self._f is not None and now - self._last_flush >= self.flush_s:
            self._last_flush = now
            self.flush()

    def sync(self, wait: bool = False) -> None:
        """Flush and fsync (a phase change, the stop). Without ``wait`` the fsync runs on a
        helper thread; one at a time."""
        if self._f is None:
            return
        self.flush()
        t = self._sync_thread
        if t is not None and t.is_alive():
            if not wait:
                return  # one is running; it covers what was flushed before it started
            t.join()
        fd = self._f.fileno()

        def run():
            try:
                os.fsync(fd)
                self.syncs += 1
            except OSError:
                self.errors += 1

        if wait:
            run()
        else:
            self._sync_thread = threading.Thread(target=run, name="tlog-fsync", daemon=True)
            self._sync_thread.start()

    def close(self) -> None:
        if self._f is not None:
            self.sync(wait=True)
            try:
                self._f.close()
            except OSError:
                self.errors += 1
            self._f = None
        self._closed = True

    def status(self) -> dict:
        return {"path": str(self.path), "frames": self.frames, "bytes": self.bytes, "errors": self.errors,
                "flushes": self.flushes, "syncs": self.syncs}


def _frame_len(data: bytes, i: int) -> int:
    """Length of the frame starting at data[i] from its header (0 if no frame starts there)."""
    if i + 3 > len(data):
        return 0
    if data[i] == MAGIC_V2:
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if data[i] == MAGIC_V1:
        return 8 + data[i + 1]
    return 0


# after damage, a position is taken for a record when its frame's checksum holds. A log of
# message ids the dialect does not know (another dialect's) has none: there, when this many
# records chain from it (each header's length leading to the next one's frame start, or to the
# end of the log). A weak test: a lone start byte (0xFD/0xFE) in garbage or in a payload is a
# frame start 1 time in ~128, and a false record's length that ends on a real record's start
# chains on through the real records
RESYNC_CHAIN = 3


def _chains(data: bytes, i: int, records: int) -> bool:
    """``records`` records follow one another from data[i] (the log's end, even mid-record, ends
    a chain well)."""
    n = len(data)
    for _ in range(records):
        if i + 8 >= n:
            return True
        flen = _frame_len(data, i + 8)
        if not flen:
            return False
        i += 8 + flen
    return True


def _next_record(data: bytes, k: int) -> int:
    """The first position from ``k`` where a whole record starts (its frame fits and its
    checksum holds; failing any, where :data:`RESYNC_CHAIN` records chain); the log's length
    if none does."""
    n = len(data)
    view = memoryview(data)
    for known in (True, False):
        for i in range(k, n - 8):
            flen = _frame_len(data, i + 8)
            if not flen or i + 8 + flen > n:
                continue
            ok = frame_crc_ok(view[i + 8:i + 8 + flen])
            if ok if known else (ok is None and _chains(data, i, RESYNC_CHAIN)):
                return i
    return n


def iter_frames(path, counters: Optional[dict] = None) -> Iterator[tuple]:
    """``(time_s, frame_bytes)`` of a tlog. Damage (a cut-off end, garbage inside or between
    records) is skipped by searching for the next position where a whole record starts
    (:func:`_next_record`), and counted in ``counters``. A record whose checksum fails is given
    (the decoder counts it), but the search for the next one starts right after its start:
    garbage inside its header may have given it a length that runs over the real records after
    it."""
    data = Path(path).read_bytes()
    c = counters if counters is not None else {}
    c.setdefault("records", 0)
    c.setdefault("resyncs", 0)
    c.setdefault("skipped_bytes", 0)
    c.setdefault("truncated_end", 0)
    i, n = 0, len(data)
    end = 0  # the bytes before it were given as records or counted as skipped
    while i + 8 < n:
        j = i + 8
        flen = _frame_len(data, j)
        if flen and j + flen <= n:
            (ts,) = _TS.unpack_from(data, i)
            c["records"] += 1
            frame = data[j:j + flen]
            yield ts * 1e-6, frame
            i = end = j + flen
            ok = frame_crc_ok(frame)
            if ok or (ok is None and _chains(data, i, RESYNC_CHAIN - 1)):
                continue
            start = j + 1
        elif flen:
            c["truncated_end"] += 1
            c["skipped_bytes"] += n - max(i, end)
            return
        else:
            start = i + 1
        # not a record here (or a damaged one given): the next position where one starts
        c["resyncs"] += 1
        k = _next_record(data, start)
        c["skipped_bytes"] += max(k - max(i, end), 0)
        i = k


class TlogImuReader:
    """Iterable of ImuBatch from the HIGHRES_IMU in a tlog; ``status()`` says what was found."""

    def __init__(self, path, settings: Optional[GatewaySettings] = None, batch_samples: int = BATCH_SAMPLES):
        from ..mavlink.source import HighresImuDecoder

        self.path = Path(path)
        self.settings = settings or GatewaySettings()
        self.batch_samples = batch_samples
        self.log_counters: dict = {}
        self.decoder_counters = new_counters()
        self.imu = HighresImuDecoder(self.settings)
        self.types: dict = {}

    def __iter__(self):
        # every record is one whole frame: parse each as a datagram of its own
        dec = FrameDecoder(self.decoder_counters, LinkPolicy(None, "permissive", self.settings.accept_mavlink1))
        hri = self.imu.msg_class
        pending = 0
        for _, frame in iter_frames(self.path, self.log_counters):
            for m in dec.feed(frame, datagram=True):
                name = m.get_type()
                self.types[name] = self.types.get(name, 0) + 1
                if type(m) is hri:
                    self.imu.add(m)
                    pending += 1
                    if pending >= self.batch_samples:
                        pending = 0
                        b = self.imu.take_batch()
                        if b is not None:
                            yield b
        b = self.imu.take_batch()
        if b is not None:
            yield b

    def damage(self) -> str:
        """What was skipped and why, in one line ("" if the log was read whole and clean)."""
        r, d, parts = self.log_counters, self.decoder_counters, []
        if r.get("resyncs"):
            parts.append(f"{r['skipped_bytes']} bytes between records skipped in {r['resyncs']} places")
        elif r.get("truncated_end"):
            parts.append(f"the last record is cut off ({r['skipped_bytes']} bytes): truncated")
        bad = {k: d[k] for k in ("crc_errors", "truncated", "unknown_ids", "mavlink1", "signing_rejected") if d.get(k)}
        if bad:
            parts.append("frames not used: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in bad.items()))
        imu_bad = {k: v for k, v in self.imu.counters.items() if v and k not in ("samples",) and
                   any(w in k for w in ("foreign", "incomplete", "nonfinite", "lost"))}
        if imu_bad:
            parts.append("HIGHRES_IMU: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in imu_bad.items()))
        if not r.get("records"):
            parts.append("no tlog records")
        elif not self.types.get("HIGHRES_IMU"):
            parts.append(f"no HIGHRES_IMU in {r['records']} records")
        return "; ".join(parts)

    def status(self) -> dict:
        return {
            "path": str(self.path),
            "records": self.log_counters,
            "decoder": dict(self.decoder_counters),
            "imu": dict(self.imu.counters),
            "locked_imu": None if self.imu.locked is None else list(self.imu.locked),
            "message_types": dict(sorted(self.types.items())),
        }


def read_imu_batches(path, settings: Optional[GatewaySettings] = None) -> TlogImuReader:
    """The HIGHRES_IMU samples of one IMU in a tlog, as ImuBatch (for ``rocketalign replay``)."""
    return TlogImuReader(path, settings)
