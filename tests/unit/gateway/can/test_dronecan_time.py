"""DroneCAN RawIMU with timestamp 0 ("unknown"): the first sample's time is the frame's own
receive time (a log's time stamp), never this computer's clock, so a log gives the same
result every time it is read."""

import can
import numpy as np

from rocketalign.gateway.dronecan_imu import DroneCanImuDecoder, RawImuNode, pack_raw_imu


def decode(log_t0):
    node = RawImuNode(42)
    dec = DroneCanImuDecoder()
    for k in range(5):
        p = pack_raw_imu(0, 0.01, [0, 0, 0], [1e-3, 0, 0], [0, 0, -9.8], [0, 0, -0.098])
        for j, (fid, d) in enumerate(node.frames(p)):
            dec.feed_message(can.Message(timestamp=log_t0 + 0.01 * k + 1e-4 * j, arbitration_id=fid, data=d,
                                         is_extended_id=True))
    return dec.take(), dec.counters, j


def test_timestamp_zero_starts_at_the_frames_time():
    b, c, last = decode(1000.0)
    assert c["timestamp_unknown"] == 5
    t_end0 = 1000.0 + 1e-4 * last  # the last frame of the first transfer
    np.testing.assert_allclose(b.t, t_end0 + 0.01 * np.arange(5) - 0.005, atol=2e-6)
    b2, _, _ = decode(1000.0)
    np.testing.assert_array_equal(b.t, b2.t)  # the same log, the same times
