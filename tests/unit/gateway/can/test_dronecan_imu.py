"""DroneCAN uavcan.equipment.ahrs.RawIMU: our packing and framing bit for bit against the dronecan
package, our decoding against dronecan's, a real dronecan Node's frames, FRD -> RFU, and the
faults DroneCAN's transport can and cannot survive.

DroneCAN RawIMU with timestamp 0 ("unknown"): the first sample's time is the frame's own
receive time (a log's time stamp), never this computer's clock, so a log gives the same
result every time it is read."""

import can
import numpy as np
import pytest

dronecan = pytest.importorskip("dronecan")
from dronecan import transport  # noqa: E402

from rocketalign.align.frames import frd_to_rfu  # noqa: E402
from rocketalign.gateway.can.dronecan_imu import (  # noqa: E402
    DroneCanDriver, DroneCanImuDecoder, RawImuNode, pack_raw_imu, raw_imu_type, unpack_raw_imu)
from rocketalign.tools.sim_imu.can import FrameFaults  # noqa: E402
from rocketalign.sim.faults import FaultInjector, FaultSpec  # noqa: E402


def samples(n=50, seed=1):
    rng = np.random.default_rng(seed)
    t = 3.0 + 0.01 * np.arange(n)
    g = rng.normal(0, 0.02, (n, 3))
    a = rng.normal(0, 0.5, (n, 3)) + [0.0, 0.0, 9.8]
    return t, g, a


@pytest.mark.parametrize("fd", [False, True])
def test_frames_are_bit_exact_with_dronecans_own_encoding(fd):
    t, g, a = samples()
    node = RawImuNode(42, fd=fd)
    per = node.encode(t, g, a, 0.01)
    assert all(len(s) == (1 if fd else 7) for s in per)
    for k, frs in enumerate(per):
        tr = transport.Transfer()
        tr.from_frames([transport.Frame(fid, d, canfd=fd) for fid, d in frs])  # dronecan decodes ours
        ref = transport.Transfer(payload=tr.payload, source_node_id=42, transfer_id=k & 31, transfer_priority=8, canfd=fd)
        assert [(f.message_id, bytes(f.bytes)) for f in ref.to_frames()] == frs
        assert tr.payload.timestamp.usec == round((t[k] + 0.005) * 1e6)
        np.testing.assert_allclose(list(tr.payload.rate_gyro_integral), np.array(g[k])[[1, 0, 2]] * [1, 1, -1] * 0.01,
                                   rtol=1e-6, atol=1e-10)  # residual carried: ~1 float32 ulp


def test_our_decoder_reads_what_dronecan_reads():
    rng = np.random.default_rng(5)
    cls, dtid, seed = raw_imu_type()
    dec = DroneCanImuDecoder(interval_s=None)
    expect = []
    for k in range(40):
        m = cls()
        m.timestamp.usec = 1_000_000 + 2500 * k
        m.integration_interval = 0.0025
        m.rate_gyro_latest = list(rng.normal(0, 1, 3))
        m.rate_gyro_integral = list(rng.normal(0, 1e-3, 3))
        m.accelerometer_latest = list(rng.normal(0, 9, 3))
        m.accelerometer_integral = list(rng.normal(0, 0.03, 3))
        m.covariance = list(rng.normal(0, 1, int(rng.integers(0, 10))))  # ignored, any length
        tr = transport.Transfer(payload=m, source_node_id=9, transfer_id=k & 31, transfer_priority=8)
        frames = tr.to_frames()
        back = transport.Transfer()
        back.from_frames(frames)
        p = back.payload
        u = unpack_raw_imu(bytes(tr.payload))
        assert u[0] == p.timestamp.usec and u[1] == pytest.approx(p.integration_interval)
        assert list(u[3]) == list(p.rate_gyro_integral) and list(u[5]) == list(p.accelerometer_integral)
        expect.append((p.timestamp.usec * 1e-6 - 0.5 * p.integration_interval,
                       frd_to_rfu(list(p.rate_gyro_integral)) / p.integration_interval,
                       frd_to_rfu(list(p.accelerometer_integral)) / p.integration_interval))
        for f in frames:
            dec.feed(f.message_id, bytes(f.bytes), True)
    b = dec.take()
    np.testing.assert_allclose(b.t, [e[0] for e in expect], atol=1e-12)
    np.testing.assert_allclose(b.gyro, [e[1] for e in expect], rtol=1e-12)
    np.testing.assert_allclose(b.accel, [e[2] for e in expect], rtol=1e-12)
    assert dec.counters["samples_out"] == 40 and dec.node_id == 9


def test_a_real_dronecan_node_broadcasting_rawimu_is_decoded_and_its_nodestatus_counted():
    """dronecan's own Node.broadcast (the way an existing DroneCAN IMU node sends) through our
    driver, and its NodeStatus; the decoder takes the IMU data and notes the node's status."""
    cls, _, _ = raw_imu_type()
    drv = DroneCanDriver()
    node = dronecan.node.Node(drv, node_id=77)
    node.mode = dronecan.uavcan.protocol.NodeStatus().MODE_MAINTENANCE  # 2: non-zero, to see the bits
    node.health = dronecan.uavcan.protocol.NodeStatus().HEALTH_WARNING  # 1
    t, g, a = samples(20)
    for k in range(20):
        m = cls()
        m.timestamp.usec = int(round((t[k] + 0.005) * 1e6))
        m.integration_interval = 0.01
        fr = np.array(g[k])[[1, 0, 2]] * [1, 1, -1]
        m.rate_gyro_integral = list(fr * 0.01)
        m.accelerometer_integral = list(np.array(a[k])[[1, 0, 2]] * [1, 1, -1] * 0.01)
        node.broadcast(m)
    node._send_node_status()
    dec = DroneCanImuDecoder()
    for fid, data, ext, fd in drv.take():
        dec.feed(fid, data, ext)
    b = dec.take()
    np.testing.assert_allclose(b.t, t, atol=1e-9)
    np.testing.assert_allclose(b.gyro, g, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.accel, a, rtol=1e-6)
    assert dec.counters["node_status"] == 1 and dec.nodes[77]["mode"] == 2 and dec.nodes[77]["health"] == 1


def test_other_nodes_messages_and_standard_ids_are_counted_not_used():
    t, g, a = samples(10)
    mine = RawImuNode(42).encode(t, g, a, 0.01)
    other = RawImuNode(43).encode(t, g, a, 0.01)
    dec = DroneCanImuDecoder(node_id=42)
    for s1, s2 in zip(mine, other):
        for fid, d in s2 + s1:
            dec.feed(fid, d, True)
    dec.feed(0x123, b"\x00" * 8, False)
    dec.feed((16 << 24) | (1001 << 8) | 42, b"\xc0", True)  # another message type, single frame
    b = dec.take()
    c = dec.counters
    assert len(b) == 10 and c["foreign_imu"] == 70 and c["unknown_ids"] == 1 and c["other_messages"] == 1


def test_duplicated_frames_are_skipped_other_faults_cost_the_transfer():
    t, g, a = samples(600)
    per = RawImuNode(42).encode(t, g, a, 0.01)
    for spec, lossless in ((FaultSpec(duplicate=0.02, seed=1), True), (FaultSpec(drop=0.01, corrupt=0.005, seed=2), False)):
        inj = FaultInjector(spec)
        ff = FrameFaults(inj)
        dec = DroneCanImuDecoder()
        for s in per:
            for fid, d in ff.apply(s):
                dec.feed(fid, d, True)
        b = dec.take()
        c = dec.counters
        if lossless:
            assert len(b) == 600 and c["duplicate_frames"] == inj.counters.duplicated
        else:
            # every drop or corruption costs (at most) its own transfer, and all are counted
            lost = 600 - len(b)
            assert 0 < lost <= inj.counters.dropped + inj.counters.corrupted
            # samples lost before the first and after the last received one cannot be seen
            k = np.round((b.t - t[0]) * 100).astype(int)
            assert c["samples_missing"] == lost - k[0] - (599 - k[-1])
            assert np.all(np.diff(b.t) > 0)


def test_timestamp_zero_is_rebuilt_from_the_intervals_and_no_integrals_give_point_samples():
    cls, _, seed = raw_imu_type()
    node = RawImuNode(42)
    dec = DroneCanImuDecoder()
    from rocketalign.gateway.can.dronecan_imu import pack_raw_imu

    for k in range(5):
        p = pack_raw_imu(0 if k else 500_000, 0.01, [0, 0, 0], [1e-3, 0, 0], [0, 0, -9.8], [0, 0, -0.098])
        for fid, d in node.frames(p):
            dec.feed(fid, d, True)
    p = pack_raw_imu(600_000, 0.0, [0.5, 0, 0], [0, 0, 0], [0, 0, -9.8], [0, 0, 0])
    for fid, d in node.frames(p):
        dec.feed(fid, d, True)
    b = dec.take()
    np.testing.assert_allclose(b.t[:5], 0.5 + 0.01 * np.arange(5) - 0.005)
    np.testing.assert_allclose(b.gyro[:5, 1], 0.1)  # 1e-3 rad about FRD x = RFU y
    assert b.t[5] == pytest.approx(0.6) and b.gyro[5, 1] == pytest.approx(0.5)
    c = dec.counters
    assert c["timestamp_unknown"] == 4 and c["point_samples"] == 1


def test_can_fd_rawimu_single_frames_are_decoded():
    t, g, a = samples(30)
    per = RawImuNode(42, fd=True).encode(t, g, a, 0.01)
    dec = DroneCanImuDecoder()
    for s in per:
        for fid, d in s:
            assert len(d) == 64
            dec.feed(fid, d, True)
    b = dec.take()
    np.testing.assert_allclose(b.t, t, atol=1e-9)
    np.testing.assert_allclose(b.gyro, g, rtol=1e-6, atol=1e-8)
    assert dec.counters["frames_used"] == 30 and dec.counters["samples_missing"] == 0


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
