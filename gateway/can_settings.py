"""Settings of the CAN side of the gateway (a section of the one config model)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CanSettings:
    interface: str = "socketcan"
    channel: str = "vcan0"
    bitrate: int = 1000000
    fd: bool = False
    format: str = "dbc"  # "dbc" (our frame set) or "dronecan" (uavcan.equipment.ahrs.RawIMU)
    node_id: int = 0  # 0: lock on to the first IMU node seen
