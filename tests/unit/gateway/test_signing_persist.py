"""A signed command's stream timestamp is on disk before the command is delivered; telemetry
is saved lazily; a command whose protection cannot be saved is rejected, not acted on."""

import json

from rocketalign.gateway import dialect, signing as sg
from rocketalign.gateway.mavlink_codec import LinkPolicy, Packer, StreamDecoders

ml = dialect.load()
KEY = sg.passphrase_key("launch pad 39A")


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
    import pytest

    from rocketalign.gateway.mavlink_settings import GatewaySettings

    blocker = tmp_path / "f"
    blocker.write_text("")
    (tmp_path / "pass.txt").write_text("x\n")
    s = GatewaySettings(signing_state_file=str(blocker / "state.json"))
    with pytest.raises(ValueError, match="cannot be written"):
        sg.signing_from_settings(s, tmp_path / "pass.txt")


def test_world_readable_passphrase_file_is_warned_about(tmp_path):
    import os

    from rocketalign.gateway.mavlink_settings import GatewaySettings

    p = tmp_path / "pass.txt"
    p.write_text("launch pad 39A\n")
    s = GatewaySettings(signing_state_file=str(tmp_path / "state.json"))
    os.chmod(p, 0o644)
    w = sg.signing_from_settings(s, p).warnings
    assert len(w) == 1 and "readable by others" in w[0] and "0644" in w[0] and "chmod 600" in w[0]
    os.chmod(p, 0o600)
    assert sg.signing_from_settings(s, p).warnings == []
