"""Signing on a running gateway: outgoing frames signed; with signing required, unsigned and
wrongly signed commands and parameter writes are rejected and counted, and so are unknown ids;
a replay is rejected, also after the gateway restarts (the signing state is persisted)."""

import pytest

from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect, signing as sg
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.tools.harness import spawn_sim_imu, stop_process

ml = dialect.load()


def start(signed_gateway):
    gw = signed_gateway()
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 5, "--duration", 120)
    return gw, sim


def client(gw, key=None, state=None, hears=True):
    c = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}", signing=None if key is None else sg.Signing(key, state))
    c.heartbeat()  # a udpin link answers the peers it has heard from
    got = c.wait_for("HEARTBEAT", 10 if hears else 2)
    assert (got is not None) == hears
    return c


def test_signing_end_to_end(tmp_path, signed_gateway):
    key = signed_gateway.key
    gw, sim = start(signed_gateway)
    plain = signed = wrong = None
    try:
        # unsigned and wrongly signed senders are never admitted as peers: nothing is sent to them
        plain = client(gw, hears=False)
        signed = client(gw, key, tmp_path / "gcs-state.json")
        wrong = client(gw, sg.passphrase_key("a guess"), tmp_path / "wrong-state.json", hears=False)
        assert wrong.counters["frames"] == 0 and plain.counters["frames"] == 0
        # every frame the vehicle sends is signed, and verifies with the shared key
        hb = signed.wait_for("HEARTBEAT", 3)
        assert hb._signed and hb._header.incompat_flags & 1
        assert signed.counters["bad_signature"] == 0 and signed.counters["accepted"] > 0
        # unsigned and wrongly signed: parameter write and command rejected, nothing answered
        for c in (plain, wrong):
            c.send(c.mav.param_set_encode(1, 1, b"ALN_LAT_DEG", 30.0, ml.MAV_PARAM_TYPE_REAL32))
            c.send(c.mav.command_long_encode(1, 1, ml.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 0, 0, 0))
        assert plain.wait_for(lambda m: m.get_type() in ("PARAM_VALUE", "COMMAND_ACK"), 1.5) is None
        assert any("rejected" in t for _, t in signed.statustexts) or \
            signed.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "rejected" in m.text, 3) is not None
        # an unknown message id (pymavlink would let it through unverified)
        f = bytearray(plain.packer.pack(plain.mav.heartbeat_encode(6, 8, 0, 0, 4)))
        f[7:10] = b"\x55\x55\x00"
        plain.send_raw(bytes(f))
        # the signed client is obeyed
        captured = []

        def send_signed(msg):
            raw = signed.packer.pack(msg)
            captured.append(raw)
            signed.send_raw(raw)

        send_signed(signed.mav.param_set_encode(1, 1, b"ALN_LAT_DEG", 33.5, ml.MAV_PARAM_TYPE_REAL32))
        pv = signed.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "ALN_LAT_DEG", 3)
        assert pv is not None and pv.param_value == pytest.approx(33.5)
        assert Config.load(tmp_path / "gw.toml").align.lat_deg == 33.5
        send_signed(signed.mav.command_long_encode(1, 1, ml.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 0, 0, 0))
        ack = signed.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 3)
        assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
        # replaying the captured signed frames from another socket: rejected (timestamps seen)
        for raw in captured:
            plain.send_raw(raw)
        plain.run_for(1.0)
        stop_process(sim)
        gw.stop()
        s = gw.summary()
        g = s["gcs"][0]
        assert g["unsigned"] >= 2 and g["bad_signature"] >= 2 and g["replayed"] == len(captured)
        assert g["rejected"]["PARAM_SET"] >= 2 and g["rejected"]["COMMAND_LONG"] >= 2 + len(captured) - 1
        assert g["unknown_ids"] == 1
        assert s["vehicle"]["param_sets"] == 1 and s["vehicle"]["commands"] == 1 and s["solution"]["restarts"] == 1
        assert s["signing"]["signed_out"] > 10
        # the restarted gateway remembers the streams: the same frames are still rejected
        for c in (plain, signed, wrong):
            c.close()
        gw, sim = start(signed_gateway)
        plain = client(gw, hears=False)
        for raw in captured:
            plain.send_raw(raw)
        plain.run_for(1.0)
        stop_process(sim)
        gw.stop()
        s2 = gw.summary()
        assert s2["gcs"][0]["replayed"] == len(captured)
        assert s2["vehicle"]["commands"] == 0 and s2["vehicle"]["param_sets"] == 0 and s2["solution"]["restarts"] == 0
    finally:
        stop_process(sim)
        gw.stop()
        for c in (plain, signed, wrong):
            if c is not None:
                c.close()
