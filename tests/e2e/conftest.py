import os
import socket

import pytest

from rocketalign.config import Config
from rocketalign.gateway.mavlink import signing as sg
from rocketalign.tools.harness import GatewayProcess

PASSPHRASE = "launch pad 39A"


def _free_udp_port() -> int:
    """A loopback UDP port nobody holds right now (for a peer that must bind it itself)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="session")
def free_udp_port():
    return _free_udp_port


@pytest.fixture
def signed_gateway(tmp_path):
    """``start()`` starts a gateway (udpin IMU and ground-station ports) that requires signed
    ground stations; called again it restarts it on the same files in ``tmp_path`` (config,
    passphrase file 0600, signing state). ``start.key``: the signing key."""
    cfg_path = tmp_path / "gw.toml"
    cfg = Config()
    cfg.gateway.signing_state_file = str(tmp_path / "signing-state.json")
    cfg.save(cfg_path, keys=[("gateway", "signing_state_file")])
    secret = tmp_path / "pass.txt"
    secret.write_text(PASSPHRASE + "\n")
    os.chmod(secret, 0o600)

    def start(*extra):
        return GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--config", cfg_path,
                               "--signing-passphrase-file", secret, "--quiet", *extra], tmp_path)

    start.key = sg.passphrase_key(PASSPHRASE)
    return start
