"""The HIGHRES_IMU fast path of the codec gives exactly what the general decoder gives, on
clean and on hostile datagrams (same samples bit for bit, same counters)."""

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
                        fast_imu=imu.add_frame if fast else None)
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
    imu = HighresImuDecoder(GatewaySettings())
    calls = []
    sd = StreamDecoders(fast_imu=lambda d, o, n: (calls.append(n), imu.add_frame(d, o, n)))
    dgs = _datagrams(5, 300)
    for d in dgs:
        sd.feed("p", d, True)
    assert len(calls) > 0.7 * len(dgs) and min(calls) < 63  # short (zero-trimmed) payloads among them


def _source_run(datagrams, plain: bool, monkeypatch):
    """The datagrams from two peers (the IMU's, and a second one sending every 7th) through a
    real udpin source on loopback; ``plain`` False turns the run fast path off."""
    import socket
    import time

    from rocketalign.gateway.mavlink import codec
    from rocketalign.gateway.mavlink.source import MavlinkImuSource

    with monkeypatch.context() as mp:
        if not plain:
            mp.setattr(codec.StreamDecoders, "feed_plain", lambda self, link, chunks, i, sid: i)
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
    c.pop("link")
    return batches, c


@pytest.mark.parametrize("seed", [1, 2])
def test_run_fast_path_of_a_udp_source_equals_the_general_decoder(seed, monkeypatch):
    dgs = _datagrams(seed)
    # datagrams too short for a header, from the IMU's own peer, behind plain ones
    for k, tiny in ((50, b""), (51, b"\xfd"), (120, b"\xfd\x3f"), (200, bytes(11)), (201, b"\x00")):
        dgs.insert(k, tiny)
    fast, c_fast = _source_run(dgs, True, monkeypatch)
    slow, c_slow = _source_run(dgs, False, monkeypatch)
    assert c_fast == c_slow
    assert c_slow["crc_errors"] > 0 and c_slow["foreign_imu"] > 0 and c_slow["seq_lost"] > 0
    for name in ("t", "gyro", "accel"):
        np.testing.assert_array_equal(np.concatenate([getattr(b, name) for b in fast]),
                                      np.concatenate([getattr(b, name) for b in slow]))
    assert sum(len(b) for b in fast) > 400


def test_a_small_batch_in_plain_floats_equals_the_array_conversion(monkeypatch):
    """take_batch of up to SMALL_BATCH_ROWS rows (plain floats) against the numpy conversion
    of the same rows: the same bits, NaN/inf counted per sensor the same way."""
    from rocketalign.gateway.mavlink import source

    rng = random.Random(9)
    packer = Packer(1, 1)
    for n in range(1, source.SMALL_BATCH_ROWS + 1):
        for _ in range(20):
            frames = [_frame(packer, rng.randrange(2 ** 40), rng) for _ in range(n)]
            got = []
            for limit in (source.SMALL_BATCH_ROWS, 0):
                monkeypatch.setattr(source, "SMALL_BATCH_ROWS", limit)
                imu = HighresImuDecoder(GatewaySettings())
                for f in frames:
                    imu.add_frame(f, 0, f[1])
                got.append((imu.take_batch(), dict(imu.counters)))
            (small, c_small), (arrays, c_arrays) = got
            assert c_small == c_arrays and c_small["samples"] == n
            for name in ("t", "gyro", "accel"):
                a, b = getattr(small, name), getattr(arrays, name)
                assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
                assert a.tobytes() == b.tobytes()  # (bit for bit: NaN payloads and -0.0 too)
