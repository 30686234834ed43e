"""The udpin peer table: a peer is admitted on its first valid frame (a good signature where
signing is required), the stalest is evicted when the table is full, and nothing is ever sent
to an address that never sent a valid frame (junk cannot push a ground station out, nor turn
the gateway into a reflector towards its forged source addresses)."""

import os
import random
import socket
import time

from rocketalign.gateway.mavlink import dialect, signing as sg
from rocketalign.gateway.mavlink.codec import LinkPolicy, Packer, StreamDecoders
from rocketalign.gateway.mavlink.link import open_link
from rocketalign.gateway.settings import GatewaySettings

ml = dialect.load()
KEY = sg.passphrase_key("launch pad 39A")


def sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def heartbeat(packer):
    return packer.pack(packer.mav.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 4))


def pump(link, streams, seconds=0.3):
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.wait(0.02)
        out += streams.read(link)
    return out


def received(s):
    n = 0
    while True:
        try:
            s.recv(65535)
            n += 1
        except BlockingIOError:
            return n


def test_junk_and_unsigned_take_no_slot_and_hear_nothing(tmp_path):
    signing = sg.Signing(KEY, tmp_path / "gw.json")
    settings = GatewaySettings(udp_max_peers=8)
    with open_link("udpin:127.0.0.1:0", settings) as link:
        streams = StreamDecoders(policy=LinkPolicy(signing, "required"))
        dest = ("127.0.0.1", link.endpoint.port)
        gcs, junk = sock(), [sock() for _ in range(9)]
        good = Packer(255, 190, sg.Signing(KEY, tmp_path / "gcs.json"))
        wrong = Packer(255, 191, sg.Signing(sg.passphrase_key("a guess"), tmp_path / "wrong.json"))
        plain = Packer(255, 192)
        rng = random.Random(1)
        try:
            for k in range(5):  # junk of every kind from 9 ports, more than the 8 slots
                for i, j in enumerate(junk):
                    kind = (i + k) % 3
                    data = (os.urandom(rng.randrange(1, 300)) if kind == 0
                            else heartbeat(plain) if kind == 1 else heartbeat(wrong))
                    j.sendto(data, dest)
            got = pump(link, streams)
            assert got == [] and not link.connected() and link.peers == {}
            gcs.sendto(heartbeat(good), dest)  # a signed ground station
            for j in junk:
                j.sendto(os.urandom(40), dest)
            got = pump(link, streams)
            assert [m.get_type() for m in got] == ["HEARTBEAT"]
            assert list(link.peers) == [gcs.getsockname()]
            link.send(b"telemetry")
            time.sleep(0.05)
            assert received(gcs) == 1
            assert sum(received(j) for j in junk) == 0  # never sent to an address that sent no valid frame
            c = streams.counters
            assert c["unsigned"] >= 10 and c["bad_signature"] >= 10 and c["accepted"] == 1
            assert link.counters["peers_evicted"] == 0
        finally:
            for s in [gcs, *junk]:
                s.close()


def test_stalest_peer_is_evicted():
    with open_link("udpin:127.0.0.1:0", GatewaySettings(udp_max_peers=2)) as link:
        streams = StreamDecoders(policy=LinkPolicy(None, "permissive"))
        dest = ("127.0.0.1", link.endpoint.port)
        a, b, c = sock(), sock(), sock()
        p = Packer(255, 190)
        try:
            for s in (a, b):
                s.sendto(heartbeat(p), dest)
                pump(link, streams, 0.1)
            a.sendto(heartbeat(p), dest)  # a is fresher than b now
            b.sendto(b"\xfd junk that is not a frame", dest)  # junk does not refresh b
            pump(link, streams, 0.1)
            c.sendto(heartbeat(p), dest)
            pump(link, streams, 0.1)
            assert list(link.peers) == [a.getsockname(), c.getsockname()]
            assert link.counters["peers_evicted"] == 1 and link.counters["peers_seen"] == 3
            link.send(b"x")
            time.sleep(0.05)
            assert (received(a), received(b), received(c)) == (1, 0, 1)
        finally:
            for s in (a, b, c):
                s.close()


def test_flood_from_many_addresses_costs_no_memory_per_address():
    with open_link("udpin:127.0.0.1:0") as link:
        streams = StreamDecoders()
        dest = ("127.0.0.1", link.endpoint.port)
        socks = [sock() for _ in range(50)]
        try:
            for s in socks:
                s.sendto(os.urandom(64), dest)
            pump(link, streams, 0.2)
            assert len(streams._decoders) <= 1 and not link.peers
        finally:
            for s in socks:
                s.close()


def test_datagrams_the_kernel_drops_on_a_full_receive_buffer_are_counted_and_said():
    """A link nobody reads while a kHz burst arrives: the receive buffer fills and the kernel
    drops the rest. The link counts exactly those (the socket's own drop counter), on its next
    service, and says so once; what it did receive plus what the kernel dropped is what was sent."""
    link = open_link("udpin:127.0.0.1:0", GatewaySettings(rcvbuf_bytes=4096))
    tx = sock()
    try:
        dest = ("127.0.0.1", link.endpoint.port)
        packer = Packer(1, 1)
        frame = heartbeat(packer)
        sent = 3000
        for _ in range(sent):
            tx.sendto(frame, dest)
        got = 0
        for _ in range(100):
            chunk = link.recv()
            if not chunk:
                break
            got += len(chunk)
        assert 0 < got < sent
        assert link.counters["kernel_dropped"] == 0  # not looked at yet: once a second, at service
        link.service(time.monotonic())
        assert link.counters["kernel_dropped"] == sent - got
        events = link.drain_events()
        assert len(events) == 1 and events[0].kind == "fault" and f"dropped {sent - got} datagram" in events[0].message
        link.service(time.monotonic() + 5.0)  # nothing new: nothing said
        assert link.drain_events() == [] and link.status()["kernel_dropped"] == sent - got
    finally:
        tx.close()
        link.close()
