"""Framing, policy and packing on top of pymavlink's generated parser.

:class:`FrameDecoder` turns the bytes of one stream (one peer, one connection) into accepted
messages with ``MAVLink.parse_buffer``-style parsing, and makes pymavlink's parser robust
against hostile input:

* after a bad frame (checksum, length, flags) it rescans from the byte after the bad frame's
  start marker, so a corrupted length byte cannot swallow the good frames behind it;
* pymavlink returns an unknown message id *before* checking its checksum, so an "unknown id"
  may be noise hiding good frames: its bytes are rescanned, and it is counted as a frame of
  another dialect only when a frame (or the end of the data) follows it. Unknown ids are never
  delivered (with signing required they would otherwise be the one unverified way in);
* on datagram links the bytes left at the end of a datagram are a truncated frame: they are
  rescanned and dropped, never glued to the next datagram;
* MAVLink 1 frames are rejected unless the link allows them (never when signing is required);
* signatures are checked by :mod:`signing` according to the link's policy.

An IMU link may pass ``fast_imu``: plain HIGHRES_IMU frames (MAVLink 2, no incompatibility
flags, so unsigned, on a link that does not require signing; a known payload length; the right
CRC) at the start of the bytes are then checked and decoded in C (``_highres_imu.c``) straight
into the IMU's rows, without building a pymavlink message: at kHz rates the message objects,
and the Python per frame, cost more than the rest of the path.
Everything else (a bad CRC, a truncated or signed frame, other messages, the bytes after the
first one that is not plain) goes through the general parser above, so every rule for hostile
input is written once.

Every outcome is counted in a counters dict shared by all streams of a link. Everything that
parsed as a frame, accepted or not, goes to the ``tap`` (the tlog).
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

from . import dialect
from ._highres_imu import frame_v2 as _frame_v2

from fastcrc.crc16 import mcrf4xx as _mcrf4xx  # pymavlink's own CRC backend (a dependency of ours)

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
_MAGICS = (MAGIC_V1, MAGIC_V2)
_MAGIC_RE = re.compile(rb"[\xfd\xfe]")

DECODER_COUNTERS = (
    "frames", "accepted", "bad_bytes", "crc_errors", "truncated", "unknown_ids", "mavlink1",
    "signing_rejected", "unsigned", "bad_signature", "replayed", "unsaved", "signed_unverified", "over_budget",
)


def new_counters() -> dict:
    return {k: 0 for k in DECODER_COUNTERS}


@dataclass
class LinkPolicy:
    """What one link accepts."""

    signing: Optional[object] = None  # a signing.Signing, or None: no verification
    mode: str = "permissive"  # "required" | "permissive" (only meaningful with a key)
    accept_mavlink1: bool = False

    @property
    def required(self) -> bool:
        return self.signing is not None and self.mode == "required"


class FrameDecoder:
    """One stream's parser. ``feed(data, datagram=True)`` returns the accepted messages."""

    def __init__(self, counters: dict, policy: Optional[LinkPolicy] = None, tap: Optional[Callable] = None,
                 rejected_types: Optional[dict] = None, fast_imu: Optional[Callable] = None):
        self.ml = dialect.load()
        self.mav = dialect.new_mavlink()
        self.counters = counters
        self.policy = policy or LinkPolicy()
        self.tap = tap
        self.rejected_types = rejected_types if rejected_types is not None else {}
        self._resync = False  # inside a run of garbage after a bad frame
        self._bad_cls = self.ml.MAVLink_bad_data
        self._unknown_cls = self.ml.MAVLink_unknown
        self._reset_len = self.ml.HEADER_LEN_V1 + 2
        self._budget = 0
        # fast_imu: the HIGHRES_IMU rows in C (_highres_imu.HighresImuRows) that check and take
        # the plain frames at the start of the bytes
        self.fast_imu = fast_imu

    def _fast(self, data) -> int:
        """Check and hand over the plain HIGHRES_IMU frames at the start of ``data``; returns the
        offset of the first byte that is not one (the general parser takes it from there)."""
        if self.policy.required:
            return 0  # unsigned frames are rejected there, with their counts
        return self.fast_imu.scan(data, 0, self.counters, self.tap)

    def _rewind(self, frame: bytes) -> None:
        """Continue parsing at the byte after the bad frame's start marker."""
        if self._budget <= 0:
            # a flood of false starts (e.g. all 0xFD): skip whole claimed frames, as pymavlink
            # does, so the work per byte stays bounded
            self.counters["bad_bytes"] += len(frame)
            return
        self._budget -= 1
        mav = self.mav
        rest = bytes(frame[1:]) + bytes(mav.buf[mav.buf_index:])
        mav.buf = bytearray(rest)
        mav.buf_index = 0
        mav.expected_length = self._reset_len
        self.counters["bad_bytes"] += 1

    def feed(self, data: bytes, datagram: bool = True) -> list:
        out = []
        mav = self.mav
        if self.fast_imu is not None and mav.buf_index >= len(mav.buf):
            o = self._fast(data)
            if o:
                self._resync = False
                if o == len(data):
                    if mav.buf:
                        self._clear()
                    return out
                data = data[o:]
        self._budget = 32 + len(data) // 16
        if datagram:
            self._resync = False  # a datagram stands alone: its first bad frame counts
        mav.buf.extend(data)
        self._drain(out)
        if datagram and mav.buf_len():
            # the datagram ended inside a frame: it was truncated. Drop its start marker and
            # rescan the rest (a spurious marker may hide whole frames behind it)
            self.counters["truncated"] += 1
            while mav.buf_len():
                mav.buf_index += 1
                mav.expected_length = self._reset_len
                self.counters["bad_bytes"] += 1
                self._drain(out)
            self._clear()
        return out

    def _drain(self, out) -> None:
        mav = self.mav
        while True:
            # skip bytes that cannot start a frame at C speed (pymavlink does it byte by byte)
            i = mav.buf_index
            if i < len(mav.buf) and mav.buf[i] not in _MAGICS:
                m = _MAGIC_RE.search(mav.buf, i)
                j = m.start() if m else len(mav.buf)
                self.counters["bad_bytes"] += j - i
                mav.buf_index = j
            m = mav.parse_char(b"")
            if m is None:
                return
            self._classify(m, out)

    def _clear(self):
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = self._reset_len

    def _classify(self, m, out):
        c = self.counters
        cls = type(m)
        if cls is self._bad_cls:
            data = m.data
            if m.reason == "Bad prefix":
                c["bad_bytes"] += len(data)
                return
            if not self._resync:  # count the corrupted frame, not every false start after it
                c["crc_errors"] += 1
                self._resync = True
            self._rewind(data)
            return
        buf = m._msgbuf
        if cls is self._unknown_cls:
            # pymavlink did not check its CRC, so it may be noise that looked like a header and
            # now hides good frames: rescan its bytes either way. It counts as a frame of another
            # dialect when a frame (or the end of the data) follows it.
            mav = self.mav
            nxt = mav.buf[mav.buf_index] if mav.buf_len() else None
            if nxt in (None, MAGIC_V1, MAGIC_V2):
                c["frames"] += 1
                c["unknown_ids"] += 1
                if self.tap is not None:
                    self.tap(buf)
                self.counters["bad_bytes"] -= 1  # (the rewind below counts its marker as bad)
            elif not self._resync:
                c["crc_errors"] += 1  # a header no frame follows: a bad frame like any other
            self._resync = True  # its payload may hold false starts: do not count them as CRC errors
            self._rewind(buf)
            return
        self._resync = False
        c["frames"] += 1
        if self.tap is not None:
            self.tap(buf)
        pol = self.policy
        if buf[0] == MAGIC_V1:
            if pol.required or not pol.accept_mavlink1:
                c["mavlink1"] += 1
                self._reject(m, "unsigned" if pol.required else None)
                return
        elif pol.signing is not None:
            hdr = m._header
            if hdr.incompat_flags & IFLAG_SIGNED:
                reason = pol.signing.verify(buf, hdr.srcSystem, hdr.srcComponent)
                if reason is not None:
                    c[reason] += 1
                    self._reject(m, reason)
                    return
                m._signed = True
            elif pol.mode == "required":
                c["unsigned"] += 1
                self._reject(m, "unsigned")
                return
        elif m._header.incompat_flags & IFLAG_SIGNED:
            c["signed_unverified"] += 1
        c["accepted"] += 1
        out.append(m)

    def _reject(self, m, reason):
        if reason is not None:
            self.counters["signing_rejected"] += 1
        name = m.get_type()
        self.rejected_types[name] = self.rejected_types.get(name, 0) + 1


class StreamDecoders:
    """A FrameDecoder per stream of a link (peer, connection), all counting into one dict.

    On datagram links every datagram stands alone (no parser state is carried from one to the
    next), so all of them share one decoder: a flood from many source addresses costs no memory
    per address. A stream whose bytes held an accepted frame is admitted by the link
    (:meth:`Link.admit`: a udpin link then sends to it)."""

    def __init__(self, counters: Optional[dict] = None, policy: Optional[LinkPolicy] = None,
                 tap: Optional[Callable] = None, rejected_types: Optional[dict] = None,
                 fast_imu: Optional[Callable] = None):
        self.counters = counters if counters is not None else new_counters()
        self.fast_imu = fast_imu
        self.policy = policy or LinkPolicy()
        self.tap = tap
        self.rejected_types = rejected_types if rejected_types is not None else {}
        self._decoders: dict = {}

    def set_tap(self, tap) -> None:
        self.tap = tap
        for d in self._decoders.values():
            d.tap = tap

    def feed(self, sid, data: bytes, datagram: bool) -> list:
        key = None if datagram else sid
        dec = self._decoders.get(key)
        if dec is None:
            dec = self._decoders[key] = FrameDecoder(self.counters, self.policy, self.tap, self.rejected_types,
                                                     self.fast_imu)
        return dec.feed(data, datagram)

    def recv(self, link) -> list:
        """The link's chunks ``[(sid, bytes)]`` now, not yet decoded; streams that ended are forgotten."""
        chunks = link.recv()
        self._forget_closed(link)
        return chunks

    def _forget_closed(self, link) -> None:
        for sid in link.drain_closed():
            if sid is not None:
                self._decoders.pop(sid, None)

    def feed_from(self, link, sid, data: bytes) -> list:
        """:meth:`feed` one chunk of ``link``; its stream is admitted (:meth:`Link.admit`) when
        the bytes held an accepted frame (the fast HIGHRES_IMU path counts as accepted too)."""
        before = self.counters["accepted"]
        msgs = self.feed(sid, data, link.datagram)
        if self.counters["accepted"] > before:
            link.admit(sid)
        return msgs

    def recv_imu(self, link, sid) -> list:
        """:meth:`recv`, the IMU stream ``sid``'s plain datagrams at the start of the read taken
        on the way (:meth:`Link.recv_imu`, under :meth:`feed_plain`'s conditions): what is left,
        in order, for :meth:`feed_plain` and :meth:`feed_from`."""
        dec = self._fast_decoder(link)
        if dec is None:
            return self.recv(link)
        chunks, taken = link.recv_imu(dec.fast_imu, sid, self.counters, dec.tap)
        if taken:
            self._took_plain(dec, link, sid)
        self._forget_closed(link)
        return chunks

    def _fast_decoder(self, link):
        """The datagram decoder whose plain HIGHRES_IMU frames may be taken by the fast path
        (none: a stream link, no fast path, bytes held in the parser, signing required: unsigned
        frames are rejected by the general parser, with their counts)."""
        if self.fast_imu is None or not link.datagram or self.policy.required:
            return None
        dec = self._decoders.get(None)
        if dec is None or dec.fast_imu is None or dec.mav.buf_index < len(dec.mav.buf):
            return None
        return dec

    def feed_plain(self, link, chunks: list, i: int, sid) -> int:
        """The fast path over a run of datagrams: from ``chunks[i]``, the consecutive datagrams
        of stream ``sid`` that each hold exactly one plain HIGHRES_IMU frame
        (:meth:`FrameDecoder._fast`), decoded in one loop; ``sid`` admitted once for them. The
        index of the first chunk not taken: the caller feeds it through :meth:`feed_from` (the
        general path, with every rule for hostile input), so the order of the chunks is kept.
        At kHz rates the per-datagram layers of :meth:`feed_from` cost more than the frame."""
        dec = self._fast_decoder(link)
        if dec is None:
            return i
        end = dec.fast_imu.scan_datagrams(chunks, i, sid, self.counters, dec.tap)
        if end > i:
            self._took_plain(dec, link, sid)
        return end

    @staticmethod
    def _took_plain(dec, link, sid) -> None:
        # the fast path accepted frames of ``sid``: as the general path would, it ends the
        # decoder's run of garbage and admits the stream
        dec._resync = False
        link.admit(sid)

    def read(self, link) -> list:
        """Everything the link has now, decoded; streams that sent a valid frame admitted."""
        out = []
        for sid, data in self.recv(link):
            out.extend(self.feed_from(link, sid, data))
        return out


_SIGN_TAIL = struct.Struct("<BQ")


_CRC_EXTRA_BYTE = [bytes([x]) for x in range(256)]


def _checksum(body, crc_extra: int) -> int:
    """MAVLink's checksum of a frame's ``body`` (the bytes after the start byte, up to the end
    of the payload) with the message's CRC_EXTRA: what the frame carries after the payload."""
    return _mcrf4xx(_CRC_EXTRA_BYTE[crc_extra], _mcrf4xx(body, 0xFFFF))


def frame_crc_ok(frame) -> Optional[bool]:
    """Whether a whole frame's checksum holds (MAVLink 1 or 2, with the dialect's CRC_EXTRA of
    its message id); None for a message id the dialect does not know. For finding frames in
    stored bytes (a tlog after damage), not for a link: a link's frames go through the decoder."""
    n = len(frame)
    if n >= 10 and frame[0] == MAGIC_V2:
        end, mid = 10 + frame[1], frame[7] | frame[8] << 8 | frame[9] << 16
    elif n >= 6 and frame[0] == MAGIC_V1:
        end, mid = 6 + frame[1], frame[5]
    else:
        return False
    if end + 2 > n:
        return False
    cls = dialect.load().mavlink_map.get(mid)
    if cls is None:
        return None
    return _checksum(memoryview(frame)[1:end], cls.crc_extra) == (frame[end] | frame[end + 1] << 8)


class Payload(NamedTuple):
    """A message given as its packed payload: what a periodic output at 50 Hz builds instead of
    a pymavlink message object (whose construction and ``pack`` cost more than the rest of the
    output). :meth:`pack` frames it exactly as the message's own ``pack(mav)`` does, byte for
    byte: MAVLink 2, trailing zero bytes of the payload cut, ``mav``'s sequence number and ids,
    and signed with ``mav``'s signing state when it signs (advancing its timestamp by one)."""

    cls: type  # the dialect's message class (id, crc_extra, unpacker, msgname)
    payload: bytes

    @classmethod
    def of(cls, msg_class, *values) -> "Payload":
        """The payload of ``msg_class`` from its field values in wire order (arrays flattened)."""
        return cls(msg_class, msg_class.unpacker.pack(*values))

    def get_type(self) -> str:
        return self.cls.msgname

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        if force_mavlink1:
            raise ValueError("a Payload is framed as MAVLink 2 only")
        sign = mav.signing.sign_outgoing
        cls = self.cls
        # header, trailing zeros cut, checksum: one C call (_highres_imu.c, the same CRC as the reader's)
        buf = _frame_v2(self.payload, cls.id, cls.crc_extra, mav.seq, mav.srcSystem, mav.srcComponent,
                        IFLAG_SIGNED if sign else 0)
        if sign:
            sg = mav.signing
            buf += _SIGN_TAIL.pack(sg.link_id, sg.timestamp)[:7]
            buf += hashlib.sha256(sg.secret_key + buf).digest()[:6]
            sg.timestamp += 1
        return buf


class Packer:
    """Packs messages of our system/component with a running sequence number (and signs them)."""

    def __init__(self, system_id: int, component_id: int, signing=None):
        self.ml = dialect.load()
        self.mav = dialect.new_mavlink(system_id, component_id)
        self.signing = signing
        if signing is not None:
            signing.setup_outgoing(self.mav)
        self.packed = 0

    def pack(self, msg) -> bytes:
        mav = self.mav
        if self.signing is not None:
            self.signing.before_pack(mav)
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        if self.signing is not None:
            self.signing.after_pack(mav)
        self.packed += 1
        return bytes(buf)
