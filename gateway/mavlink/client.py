"""A small ground-station-side MAVLink client on the gateway's own link layer and dialect.

It is what ``rocketalign demo`` listens with, what the tests and the benchmark talk to the
gateway through, and a starting point for scripts: it keeps the last message of each type,
reassembles chunked STATUSTEXT, and speaks the parameter and command protocols the way
QGroundControl does (retransmitting a command with an increasing ``confirmation``).
"""

from __future__ import annotations

import collections
import time
from typing import Callable, Optional

from . import dialect
from .codec import LinkPolicy, Packer, StreamDecoders, new_counters
from .link import open_link


class StatusTextAssembler:
    """STATUSTEXT as ground stations show it: chunks of one text (``id`` > 0, ``chunk_seq``)
    joined until a chunk shorter than 50 characters ends it. ``add`` returns the finished
    ``(severity, text)`` or None."""

    MAX_OPEN = 32

    def __init__(self):
        self._chunks: dict = {}

    def add(self, m):
        text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
        if not m.id:
            return m.severity, text
        if m.id not in self._chunks and len(self._chunks) >= self.MAX_OPEN:
            self._chunks.pop(next(iter(self._chunks)))  # texts that never end do not pile up
        parts = self._chunks.setdefault(m.id, {})
        parts[m.chunk_seq] = text
        if len(text) < 50:
            del self._chunks[m.id]
            return m.severity, "".join(parts[k] for k in sorted(parts))
        return None


class MavlinkClient:
    def __init__(self, spec: str = "udpin:127.0.0.1:0", system_id: int = 255, component_id: int = 190,
                 signing=None, policy: str = "permissive", target=(1, 1)):
        self.ml = dialect.load()
        self.link = open_link(spec)
        self.packer = Packer(system_id, component_id, signing)
        self.mav = self.packer.mav
        self.counters = new_counters()
        self.policy = LinkPolicy(signing, policy, accept_mavlink1=True)
        self.rejected: dict = {}
        self.streams = StreamDecoders(self.counters, self.policy, None, self.rejected)
        self.last: dict = {}  # message type -> last message
        self.counts: collections.Counter = collections.Counter()
        self.first_seen: dict = {}  # message type -> monotonic time of the first one
        self.statustexts: list = []  # (severity, text)
        self._texts = StatusTextAssembler()
        self.target = tuple(target)
        self.on_message: Optional[Callable] = None  # (msg, monotonic receive time)
        self.t0 = time.monotonic()

    @property
    def address(self) -> str:
        return self.link.address

    # ------------------------------------------------------------------ receiving
    def poll(self, timeout_s: float = 0.0) -> list:
        """Messages received within ``timeout_s`` (returns as soon as some arrived)."""
        self.link.wait(timeout_s)
        now = time.monotonic()
        out = self.streams.read(self.link)
        for m in out:
            self._note(m, now)
        self.link.service(now)
        return out

    def _note(self, m, now):
        name = m.get_type()
        self.last[name] = m
        self.counts[name] += 1
        self.first_seen.setdefault(name, now)
        if name == "STATUSTEXT":
            self._statustext(m)
        if self.on_message is not None:
            self.on_message(m, now)

    def _statustext(self, m):
        done = self._texts.add(m)
        if done is not None:
            self.statustexts.append(done)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.poll(min(0.05, max(end - time.monotonic(), 0.0)))

    def wait_for(self, pred, timeout_s: float, during: Optional[Callable] = None):
        """The first message with ``pred(m)`` true, or None after ``timeout_s``. ``pred`` may
        also be a message type name."""
        if isinstance(pred, str):
            name = pred
            pred = lambda m: m.get_type() == name  # noqa: E731
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.poll(min(0.05, max(end - time.monotonic(), 0.0))):
                if pred(m):
                    return m
            if during is not None:
                during()
        return None

    # ------------------------------------------------------------------ sending
    def send(self, msg) -> None:
        self.link.send(self.packer.pack(msg))

    def send_raw(self, data: bytes) -> None:
        self.link.send(data)

    def heartbeat(self) -> None:
        ml = self.ml
        self.send(self.mav.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE))

    def command_long(self, command: int, params=(0, 0, 0, 0, 0, 0, 0), timeout_s: float = 3.0, retries: int = 3):
        """Send a command until its COMMAND_ACK arrives; returns the ACK (or None)."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(retries):
            self.send(self.mav.command_long_encode(self.target[0], self.target[1], command, confirmation, *p))
            ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s / retries)
            if ack is not None:
                return ack
        return None

    def request_message(self, msg_id: int, timeout_s: float = 3.0):
        """MAV_CMD_REQUEST_MESSAGE; returns (ack, the message or None)."""
        name = dialect.message_name(msg_id)
        ack, got = self.command_reply(self.ml.MAV_CMD_REQUEST_MESSAGE, (msg_id,), name, timeout_s)
        return ack, got

    def command_reply(self, command: int, params, reply: str, timeout_s: float = 3.0):
        """A command whose answer is a message following its ACK: (ack, message or None)."""
        n0 = self.counts[reply]
        ack = self.command_long(command, params, timeout_s)
        if ack is None or ack.result != self.ml.MAV_RESULT_ACCEPTED:
            return ack, None
        if self.counts[reply] > n0:  # came in the same datagram as the ACK
            return ack, self.last[reply]
        return ack, self.wait_for(reply, timeout_s)

    def param_list(self, timeout_s: float = 5.0) -> dict:
        self.send(self.mav.param_request_list_encode(self.target[0], self.target[1]))
        values, count = {}, None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and (count is None or len(values) < count):
            for m in self.poll(0.05):
                if m.get_type() == "PARAM_VALUE":
                    values[m.param_id] = m.param_value
                    count = m.param_count
        return values

    def param_set(self, name: str, value: float, timeout_s: float = 3.0):
        self.send(self.mav.param_set_encode(self.target[0], self.target[1], name.encode(), float(value),
                                            self.ml.MAV_PARAM_TYPE_REAL32))
        return self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout_s)

    def param_read(self, name: str, timeout_s: float = 3.0):
        self.send(self.mav.param_request_read_encode(self.target[0], self.target[1], name.encode(), -1))
        return self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout_s)

    def close(self) -> None:
        self.link.close()
