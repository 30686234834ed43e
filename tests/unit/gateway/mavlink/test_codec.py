"""The dialect, the robust framing over pymavlink's parser, endpoint strings and the links."""

import os
import random
import socket
import time

import numpy as np
import pytest

from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.codec import FrameDecoder, LinkPolicy, Packer, new_counters
from rocketalign.gateway.mavlink.link import Endpoint, open_link, parse_endpoint
from rocketalign.gateway.mavlink.source import HighresImuDecoder
from rocketalign.gateway.settings import GatewaySettings

ml = dialect.load()


def imu_frame(packer, k, sysid_comp=None, instance=0, fields=0x3F, t_us=None):
    msg = ml.MAVLink_highres_imu_message(k * 10000 if t_us is None else t_us, 0.1, 0.2, -9.8, 1e-3, 2e-3, 3e-3,
                                         0, 0, 0, 0, 0, 0, 0, fields, instance)
    return packer.pack(msg)


@pytest.fixture
def packer():
    return Packer(1, 200)


# ------------------------------------------------------------------------------ dialect
def test_dialect_generated_from_xml_into_cache_keyed_by_hash(tmp_path, monkeypatch):
    path = dialect.module_path()
    assert path.exists() and dialect.cache_dir() in path.parents
    assert dialect.dialect_hash()[:16] in path.name
    # the repository holds the XML only
    repo_gateway = dialect.XML_PATH.parent
    assert not list(repo_gateway.glob("rocketalign_*.py"))
    # a fresh cache is filled by mavgen on first use
    out = tmp_path / "gen.py"
    dialect.generate(out)
    text = out.read_text()
    assert "MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE = 50100" in text
    assert "MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS = 50101" in text
    assert "MAVLINK_MSG_ID_HIGHRES_IMU = 105" in text  # common.xml is included


def test_another_installations_dialect_module_is_left_alone_until_long_unused(tmp_path):
    """Two checkouts with different XML share the cache: generating ours must not delete theirs
    (each would regenerate, or fail mid-import); a module unused for PRUNE_AFTER_S goes."""
    ours = tmp_path / f"{dialect.DIALECT_NAME}_aaaa_pymavlink2.py"
    theirs = tmp_path / f"{dialect.DIALECT_NAME}_bbbb_pymavlink2.py"
    stale = tmp_path / f"{dialect.DIALECT_NAME}_cccc_pymavlink2.py"
    for p in (ours, theirs, stale):
        p.write_text("# generated\n")
    old = time.time() - dialect.PRUNE_AFTER_S - 60
    os.utime(stale, (old, old))
    os.utime(ours, (old, old))  # kept whatever its age: it is the one in use
    assert dialect.prune(tmp_path, keep=ours) == [stale]
    assert ours.exists() and theirs.exists() and not stale.exists()


def test_dialect_messages_in_the_private_range_and_protocol_version_crc():
    ids = [dialect.message_id(n) for n in (dialect.DRIFT_ESTIMATE, dialect.ALIGN_STATUS, dialect.INPUT_STATUS)]
    assert all(50100 <= i <= 50999 for i in ids)
    # PROTOCOL_VERSION as upstream defines it: same CRC extra as QGroundControl/MAVSDK use
    assert ml.MAVLink_protocol_version_message.crc_extra == 217
    assert dialect.PHASES == ("waiting", "warmup", "coarse", "fine", "aligned")
    assert [getattr(ml, f"ROCKETALIGN_PHASE_{p.upper()}") for p in dialect.PHASES] == [0, 1, 2, 3, 4]


def test_drift_message_round_trip():
    pk = Packer(1, 1)
    m = pk.mav.rocketalign_drift_estimate_encode(123456789, [0.01, -0.02, 0.03], [1e-3] * 3, [10.0, -5.0, float("nan")],
                                                 [2.0, 2.0, float("nan")], 3)
    got = FrameDecoder(new_counters()).feed(pk.pack(m))[0]
    assert got.get_type() == dialect.DRIFT_ESTIMATE and got.time_usec == 123456789
    assert np.allclose(got.gyro_drift, [0.01, -0.02, 0.03]) and np.isnan(got.accel_bias[2]) and got.phase == 3


# ------------------------------------------------------------------------------ framing
def test_clean_frames(packer):
    c = new_counters()
    d = FrameDecoder(c)
    out = [m for k in range(50) for m in d.feed(imu_frame(packer, k))]
    assert len(out) == 50 and c["accepted"] == 50 and c["bad_bytes"] == 0


def test_several_frames_per_datagram_and_split_stream(packer):
    frames = b"".join(imu_frame(packer, k) for k in range(20))
    assert len(FrameDecoder(new_counters()).feed(frames)) == 20
    d = FrameDecoder(new_counters())
    got = []
    for i in range(0, len(frames), 7):  # a byte stream cut anywhere (TCP, serial)
        got += d.feed(frames[i:i + 7], datagram=False)
    assert [m.time_usec for m in got] == [k * 10000 for k in range(20)]


def test_corrupted_length_does_not_swallow_following_frames(packer):
    frames = [imu_frame(packer, k) for k in range(6)]
    bad = bytearray(frames[0])
    bad[1] = 250  # length byte: pymavlink alone would eat the next frames as this one's payload
    c = new_counters()
    out = FrameDecoder(c).feed(bytes(bad) + b"".join(frames[1:]))
    assert [m.time_usec for m in out] == [k * 10000 for k in range(1, 6)]
    assert c["crc_errors"] == 1


def test_bad_crc_truncated_and_junk_counted(packer):
    c = new_counters()
    d = FrameDecoder(c)
    f = bytearray(imu_frame(packer, 1))
    f[20] ^= 0x10
    assert d.feed(bytes(f)) == [] and c["crc_errors"] == 1
    assert d.feed(imu_frame(packer, 2)[:30]) == [] and c["truncated"] == 1
    assert d.feed(b"\x00\x11junk" + imu_frame(packer, 3))[0].time_usec == 30000
    assert c["bad_bytes"] >= 6
    # a truncated frame at the end of one datagram is never glued to the next datagram
    assert len(d.feed(imu_frame(packer, 4))) == 1


def test_random_junk_before_each_frame_recovers_every_frame(packer):
    rnd = random.Random(7)
    frames = [imu_frame(packer, k) for k in range(300)]
    for datagram in (True, False):
        c = new_counters()
        d = FrameDecoder(c)
        got = 0
        for f in frames:
            got += len(d.feed(bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 200))) + f, datagram))
        if not datagram:  # a stream cannot tell a cut-off frame from one still arriving: more bytes come
            got += len(d.feed(bytes(300), datagram))
        assert got == len(frames), (datagram, c)


def test_flood_of_start_markers_is_bounded():
    c = new_counters()
    d = FrameDecoder(c)
    d.feed(b"\xfd" * 65000)
    # rescans stop at the per-datagram budget; the rest is skipped whole frames at a time
    assert d._budget <= 0 and c["accepted"] == 0 and c["bad_bytes"] == 65000


def test_mavlink1_rejected_by_default_and_allowed_by_setting():
    pk = Packer(1, 200)
    msg = ml.MAVLink_highres_imu_message(1000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    v1 = bytes(msg.pack(pk.mav, force_mavlink1=True))
    assert v1[0] == 0xFE
    c = new_counters()
    assert FrameDecoder(c).feed(v1) == [] and c["mavlink1"] == 1
    assert len(FrameDecoder(new_counters(), LinkPolicy(accept_mavlink1=True)).feed(v1)) == 1


def test_unknown_ids_never_delivered_and_do_not_hide_frames(packer):
    f = bytearray(imu_frame(packer, 5))
    f[7], f[8], f[9] = 0x34, 0x12, 0x00  # message id 0x1234: not in the dialect
    c = new_counters()
    out = FrameDecoder(c).feed(bytes(f) + imu_frame(packer, 6))
    assert [m.get_type() for m in out] == ["HIGHRES_IMU"] and c["unknown_ids"] == 1


# ------------------------------------------------------------------------------ HIGHRES_IMU decoding
def test_highres_imu_to_rfu_seconds_and_lock_on(packer):
    dec = HighresImuDecoder(GatewaySettings())
    parse = FrameDecoder(new_counters())
    other = Packer(1, 201)
    for k in range(10):
        for m in parse.feed(imu_frame(packer, k)) + parse.feed(imu_frame(other, k)):
            dec.add(m)
    b = dec.take_batch()
    assert dec.locked == (1, 200, 0) and dec.counters["foreign_imu"] == 10 and len(b) == 10
    assert np.allclose(b.t, np.arange(10) * 0.01)
    # FRD (x forward, y right, z down) -> RFU (x right, y forward, z up)
    assert np.allclose(b.accel[0], [0.2, 0.1, 9.8], atol=1e-6) and np.allclose(b.gyro[0], [2e-3, 1e-3, -3e-3])
    assert any("2nd IMU 1/201" in e.message and e.kind == "fault" for e in dec.events)


def test_highres_imu_incomplete_and_sequence_counters(packer):
    dec = HighresImuDecoder(GatewaySettings())
    parse = FrameDecoder(new_counters())
    frames = [imu_frame(packer, k) for k in range(10)]
    seq = [0, 1, 3, 2, 4, 4, 9]  # one late, one repeated, gaps
    for i in seq:
        for m in parse.feed(frames[i]):
            dec.add(m)
    for m in parse.feed(imu_frame(packer, 11, fields=0x07)):  # accel only
        dec.add(m)
    c = dec.counters
    assert c["incomplete"] == 1 and c["seq_reordered"] == 1 and c["seq_repeats"] == 1
    assert c["seq_lost"] == 4  # slot 2 arrived late (not lost); 5..8 lost; the incomplete one has seq 10


# ------------------------------------------------------------------------------ endpoints
@pytest.mark.parametrize("spec,expect", [
    ("udpin:127.0.0.1:14560", Endpoint("udpin", "127.0.0.1", 14560)),
    ("udp:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
    ("udpout:localhost:14550", Endpoint("udpout", "localhost", 14550)),
    ("tcpin:127.0.0.1:5760", Endpoint("tcpin", "127.0.0.1", 5760)),
    ("tcp:[::1]:5760", Endpoint("tcp", "::1", 5760)),
    ("udpin::14550", Endpoint("udpin", "", 14550)),
    ("/dev/ttyUSB0,921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
    ("serial:/dev/ttyACM0:57600", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
    ("/dev/ttyS1", Endpoint("serial", device="/dev/ttyS1", baud=115200)),
])
def test_parse_endpoint(spec, expect):
    ep = parse_endpoint(spec)
    assert (ep.scheme, ep.host, ep.port, ep.device, ep.baud) == (expect.scheme, expect.host, expect.port, expect.device, expect.baud)


@pytest.mark.parametrize("spec", ["http://x", "udpin:127.0.0.1", "udpout:127.0.0.1:0", "tcp:host:99999", "serial:/dev/x:fast", "x"])
def test_parse_endpoint_rejects(spec):
    with pytest.raises(ValueError):
        parse_endpoint(spec)


def test_servers_bind_loopback_by_default():
    with open_link("udpin::0") as lk:
        assert lk.address.startswith("udpin:127.0.0.1:")


# ------------------------------------------------------------------------------ links
def poll_until(link, pred, timeout_s=3.0):
    got = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got += link.recv()
        if pred(got):
            return got
        time.sleep(0.005)
    return got


def test_udp_in_out_both_ways():
    with open_link("udpin:127.0.0.1:0") as srv:
        with open_link(f"udpout:127.0.0.1:{srv.endpoint.port}") as cli:
            assert srv.status()["rcvbuf_bytes"] >= 1 << 20  # enlarged for kHz streams
            cli.send(b"hello")
            got = poll_until(srv, lambda g: g)
            assert got[0][1] == b"hello" and not srv.connected()  # bytes alone admit no peer
            srv.admit(got[0][0])  # (the decoder above admits a peer on its first valid frame)
            srv.send(b"reply")  # to the peer it admitted
            assert poll_until(cli, lambda g: g)[0][1] == b"reply"


def test_tcp_server_serves_several_clients():
    with open_link("tcpin:127.0.0.1:0") as srv:
        port = srv.endpoint.port
        a, b = socket.create_connection(("127.0.0.1", port)), socket.create_connection(("127.0.0.1", port))
        try:
            poll_until(srv, lambda g: len(srv.conns) == 2)
            a.sendall(b"from-a")
            b.sendall(b"from-b")
            got = poll_until(srv, lambda g: len(g) >= 2)
            assert sorted(d for _, d in got) == [b"from-a", b"from-b"]
            assert len({sid for sid, _ in got}) == 2  # separate streams: parsers never mix them
            srv.send(b"to-all")
            for s in (a, b):
                s.settimeout(2)
                assert s.recv(100) == b"to-all"
            a.close()
            poll_until(srv, lambda g: len(srv.conns) == 1)
            assert srv.drain_closed()
        finally:
            a.close()
            b.close()


def test_tcp_client_reconnects_with_backoff():
    lsock = socket.socket()
    lsock.bind(("127.0.0.1", 0))
    port = lsock.getsockname()[1]
    lsock.close()  # nobody listens yet
    s = GatewaySettings(tcp_reconnect_min_s=0.05, tcp_reconnect_max_s=0.2)
    with open_link(f"tcp:127.0.0.1:{port}", s) as cli:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            cli.service(time.monotonic())
            cli.recv()
            time.sleep(0.01)
        assert cli.counters["connect_failures"] >= 2 and not cli.connected()
        cli.send(b"x")
        assert cli.counters["tx_dropped"] >= 1  # counted, never blocks
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        try:
            end = time.monotonic() + 3.0
            while not cli.connected() and time.monotonic() < end:
                cli.service(time.monotonic())
                cli.recv()
                time.sleep(0.01)
            assert cli.connected()
            conn, _ = srv.accept()
            cli.send(b"hello")
            cli.flush(1.0)
            conn.settimeout(2)
            assert conn.recv(10) == b"hello"
            conn.close()  # the server drops us: the client notices and reconnects
            poll_until(cli, lambda g: not cli.connected(), 2.0)
            end = time.monotonic() + 3.0
            while not cli.connected() and time.monotonic() < end:
                cli.service(time.monotonic())
                cli.recv()
                time.sleep(0.01)
            assert cli.connected() and cli.counters["connects"] == 2
        finally:
            srv.close()


def test_serial_link_over_a_pty():
    master, slave = os.openpty()
    try:
        name = os.ttyname(slave)
        with open_link(f"serial:{name}:921600") as lk:
            os.write(master, b"\xfdabc")
            got = poll_until(lk, lambda g: g)
            assert b"".join(d for _, d in got) == b"\xfdabc"
            lk.send(b"out")
            assert os.read(master, 10) == b"out"
        with pytest.raises(ValueError):
            open_link(f"serial:{name}:12345")  # not a baud rate termios knows
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("signed", [False, True])
def test_a_payload_is_framed_byte_for_byte_as_pymavlink_frames_the_message(signed, tmp_path):
    """codec.Payload (the attitude outputs) against pymavlink's own pack of the same message:
    same bytes through a sequence wrap, trailing zeros cut, signed or not, with pymavlink's
    messages interleaved on the same packer (one sequence, one signing timestamp)."""
    from rocketalign.gateway.mavlink import signing as sg
    from rocketalign.gateway.mavlink.codec import Payload

    def packers():
        if not signed:
            return Packer(7, 1), Packer(7, 1)
        key = sg.passphrase_key("pad 39A")
        # one saved state for both: the two packers start at the same signing timestamp
        a = sg.Signing(key, tmp_path / "a.json", link_id=3)
        b = sg.Signing(key, tmp_path / "b.json", link_id=3)
        a.timestamp = b.timestamp = sg.now_timestamp() + 10_000_000
        return Packer(7, 1, a), Packer(7, 1, b)

    ours, theirs = packers()
    rng = random.Random(5)
    aq, att = ml.MAVLink_attitude_quaternion_message, ml.MAVLink_attitude_message
    got, want = [], []
    for k in range(300):  # (past a sequence wrap)
        v = [rng.choice([0.0, rng.gauss(0, 1), float("nan")]) for _ in range(8)]
        t = rng.randrange(2 ** 32)
        off = rng.choice([[1.0, 0.0, 0.0, 0.0], [0.0] * 4, [0.5, 0.5, 0.5, 0.5]])
        if k % 3 == 0:
            got.append(ours.pack(Payload.of(aq, t, *v[:7], *off)))
            want.append(theirs.pack(theirs.mav.attitude_quaternion_encode(t, *v[:7], off)))
        elif k % 3 == 1:
            got.append(ours.pack(Payload.of(att, t, *v[:6])))
            want.append(theirs.pack(theirs.mav.attitude_encode(t, *v[:6])))
        else:
            for p in (ours, theirs):
                (got if p is ours else want).append(p.pack(p.mav.heartbeat_encode(27, 0, 0, k, 4)))
    assert [bytes(x) for x in got] == [bytes(x) for x in want]
    assert any(len(x) < len(want[0]) for x in want[::3])  # trailing zeros were cut somewhere
    rx = dialect.new_mavlink(255, 190)
    if signed:
        rx.signing.secret_key = sg.passphrase_key("pad 39A")
    msgs = [rx.decode(bytearray(x)) for x in got[:6]]
    assert [m.get_type() for m in msgs] == ["ATTITUDE_QUATERNION", "ATTITUDE", "HEARTBEAT"] * 2
    assert Payload.of(aq, 1, *[0.0] * 11).get_type() == "ATTITUDE_QUATERNION"


def test_the_c_framer_frames_as_pymavlink_at_the_edges_and_refuses_what_does_not_fit():
    """_highres_imu.frame_v2, under codec.Payload: against pymavlink's pack of the same message
    for every sequence number, both ids at their limits, a payload of all zeros (one byte kept),
    a dialect message of ours, the third byte of a message id beyond 16 bits; and it refuses
    values that do not fit their header fields rather than wrapping them."""
    from fastcrc.crc16 import mcrf4xx

    from rocketalign.gateway.mavlink._highres_imu import frame_v2

    def pymavlink_frame(mav, msg):
        frame = bytes(msg.pack(mav))
        return frame, frame[10:10 + frame[1]]  # (its payload, trailing zeros cut already)

    hb = ml.MAVLink_heartbeat_message
    for seq in range(256):
        for sysid, compid in ((1, 1), (255, 0), (0, 255)):
            mav = dialect.new_mavlink(sysid, compid)
            mav.seq = seq
            msg = mav.heartbeat_encode(0, 0, 0, 0, 0, 0) if seq % 2 else mav.heartbeat_encode(27, 8, 129, seq, 4)
            want, payload = pymavlink_frame(mav, msg)
            # (the zeros pymavlink cut, given back: cut again)
            assert frame_v2(payload + bytes(9 - len(payload)), hb.id, hb.crc_extra, seq, sysid, compid, 0) == want
    assert len(frame_v2(bytes(9), hb.id, hb.crc_extra, 0, 1, 1, 0)) == 10 + 1 + 2  # (all zeros: one byte kept)
    mav = dialect.new_mavlink(7, 1)
    msg = mav.rocketalign_drift_estimate_encode(123456, [0.5, -0.25, 0.125], [0.01, 0.02, 0.03], [5.0, 0.0, -7.5],
                                                [1.0, 1.0, 2.0], 2)
    want, payload = pymavlink_frame(mav, msg)
    assert frame_v2(payload, msg.id, msg.crc_extra, 0, 7, 1, 0) == want
    f = frame_v2(b"\x05", 0x123456, 77, 9, 1, 2, 0)
    assert f[:10] == bytes([0xFD, 1, 0, 0, 9, 1, 2, 0x56, 0x34, 0x12]) and f[10] == 5
    assert int.from_bytes(f[11:], "little") == mcrf4xx(bytes([77]), mcrf4xx(f[1:11], 0xFFFF))
    for bad in ((-1, 0, 0, 0, 0, 0), (1 << 24, 0, 0, 0, 0, 0), (0, 256, 0, 0, 0, 0), (0, 0, 256, 0, 0, 0),
                (0, 0, 0, -1, 0, 0), (0, 0, 0, 0, 256, 0), (0, 0, 0, 0, 0, 256)):
        with pytest.raises(ValueError):
            frame_v2(b"\x01", *bad)
    for size in (0, 256):
        with pytest.raises(ValueError):
            frame_v2(bytes(size), 0, 0, 0, 0, 0, 0)
    with pytest.raises(TypeError):
        frame_v2(b"\x01", 0, 0, 0, 0, 0)
    with pytest.raises(TypeError):
        frame_v2("text", 0, 0, 0, 0, 0, 0)
