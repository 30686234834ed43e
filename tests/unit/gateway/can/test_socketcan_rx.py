"""The direct SocketCAN reader: frame layouts, ancillary data, and the kernel's drop count.

This kernel has no SocketCAN, so the reader is driven here through a UDP socket on loopback:
the same recvmsg, the same SO_RXQ_OVFL drop count (UDP queues and drops like a CAN raw socket),
datagrams laid out as struct can_frame / canfd_frame. The lane runs it on a real vcan0."""

import select
import socket
import struct
import time

import can
import pytest

from rocketalign.gateway.can.socketcan_rx import (CANFD_MTU, SO_RXQ_OVFL, SO_TIMESTAMPNS, SocketcanReader,
                                                   parse_ancillary, parse_frame)
from rocketalign.gateway.can.source import socketcan_reader


def raw_frame(can_id, data, fd=False):
    size = 64 if fd else 8
    return struct.pack("=IB3x", can_id, len(data)) + bytes(data) + bytes(size - len(data))


def test_frame_layouts_read_like_python_can_messages():
    f = parse_frame(raw_frame(0x123, b"\x01\x02\x03"), 12.5)
    assert (f.arbitration_id, bytes(f.data), f.dlc, f.is_extended_id, f.is_fd, f.timestamp) == (0x123, b"\x01\x02\x03", 3,
                                                                                                False, False, 12.5)
    assert not f.is_error_frame and not f.is_remote_frame
    f = parse_frame(raw_frame(0x80000000 | 0x1ABCDE01, bytes(range(64)), fd=True))
    assert f.is_extended_id and f.is_fd and f.arbitration_id == 0x1ABCDE01 and bytes(f.data) == bytes(range(64))
    assert len(raw_frame(0, b"", fd=True)) == CANFD_MTU
    err = parse_frame(raw_frame(0x20000000 | 0x40, bytes(8)))
    assert err.is_error_frame and err.arbitration_id == 0x40  # bus-off class, as python-can masks it
    assert parse_frame(raw_frame(0x40000000 | 0x10, b"")).is_remote_frame
    # what a raw CAN socket never delivers is refused, not guessed at
    assert parse_frame(b"\x00" * 8) is None
    assert parse_frame(struct.pack("=IB3x", 0x10, 9) + bytes(8)) is None  # classic frame longer than 8
    assert parse_frame(struct.pack("=IB3x", 0x10, 65) + bytes(64)) is None


def test_ancillary_data_gives_the_receive_time_and_the_drop_count():
    anc = [(socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("@ll", 1700000000, 250_000_000)),
           (socket.SOL_SOCKET, SO_RXQ_OVFL, struct.pack("=I", 17))]
    stamp, drops = parse_ancillary(anc)
    assert stamp == pytest.approx(1700000000.25) and drops == 17
    assert parse_ancillary([]) == (None, None)
    assert parse_ancillary([(socket.SOL_SOCKET, SO_RXQ_OVFL, b"\x01")]) == (None, None)  # truncated: ignored


@pytest.fixture
def loopback_pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a few dozen frames: easy to overrun
    rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    yield rx, tx
    rx.close()
    tx.close()


def test_frames_the_kernel_dropped_are_counted_exactly(loopback_pair):
    rx, tx = loopback_pair
    reader = SocketcanReader(rx)
    assert reader.counts_drops
    sent = 2000
    for k in range(sent):  # nobody reads: the receive buffer fills and the kernel drops the rest
        tx.send(raw_frame(0x100 + k % 8, struct.pack("<I", k), fd=True))
    got = []
    for _ in range(100):
        chunk = reader.read(0.0, 10_000)
        if not chunk:
            break
        got += chunk
    assert 0 < len(got) < sent
    assert all(f.is_fd and f.timestamp > 1e9 for f in got)
    assert reader.kernel_dropped == 0  # the count rides on frames queued after a drop...
    tx.send(raw_frame(0x100, struct.pack("<I", sent), fd=True))
    last = reader.read(1.0, 10)
    assert [struct.unpack("<I", bytes(f.data))[0] for f in last] == [sent]
    assert reader.kernel_dropped == sent - len(got)  # ...and then it is exact
    seq = [struct.unpack("<I", bytes(f.data))[0] for f in got]
    assert seq == sorted(seq) and seq[0] == 0  # what was kept came in order, the first ones


def test_a_read_returns_every_waiting_frame_up_to_the_cap_and_waits_only_when_none_is(loopback_pair):
    rx, tx = loopback_pair
    reader = SocketcanReader(rx)
    for k in range(5):
        tx.send(raw_frame(0x10 + k, b"\x00"))
    select.select([rx], [], [], 1.0)
    assert [f.arbitration_id for f in reader.read(5.0, 3)] == [0x10, 0x11, 0x12]
    assert [f.arbitration_id for f in reader.read(5.0, 100)] == [0x13, 0x14]
    t0 = time.monotonic()
    assert reader.read(0.2, 100) == []
    assert 0.15 <= time.monotonic() - t0 < 2.0
    tx.send(b"\x00" * 5)  # not a CAN frame: counted and skipped
    tx.send(raw_frame(0x20, b"\x01"))
    select.select([rx], [], [], 1.0)
    time.sleep(0.05)
    assert [f.arbitration_id for f in reader.read(0.5, 100)] == [0x20] and reader.bad_frames == 1


def test_only_a_socketcan_bus_is_read_directly():
    bus = can.Bus(interface="virtual", channel="socketcan-rx-test")
    try:
        assert socketcan_reader(bus) is None  # read through bus.recv as before
    finally:
        bus.shutdown()


def test_the_can_source_counts_every_kernel_drop_and_says_it_at_most_once_a_second(loopback_pair, monkeypatch):
    """The CAN source over the reader (here on the loopback UDP pair in place of a raw CAN
    socket): drops counted at once, across bursts, and said once a second at most."""
    from rocketalign.config import Config
    from rocketalign.gateway.can import source as can_source
    from rocketalign.gateway.imu_source import open_source

    rx, tx = loopback_pair
    src = open_source("can:virtual:socketcan-rx-drops?format=dbc-fd", Config())
    src.reader = SocketcanReader(rx)

    def burst(n):
        for k in range(n):
            tx.send(raw_frame(0x7F0, struct.pack("<I", k), fd=True))

    def read_all():
        for _ in range(100):
            before = src.counters()["frames_in"]
            src.read(0.0)
            if src.counters()["frames_in"] == before:
                return

    def next_frame_tells():  # (the count rides on the next frame queued)
        tx.send(raw_frame(0x7F0, b"\xff\xff\xff\xff", fd=True))
        select.select([rx], [], [], 1.0)
        src.read(0.5)

    try:
        burst(2000)
        read_all()
        next_frame_tells()
        c = src.counters()
        first = c["kernel_dropped_frames"]
        assert first > 0 and c["frames_in"] + first == 2001, c
        said = [e for e in src.drain_events() if "kernel dropped" in e.message]
        assert len(said) == 1 and said[0].kind == "fault" and f"dropped {first} frame(s)" in said[0].message
        burst(2000)  # a second burst within the second: counted, not said yet
        read_all()
        next_frame_tells()
        c = src.counters()
        assert c["kernel_dropped_frames"] > first and c["frames_in"] + c["kernel_dropped_frames"] == 4002, c
        assert c["unreadable_frames"] == 0
        assert not [e for e in src.drain_events() if "kernel dropped" in e.message]
        monkeypatch.setattr(can_source, "KERNEL_DROPS_SAID_EVERY_S", 0.0)
        src.read(0.0)  # the next look after the second has passed says the rest
        said = [e.message for e in src.drain_events() if "kernel dropped" in e.message]
        assert said == [said[0]] and f"dropped {c['kernel_dropped_frames'] - first} frame(s)" in said[0]
        tx.send(b"\x00" * 5)  # not a CAN frame: counted, the source goes on
        next_frame_tells()
        c2 = src.counters()
        assert c2["unreadable_frames"] == 1 and c2["frames_in"] == c["frames_in"] + 1
    finally:
        src.reader = None
        src.close()
