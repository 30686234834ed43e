"""Messages of a tlog decoded with our dialect, and their text, CSV and JSON forms.

What pymavlink's ``mavlogdump.py`` does for a tlog, but with the rocketalign dialect, so that
ROCKETALIGN_* messages come out by name with their fields instead of as UNKNOWN_501xx; the
options and output formats follow mavlogdump's (``--types`` with wildcards, ``--nottypes``,
``--condition`` evaluated by pymavlink's own ``mavutil.evaluate_condition`` over the latest
message of each type, CSV columns ``TYPE.field``, JSON lines ``{"meta": ..., "data": ...}``).

Differences, on purpose: a CSV array field is one column per element (``TYPE.field[i]``) rather
than a Python list in one cell, and JSON is strict (NaN and inf are ``null``), so that any CSV
or JSON reader takes the output as it is.
"""

from __future__ import annotations

import fnmatch
import time
from typing import Iterable, Iterator, Optional

from ...durable import json_safe
from ..mavlink import dialect
from ..mavlink.codec import FrameDecoder, LinkPolicy, new_counters
from .tlog import iter_frames


class TlogMessages:
    """Iterable of ``(time_s, message)`` of a tlog (time: the record's wall-clock stamp).

    Every record is one whole frame and is decoded on its own with the gateway's decoder; what
    is not a good frame of the dialect (damage, bad CRC, an unknown id) is counted, not shown:
    ``counters`` (records, resyncs, truncated_end) and ``decoder`` (crc_errors, unknown_ids ...).
    """

    def __init__(self, path):
        self.path = path
        self.counters: dict = {}
        self.decoder = new_counters()

    def __iter__(self) -> Iterator[tuple]:
        dec = FrameDecoder(self.decoder, LinkPolicy(None, "permissive", accept_mavlink1=True))
        for t, frame in iter_frames(self.path, self.counters):
            for m in dec.feed(frame, datagram=True):
                yield t, m

    def damage(self) -> dict:
        """Non-zero counts of what could not be shown."""
        keys = ("resyncs", "truncated_end", "crc_errors", "truncated", "bad_bytes", "unknown_ids")
        both = {**self.counters, **self.decoder}
        return {k: both[k] for k in keys if both.get(k)}


def type_patterns(text: Optional[str]) -> Optional[list]:
    """``"ATTITUDE*,ROCKETALIGN_*"`` -> upper-case patterns (None: no filter)."""
    if not text:
        return None
    return [p.strip().upper() for p in text.split(",") if p.strip()]


def matches(name: str, patterns: Optional[list]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def dialect_types(patterns: Iterable[str]) -> list:
    """Message names of the dialect matched by the patterns, in the order the patterns name them."""
    names = sorted(cls.msgname for cls in dialect.load().mavlink_map.values())
    out = []
    for p in patterns:
        hit = [n for n in names if fnmatch.fnmatchcase(n, p)]
        if not hit:
            raise ValueError(f"no message type {p!r} in the dialect")
        out.extend(n for n in hit if n not in out)
    return out


class MessageFilter:
    """mavlogdump's selection: types, not-types, source system/component, condition."""

    def __init__(self, types=None, nottypes=None, condition=None, source_system=None, source_component=None):
        self.types = type_patterns(types)
        self.nottypes = type_patterns(nottypes)
        self.condition = condition or None
        self.source_system = source_system
        self.source_component = source_component
        self.latest: dict = {}  # type -> latest message, what the condition sees (as mavlogdump's)

    def __call__(self, m) -> bool:
        name = m.get_type()
        self.latest[name] = m
        if self.types is not None and not matches(name, self.types):
            return False
        if self.nottypes is not None and matches(name, self.nottypes):
            return False
        if self.source_system is not None and m.get_srcSystem() != self.source_system:
            return False
        if self.source_component is not None and m.get_srcComponent() != self.source_component:
            return False
        if self.condition is not None:
            from pymavlink import mavutil

            return bool(mavutil.evaluate_condition(self.condition, self.latest))
        return True


def _plain(v):
    """A field's value JSON-safe: a char array as text, NaN/inf as null (:func:`json_safe`)."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace").rstrip("\x00")
    return json_safe(v)


def message_data(m) -> dict:
    """Fields of a message in declaration order, JSON-safe."""
    return {f: _plain(getattr(m, f)) for f in m.get_fieldnames()}


def text_line(t: float, m, show_source: bool = False) -> str:
    """mavlogdump's standard line: local time to 1/100 s, then pymavlink's own str(message)."""
    s = "%s.%02u: %s" % (time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)), int(t * 100.0) % 100, m)
    if show_source:
        s += " srcSystem=%u srcComponent=%u" % (m.get_srcSystem(), m.get_srcComponent())
    return s


def json_record(t: float, m, show_source: bool = False) -> dict:
    meta = {"type": m.get_type(), "timestamp": t}
    if show_source:
        meta["srcSystem"] = m.get_srcSystem()
        meta["srcComponent"] = m.get_srcComponent()
    return {"meta": meta, "data": message_data(m)}


def _array_lengths(cls) -> dict:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    # char arrays are strings: one column
    return {f: (0 if types.get(f) == "char" else lengths.get(f, 0)) for f in cls.fieldnames}


class CsvColumns:
    """CSV columns of a set of message types: ``timestamp``, then ``TYPE.field`` (``[i]`` per
    array element); a row fills the columns of its own type and leaves the others empty."""

    def __init__(self, types: list):
        ml = dialect.load()
        self.header = ["timestamp"]
        self._cols: dict = {}  # type -> (first column, [(field, n)])
        for name in types:
            cls = getattr(ml, f"MAVLink_{name.lower()}_message")
            fields = list(_array_lengths(cls).items())
            self._cols[name] = (len(self.header), fields)
            for f, n in fields:
                self.header.extend([f"{name}.{f}[{i}]" for i in range(n)] if n else [f"{name}.{f}"])

    def row(self, t: float, m) -> Optional[list]:
        spec = self._cols.get(m.get_type())
        if spec is None:
            return None
        start, fields = spec
        out = [""] * len(self.header)
        out[0] = f"{t:.8f}"
        k = start
        for f, n in fields:
            v = _plain(getattr(m, f))
            vals = list(v) if n else [v]
            for x in vals:
                out[k] = "" if x is None else str(x)
                k += 1
        return out
