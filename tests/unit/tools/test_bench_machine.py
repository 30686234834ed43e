"""The benchmarks' machine figures run and say what they measured (their values are machine
facts, reported by `rocketalign bench-mavlink`, not asserted here)."""

import pytest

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


def test_loop_profile_classes_every_wake_up_and_accounts_for_the_loop():
    """The loop profile (bench-mavlink --profile-loop) on a short 500 Hz run: the attitude's
    wake-ups are there at ~50/s, edges at the epoch rate, the pieces' CPU is within the loop's
    and the loop's within the process's (figures are machine facts: not asserted)."""
    from rocketalign.tools.bench.loop_profile import format_profile, profile_loop

    p = profile_loop(500.0, 3.0, warmup_s=2.0)
    wakes = p["wakes"]
    out = sum(w["per_s"] for k, w in wakes.items() if "out" in k.split("+"))
    edge = sum(w["per_s"] for k, w in wakes.items() if "edge" in k.split("+"))
    assert 40.0 <= out <= 55.0, wakes
    assert 5.0 <= edge <= 12.0, wakes  # (10 Hz epochs; the gateway flushes at each edge)
    parts = p["parts_us_per_message"]
    assert all(v >= 0.0 for v in parts.values()) and all(parts[k] > 0.0 for k in ("edges", "carry", "push", "build", "pack", "send", "read", "take"))
    assert sum(parts.values()) <= p["loop_us_per_message"] * 1.0001
    assert p["loop_us_per_message"] <= p["process_cpu_us_per_message"] * 1.05
    assert sum(w["us_per_message"] for w in wakes.values()) == pytest.approx(p["loop_us_per_message"])
    # the gateway's own latency, sample to attitude, timed on most outputs of the window
    assert p["outputs_timed"] >= 0.8 * out * p["window_s"], p["outputs_timed"]
    lat = p["latency_in_gateway_ms"]
    assert 0.0 < lat["p50"] <= lat["p90"] <= lat["p99"] < 1000.0 / 500.0 + 50.0, lat
    text = format_profile(p)
    assert "carry" in text and "out+push+read" in text and "leaving the gateway" in text


def test_loop_profile_skeleton_keeps_the_loop_and_drops_the_work():
    """--profile-loop --skeleton: the same wake-ups and reads, an attitude datagram at every
    attitude output (~50/s), every sample read taken and dropped, so the core does nothing in
    the window (the datagram is built before it) and no latency is timed."""
    from rocketalign.tools.bench.loop_profile import format_profile, profile_loop

    p = profile_loop(500.0, 3.0, warmup_s=2.0, skeleton=True)
    sk, wakes = p["skeleton"], p["wakes"]
    assert 40.0 * p["window_s"] <= sk["attitude_datagrams"] <= 55.0 * p["window_s"], sk
    assert sk["samples_dropped"] >= 0.9 * 500.0 * p["window_s"], sk
    assert not any("edge" in k.split("+") for k in wakes), wakes
    parts = p["parts_us_per_message"]
    assert parts["read"] > 0.0 and parts["send"] > 0.0  # (the prebuilt datagram)
    assert parts["edges"] == parts["carry"] == parts["push"] == parts["pack"] == 0.0, parts
    assert parts["build"] < 0.05 * p["loop_us_per_message"], parts  # (only the IMU's 1 Hz heartbeat)
    assert p["outputs_timed"] == 0 and p["latency_in_gateway_ms"]["p50"] is None
    assert "the skeleton only" in format_profile(p)


def test_hot_period_times_every_piece_of_a_period_that_lost_nothing():
    """bench-mavlink --hot-period on a short 500 Hz run: every datagram of every period read,
    the coarse phase reached, each piece timed, the blocks of edges at their rate (the times
    themselves are machine facts: not asserted)."""
    from rocketalign.tools.bench.hot_period import PIECES, format_hot_period, hot_period

    r = hot_period(500.0, periods=60)
    assert r["samples_per_period"] == 10 and r["phase"] == "coarse"
    assert r["samples_taken"] == r["samples_sent"] == 10 * (600 + 60)
    assert all(r["hot_us"][k] > 0 for k in PIECES) and r["hot_us"]["flush"] > 0
    assert r["flushes_per_period"] == pytest.approx(2 / 50, abs=0.02)  # (alignment_update_s 0.5)
    assert r["period_us"] == pytest.approx(sum(r["hot_us"][k] for k in PIECES))
    assert "per message with the edges" in format_hot_period(r)


def test_the_benchmark_listener_keeps_each_datagrams_arrival():
    """StampedListener (bench-mavlink's ground station): every message of a datagram with the
    datagram's kernel arrival, on the perf_counter clock, before this process read it. Three
    listeners one after the other: when the last stamping socket closes, the kernel turns
    stamping off, and the next one's first datagrams were stamped at the read (a fresh CI
    machine failed so), unless the listener waits for stamping on arrival as it now does."""
    import socket
    import time

    from rocketalign.gateway.mavlink.codec import Packer
    from rocketalign.tools.bench.mavlink import StampedListener

    p = Packer(1, 1)
    hb = p.pack(p.mav.heartbeat_encode(0, 0, 0, 0, 0))
    for _ in range(3):
        got = []
        lis = StampedListener(lambda m, read_at, arrival: got.append((m.get_type(), read_at, arrival)))
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sent_at = time.perf_counter()
            tx.sendto(hb + hb, ("127.0.0.1", lis.port))  # two frames, one datagram
            time.sleep(0.05)  # read well after it arrived
            lis.poll(1.0)
        finally:
            tx.close()
            lis.close()
        assert lis.stamps_at_arrival
        assert [g[0] for g in got] == ["HEARTBEAT", "HEARTBEAT"] and got[0][2] == got[1][2]
        _, read_at, arrival = got[0]
        assert arrival is not None and sent_at - 0.002 <= arrival <= sent_at + 0.01 and read_at - arrival >= 0.04
