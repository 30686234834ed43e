"""recv_all (gateway/mavlink/_datagrams.c) against socket.recvfrom: the same datagrams, in order,
with the same addresses, one tuple per sender while it stays the same; bounded by its budget;
port-unreachable reports counted and skipped. Loopback only, every loop bounded."""

import socket
import time

import pytest

from rocketalign.gateway.mavlink._datagrams import recv_all


def _pair(family=socket.AF_INET, host="127.0.0.1"):
    rx = socket.socket(family, socket.SOCK_DGRAM)
    rx.bind((host, 0))
    rx.setblocking(False)
    return rx, rx.getsockname()


def _wait_readable(sock, timeout_s=2.0):
    import select

    select.select([sock], [], [], timeout_s)
    time.sleep(0.02)  # (loopback delivers in order; let the rest of the burst land)


def test_same_datagrams_and_addresses_as_recvfrom():
    rx, addr = _pair()
    tx1, tx2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx1.bind(("127.0.0.1", 0))
    tx2.bind(("127.0.0.1", 0))
    try:
        tx1.sendto(b"first", addr)  # (read by Python's own recvfrom: the reference address)
        _wait_readable(rx)
        ref = rx.recvfrom(65535)
        sent = []
        for k in range(30):
            tx = tx1 if k % 4 else tx2
            d = bytes([k]) * (k + 1) if k != 7 else b""  # (an empty datagram is a datagram too)
            tx.sendto(d, addr)
            sent.append((tx.getsockname(), d))
        big = bytes(range(256)) * 200  # 51200 bytes
        tx1.sendto(big, addr)
        sent.append((tx1.getsockname(), big))
        _wait_readable(rx)
        got, nbytes, refused, error, full, _ = recv_all(rx.fileno(), 4096)
        assert [(a, d) for a, d in got] == sent and nbytes == sum(len(d) for _, d in sent)
        assert ref == (b"first", tx1.getsockname()) and type(got[1][0]) is type(ref[1])
        assert refused == 0 and error == 0 and full is False
        by_sender = {}
        for a, _ in got:
            by_sender.setdefault(a, set()).add(id(a))
        # a sender's datagrams in one run share the tuple (runs of one sender: 3 in a row here)
        assert all(len(ids) < 10 for ids in by_sender.values())
        assert recv_all(rx.fileno(), 4096)[0] == []  # nothing more waiting: no block, no error
    finally:
        for s in (rx, tx1, tx2):
            s.close()


def test_ipv6_addresses_as_recvfrom():
    try:
        rx, addr = _pair(socket.AF_INET6, "::1")
    except OSError:
        pytest.skip("no IPv6 loopback here")
    tx = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    tx.bind(("::1", 0))
    try:
        tx.sendto(b"0", addr)
        _wait_readable(rx)
        ref = rx.recvfrom(16)[1]
        tx.sendto(b"a", addr)
        tx.sendto(b"b", addr)
        _wait_readable(rx)
        got = recv_all(rx.fileno(), 16)[0]
        assert [d for _, d in got] == [b"a", b"b"]
        assert got[0][0] == ref == tx.getsockname() and got[0][0] is got[1][0]
    finally:
        rx.close()
        tx.close()


def test_budget_bounds_one_call():
    rx, addr = _pair()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(10):
            tx.sendto(bytes([k]), addr)
        _wait_readable(rx)
        got, _, _, _, full, _ = recv_all(rx.fileno(), 4)
        assert [d for _, d in got] == [bytes([k]) for k in range(4)] and full is True
        got, _, _, _, full, _ = recv_all(rx.fileno(), 100)
        assert [d for _, d in got] == [bytes([k]) for k in range(4, 10)] and full is False
        assert recv_all(rx.fileno(), 0)[0] == []
    finally:
        rx.close()
        tx.close()


def test_port_unreachable_is_counted_and_skipped():
    """A connected socket that sent to a port nobody listens on gets ECONNREFUSED from its next
    receive (Linux reports the ICMP error there); the datagrams behind it are still read."""
    dead = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dead.bind(("127.0.0.1", 0))
    dead_addr = dead.getsockname()
    dead.close()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    s.connect(dead_addr)
    try:
        s.send(b"x")
        time.sleep(0.05)
        got, _, refused, error, _, _ = recv_all(s.fileno(), 8)
        assert got == [] and refused == 1 and error == 0
    finally:
        s.close()


def test_a_bad_descriptor_is_an_error_not_a_crash():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fd = s.fileno()
    s.close()
    got, _, _, error, _, _ = recv_all(fd, 8)
    assert got == [] and error != 0


def test_more_than_one_batch_in_one_call_and_a_budget_across_batches():
    """recv_all takes datagrams in batches (one recvmmsg each): more than a batch waiting comes
    back whole and in order in one call, a budget that ends inside the second batch stops
    exactly there, and a sender's tuple is shared across the batches."""
    rx, addr = _pair()
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tx1, tx2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent = []
        for k in range(150):
            tx = tx1 if (k // 50) % 2 == 0 else tx2  # runs of 50 from one sender
            tx.sendto(k.to_bytes(2, "big"), addr)
            sent.append(k.to_bytes(2, "big"))
        _wait_readable(rx)
        got, nbytes, _, error, full, _ = recv_all(rx.fileno(), 40)
        assert [d for _, d in got] == sent[:40] and nbytes == 80 and full is True and error == 0
        assert len({id(a) for a, _ in got}) == 1  # one run of one sender: one tuple
        got, _, _, _, full, _ = recv_all(rx.fileno(), 4096)
        assert [d for _, d in got] == sent[40:] and full is False
        assert len({id(a) for a, _ in got}) == 3  # (the first run's rest, the second, the third)
    finally:
        for s in (rx, tx1, tx2):
            s.close()


def test_the_newest_datagrams_kernel_arrival_time_on_the_monotonic_clock():
    """With SO_TIMESTAMPNS set, recv_all gives the kernel's receive time of the newest datagram
    read, on time.monotonic()'s clock: not the first datagram's, not the time of the read.
    Without it, and with nothing read, NaN."""
    import math
    import sys

    from rocketalign.gateway.mavlink.udp import SO_TIMESTAMPNS

    if not sys.platform.startswith("linux"):
        pytest.skip("SO_TIMESTAMPNS is Linux's")
    rx, addr = _pair()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(b"plain", addr)
        _wait_readable(rx)
        got, *_, arrival = recv_all(rx.fileno(), 8)
        assert len(got) == 1 and math.isnan(arrival)
        assert math.isnan(recv_all(rx.fileno(), 8)[5])
        rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        # Linux turns stamping on lazily (a deferred work item when the first socket asks):
        # until then a datagram is stamped when read. Tries until the stamp precedes the read.
        for _ in range(100):
            tx.sendto(b"old", addr)
            time.sleep(0.03)
            t0 = time.monotonic()
            tx.sendto(b"new", addr)
            t1 = time.monotonic()
            time.sleep(0.03)
            got, *_, arrival = recv_all(rx.fileno(), 8)
            t2 = time.monotonic()
            assert [d for _, d in got] == [b"old", b"new"]
            assert t0 - 1e-3 <= arrival <= t2 + 1e-3  # the newest's, never the first's (30 ms before t0)
            if arrival <= t1 + 5e-3:  # (stamped on arrival: 25 ms before the read)
                break
        else:
            pytest.fail("no datagram was stamped before it was read in 100 tries")
        assert t0 - 1e-3 <= arrival <= t1 + 5e-3 and arrival < t2 - 0.02
    finally:
        rx.close()
        tx.close()


def _imu_frames(n, seed):
    import random

    from rocketalign.gateway.mavlink import dialect
    from rocketalign.gateway.mavlink.codec import Packer

    hri, pk, rng = dialect.load().MAVLink_highres_imu_message, Packer(1, 1), random.Random(seed)
    return [pk.pack(hri(k * 1000, *[rng.gauss(0, 1) for _ in range(6)], *([0.0] * 7), 0x3F, 0)) for k in range(n)]


@pytest.mark.parametrize("stamped", [False, True])
def test_recv_scan_is_recv_all_then_scan_datagrams(stamped):
    """Rows.recv_scan (the IMU's read and decode in one call) gives what recv_all followed by
    scan_datagrams from index 0 gives: the same rows, counters and taps for the plain datagrams
    of the IMU's sender at the start, the rest of the read as recv_all's tuples, in order (a
    second sender's datagram, a bad CRC, two frames in one datagram all end the run), and
    recv_all's byte count, budget and arrival time over everything read."""
    import math

    import numpy as np

    from rocketalign.gateway.mavlink.source import HighresImuDecoder
    from rocketalign.gateway.mavlink.udp import SO_TIMESTAMPNS
    from rocketalign.gateway.settings import GatewaySettings

    frames = _imu_frames(40, 1)
    bad = bytearray(frames[13])
    bad[20] ^= 0x10
    imu_tx, other_tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    imu_tx.bind(("127.0.0.1", 0))
    # (sender, datagram): three runs of plain frames, each ended by another kind of datagram
    plan = ([(imu_tx, f) for f in frames[:10]] + [(other_tx, frames[10])] + [(imu_tx, f) for f in frames[11:13]]
            + [(imu_tx, bytes(bad))] + [(imu_tx, f) for f in frames[14:20]] + [(imu_tx, frames[20] + frames[21])]
            + [(imu_tx, f) for f in frames[22:]])
    results = []
    for fused in (True, False):
        rx, addr = _pair()
        if stamped:
            rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        dec = HighresImuDecoder(GatewaySettings())
        counters, taps = {"frames": 0, "accepted": 0}, []
        sid = imu_tx.getsockname()
        try:
            out = []
            for budget in (12, 4096):  # (the first read ends inside the first run: full)
                for tx, d in plan[:12] if budget == 12 else plan[12:]:
                    tx.sendto(d, addr)
                _wait_readable(rx)
                if fused:
                    rest, nbytes, refused, error, full, arrival, taken = dec.fast.recv_scan(
                        rx.fileno(), budget, sid, counters, taps.append)
                else:
                    got, nbytes, refused, error, full, arrival = recv_all(rx.fileno(), budget)
                    end = dec.fast.scan_datagrams(got, 0, sid, counters, taps.append)
                    rest, taken = got[end:], end
                assert refused == 0 and error == 0 and full is (budget == 12)
                # (the stamp's meaning is recv_all's test's: one reading loop gives both. Not
                # compared with the read's time here: the kernel stamps on the wall clock, and a
                # step of it mid-run is the likely cause of a stamp after its read in one CI run)
                assert math.isfinite(arrival) if stamped else math.isnan(arrival)
                out.append((taken, [(a, bytes(d)) for a, d in rest], nbytes))
            b = dec.take_batch()
            results.append((out, dict(counters), taps, b.t.copy(), b.gyro.copy(), b.accel.copy(), dec.counters))
        finally:
            rx.close()
    fused_r, ref = results
    assert fused_r[0] == ref[0] and fused_r[1] == ref[1] and fused_r[2] == ref[2] and fused_r[6] == ref[6]
    for x, y in zip(fused_r[3:6], ref[3:6]):
        np.testing.assert_array_equal(x, y)
    (taken1, rest1, _), (taken2, rest2, nbytes2) = ref[0]
    assert taken1 == 10 and [d for _, d in rest1] == [frames[10], frames[11]]  # (the other sender ends the run)
    # (each read starts a run again: the bad CRC ends the second's after one frame)
    assert taken2 == 1 and rest2[0][1] == bytes(bad) and len(rest2) == len(plan) - 13
    assert nbytes2 == sum(len(d) for _, d in plan[12:]) and ref[1] == {"frames": 11, "accepted": 11}
    imu_tx.close()
    other_tx.close()


def test_recv_scan_takes_a_whole_read_and_a_failing_tap_raises_after_counting():
    from rocketalign.gateway.mavlink.source import HighresImuDecoder
    from rocketalign.gateway.settings import GatewaySettings

    frames = _imu_frames(30, 2)
    rx, addr = _pair()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    dec = HighresImuDecoder(GatewaySettings())
    try:
        for f in frames[:20]:
            tx.sendto(f, addr)
        _wait_readable(rx)
        counters = {"frames": 0, "accepted": 0}
        rest, nbytes, _, error, full, _, taken = dec.fast.recv_scan(rx.fileno(), 4096, tx.getsockname(), counters, None)
        assert rest == [] and taken == 20 and nbytes == sum(map(len, frames[:20])) and not full and error == 0
        assert dec.waiting == 20 and counters == {"frames": 20, "accepted": 20}
        seen = []

        def tap(f):
            seen.append(f)
            if len(seen) == 3:
                raise OSError("disk full")

        for f in frames[20:]:
            tx.sendto(f, addr)
        _wait_readable(rx)
        with pytest.raises(OSError):
            dec.fast.recv_scan(rx.fileno(), 4096, tx.getsockname(), counters, tap)
        # (the frame whose tap raised is counted, as the Python loop counted it, but not added)
        assert counters == {"frames": 23, "accepted": 23} and dec.waiting == 22
        with pytest.raises(TypeError):
            dec.fast.recv_scan(rx.fileno(), 4096, tx.getsockname(), ["not", "a", "dict"], None)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fd = s.fileno()
        s.close()
        rest, _, _, error, _, _, taken = dec.fast.recv_scan(fd, 8, tx.getsockname(), None, None)
        assert rest == [] and taken == 0 and error != 0  # (a bad descriptor: an error, not a crash)
    finally:
        rx.close()
        tx.close()
