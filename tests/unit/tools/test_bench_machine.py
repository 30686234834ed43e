"""The benchmarks' machine figures run and say what they measured (their values are machine
facts, reported by `rocketalign bench-mavlink`, not asserted here)."""

from rocketalign.tools.bench.machine import cold_episode_probe, format_probe
from rocketalign.tools.bench.mavlink import bench_python_floor


def test_cold_episode_probe_reports_hot_and_paused_costs():
    p = cold_episode_probe(pauses_s=(0.002,), reps=40)
    assert p["hot_us"] > 0 and p["after_2ms_us"] > 0 and p["after_2ms_ratio"] > 0
    assert "after 2ms idle" in format_probe(p)


def test_batched_python_floor_reads_every_datagram_and_sends_one_in_n_on():
    f = bench_python_floor(200.0, 1.0, period_ms=20.0)
    assert f["period_ms"] == 20.0 and f["datagrams"] >= 200
    # one in rate/50 = 4 is sent on (every HIGHRES_IMU of the 200 s^-1 stream counted by the listener)
    assert 40 <= f["sent_on"] <= 60, f
    # (CPU is read from /proc in clock ticks: 10 ms, about what this short run costs)
    assert f["cpu_us_per_message"] >= 0 and f["latency_ms_p50"] is not None
