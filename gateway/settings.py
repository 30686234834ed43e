"""Settings of the MAVLink side of the gateway (the [gateway] table of the one config model).

Command-line options (``rocketalign gateway --imu ... --gcs ...``) override the endpoint lists
here; the output rates and the mounting are also MAVLink parameters (SR_*, MNT_*), which a
ground station can change and which are then written back into this table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..align.config import SettingsMixin

SIGNING_POLICIES = ("required", "permissive")
FAILOVER_MODES = ("restart", "seamless")
INT32_MAX = 0x7FFFFFFF  # socket buffer sizes are C ints
MAX_ALIGNMENT_UPDATE_S = 1.0


@dataclass
class GatewaySettings(SettingsMixin):
    # identity: QGroundControl and MAVSDK only accept component 1 as the vehicle
    system_id: int = 1
    component_id: int = 1
    # output rates [Hz] (0 switches a stream off); SET_MESSAGE_INTERVAL overrides them until restart
    heartbeat_hz: float = 1.0
    attitude_hz: float = 50.0  # ATTITUDE_QUATERNION and ATTITUDE
    drift_hz: float = 1.0  # ROCKETALIGN_DRIFT_ESTIMATE, NAMED_VALUE_FLOAT, DEBUG_VECT
    status_hz: float = 1.0  # SYS_STATUS, ROCKETALIGN_ALIGN_STATUS, ROCKETALIGN_INPUT_STATUS
    # the alignment's epochs are processed in blocks this long (0: at every epoch edge); in
    # between, the outputs carry the last processed edge's estimates with the gyros, so the
    # refinement (fit, filter, sigmas, phase) they show lags by up to this much; the
    # alignment's results are the same (README, "Speed and memory")
    alignment_update_s: float = 0.5
    mounting_deg: tuple = (0.0, 0.0, 0.0)  # IMU -> vehicle, [pitch, roll, yaw] PSINS order
    bind_host: str = "127.0.0.1"  # servers written without a host (udpin::14550) bind this
    # endpoints used when the command line names none
    imu: tuple = ("udpin:127.0.0.1:14560",)
    gcs: tuple = ("udpout:127.0.0.1:14550",)
    # IMU lock-on: 0 (or -1 for the instance) = the first IMU heard
    imu_system_id: int = 0
    imu_component_id: int = 0
    imu_instance: int = -1  # HIGHRES_IMU.id
    imu_timeout_s: float = 0.5  # no sample for this long: the IMU is lost (SYS_STATUS, STATUSTEXT)
    imu_failover: str = "restart"  # switching to another --imu restarts the alignment; "seamless"
    #                                if all --imu are paths to the same IMU (same clock)
    require_fields_updated: bool = True  # HIGHRES_IMU must flag gyro and accel fields as updated
    accept_mavlink1: bool = False  # MAVLink 1 frames (never accepted when signing is required)
    # links
    rcvbuf_bytes: int = 4 << 20
    sndbuf_bytes: int = 1 << 20
    udp_max_peers: int = 8
    tcp_max_clients: int = 8
    tcp_max_queue_bytes: int = 1 << 20  # a client that lets more pile up is disconnected
    tcp_reconnect_min_s: float = 0.5
    tcp_reconnect_max_s: float = 10.0
    # MAVLink 2 signing (off unless a passphrase or key file is given here or on the command line)
    signing_passphrase_file: str = ""
    signing_key_file: str = ""
    signing_policy: str = "required"  # incoming on ground-station links
    signing_imu_policy: str = "permissive"  # incoming on IMU links
    signing_link_policy: dict = field(default_factory=dict)  # endpoint string -> policy override
    signing_link_id: int = 0
    signing_state_file: str = ""  # default: $XDG_STATE_HOME/rocketalign/signing-<key id>.json
    # STATUSTEXT: repeated fault messages of one kind at most this often (counted in between)
    statustext_min_interval_s: float = 1.0

    def validate(self) -> None:
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 1 <= v <= 255:
                raise ValueError(f"gateway.{name} must be an integer 1..255, got {v!r}")
        for name in ("imu_system_id", "imu_component_id"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= 255:
                raise ValueError(f"gateway.{name} must be an integer 0..255 (0: first heard), got {v!r}")
        if not isinstance(self.imu_instance, int) or not -1 <= self.imu_instance <= 255:
            raise ValueError("gateway.imu_instance must be -1 (first heard) or 0..255")
        for name in ("heartbeat_hz", "attitude_hz", "drift_hz", "status_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1000):
                raise ValueError(f"gateway.{name} must be in [0, 1000] Hz, got {v!r}")
        v = self.alignment_update_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= MAX_ALIGNMENT_UPDATE_S:
            raise ValueError(f"gateway.alignment_update_s must be in [0, {MAX_ALIGNMENT_UPDATE_S:g}] s, got {v!r}")
        if len(self.mounting_deg) != 3 or not all(math.isfinite(float(x)) for x in self.mounting_deg):
            raise ValueError("gateway.mounting_deg must be three finite angles [pitch, roll, yaw]")
        v = self.imu_timeout_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.01 <= v <= 60:
            raise ValueError(f"gateway.imu_timeout_s must be in [0.01, 60] s, got {v!r}")
        if self.imu_failover not in FAILOVER_MODES:
            raise ValueError(f"gateway.imu_failover must be one of {FAILOVER_MODES}")
        for name in ("signing_policy", "signing_imu_policy"):
            if getattr(self, name) not in SIGNING_POLICIES:
                raise ValueError(f"gateway.{name} must be one of {SIGNING_POLICIES}")
        if not isinstance(self.signing_link_policy, dict):
            raise ValueError(f"gateway.signing_link_policy must be a table of endpoint = policy, got {self.signing_link_policy!r}")
        for k, v in self.signing_link_policy.items():
            if v not in SIGNING_POLICIES:
                raise ValueError(f"gateway.signing_link_policy[{k!r}] must be one of {SIGNING_POLICIES}")
        if not 0 <= self.signing_link_id <= 255:
            raise ValueError("gateway.signing_link_id must be 0..255")
        if not 0 < self.tcp_reconnect_min_s <= self.tcp_reconnect_max_s:
            raise ValueError("need 0 < tcp_reconnect_min_s <= tcp_reconnect_max_s")
        for name in ("rcvbuf_bytes", "sndbuf_bytes", "udp_max_peers", "tcp_max_clients", "tcp_max_queue_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= INT32_MAX:
                raise ValueError(f"gateway.{name} must be an integer 1..{INT32_MAX}, got {v!r}")
        for name in ("imu", "gcs"):
            from .mavlink.link import parse_endpoint

            specs = getattr(self, name)
            if isinstance(specs, str) or not all(isinstance(x, str) for x in specs):
                raise ValueError(f"gateway.{name} must be a list of endpoint strings, got {specs!r}")
            for spec in specs:
                if not spec.lower().startswith("can:"):
                    try:
                        parse_endpoint(spec)
                    except ValueError as e:
                        raise ValueError(f"gateway.{name}: {e}") from None
        if self.statustext_min_interval_s < 0:
            raise ValueError("gateway.statustext_min_interval_s must be >= 0")

    def policy_for(self, spec: str, imu: bool) -> str:
        return self.signing_link_policy.get(spec, self.signing_imu_policy if imu else self.signing_policy)
