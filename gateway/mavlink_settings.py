"""Settings of the MAVLink side of the gateway (a section of the one config model)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class GatewaySettings:
    system_id: int = 1
    component_id: int = 1  # QGroundControl and MAVSDK only accept component 1 as the vehicle
    heartbeat_hz: float = 1.0
    attitude_hz: float = 50.0
    drift_hz: float = 1.0
    status_hz: float = 1.0
    mounting_deg: tuple = (0.0, 0.0, 0.0)  # IMU -> vehicle, [pitch, roll, yaw] PSINS order
    bind_host: str = "127.0.0.1"
