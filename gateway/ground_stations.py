"""The gateway's ground-station side: the links to the ground stations, the bounded work spent
reading each (a flood must never starve the IMU and the outputs), the counts of what they sent
that was rejected, and one send to all of them. What the messages mean is the vehicle's business
(:mod:`.mavlink.vehicle`); the loop (:mod:`.loop`) decides when to read and what to send.
"""

from __future__ import annotations

import selectors
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from .imu_source import EVENT_SEVERITY
from .mavlink.codec import LinkPolicy, StreamDecoders, new_counters
from .mavlink.link import open_link

# Work on a ground-station link is bounded (a flood must not starve the IMU and the outputs):
# at most this many datagrams per second are decoded, in bursts up to GCS_BURST; what waits
# beyond that is dropped unread and counted (the link's over_budget_dropped). A ground station
# sends tens of messages a second, a parameter download a few hundred.
GCS_DATAGRAMS_PER_S = 2000.0
GCS_BURST = 256.0


@dataclass
class GcsLink:
    spec: str
    link: object
    policy: LinkPolicy
    counters: dict = field(default_factory=new_counters)
    rejected: dict = field(default_factory=dict)
    streams: Optional[StreamDecoders] = None
    reported_rejected: int = 0
    tokens: float = GCS_BURST  # datagrams it may still decode now (refilled GCS_DATAGRAMS_PER_S)
    tokens_t: float = 0.0


class GroundStations:
    """The ground-station links of one gateway, registered in every selector of ``selectors_all``
    (key data ``("gcs", i)``); ``report(severity, text, limit=True)`` says what happens."""

    def __init__(self, specs, settings, signing, tap: Optional[Callable], selectors_all, report: Callable):
        self.report = report
        self.links: list = []
        for i, spec in enumerate(specs):
            link = open_link(spec, settings)
            pol = LinkPolicy(signing, settings.policy_for(spec, imu=False), settings.accept_mavlink1)
            g = GcsLink(spec, link, pol)
            g.streams = StreamDecoders(g.counters, pol, tap, g.rejected)
            self.links.append(g)
            for sel in selectors_all:
                sel.register(link.fileno(), selectors.EVENT_READ, ("gcs", i))

    def __len__(self) -> int:
        return len(self.links)

    def read(self, i: int) -> list:
        """The messages link ``i`` has (within its budget on a datagram link); new rejections said."""
        g = self.links[i]
        link = g.link
        if link.datagram:  # bounded work per datagram link, the excess dropped unread (Link.recv_budget)
            now = time.monotonic()
            g.tokens = min(GCS_BURST, g.tokens + (now - g.tokens_t) * GCS_DATAGRAMS_PER_S)
            g.tokens_t = now
            link.recv_budget = int(g.tokens)
            before = link.counters["chunks_in"]
            msgs = g.streams.read(link)
            g.tokens -= link.counters["chunks_in"] - before
        else:
            msgs = g.streams.read(link)
        n = g.counters["signing_rejected"] + g.counters["mavlink1"] + g.counters["unknown_ids"]
        if n > g.reported_rejected:
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(g.rejected.items()))
            self.report("WARNING", f"GCS link {i}: {n} frames rejected ({kinds})")
            g.reported_rejected = n
        return msgs

    def send_all(self, data: bytes) -> None:
        for g in self.links:
            g.link.send(data)

    def service(self, now: float) -> None:
        for i, g in enumerate(self.links):
            g.link.service(now)
            for ev in g.link.drain_events():  # a serial device lost or back
                self.report(EVENT_SEVERITY[ev.kind], f"GCS link {i}: {ev.message}", limit=False)

    def addresses(self) -> list:
        return [g.link.address for g in self.links]

    def summary(self) -> list:
        return [{"spec": g.spec, **g.counters, "rejected": dict(g.rejected), "link": g.link.status()} for g in self.links]

    def close(self) -> None:
        for g in self.links:
            g.link.close()
