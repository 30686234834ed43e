"""The HIGHRES_IMU fast path of the codec (in C, gateway/mavlink/_highres_imu.c) gives exactly
what the general decoder (pymavlink's parser) gives, on clean and on hostile datagrams (same
samples bit for bit, same counters, same tlog), and its rows are the arrays the core expects."""

import math
import random

import numpy as np
import pytest

from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.codec import LinkPolicy, Packer, StreamDecoders
from rocketalign.gateway.mavlink.source import HighresImuDecoder
from rocketalign.gateway.settings import GatewaySettings

ml = dialect.load()


def _frame(packer, k, rng, instance=0, fields=0x3F):
    vals = [rng.gauss(0, 1) for _ in range(6)]
    if rng.random() < 0.05:
        vals[rng.randrange(6)] = rng.choice([math.nan, math.inf, -math.inf])
    # zeros at the end of the payload are cut off on the wire (MAVLink 2): exercise short payloads
    tail = [0.0] * 7 if rng.random() < 0.5 else [rng.random() for _ in range(7)]
    msg = ml.MAVLink_highres_imu_message(k * 1000, *vals[3:], *vals[:3], *tail, fields, instance)
    return packer.pack(msg)


def _datagrams(seed, n=600):
    rng = random.Random(seed)
    imu, other, hb = Packer(1, 1), Packer(1, 2), Packer(1, 1)
    out = []
    for k in range(n):
        r = rng.random()
        if r < 0.05:
            f = _frame(other, k, rng)  # a second IMU
        elif r < 0.08:
            f = _frame(imu, k, rng, instance=rng.choice([0, 1]))
        elif r < 0.11:
            f = _frame(imu, k, rng, fields=rng.choice([0x07, 0x38, 0x1FFF, 0]))
        else:
            f = _frame(imu, k, rng)
        b = bytearray(f)
        r = rng.random()
        if r < 0.06:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # a flipped bit anywhere
        elif r < 0.09:
            b = b[:rng.randrange(1, len(b))]  # truncated
        elif r < 0.12:
            b += hb.pack(hb.mav.heartbeat_encode(2, 0, 0, 0, 4))  # two frames in one datagram
        elif r < 0.14:
            b = bytearray(hb.pack(hb.mav.heartbeat_encode(2, 0, 0, 0, 4))) + b
        elif r < 0.16:
            b += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))  # junk behind it
        elif r < 0.18:
            b += _frame(imu, k, rng)  # two samples in one datagram
        elif r < 0.19:
            b[1] = 70  # a payload longer than the message's
        if rng.random() < 0.03:
            out.append(bytes(out[-1]) if out else bytes(b))  # a repeated datagram
        out.append(bytes(b))
    return out


def _run(datagrams, fast, policy=None, datagram=True):
    imu = HighresImuDecoder(GatewaySettings())
    taps = []
    sd = StreamDecoders(policy=policy, tap=lambda f: taps.append(bytes(f)),
                        fast_imu=imu.fast if fast else None)
    hri = ml.MAVLink_highres_imu_message
    for d in datagrams:
        for m in sd.feed("peer", d, datagram):
            if type(m) is hri:
                imu.add(m)
            else:
                imu.note_other(m)
    return imu.take_batch(), dict(sd.counters), dict(imu.counters), imu.locked, taps


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("datagram", [True, False])
def test_fast_path_equals_general_decoder_on_hostile_input(seed, datagram):
    dgs = _datagrams(seed)
    b_fast, c_fast, i_fast, lock_fast, tap_fast = _run(dgs, True, datagram=datagram)
    b_slow, c_slow, i_slow, lock_slow, tap_slow = _run(dgs, False, datagram=datagram)
    assert c_fast == c_slow and i_fast == i_slow and lock_fast == lock_slow == (1, 1, 0)
    assert tap_fast == tap_slow
    assert c_slow["crc_errors"] > 0 and i_slow["foreign_imu"] > 0 and i_slow["incomplete"] > 0
    assert i_slow["gyro_nonfinite"] + i_slow["accel_nonfinite"] > 0 and i_slow["seq_repeats"] > 0
    for name in ("t", "gyro", "accel"):
        np.testing.assert_array_equal(getattr(b_fast, name), getattr(b_slow, name))
    assert len(b_fast) > 400


def test_fast_path_is_off_where_signing_is_required():
    # (no frame here is signed, so the key object is never asked to verify one)
    pol = LinkPolicy(signing=object(), mode="required")
    b, c, i, _, _ = _run(_datagrams(4, 50), True, policy=pol)
    assert b is None and c["accepted"] == 0 and c["unsigned"] > 0


def test_fast_path_takes_the_plain_frames():
    """Most datagrams never reach pymavlink's parser, short (zero-trimmed) payloads included."""
    imu = HighresImuDecoder(GatewaySettings())
    sd = StreamDecoders(fast_imu=imu.fast)
    dgs = _datagrams(5, 300)
    fast_lengths = []
    for d in dgs:
        before = imu.rows
        msgs = sd.feed("p", d, True)
        if imu.rows > before and not msgs:
            fast_lengths.append(d[1])
    assert len(fast_lengths) > 0.7 * len(dgs) and min(fast_lengths) < 63


def _source_run(datagrams, mode: str, monkeypatch):
    """The datagrams from two peers (the IMU's, and a second one sending every 7th) through a
    real udpin source on loopback; ``mode``: "both" the fast paths over runs of datagrams (the
    read's own, Link.recv_imu, then feed_plain's), "fused" only the read's, "plain" only
    feed_plain's, "general" neither (the per-datagram path, which still has the per-frame C
    path of FrameDecoder._fast)."""
    import socket
    import time

    from rocketalign.gateway.mavlink import codec
    from rocketalign.gateway.mavlink.source import MavlinkImuSource

    with monkeypatch.context() as mp:
        if mode in ("fused", "general"):
            mp.setattr(codec.StreamDecoders, "feed_plain", lambda self, link, chunks, i, sid: i)
        if mode in ("plain", "general"):
            mp.setattr(codec.StreamDecoders, "recv_imu", lambda self, link, sid: self.recv(link))
        from rocketalign.gateway.mavlink import udp

        taken, recv_imu = [0], udp._UdpLink.recv_imu

        def counting(self, *a):
            rest, k = recv_imu(self, *a)
            taken[0] += k
            return rest, k

        mp.setattr(udp._UdpLink, "recv_imu", counting)
        src = MavlinkImuSource("udpin:127.0.0.1:0")
        port = int(src.link.address.rsplit(":", 1)[1])
        imu_tx, other_tx = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        batches = []
        try:
            for k in range(0, len(datagrams), 40):  # (40 at a time: within the default receive buffer)
                for j, d in enumerate(datagrams[k:k + 40]):
                    (other_tx if (k + j) % 7 == 3 else imu_tx).sendto(d, ("127.0.0.1", port))
                deadline = time.monotonic() + 2.0
                while src.link.counters["chunks_in"] < min(k + 40, len(datagrams)) and time.monotonic() < deadline:
                    src.poll()
                batches += src.take_polled()
        finally:
            imu_tx.close()
            other_tx.close()
            src.close()
    c = src.counters()
    link = c.pop("link")
    return batches, c, (link["chunks_in"], link["bytes_in"], taken[0])


@pytest.mark.parametrize("seed", [1, 2])
def test_run_fast_path_of_a_udp_source_equals_the_general_decoder(seed, monkeypatch):
    dgs = _datagrams(seed)
    # datagrams too short for a header, from the IMU's own peer, behind plain ones
    for k, tiny in ((50, b""), (51, b"\xfd"), (120, b"\xfd\x3f"), (200, bytes(11)), (201, b"\x00")):
        dgs.insert(k, tiny)
    slow, c_slow, link_slow = _source_run(dgs, "general", monkeypatch)
    assert c_slow["crc_errors"] > 0 and c_slow["foreign_imu"] > 0 and c_slow["seq_lost"] > 0
    assert link_slow == (len(dgs), sum(map(len, dgs)), 0)
    for mode in ("both", "fused", "plain"):
        fast, c_fast, link_fast = _source_run(dgs, mode, monkeypatch)
        assert c_fast == c_slow and link_fast[:2] == link_slow[:2], mode
        # (the read's fast path ran: the runs at the start of each read of 40, up to the first
        # datagram that is not a plain frame of the IMU's sender, every 7th at the latest)
        assert (link_fast[2] >= 10) if mode != "plain" else link_fast[2] == 0
        for name in ("t", "gyro", "accel"):
            np.testing.assert_array_equal(np.concatenate([getattr(b, name) for b in fast]),
                                          np.concatenate([getattr(b, name) for b in slow]))
        assert sum(len(b) for b in fast) > 400


def test_rows_are_the_payloads_turned_into_the_cores_axes_bit_for_bit():
    """take_batch against the reference conversion of the same frames: pymavlink's decode of
    each, then frames.FRD_TO_RFU_INDEX/SIGN as an array operation; the same bits (NaN payloads
    and -0.0 too), NaN/inf counted per sensor, for batches of 1 to 300 rows."""
    from rocketalign.align.frames import FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN

    rng = random.Random(9)
    packer, mav = Packer(1, 1), dialect.new_mavlink()
    for n in list(range(1, 25)) + [100, 300]:
        frames = [_frame(packer, rng.randrange(2 ** 52), rng) for _ in range(n)]
        frames[rng.randrange(n)] = bytearray(frames[0])  # (scan takes any bytes-like object)
        imu = HighresImuDecoder(GatewaySettings())
        for f in frames:
            assert imu.fast.scan(f, 0, None, None) == len(f)
        got = imu.take_batch()
        msgs = [mav.parse_char(bytes(f)) for f in frames]
        t = np.array([m.time_usec for m in msgs], dtype=np.uint64) * 1e-6
        acc = np.array([[m.xacc, m.yacc, m.zacc] for m in msgs])
        gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in msgs])
        idx, sign = list(FRD_TO_RFU_INDEX), np.array(FRD_TO_RFU_SIGN)
        for name, want in (("t", t), ("gyro", gyro[:, idx] * sign), ("accel", acc[:, idx] * sign)):
            a = getattr(got, name)
            assert a.dtype == np.float64 and a.shape == want.shape
            assert a.tobytes() == np.ascontiguousarray(want).tobytes()
        c = imu.counters
        assert c["samples"] == n and imu.waiting == 0 and imu.take_batch() is None
        assert c["gyro_nonfinite"] == int((~np.isfinite(gyro)).any(axis=1).sum())
        assert c["accel_nonfinite"] == int((~np.isfinite(acc)).any(axis=1).sum())


def test_c_crc_is_mavlinks():
    from fastcrc.crc16 import mcrf4xx

    from rocketalign.gateway.mavlink._highres_imu import crc_x25

    rng = random.Random(3)
    for n in (0, 1, 2, 7, 63, 280):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc_x25(data) == mcrf4xx(data, 0xFFFF)
        assert crc_x25(data[1:], crc_x25(data[:1])) == mcrf4xx(data, 0xFFFF)


def test_scan_stops_at_what_is_not_a_plain_frame_and_counts_what_it_took():
    packer, rng = Packer(1, 1), random.Random(4)
    f1, f2 = _frame(packer, 1, rng), _frame(packer, 2, rng)
    imu = HighresImuDecoder(GatewaySettings())
    counters, taps = {"frames": 0, "accepted": 0}, []
    data = f1 + f2 + b"\xfd\x05junk"
    assert imu.fast.scan(data, 0, counters, taps.append) == len(f1) + len(f2)
    assert counters == {"frames": 2, "accepted": 2} and taps == [f1, f2] and imu.waiting == 2
    assert imu.fast.scan(data, len(f1), None, None) == len(f1) + len(f2)  # from an offset
    bad = bytearray(f1)
    bad[20] ^= 0x10
    assert imu.fast.scan(bytes(bad), 0, counters, None) == 0  # a bad CRC: left to the general parser
    assert imu.fast.scan(f1[:-1], 0, counters, None) == 0  # truncated
    assert imu.fast.scan(b"", 0, counters, None) == 0 and imu.fast.scan(f1, 10 ** 6, None, None) == 10 ** 6
    assert counters == {"frames": 2, "accepted": 2} and imu.waiting == 3


def test_a_failing_tap_is_counted_like_python_would_and_raises():
    """The tlog tap raising: the frame counted (it was parsed), not added, the error raised."""
    packer, rng = Packer(1, 1), random.Random(5)
    frames = [_frame(packer, k, rng) for k in range(3)]
    imu = HighresImuDecoder(GatewaySettings())
    counters, seen = {"frames": 0, "accepted": 0}, []

    def tap(f):
        seen.append(f)
        if len(seen) == 2:
            raise OSError("disk full")

    with pytest.raises(OSError):
        imu.fast.scan_datagrams([("p", f) for f in frames], 0, "p", counters, tap)
    assert counters == {"frames": 2, "accepted": 2} and imu.waiting == 1
    seen.clear()
    with pytest.raises(OSError):  # the same in one stream's bytes
        imu.fast.scan(b"".join(frames), 0, counters, tap)
    assert counters == {"frames": 4, "accepted": 4} and imu.waiting == 2
    with pytest.raises(TypeError):
        imu.fast.scan(frames[0], 0, ["not", "a", "dict"], None)


def test_rows_reject_bad_arguments():
    from rocketalign.gateway.mavlink._highres_imu import HighresImuRows

    imu = HighresImuDecoder(GatewaySettings())
    with pytest.raises(ValueError):
        imu.fast.lock = (1, 300, 0)
    with pytest.raises(ValueError):
        HighresImuRows(105, 64, 93, (1, 0, 2), (1.0, 1.0, -1.0))
    rng = random.Random(6)
    imu.fast.scan(_frame(Packer(1, 1), 1, rng), 0, None, None)
    for out in (np.empty(6), np.empty(7, dtype=np.float32), bytes(56)):
        with pytest.raises((ValueError, TypeError, BufferError)):
            imu.fast.take(out)
    assert imu.waiting == 1  # (nothing taken by a failed call)
