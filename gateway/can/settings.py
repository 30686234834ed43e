"""Settings of the CAN side of the gateway (the [can] table of the one config model).

The bus is chosen like every python-can tool chooses it: the endpoint ``can:INTERFACE:CHANNEL``
on the command line, else ``interface`` / ``channel`` here, else python-can's own configuration
(``~/.canrc``, ``can.ini``, ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` ...; a section
of that file is picked with ``config_context``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ...align.config import SettingsMixin
from .formats import CAN_FORMATS


@dataclass
class CanSettings(SettingsMixin):
    interface: str = ""  # python-can interface: socketcan, virtual, slcan, serial, socketcand...; "" = python-can's config
    channel: str = ""  # vcan0, can0, /dev/ttyACM0@115200, socket://host:port...; "" = python-can's config
    bitrate: int = 0  # bit/s; 0 = leave it to the interface (SocketCAN sets it with `ip link`)
    fd: bool = False  # open the bus for CAN FD frames (always done for format "dbc-fd")
    data_bitrate: int = 0  # CAN FD data phase, bit/s; 0 = interface default
    bus_options: dict = field(default_factory=dict)  # more python-can Bus arguments (host, port, ...)
    config_context: str = ""  # section of the python-can config file
    format: str = "dbc"  # "dbc" / "dbc-fd" (rocketalign_imu.dbc) or "dronecan" (uavcan.equipment.ahrs.RawIMU)
    node_id: int = 0  # IMU node to use; 0: lock on to the first one heard
    reorder_window_frames: int = 1  # frames a complete sample waits for an older, incomplete one
    imu_rate_hz: float = 0.0  # 0: the sample interval is measured from the stream
    reopen_initial_s: float = 0.1  # a bus that went down is reopened after this...
    reopen_max_s: float = 5.0  # ...doubling up to this
    error_frames_reopen: int = 0  # this many error frames within one second reopen the bus (0: never)
    rcvbuf_bytes: int = 4 << 20  # SocketCAN receive buffer: a kHz IMU must survive the reader being busy
    idle_flush_s: float = 0.02  # no frame for this long: held samples are released
    stale_s: float = 0.5  # no sample for this long: the source is not healthy

    def validate(self) -> None:
        if self.format not in CAN_FORMATS:
            raise ValueError(f"can.format must be one of {CAN_FORMATS}, got {self.format!r}")
        top = 127 if self.format == "dronecan" else 15
        if not isinstance(self.node_id, int) or not 0 <= self.node_id <= top:
            raise ValueError(f"can.node_id must be 0 (first heard) or 1..{top} for format {self.format}, got {self.node_id!r}")
        for name in ("bitrate", "data_bitrate", "reorder_window_frames", "error_frames_reopen", "rcvbuf_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"can.{name} must be a non-negative integer, got {v!r}")
        for name in ("imu_rate_hz", "reopen_initial_s", "reopen_max_s", "idle_flush_s", "stale_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"can.{name} must be a finite non-negative number, got {v!r}")
        if not 0 < self.reopen_initial_s <= self.reopen_max_s:
            raise ValueError("need 0 < can.reopen_initial_s <= can.reopen_max_s")
        if not isinstance(self.bus_options, dict):
            raise ValueError("can.bus_options must be a table of python-can Bus arguments")


def can_settings(settings) -> CanSettings:
    """Accept the whole Config, a CanSettings, or None."""
    if settings is None:
        return CanSettings()
    return getattr(settings, "can", settings)
