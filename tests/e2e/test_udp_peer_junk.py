"""A running, signing gateway on a udpin ground-station port under junk from 9 source ports
(100 datagrams/s in all: random bytes, unsigned frames, wrongly signed frames): the signed
ground station keeps its full attitude rate, and nothing is sent to the junk's senders."""

import os
import socket
import time

from rocketalign.gateway.mavlink import dialect, signing as sg
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.mavlink.codec import Packer
from rocketalign.tools.harness import spawn_sim_imu, stop_process

ml = dialect.load()


def test_junk_from_nine_ports_does_not_cut_a_signed_ground_station(tmp_path, signed_gateway):
    gw = signed_gateway()
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 8, "--duration", 240)
    key = signed_gateway.key
    cl = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}", signing=sg.Signing(key, tmp_path / "gcs.json"))
    junk = []
    try:
        cl.heartbeat()
        assert cl.wait_for("ATTITUDE_QUATERNION", 15) is not None
        dest = ("127.0.0.1", gw.port("gcs"))
        for _ in range(9):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            junk.append(s)
        plain = Packer(255, 191)
        wrong = Packer(255, 192, sg.Signing(sg.passphrase_key("a guess"), tmp_path / "wrong.json"))
        n0 = cl.counts["ATTITUDE_QUATERNION"]
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 2.0:  # 9 ports x ~11/s = 100 datagrams/s for 2 s
            for s in junk:
                kind = k % 3
                hb = lambda p: p.pack(p.mav.heartbeat_encode(6, 8, 0, 0, 4))  # noqa: E731
                s.sendto(os.urandom(60) if kind == 0 else hb(plain) if kind == 1 else hb(wrong), dest)
                k += 1
            cl.run_for(0.09)
            if k % 90 == 0:
                cl.heartbeat()
        rate = (cl.counts["ATTITUDE_QUATERNION"] - n0) / (time.monotonic() - t0)
        got = 0
        for s in junk:
            while True:
                try:
                    s.recv(65535)
                    got += 1
                except BlockingIOError:
                    break
        assert rate >= 40, rate  # 50/s configured
        assert got == 0  # nothing for addresses that never sent a valid frame
    finally:
        stop_process(sim)
        gw.stop()
        cl.close()
        for s in junk:
            s.close()
    g = gw.summary()["gcs"][0]
    assert g["link"]["peers_seen"] == 1 and g["link"]["peers_evicted"] == 0
    assert g["unsigned"] >= 30 and g["bad_signature"] >= 30
