"""MAVLink 2 signing: key derivation, verification, policies, replay protection across restarts.

A signed command's stream timestamp is on disk before the command is delivered; telemetry
is saved lazily; a command whose protection cannot be saved is rejected, not acted on."""

import hashlib
import json
import struct

import pytest

from rocketalign.gateway.mavlink import dialect, signing as sg
from rocketalign.gateway.mavlink.codec import FrameDecoder, LinkPolicy, Packer, StreamDecoders, new_counters

ml = dialect.load()
KEY = sg.passphrase_key("correct horse battery staple")


def command(packer, cmd=ml.MAV_CMD_PREFLIGHT_CALIBRATION):
    return packer.pack(packer.mav.command_long_encode(1, 1, cmd, 0, 1, 0, 0, 0, 0, 0, 0))


def test_key_from_passphrase_is_sha256_as_mavproxy_and_qgc(tmp_path):
    assert KEY == hashlib.sha256(b"correct horse battery staple").digest()
    p = tmp_path / "pass.txt"
    p.write_text("correct horse battery staple\n")
    assert sg.read_passphrase_file(p) == KEY
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    hexf = tmp_path / "k.hex"
    hexf.write_text(KEY.hex() + "\n")
    assert sg.read_key_file(raw) == sg.read_key_file(hexf) == KEY
    (tmp_path / "bad").write_text("nope")
    with pytest.raises(ValueError):
        sg.read_key_file(tmp_path / "bad")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError):
        sg.read_passphrase_file(tmp_path / "empty")


def test_interoperates_with_pymavlink_signing(tmp_path):
    ours = sg.Signing(KEY, tmp_path / "s.json")
    # pymavlink (MAVProxy's and mavutil's implementation) signs, we verify
    theirs = ml.MAVLink(None, 255, 190)
    theirs.signing.secret_key = KEY
    theirs.signing.sign_outgoing = True
    theirs.signing.timestamp = sg.now_timestamp()
    buf = bytes(theirs.command_long_encode(1, 1, 241, 0, 1, 0, 0, 0, 0, 0, 0).pack(theirs))
    c = new_counters()
    out = FrameDecoder(c, LinkPolicy(ours, "required")).feed(buf)
    assert len(out) == 1 and out[0]._signed and c["accepted"] == 1
    # we sign, pymavlink verifies
    pk = Packer(1, 1, sg.Signing(KEY, tmp_path / "t.json"))
    rx = ml.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = 0
    m = rx.parse_buffer(pk.pack(pk.mav.heartbeat_encode(9, 0, 0, 0, 3)))[0]
    assert m.get_type() == "HEARTBEAT" and m._signed


def test_policies_and_rejections(tmp_path):
    s = sg.Signing(KEY, tmp_path / "s.json")
    signed = Packer(255, 190, sg.Signing(KEY, tmp_path / "gcs.json"))
    wrong = Packer(255, 191, sg.Signing(sg.passphrase_key("wrong"), tmp_path / "w.json"))
    plain = Packer(255, 192)
    c, rejected = new_counters(), {}
    req = FrameDecoder(c, LinkPolicy(s, "required"), rejected_types=rejected)
    assert len(req.feed(command(signed))) == 1
    assert req.feed(command(plain)) == [] and c["unsigned"] == 1
    assert req.feed(command(wrong)) == [] and c["bad_signature"] == 1
    assert rejected == {"COMMAND_LONG": 2} and c["signing_rejected"] == 2
    v1 = bytes(plain.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(plain.mav, force_mavlink1=True))
    assert req.feed(v1) == [] and c["mavlink1"] == 1  # MAVLink 1 cannot be signed
    # unknown ids: pymavlink would hand them over unverified; we never do
    f = bytearray(command(plain))
    f[7], f[8], f[9] = 0x21, 0x43, 0x00
    assert req.feed(bytes(f)) == [] and c["unknown_ids"] == 1
    # permissive: unsigned accepted, wrongly signed still rejected
    c2 = new_counters()
    perm = FrameDecoder(c2, LinkPolicy(s, "permissive"))
    assert len(perm.feed(command(plain))) == 1
    assert perm.feed(command(wrong)) == [] and c2["bad_signature"] == 1


def test_replay_rejected_and_forged_timestamp_cannot_lock_out(tmp_path):
    s = sg.Signing(KEY, tmp_path / "s.json")
    gcs = Packer(255, 190, sg.Signing(KEY, tmp_path / "gcs.json"))
    c = new_counters()
    d = FrameDecoder(c, LinkPolicy(s, "required"))
    frame = command(gcs)
    assert len(d.feed(frame)) == 1
    assert d.feed(frame) == [] and c["replayed"] == 1
    # a forged frame with a far-future timestamp and no valid signature must not advance the
    # stream's timestamp (pymavlink's own check_signature records it before checking)
    forged = bytearray(command(gcs))
    struct.pack_into("<Q", forged, len(forged) - 12, (1 << 47))  # timestamp field (6 bytes) + garbage
    forged[-6:] = b"\x00" * 6
    assert d.feed(bytes(forged)) == [] and c["bad_signature"] == 1
    assert len(d.feed(command(gcs))) == 1  # the real ground station is not locked out


def test_stale_new_stream_rejected(tmp_path):
    s = sg.Signing(KEY, tmp_path / "s.json")
    old_signer = sg.Signing(KEY, tmp_path / "old.json")
    pk = Packer(255, 190, old_signer)
    old_signer.timestamp = sg.now_timestamp() - 120 * sg.TS_PER_S
    pk.mav.signing.timestamp = old_signer.timestamp
    buf = pk.mav.command_long_encode(1, 1, 241, 0, 0, 0, 0, 0, 0, 0, 0).pack(pk.mav)  # no clock catch-up
    c = new_counters()
    assert FrameDecoder(c, LinkPolicy(s, "required")).feed(bytes(buf)) == [] and c["replayed"] == 1


def test_state_persisted_so_a_restart_cannot_be_replayed_against(tmp_path, monkeypatch):
    state = tmp_path / "state.json"
    gcs = Packer(255, 190, sg.Signing(KEY, tmp_path / "gcs.json"))
    frame = command(gcs)
    s1 = sg.Signing(KEY, state)
    assert len(FrameDecoder(new_counters(), LinkPolicy(s1, "required")).feed(frame)) == 1
    out1 = Packer(1, 1, s1)
    out1.pack(out1.mav.heartbeat_encode(9, 0, 0, 0, 3))
    last_out = s1.timestamp
    s1.save(force=True)
    assert str(KEY.hex()) not in state.read_text()  # the state holds timestamps, never the key
    # the "restarted" gateway, with its wall clock set back by an hour
    real = sg.time.time
    monkeypatch.setattr(sg.time, "time", lambda: real() - 3600)
    s2 = sg.Signing(KEY, state)
    c = new_counters()
    assert FrameDecoder(c, LinkPolicy(s2, "required")).feed(frame) == [] and c["replayed"] == 1
    out2 = Packer(1, 1, s2)
    out2.pack(out2.mav.heartbeat_encode(9, 0, 0, 0, 3))
    assert s2.timestamp > last_out  # never re-uses a timestamp it may have sent before
    # another key does not pick up this key's state
    assert sg.Signing(sg.passphrase_key("other"), state).streams == {}


def test_outgoing_timestamp_follows_the_clock(tmp_path, monkeypatch):
    s = sg.Signing(KEY, tmp_path / "s.json")
    pk = Packer(1, 1, s)
    pk.pack(pk.mav.heartbeat_encode(9, 0, 0, 0, 3))
    t1 = s.timestamp
    real = sg.time.time
    monkeypatch.setattr(sg.time, "time", lambda: real() + 300)
    pk.pack(pk.mav.heartbeat_encode(9, 0, 0, 0, 3))
    # a ground station meeting us as a new stream compares with its own clock: keep up with it
    assert s.timestamp - t1 >= 299 * sg.TS_PER_S


# ------------------------------------------------------------------ a command is on disk before it is delivered
def frames(tmp_path):
    p = Packer(255, 190, sg.Signing(KEY, tmp_path / "gcs.json"))
    hb = p.pack(p.mav.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 4))
    cmd = p.pack(p.mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, -1, 0, 0, 0, 0, 0))
    return hb, cmd


def test_command_is_persisted_before_delivery(tmp_path):
    state = tmp_path / "gw.json"
    gw = sg.Signing(KEY, state)
    gw.save(force=True)
    saved0 = gw.counters["state_saves"]
    hb, cmd = frames(tmp_path)
    dec = StreamDecoders(policy=LinkPolicy(gw, "required"))
    assert [m.get_type() for m in dec.feed("a", hb, True)] == ["HEARTBEAT"]
    assert gw.counters["state_saves"] == saved0  # telemetry: saved every few seconds, not per frame
    seen = []

    class Probe(StreamDecoders):  # what is on disk at the moment the command is handed over
        def feed(self, sid, data, datagram):
            out = super().feed(sid, data, datagram)
            seen.append(json.loads(state.read_text())["streams"])
            return out

    dec = Probe(policy=LinkPolicy(gw, "required"))
    assert [m.get_type() for m in dec.feed("a", cmd, True)] == ["COMMAND_LONG"]
    ts = int.from_bytes(cmd[-12:-6], "little")
    assert seen[0] == {"0/255/190": ts}
    # after a restart (a new Signing on the same file) the same frame is a replay
    again = sg.Signing(KEY, state)
    assert again.verify(cmd, 255, 190) == "replayed"


def test_command_whose_state_cannot_be_saved_is_rejected(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    gw = sg.Signing(KEY, blocker / "state.json")
    hb, cmd = frames(tmp_path)
    dec = StreamDecoders(policy=LinkPolicy(gw, "required"))
    assert len(dec.feed("a", hb, True)) == 1
    assert dec.feed("a", cmd, True) == []
    assert gw.counters["unsaved"] == 1 and dec.counters["unsaved"] == 1 and dec.counters["signing_rejected"] == 1


def test_unwritable_state_refuses_to_start(tmp_path):
    from rocketalign.gateway.settings import GatewaySettings

    blocker = tmp_path / "f"
    blocker.write_text("")
    (tmp_path / "pass.txt").write_text("x\n")
    s = GatewaySettings(signing_state_file=str(blocker / "state.json"))
    with pytest.raises(ValueError, match="cannot be written"):
        sg.signing_from_settings(s, tmp_path / "pass.txt")


def test_world_readable_passphrase_file_is_warned_about(tmp_path):
    import os

    from rocketalign.gateway.settings import GatewaySettings

    p = tmp_path / "pass.txt"
    p.write_text("launch pad 39A\n")
    s = GatewaySettings(signing_state_file=str(tmp_path / "state.json"))
    os.chmod(p, 0o644)
    w = sg.signing_from_settings(s, p).warnings
    assert len(w) == 1 and "readable by others" in w[0] and "0644" in w[0] and "chmod 600" in w[0]
    os.chmod(p, 0o600)
    assert sg.signing_from_settings(s, p).warnings == []
