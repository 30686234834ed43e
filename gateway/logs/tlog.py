"""Telemetry logs (.tlog): every MAVLink frame in and out, each preceded by its receive/send
time as an 8-byte big-endian count of microseconds since the Unix epoch - the format MAVProxy
writes and pymavlink's ``mavlogdump.py`` reads.

:func:`read_imu_batches` is the reader behind ``rocketalign replay FILE.tlog``: it takes the
HIGHRES_IMU of one IMU out of a log (ours or any other tlog) with exactly the decoder the live
gateway uses, so a replay sees the samples the gateway saw.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import Iterator, Optional

from ..mavlink.codec import MAGIC_V1, MAGIC_V2, FrameDecoder, LinkPolicy, new_counters
from ..settings import GatewaySettings

_TS = struct.Struct(">Q")
BATCH_SAMPLES = 20000


class TlogWriter:
    """Append frames with their wall-clock time; buffered, flushed at least every second."""

    def __init__(self, path, flush_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=1 << 16)
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.frames = 0
        self.bytes = 0
        self.errors = 0

    def write(self, frame: bytes, t_s: Optional[float] = None) -> None:
        if self._f is None:
            return
        t = time.time() if t_s is None else t_s
        try:
            self._f.write(_TS.pack(int(t * 1e6)) + bytes(frame))
        except (OSError, ValueError):
            self.errors += 1  # a full disk must not stop the alignment
            return
        self.frames += 1
        self.bytes += 8 + len(frame)

    def service(self, now: float) -> None:
        if self._f is not None and now - self._last_flush >= self.flush_s:
            self._last_flush = now
            try:
                self._f.flush()
            except OSError:
                self.errors += 1

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            except OSError:
                self.errors += 1
            self._f = None

    def status(self) -> dict:
        return {"path": str(self.path), "frames": self.frames, "bytes": self.bytes, "errors": self.errors}


def _frame_len(data: bytes, i: int) -> int:
    """Length of the frame starting at data[i] from its header (0 if no frame starts there)."""
    if i + 3 > len(data):
        return 0
    if data[i] == MAGIC_V2:
        return 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    if data[i] == MAGIC_V1:
        return 8 + data[i + 1]
    return 0


def iter_frames(path, counters: Optional[dict] = None) -> Iterator[tuple]:
    """``(time_s, frame_bytes)`` of a tlog. Damage (a cut-off end, garbage between records) is
    skipped by searching for the next plausible record and counted in ``counters``."""
    data = Path(path).read_bytes()
    c = counters if counters is not None else {}
    c.setdefault("records", 0)
    c.setdefault("resyncs", 0)
    c.setdefault("truncated_end", 0)
    i, n = 0, len(data)
    while i + 8 < n:
        j = i + 8
        flen = _frame_len(data, j)
        if flen and j + flen <= n:
            (ts,) = _TS.unpack_from(data, i)
            c["records"] += 1
            yield ts * 1e-6, data[j:j + flen]
            i = j + flen
            continue
        if flen and j + flen > n:
            c["truncated_end"] += 1
            break
        # not a record here: find the next position where a timestamp is followed by a frame start
        c["resyncs"] += 1
        k = i + 1
        while k + 8 < n and data[k + 8] not in (MAGIC_V1, MAGIC_V2):
            k += 1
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
