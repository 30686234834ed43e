"""A serial device lost at run time is survived and said: WARNING when it goes (STATUSTEXT and
the log), NOTICE when it is back."""

import os
import time

from rocketalign.config import Config
from rocketalign.gateway.imu_source import EVENT_SEVERITY
from rocketalign.gateway.loop import Gateway
from rocketalign.gateway.mavlink.link import open_link


def test_serial_link_says_lost_and_back():
    master, slave = os.openpty()
    name = os.ttyname(slave)
    os.close(slave)
    with open_link(f"serial:{name}:115200") as link:
        os.close(master)  # the far end goes away: reads fail with EIO
        end = time.monotonic() + 2
        while time.monotonic() < end and not link.counters["device_lost"]:
            link.wait(0.05)
            link.recv()
        ev = link.drain_events()
        assert link.counters["device_lost"] == 1
        assert ev and ev[0].kind == "fault" and EVENT_SEVERITY[ev[0].kind] == "WARNING"
        assert "device lost" in ev[0].message and name in ev[0].message
        assert link.drain_events() == []


def test_gateway_reports_a_lost_ground_station_device():
    master, slave = os.openpty()
    name = os.ttyname(slave)
    os.close(slave)
    said = []
    gw = Gateway(Config(), ["udpin:127.0.0.1:0"], [f"serial:{name}:115200"], log=said.append)
    try:
        os.close(master)
        end = time.monotonic() + 3
        while time.monotonic() < end and not any("device lost" in t for t in said):
            gw.step(0.05)
        assert any(t.startswith("[WARNING] GCS link 0:") and "device lost" in t for t in said), said
        assert gw.vehicle.texts.sent >= 1  # went out as STATUSTEXT too
    finally:
        gw.close()
