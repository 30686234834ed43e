"""Two floods at once cannot starve the loop: 20 000 random datagrams/s at the IMU port and at a
ground station's udpin port while a real IMU streams at 1 kHz (loopback; processes ended by pid;
about 15 s). The IMU is served first, ground-station work is bounded and the excess dropped
unread, junk at the IMU port is read but not decoded beyond a budget."""

from rocketalign.tools.bench.flood import run_flood


def test_double_flood_keeps_attitude_and_alignment(tmp_path):
    r = run_flood(flood_hz=20000.0, flood_s=6.0, workdir=tmp_path)
    assert r["restarts"] == 0 and r["gap_restarts"] == 0, r
    assert r["imu_lost"] <= 0.01 * r["imu_sent"], r
    assert r["attitude_hz_mean"] >= 40.0, r
    # the flood reached the gateway and was dropped as counted excess, not decoded
    assert r["gcs_link"]["over_budget_dropped"] > 10000, r
