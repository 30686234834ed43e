import socket

import pytest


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
