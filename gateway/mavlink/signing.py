"""MAVLink 2 message signing: keys, verification, replay protection that survives restarts.

* Key: SHA-256 of a passphrase (as MAVProxy's ``signing setup`` and QGroundControl derive it),
  or a key file holding the 32-byte secret (raw, or as 64 hex digits).
* Outgoing frames are signed; the 48-bit timestamp (10 µs units since 2015-01-01) follows the
  wall clock and never goes back, also across restarts and a clock set back.
* Incoming frames are verified here rather than by pymavlink, for two reasons: pymavlink records
  a stream's timestamp *before* it checks the signature (so one forged frame with a far-future
  timestamp locks the real sender out), and it lets unknown message ids through unverified.
  Per link the policy is ``required`` (unsigned and wrongly signed frames are rejected) or
  ``permissive`` (unsigned frames accepted, signed ones must verify).
* The last timestamp of every incoming stream (link id, system, component) and our own outgoing
  timestamp are persisted atomically (fsync, rename), so a frame recorded before a restart cannot
  be replayed after it. A signed command (:data:`COMMAND_MESSAGES`: parameter protocol,
  COMMAND_LONG/INT, TIMESYNC) is persisted *before* it is delivered, so even a kill -9 right after
  it was acted on cannot make it acceptable again; if that save fails the command is rejected
  ("unsaved"), never acted on unprotected. Everything else is saved every few seconds.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import time
from pathlib import Path
from typing import Optional

from ...durable import atomic_write

EPOCH_2015 = 1420070400  # 2015-01-01T00:00:00Z
TS_PER_S = 100_000  # signing timestamp unit: 10 µs
NEW_STREAM_WINDOW = 60 * TS_PER_S  # a new stream may lag our clock by at most a minute (as pymavlink)
SAVE_INTERVAL_S = 2.0
POLICIES = ("required", "permissive")
_TS = struct.Struct("<IH")
#: messages a ground station commands with: their stream timestamp is on disk before they are
#: acted on (state-changing or not: a replayed request still makes us answer)
COMMAND_MESSAGES = ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET", "COMMAND_INT", "COMMAND_LONG",
                    "TIMESYNC", "SET_MODE", "PARAM_EXT_SET", "PARAM_EXT_REQUEST_READ", "PARAM_EXT_REQUEST_LIST")


def command_message_ids() -> frozenset:
    from . import dialect

    ml = dialect.load()
    return frozenset(getattr(ml, f"MAVLINK_MSG_ID_{n}") for n in COMMAND_MESSAGES if hasattr(ml, f"MAVLINK_MSG_ID_{n}"))


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte secret MAVProxy and QGroundControl derive from a passphrase."""
    if not passphrase:
        raise ValueError("empty signing passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def secret_file_warning(path) -> str:
    """A warning if a file holding a signing secret can be read by others ("" if not)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return ""
    if mode & 0o077:
        return (f"{path} is readable by others (mode {mode & 0o777:04o}): anyone who can read it can command "
                f"this vehicle; chmod 600 {path}")
    return ""


def read_passphrase_file(path) -> bytes:
    text = Path(path).read_text(encoding="utf-8").splitlines()
    if not text or not text[0]:
        raise ValueError(f"{path}: the first line must hold the signing passphrase")
    return passphrase_key(text[0])


def read_key_file(path) -> bytes:
    """A key file: 32 raw bytes, or 64 hex digits (whitespace ignored)."""
    data = Path(path).read_bytes()
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise ValueError(f"{path}: a signing key file holds 32 raw bytes or 64 hex digits")
    return key


def now_timestamp() -> int:
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * TS_PER_S)


def default_state_path(key: bytes) -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "rocketalign" / f"signing-{key_id(key)}.json"


def key_id(key: bytes) -> str:
    """A public name for a key (never the key): the first 8 hex digits of SHA-256(key)."""
    return hashlib.sha256(key).hexdigest()[:8]


class Signing:
    """Signing state of one gateway (one key, one outgoing link id, shared stream table)."""

    def __init__(self, key: bytes, state_path=None, link_id: int = 0):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self.key = bytes(key)
        self.link_id = int(link_id) & 0xFF
        self.state_path = Path(state_path) if state_path else default_state_path(self.key)
        self.timestamp = now_timestamp()
        self.streams: dict = {}  # (link_id, sysid, compid) -> last accepted timestamp
        self._dirty = False
        self._saved_at = 0.0
        self.counters = {"signed_out": 0, "verified": 0, "bad_signature": 0, "replayed": 0, "stale_stream": 0,
                         "state_saves": 0, "state_save_errors": 0, "unsaved": 0}
        self.command_ids = command_message_ids()
        self.warnings: list = []  # for the owner to say at start (a secret readable by others)
        self._load()

    # ------------------------------------------------------------------ persistence
    def _load(self):
        try:
            d = json.loads(self.state_path.read_text())
        except (OSError, ValueError):
            return
        if d.get("key_id") != key_id(self.key):
            return
        saved = int(d.get("timestamp", 0))
        # frames may have gone out after the last save: step past anything they could have used
        margin = int((2 * SAVE_INTERVAL_S + 1) * TS_PER_S)
        self.timestamp = max(self.timestamp, saved + margin)
        for k, v in d.get("streams", {}).items():
            try:
                link, sysid, comp = (int(x) for x in k.split("/"))
                self.streams[(link, sysid, comp)] = int(v)
            except ValueError:
                continue

    def save(self, force: bool = False) -> bool:
        """Write the state (at most every SAVE_INTERVAL_S unless forced); False if that failed."""
        now = time.monotonic()
        if not force and (not self._dirty or now - self._saved_at < SAVE_INTERVAL_S):
            return True
        d = {"key_id": key_id(self.key), "timestamp": self.timestamp,
             "streams": {f"{a}/{b}/{c}": v for (a, b, c), v in self.streams.items()}}
        try:
            self.state_path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.state_path, json.dumps(d).encode(), 0o600)  # private: who talks to us
            self.counters["state_saves"] += 1
            ok = True
        except OSError:
            self.counters["state_save_errors"] += 1
            ok = False
        self._dirty = not ok
        self._saved_at = now
        return ok

    # ------------------------------------------------------------------ outgoing
    def setup_outgoing(self, mav) -> None:
        """Make a pymavlink MAVLink object sign what it packs."""
        mav.signing.secret_key = self.key
        mav.signing.link_id = self.link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = self.timestamp

    def before_pack(self, mav) -> None:
        # follow the wall clock (a receiver that meets us as a new stream compares with its own
        # clock) but never step back
        ts = max(mav.signing.timestamp, self.timestamp + 1, now_timestamp())
        mav.signing.timestamp = ts

    def after_pack(self, mav) -> None:
        self.timestamp = mav.signing.timestamp  # pymavlink advanced it by one
        self.counters["signed_out"] += 1
        self._dirty = True

    # ------------------------------------------------------------------ incoming
    def verify(self, buf, src_system: int, src_component: int) -> Optional[str]:
        """Check a signed frame's signature and timestamp. None if good, else the reason."""
        if len(buf) < 13 + 12:
            return "bad_signature"
        link_id = buf[-13]
        lo, hi = _TS.unpack_from(buf, len(buf) - 12)
        ts = lo | (hi << 32)
        sig = hashlib.sha256(self.key + bytes(buf[:-6])).digest()[:6]
        if sig != bytes(buf[-6:]):
            self.counters["bad_signature"] += 1
            return "bad_signature"
        key = (link_id, src_system, src_component)
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                self.counters["replayed"] += 1
                return "replayed"
        elif ts + NEW_STREAM_WINDOW < self.timestamp:
            self.counters["stale_stream"] += 1
            return "replayed"
        self.streams[key] = ts
        self.timestamp = max(self.timestamp, ts)
        self.counters["verified"] += 1
        self._dirty = True
        if buf[0] == 0xFD and (buf[7] | (buf[8] << 8) | (buf[9] << 16)) in self.command_ids:
            # a command: its timestamp must be on disk before anyone acts on it
            if not self.save(force=True):
                self.counters["unsaved"] += 1
                return "unsaved"
        return None

    def status(self) -> dict:
        return {"key_id": key_id(self.key), "link_id": self.link_id, "timestamp": self.timestamp,
                "streams": len(self.streams), "state_file": str(self.state_path), **self.counters}


def signing_from_settings(settings, passphrase_file=None, key_file=None) -> Optional[Signing]:
    """The gateway's Signing from [gateway] settings and command-line overrides (None: off)."""
    pf = passphrase_file or getattr(settings, "signing_passphrase_file", "")
    kf = key_file or getattr(settings, "signing_key_file", "")
    if pf and kf:
        raise ValueError("give a signing passphrase file or a key file, not both")
    if not pf and not kf:
        return None
    key = read_passphrase_file(pf) if pf else read_key_file(kf)
    s = Signing(key, getattr(settings, "signing_state_file", "") or None, getattr(settings, "signing_link_id", 0))
    s.warnings = [w for w in (secret_file_warning(pf or kf),) if w]
    if not s.save(force=True):  # replay protection that cannot be persisted is no protection
        raise ValueError(f"signing state {s.state_path} cannot be written (gateway signing_state_file)")
    return s
