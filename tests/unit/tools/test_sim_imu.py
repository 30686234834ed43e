"""The simulated IMU endpoint on a udpin link: it streams to the gateway once the gateway's first
valid frame (its heartbeat) has arrived, and never to a sender of junk."""

import socket

from rocketalign.gateway.mavlink.codec import Packer
from rocketalign.gateway.mavlink.link import open_link
from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer


def test_udpin_endpoint_learns_the_gateway_from_its_heartbeat():
    with open_link("udpin:127.0.0.1:0") as link:
        sim = MavlinkImuStreamer(link)
        port = int(link.address.rsplit(":", 1)[1])
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            junk.sendto(b"\xfd\x09junk", ("127.0.0.1", port))
            assert not sim.wait_peer(0.2)  # junk admits no peer
            with open_link(f"udpout:127.0.0.1:{port}") as gw:
                p = Packer(1, 1)
                gw.send(p.pack(p.mav.heartbeat_encode(18, 8, 0, 0, 3)))
                assert sim.wait_peer(2.0)
                sim.queue([sim.encode(0.0, [0.0, 0.0, 0.0], [0.0, 0.0, -9.8])], backpressure=False)
                sim.flush()
                got = []
                for _ in range(50):
                    gw.wait(0.02)
                    got += gw.recv()
                    if got:
                        break
                assert got, "the gateway got no sample"
            junk.settimeout(0.1)
            try:
                assert junk.recv(2048) is None, "the junk's sender was sent something"
            except socket.timeout:
                pass
        finally:
            junk.close()
