"""The CAN formats by name, the one table that knows them: ``dbc`` / ``dbc-fd`` (our frame set,
rocketalign_imu.dbc, classic or FD) and ``dronecan`` (uavcan.equipment.ahrs.RawIMU).
Every part that takes a format name (settings, the source, logs, the simulated IMU, the
benchmarks, the command line) gets its decoder or encoder here."""

from __future__ import annotations

from typing import Optional

CAN_FORMATS = ("dbc", "dbc-fd", "dronecan")
DEFAULT_NODE_ID = {"dbc": 1, "dbc-fd": 1, "dronecan": 42}  # what an encoder uses for node id 0


def check_format(can_format: Optional[str]) -> str:
    """The format name, lower case (default "dbc"); ValueError if it is not one of CAN_FORMATS."""
    fmt = (can_format or "dbc").lower()
    if fmt not in CAN_FORMATS:
        raise ValueError(f"unknown CAN format {can_format!r}; known: {', '.join(CAN_FORMATS)}")
    return fmt


def make_decoder(can_format: str, node_id: int = 0, reorder_window_frames: int = 1, interval_s=None):
    """The frame decoder of a format: dbc and dbc-fd are one decoder (classic or FD is told by
    the identifier), dronecan has its own. Both count into DECODER_COUNTER_NAMES."""
    fmt = check_format(can_format)
    if fmt == "dronecan":
        from .dronecan_imu import DroneCanImuDecoder  # imports the dronecan package: only when used

        return DroneCanImuDecoder(node_id, interval_s=interval_s)
    from .dbc_decoder import DbcImuDecoder

    return DbcImuDecoder(node_id, reorder_window_frames, interval_s)


class FormatEncoder:
    """The frame encoder of a format: ``encode(t, gyro, accel, interval_s, counts=None)`` gives,
    per sample, its frames as (arbitration_id, data); ``extended`` / ``fd`` say how they go on
    the bus. ``node`` is the underlying encoder (a DroneCAN node also answers on the bus:
    :meth:`service`)."""

    def __init__(self, can_format: str, node_id: int = 0, bus=None):
        self.format = fmt = check_format(can_format)
        self.node_id = int(node_id) or DEFAULT_NODE_ID[fmt]
        if fmt == "dronecan":
            from .dronecan_imu import RawImuNode

            self.node = RawImuNode(self.node_id, bus=bus)
            self.extended, self.fd = True, False
        else:
            from .encoder import ImuFrameEncoder

            self.node = ImuFrameEncoder(node_id=self.node_id, fd=fmt == "dbc-fd")
            self.extended, self.fd = False, fmt == "dbc-fd"

    def encode(self, t, gyro, accel, interval_s: float, counts=None) -> list:
        if self.format == "dronecan":  # DroneCAN's transfer ids count on their own
            return self.node.encode(t, gyro, accel, interval_s)
        return self.node.encode_rates(t, gyro, accel, interval_s, counts=counts)

    def service(self) -> list:
        """Frames the node sends on its own (DroneCAN NodeStatus, GetNodeInfo answers)."""
        return self.node.service() if self.format == "dronecan" else []
