"""CAN logs: align from them, and write the simulator's run as one (putting one back on a bus:
:mod:`.canreplay`).

* :func:`read_imu_batches` reads candump ``.log`` (``candump -L``), Vector ``.asc``, ``.blf`` and
  PEAK ``.trc`` through python-can's LogReader and decodes the IMU frames with the same decoder
  as the live source (one implementation), as fast as the reader goes, with a progress bar on a
  terminal. python-can stops at the first line it cannot parse; here every text line is
  numbered and an unparsable one is skipped and reported with its number, the reader carrying
  on with the next. Frames that parse but are not usable (unknown id, bad length or CRC) are
  counted by the decoder and the first of them listed with their line numbers. A truncated
  file (no final newline, a BLF shorter than its header says, a BLF object cut off) is
  reported as such. Nothing in a log raises; ``.status()`` says what was read and skipped.
* :func:`write_sim_candump` writes a simulator run as a ``candump -L`` log (what candump would
  have recorded from the simulated IMU), which ``canplayer`` plays and this module reads.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from ..can.formats import FormatEncoder, make_decoder

LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc")
TEXT_SUFFIXES = (".log", ".asc", ".trc")
MAX_LISTED = 20  # skipped lines / rejected frames listed in the report
BATCH_FRAMES = 20000


class _Lines:
    """A text file as python-can's readers iterate it, numbering lines as they go."""

    def __init__(self, path):
        self.f = open(path, "r", encoding="utf-8", errors="replace", newline=None)
        self.no = 0
        self.line = ""
        self._it = self._gen()

    def _gen(self):
        for line in self.f:  # a generator: much cheaper per line than a __next__ method
            self.no += 1
            self.line = line
            yield line

    def __iter__(self):
        return self._it

    def __next__(self):
        return next(self._it)

    def __bool__(self):
        return True

    @property
    def last_had_newline(self):
        return self.line.endswith("\n") or not self.line

    def tell(self):
        try:
            return self.f.buffer.tell()
        except (OSError, ValueError, AttributeError):
            return 0

    def close(self):
        self.f.close()


def _reader_class(suffix):
    import can

    return {".log": can.CanutilsLogReader, ".asc": can.ASCReader, ".trc": can.TRCReader, ".blf": can.BLFReader}[suffix]


class LogMessages:
    """python-can Messages of a log, surviving bad lines; ``where`` is the current line (text) or
    object index (BLF). Problems are collected in :attr:`skipped` and :attr:`problems`."""

    def __init__(self, path):
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in LOG_SUFFIXES:
            raise ValueError(f"{self.path}: unknown CAN log type {self.suffix!r}; known: {', '.join(LOG_SUFFIXES)}")
        if not self.path.is_file():
            raise ValueError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        self.skipped = 0  # unparsable lines
        self.skipped_listed: list = []  # (line, reason, text)
        self.problems: list = []  # file-level: truncation, parse errors that end the file
        self.messages = 0
        self.where = 0
        self._lines: Optional[_Lines] = None
        self._blf = None

    def position(self) -> int:
        """Bytes consumed so far (for a progress bar)."""
        if self._lines is not None:
            return self._lines.tell()
        if self._blf is not None:
            try:
                return self._blf.file.tell()
            except (OSError, ValueError):
                return 0
        return 0

    def __iter__(self):
        if self.suffix in TEXT_SUFFIXES:
            yield from self._text()
        else:
            yield from self._blf_messages()

    def _text(self):
        lines = self._lines = _Lines(self.path)
        reader = _reader_class(self.suffix)(lines)
        fold = _FoldLibraryWarnings(self, lambda: lines.no)
        try:
            while True:
                try:
                    for msg in reader:
                        self.messages += 1
                        self.where = lines.no
                        yield msg
                    break
                except Exception as e:  # python-can could not parse this line: skip it, go on
                    self.skip(lines.no, _reason(e), lines.line.strip()[:120])
                    # resume on the next line with the header state already read
                    reader._extract_header = lambda: None
            if not lines.last_had_newline and lines.no:
                self.problems.append(f"line {lines.no}: the file ends without a newline (truncated?)")
        finally:
            fold.close()
            lines.close()

    def _blf_messages(self):
        import can

        try:
            reader = self._blf = can.BLFReader(str(self.path))
        except Exception as e:
            self.problems.append(f"not a readable BLF file: {_reason(e)}")
            return
        if reader.file_size and self.size < reader.file_size:
            self.problems.append(f"the file has {self.size} bytes, its header says {reader.file_size}: truncated")
        fold = _FoldLibraryWarnings(self, lambda: self.messages)
        try:
            for msg in reader:
                self.messages += 1
                self.where = self.messages
                yield msg
        except Exception as e:  # a broken object: BLF cannot be resynchronised reliably
            self.problems.append(f"after object {self.messages}, at byte {self.position()}: {_reason(e)}; "
                                 "the rest of the file is not read")
        finally:
            fold.close()
            try:
                reader.file.close()
            except Exception:
                pass

    def skip(self, where: int, reason: str, text: str = "") -> None:
        self.skipped += 1
        if len(self.skipped_listed) < MAX_LISTED:
            self.skipped_listed.append((where, reason, text))

    def status(self) -> dict:
        out = {"file": str(self.path), "bytes": self.size, "messages": self.messages, "skipped_lines": self.skipped}
        if self.skipped_listed:
            out["skipped"] = [{"line": n, "reason": r, "text": t} for n, r, t in self.skipped_listed]
        if self.problems:
            out["problems"] = list(self.problems)
        return out


class _FoldLibraryWarnings(logging.Handler):
    """While a log is read, python-can's own warnings ("Failed to parse message ...", one per
    bad line: 313 KB of them for a random .trc) are not printed: each becomes a skipped line of
    ours, counted and listed with its line number like the lines we skip ourselves."""

    def __init__(self, messages: "LogMessages", where):
        super().__init__(logging.WARNING)
        self.messages, self.where = messages, where
        self.logger = logging.getLogger("can")
        self._propagate = self.logger.propagate
        self.logger.addHandler(self)
        self.logger.propagate = False

    def emit(self, record):
        try:
            text = record.getMessage()
        except Exception:
            text = str(record.msg)
        self.messages.skip(self.where(), f"python-can: {text.split(chr(39))[0].strip()}", text[:120])

    def close(self):
        self.logger.removeHandler(self)
        self.logger.propagate = self._propagate
        super().close()


def _reason(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


class CanLogImuBatches:
    """Iterable of ImuBatch from a CAN log; ``status()`` afterwards (also after a partial read)."""

    REJECTS = ("unknown_ids", "bad_length", "crc_errors", "bad_counter", "foreign_imu", "other_format",
               "bad_payload", "transfer_errors", "orphan_frames")

    def __init__(self, path, can_format: str = "dbc", node_id: int = 0, progress: Optional[bool] = None,
                 reorder_window_frames: int = 1):
        self.messages = LogMessages(path)  # raises ValueError for a missing file / unknown type
        self.can_format = can_format
        self.decoder = make_decoder(can_format, node_id, reorder_window_frames)
        self.progress = progress  # None: only on a terminal
        self.rejected: list = []  # (line, reason, arbitration id)
        self.elapsed_s = 0.0
        self.samples = 0
        self.detected = False

    def __iter__(self):
        t0 = time.perf_counter()
        dec = self.decoder
        feed = dec.feed_message
        c = dec.counters
        msgs = self.messages
        bar = _progress(msgs.size, self.progress, str(msgs.path))
        n = 0
        used = 0
        try:
            for msg in msgs:
                feed(msg)
                if c["frames_used"] == used + 1:
                    used += 1
                elif len(self.rejected) < MAX_LISTED:
                    self._note_reject(msgs.where, msg)
                    used = c["frames_used"]
                n += 1
                if n % BATCH_FRAMES == 0:
                    if bar is not None:
                        bar.update(msgs.position() - bar.n)
                    b = dec.take()
                    if b is not None:
                        self.samples += len(b)
                        yield b
            dec.flush(end_of_stream=True)
            b = dec.take()
            if b is not None:
                self.samples += len(b)
                yield b
        finally:
            if bar is not None:
                bar.update(max(msgs.size - bar.n, 0))
                bar.close()
            self.elapsed_s = time.perf_counter() - t0

    def _note_reject(self, where, msg):
        """The frame was not used: list it if it was rejected (not a duplicate or late one)."""
        c = self.decoder.counters
        now = {k: c[k] for k in self.REJECTS if k in c}
        prev = getattr(self, "_prev", None) or dict.fromkeys(now, 0)
        for k, v in now.items():
            if v != prev.get(k, 0):
                self.rejected.append((where, k, f"{msg.arbitration_id:X}"))
                break
        self._prev = now

    def status(self) -> dict:
        out = self.messages.status()
        dec = self.decoder.status()
        out["format"] = dec.get("format", self.can_format)  # what the log holds ("dbc-fd" for FD frames)
        out["samples"] = self.samples
        out["read_s"] = round(self.elapsed_s, 3)
        out["decoder"] = dec
        if self.rejected:
            out["rejected_frames"] = [{"line": n, "reason": r, "id": i} for n, r, i in self.rejected]
        if self.detected:
            out["format_detected"] = True
        return out

    def damage(self) -> str:
        """What was skipped and why, in one line ("" if the log was read whole and clean)."""
        m = self.messages
        parts = []
        if m.skipped:
            why = list(dict.fromkeys("".join(ch if ch.isprintable() else "?" for ch in r[:60])
                                     for _, r, _ in m.skipped_listed))[:2]
            first = m.skipped_listed[0][0] if m.skipped_listed else "?"
            unit = "lines" if m.suffix in TEXT_SUFFIXES else "objects"
            parts.append(f"{m.skipped} unreadable {unit} skipped (first: {first}; {'; '.join(why)})")
        parts += m.problems
        c = self.decoder.counters
        bad = {k: c[k] for k in self.REJECTS if c.get(k)}
        if bad:
            parts.append("frames not used: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in bad.items()))
        if m.messages and not self.samples:
            parts.append(f"no IMU samples in {m.messages} frames (format {self.can_format})")
        elif not m.messages:
            parts.append("no CAN frames read")
        return "; ".join(parts)


def _progress(total, enabled, desc):
    if enabled is False:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="B", unit_scale=True, desc=Path(desc).name, leave=False,
                disable=None if enabled is None else not enabled, file=sys.stderr)


DETECT_FRAMES = 2000


def detect_format(path, node_id: int = 0) -> Optional[str]:
    """The frame set of a CAN log ("dbc", "dbc-fd" or "dronecan"): each decoder is tried on the
    first DETECT_FRAMES frames and the one that uses most of them wins; None if none uses any."""
    import itertools

    best, best_used = None, 0
    for fmt in ("dbc", "dronecan"):
        msgs = LogMessages(path)
        fold = _FoldLibraryWarnings(msgs, lambda: 0)  # what is wrong is said by the real read
        try:
            dec = make_decoder(fmt, node_id if fmt == "dronecan" or node_id <= 15 else 0)
            for msg in itertools.islice(msgs, DETECT_FRAMES):
                dec.feed_message(msg)
        finally:
            fold.close()
        used = dec.counters.get("frames_used", 0)
        if used > best_used:
            best, best_used = dec.status().get("format", fmt), used
    return best


def read_imu_batches(path, can_format: Optional[str] = "dbc", node_id: int = 0, progress: Optional[bool] = None,
                     reorder_window_frames: int = 1):
    """ImuBatch iterable from a CAN log (see :class:`CanLogImuBatches`); has ``.status()`` and
    ``.damage()``. ``can_format`` None: detected from the log (:func:`detect_format`)."""
    detected = can_format is None
    if detected:
        can_format = detect_format(path, node_id) or "dbc"
    r = CanLogImuBatches(path, can_format, node_id, progress, reorder_window_frames)
    r.detected = detected
    return r


# ---------------------------------------------------------------------------------- writing
def candump_line(timestamp: float, channel: str, arbitration_id: int, data: bytes, is_extended=False, is_fd=False) -> str:
    """One ``candump -L`` line: ``(sssssssss.uuuuuu) CHANNEL ID#DATA`` (FD: ``ID##<flags>DATA``)."""
    sec = int(timestamp)
    usec = int(round((timestamp - sec) * 1e6))
    if usec >= 1000000:
        sec, usec = sec + 1, usec - 1000000
    ident = f"{arbitration_id:08X}" if is_extended else f"{arbitration_id:03X}"
    sep = "##0" if is_fd else "#"
    return f"({sec:010d}.{usec:06d}) {channel} {ident}{sep}{data.hex().upper()}\n"


def write_sim_candump(path, chunk, can_format: str = "dbc", channel: str = "vcan0", node_id: Optional[int] = None,
                      frame_spacing_s: float = 1e-4, speed: float = 1.0) -> int:
    """Write a simulator run (SimChunk) as the ``candump -L`` log candump would have recorded
    from the simulated IMU: time stamps are the sensor time at each sample's end, the frames of
    one sample ``frame_spacing_s`` apart (about one classic frame's bus time at 1 Mbit/s).
    ``speed`` > 1 compresses the log's time stamps (a player then sends the run that much
    faster); the sensor times inside the frames, which the alignment uses, stay as they are.
    Returns the number of frames written."""
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    t = np.asarray(chunk.t, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 100.0
    if abs(rate - round(rate)) < 1e-6 * rate:
        rate = float(round(rate))  # the simulator's 1/rate_hz exactly, as the live endpoint uses
    dt = 1.0 / rate
    enc = FormatEncoder(can_format, node_id or 0)
    per = enc.encode(t, chunk.gyro, chunk.accel, dt)
    ext, fd = enc.extended, enc.fd
    spacing = min(frame_spacing_s, dt / speed / (max(len(p) for p in per) + 1)) if per else frame_spacing_s
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    n = 0
    with open(tmp, "w", newline="\n") as f:
        lines = []
        for k, frames in enumerate(per):
            t_end = (t[k] + 0.5 * dt) / speed
            for j, (fid, data) in enumerate(frames):
                lines.append(candump_line(t_end + j * spacing, channel, fid, data, ext, fd))
            n += len(frames)
            if len(lines) >= 20000:
                f.write("".join(lines))
                lines = []
        f.write("".join(lines))
    os.replace(tmp, path)
    return n
