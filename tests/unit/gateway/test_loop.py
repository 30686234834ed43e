"""The Gateway in-process (no child processes): samples in through its input side, what it
sends captured at the links. The attitude goes out first and alone, carried to the newest
sample; the vehicle's outbox is carried out (parameters applied and persisted, a restart with
the pending parameters); a lost IMU stops the attitude and says so. A parameter write saves
only its own key and is answered once saved; a failed save keeps the value in force."""

import os
import socket
import time

import pytest

from rocketalign.align.imu_batch import ImuBatch
from rocketalign.config import Config
from rocketalign.gateway import imu_source
from rocketalign.gateway.loop import Gateway
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.codec import Packer
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset

ml = dialect.load()
GCS = Packer(255, 190)


class QuietSource(imu_source.ImuSource):
    """Delivers nothing by itself: the test hands the gateway its samples."""

    def __init__(self, spec, settings=None):
        self.spec = spec

    def read(self, timeout_s):
        time.sleep(min(timeout_s, 0.01))
        return []

    def counters(self):
        return {}


@pytest.fixture
def gateway(monkeypatch, tmp_path):
    monkeypatch.setitem(imu_source.SOURCE_SCHEMES, "quiet", f"{__name__}:QuietSource")
    gw = Gateway(Config(), ["quiet:"], ["udpin:127.0.0.1:0"], config_path=tmp_path / "gw.toml")
    sent = []
    monkeypatch.setattr(gw, "_send_all", sent.append)
    gw.sent = sent
    yield gw
    gw.close()


def feed(gw, seconds=30.0):
    ch = SimulatedImu(preset("still", duration_s=seconds), 0).next_chunk(10 ** 6)
    assert gw._fed(gw.inputs.on_batches(0, [ImuBatch(ch.t, ch.gyro, ch.accel)]))
    return ch


def received(datagrams):
    mav = dialect.new_mavlink(255, 190)
    return [[m.get_type() for m in mav.parse_buffer(d) or []] for d in datagrams]


def texts(gw):
    mav = dialect.new_mavlink(255, 190)
    return [m.text for d in gw.sent for m in (mav.parse_buffer(d) or []) if m.get_type() == "STATUSTEXT"]


def test_attitude_first_and_alone_carried_to_the_newest_sample(gateway, monkeypatch):
    gw = gateway
    ch = feed(gw)
    gw.sent.clear()
    events = []  # (the order of building the streams and sending the datagrams)
    stream, attitudes, send = gw.vehicle.stream, gw.vehicle.attitudes, gw._send_all
    monkeypatch.setattr(gw.vehicle, "stream", lambda mid, s: events.append(mid) or stream(mid, s))
    monkeypatch.setattr(gw.vehicle, "attitudes", lambda ids, *a: events.append(tuple(ids)) or attitudes(ids, *a))
    monkeypatch.setattr(gw, "_send_all", lambda data: events.append("send") or send(data))
    gw._emit_due(time.monotonic(), fresh_sample=True)
    got = received(gw.sent)
    assert got[0] == ["ATTITUDE_QUATERNION", "ATTITUDE"]  # in one datagram, before the rest is built
    att = (ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_ATTITUDE)
    first_send = events.index("send")
    assert events[:first_send] == [att] and len(events) > first_send + 1, events
    assert not set(att) & set(events[first_send:]), events  # (built once)
    rest = [t for d in got[1:] for t in d]
    assert "HEARTBEAT" in rest and "SYS_STATUS" in rest and "ROCKETALIGN_INPUT_STATUS" in rest
    q, _ = dialect.new_mavlink(255, 190).parse_buffer(gw.sent[0])
    assert q.time_boot_ms == int(round(ch.t[-1] * 1000))
    # nothing is due again until its next slot
    gw.sent.clear()
    gw._emit_due(time.monotonic(), fresh_sample=True)
    assert gw.sent == []


def test_the_core_works_in_blocks_of_edges_and_outputs_carry_in_between(gateway):
    """The loop's rule for the core's work, 20 ms of samples at a time as a 50 Hz output takes
    them: one flush per epoch edge in the warm-up, one per alignment_update_s (0.5 s: five
    edges) after it; an output in between processes nothing and is carried to the newest
    sample; a source that goes quiet leaves nothing waiting (CORE_IDLE_FLUSH_S)."""
    gw = gateway
    assert gw.settings.alignment_update_s == 0.5
    ch = SimulatedImu(preset("paper", duration_s=16.0), 0).next_chunk(10 ** 6)
    al = gw.aligner
    per = int(round(0.02 * preset("paper").rate_hz))
    flushes = {"warmup": 0, "coarse": 0}
    seconds = {"warmup": 0.0, "coarse": 0.0}
    fed = 0
    real_flush = al.flush

    def counted_flush():
        flushes[al.phase_processed] = flushes.get(al.phase_processed, 0) + 1
        real_flush()

    al.flush = counted_flush
    for i in range(0, ch.t.size - per, per):
        assert gw._fed(gw.inputs.on_batches(0, [ImuBatch(ch.t[i:i + per], ch.gyro[i:i + per], ch.accel[i:i + per])]))
        fed += per
        epochs = al._counters["epochs"]
        sol = gw.solution()
        assert al._counters["epochs"] == epochs and sol.time_s == ch.t[i + per - 1]
        if gw._core_due():
            gw.flush_input()
        if al.phase_processed in seconds:
            seconds[al.phase_processed] += 0.02
    assert seconds["warmup"] > 8.0 and seconds["coarse"] > 4.0, seconds
    assert 9.0 <= flushes["warmup"] / seconds["warmup"] <= 11.0, (flushes, seconds)
    assert 1.5 <= flushes["coarse"] / seconds["coarse"] <= 2.5, (flushes, seconds)
    assert al._inbox_n > 0  # (a block not complete yet)
    now = time.monotonic()
    gw.inputs.states[gw.inputs.active].last = now - 0.05
    gw._service(now)
    assert al._inbox_n > 0  # (quiet for less than CORE_IDLE_FLUSH_S: the block may still complete)
    gw.inputs.states[gw.inputs.active].last = now - 0.2
    gw._service(now)
    assert al._inbox_n == 0 and gw._core_waiting == 0
    assert al.solution().counters["samples_accepted"] == fed


def test_parameters_applied_persisted_and_held_for_the_next_alignment(gateway):

    gw = gateway
    feed(gw)
    gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", 10.0, ml.MAV_PARAM_TYPE_REAL32)), True)
    assert gw.schedule.interval_s(ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == pytest.approx(0.1)  # immediate
    assert Config.load(gw.config_path).gateway.attitude_hz == 10.0
    gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.param_set_encode(1, 1, b"ALN_DURATION_S", 600.0, ml.MAV_PARAM_TYPE_REAL32)), True)
    assert gw.params_pending and gw.pending.align.alignment_duration_s == 600.0
    assert gw.config.align.alignment_duration_s != 600.0  # the running alignment keeps its settings
    assert gw.summary()["vehicle"]["param_saves"] == 2
    gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.command_long_encode(1, 1, ml.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, 0)), True)
    assert gw.aligner.counters["restarts"] == 1 and not gw.params_pending
    assert gw.config.align.alignment_duration_s == 600.0
    assert any("SR_ATT_HZ=10 now" in t for t in texts(gw)) and any("at next alignment" in t for t in texts(gw))


def param_values(gw):
    mav = dialect.new_mavlink(255, 190)
    return [m for d in gw.sent for m in (mav.parse_buffer(d) or []) if m.get_type() == "PARAM_VALUE"]


def test_a_parameter_write_saves_only_its_own_key(gateway):
    gw = gateway
    gw.config_path.write_text("# ours\n[align]\nlat_deg = 28.6  # surveyed\n")
    gw.config.gateway.signing_policy = gw.pending.gateway.signing_policy = "permissive"  # a one-run option
    gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", 10.0, ml.MAV_PARAM_TYPE_REAL32)), True)
    assert gw.config_path.read_text() == "# ours\n[align]\nlat_deg = 28.6  # surveyed\n\n[gateway]\nattitude_hz = 10.0\n"
    (pv,) = param_values(gw)
    assert pv.param_id == "SR_ATT_HZ" and pv.param_value == 10.0


def test_a_failed_save_keeps_the_value_in_force(gateway, tmp_path):
    gw = gateway
    gw.config_path = tmp_path / "gone" / "gw.toml"  # its folder does not exist: the save fails
    before = gw.pending.gateway.attitude_hz
    gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", 10.0, ml.MAV_PARAM_TYPE_REAL32)), True)
    (pv,) = param_values(gw)  # one answer: the value in force, never the unsaved one
    assert pv.param_value == before and gw.pending.gateway.attitude_hz == before
    assert gw.schedule.interval_s(ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == pytest.approx(1 / before)
    said = "".join(texts(gw))  # (a long text goes out in 50-character chunks)
    assert "SR_ATT_HZ not set: " in said and "gw.toml not saved" in said
    assert not any("SR_ATT_HZ=10" in t for t in texts(gw))
    assert gw.summary()["vehicle"]["param_save_errors"] == 1 and not os.path.exists(gw.config_path)


def test_a_lost_imu_stops_the_attitude_and_says_so(gateway):
    gw = gateway
    feed(gw)
    now = time.monotonic()
    gw.inputs.states[0].last = now - gw.settings.imu_timeout_s - 1.0
    gw._service(now)
    assert gw.inputs.states[0].lost and any("IMU 0 lost" in t for t in texts(gw))
    gw.sent.clear()
    gw._emit_due(now + 1.0, fresh_sample=False)
    sent = [t for d in received(gw.sent) for t in d]
    assert "HEARTBEAT" in sent and "ATTITUDE_QUATERNION" not in sent and "ATTITUDE" not in sent
    hb = [m for d in gw.sent for m in dialect.new_mavlink(255, 190).parse_buffer(d) or [] if m.get_type() == "HEARTBEAT"]
    assert hb[0].system_status == ml.MAV_STATE_CRITICAL


def test_gateway_fsyncs_its_tlog_at_a_phase_change(tmp_path):
    from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer

    class Null:
        def send(self, data):
            pass

    gw = Gateway(Config(), ["udpin:127.0.0.1:0"], [], tlog_path=tmp_path / "run.tlog")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        enc = MavlinkImuStreamer(Null())
        for k in range(50):  # the first samples: waiting -> warmup is a phase change
            s.sendto(enc.encode(k * 0.01, [0.0, 0.0, 0.0], [0.0, 0.0, -9.8]), ("127.0.0.1", port))
        end = time.monotonic() + 3
        while time.monotonic() < end and gw.aligner.phase == "waiting":
            gw.step(0.02)
        assert gw.aligner.phase != "waiting"
        t = gw.tlog._sync_thread
        assert t is not None
        t.join(2)
        assert gw.tlog.status()["syncs"] >= 1
    finally:
        s.close()
        gw.close()


def test_the_imu_link_gets_the_vehicles_own_heartbeat(tmp_path):
    """One component (1/1), one heartbeat: what the IMU link hears is what a ground station
    hears (type, base mode, custom mode = phase, system status), never a second, different one."""
    import socket

    imu_peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    imu_peer.bind(("127.0.0.1", 0))
    imu_peer.settimeout(5.0)
    gw = Gateway(Config(), [f"udpout:127.0.0.1:{imu_peer.getsockname()[1]}"], ["udpin:127.0.0.1:0"])
    try:
        sent = []
        gw._send_all = sent.append
        feed(gw)
        gw.flush_input()
        now = time.monotonic()
        gw.inputs.sources[0].service(now)
        gw._emit_due(now + 1.0, fresh_sample=False)
        mav = dialect.new_mavlink(255, 190)
        on_imu = [m for m in mav.parse_buffer(imu_peer.recv(2048)) or [] if m.get_type() == "HEARTBEAT"]
        to_gcs = [m for d in sent for m in dialect.new_mavlink(255, 190).parse_buffer(d) or []
                  if m.get_type() == "HEARTBEAT"]
        assert on_imu and to_gcs
        a, b = on_imu[0], to_gcs[0]
        assert (a.get_srcSystem(), a.get_srcComponent()) == (b.get_srcSystem(), b.get_srcComponent()) == (1, 1)
        assert (a.type, a.autopilot, a.base_mode, a.custom_mode, a.system_status) == \
               (b.type, b.autopilot, b.base_mode, b.custom_mode, b.system_status)
        assert a.custom_mode != 0 and a.system_status == ml.MAV_STATE_CALIBRATING
    finally:
        gw.close()
        imu_peer.close()


def test_the_nominal_heading_parameter_sets_and_unsets_the_prior(gateway):
    """ALN_HDG_DEG: a heading in [0, 360) is written to the file and used by the next alignment;
    -1 is 'none' (the key leaves the file); anything else is refused with the value in force."""
    gw = gateway
    gw.config_path.write_text("# ours\n[align]\nlat_deg = 28.6\n")

    def set_hdg(v):
        gw.sent.clear()
        gw.ingest_gcs(0, "t", GCS.pack(GCS.mav.param_set_encode(1, 1, b"ALN_HDG_DEG", v, ml.MAV_PARAM_TYPE_REAL32)), True)
        (pv,) = param_values(gw)
        return pv.param_value

    assert set_hdg(-1.0) == -1.0  # none by default
    assert set_hdg(123.5) == 123.5
    assert Config.load(gw.config_path).align.nominal_heading_deg == 123.5
    assert gw.pending.align.nominal_heading_deg == 123.5 and gw.params_pending  # at the next alignment
    assert set_hdg(400.0) == 123.5  # refused: the value in force is the answer
    said = "".join(texts(gw))  # (a long text goes out in 50-character chunks)
    assert "ALN_HDG_DEG rejected" in said and "[0, 360)" in said
    assert set_hdg(-1.0) == -1.0
    assert "nominal_heading_deg" not in gw.config_path.read_text() and gw.pending.align.nominal_heading_deg is None


def test_imu_datagrams_the_kernel_drops_are_counted_and_said_to_the_ground_station(tmp_path):
    """A burst into the IMU port while the gateway does not read it (here: before its loop
    runs; on a pad, a descheduled gateway): the receive buffer fills and the kernel drops the
    rest. The link counts exactly those and the ground station hears it in a STATUSTEXT; the
    samples that did arrive go on into the alignment."""
    from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer

    class Null:
        def send(self, data):
            pass

    gw = Gateway(Config.from_dict({"gateway": {"rcvbuf_bytes": 4096}}), ["udpin:127.0.0.1:0"], ["udpin:127.0.0.1:0"])
    sent_out = []
    gw._send_all = sent_out.append
    gw.sent = sent_out
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        enc = MavlinkImuStreamer(Null())
        burst = 2000
        for k in range(burst):
            s.sendto(enc.encode(k * 0.001, [0.0, 0.0, 0.0], [0.0, 0.0, -9.8]), ("127.0.0.1", port))
        end = time.monotonic() + 5.0
        link = gw.inputs.sources[0].link
        while time.monotonic() < end and not link.counters["kernel_dropped"]:
            gw.step(0.02)
        gw._service(time.monotonic() + 1.0)  # (the report goes out at the gateway's service)
        c = gw.summary()["sources"][0]
        dropped = c["link"]["kernel_dropped"]
        assert dropped > 0 and c["link"]["chunks_in"] + dropped == burst, c["link"]
        assert c["samples"] == c["link"]["chunks_in"]  # what arrived was used
        said = "".join(texts(gw))  # (a long STATUSTEXT goes out in 50-character chunks)
        assert f"the kernel dropped {dropped} datagram(s)" in said, said
    finally:
        s.close()
        gw.close()


def test_a_source_read_that_raises_is_counted_said_and_survived(tmp_path):
    """A bug of ours in an input's read (here: the decoder raises on the third read) must not
    stop the gateway: counted per source, said to the ground station, and the next reads go on
    into the alignment."""
    from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer

    class Null:
        def send(self, data):
            pass

    gw = Gateway(Config(), ["udpin:127.0.0.1:0"], ["udpin:127.0.0.1:0"])
    texts = []
    gw._send_text = lambda sev, text: texts.append(text)
    src = gw.inputs.sources[0]
    real, calls = src._read_chunks, []

    def flaky():
        calls.append(1)
        if len(calls) == 3:
            raise IndexError("index out of range")
        return real()

    src._read_chunks = flaky
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        enc = MavlinkImuStreamer(Null())
        for k in range(400):
            s.sendto(enc.encode(k * 0.001, [0.0, 0.0, 0.0], [0.0, 0.0, -9.8]), ("127.0.0.1", port))
            if k % 20 == 19:
                gw.step(0.0)
                time.sleep(0.002)
        for _ in range(20):
            gw.step(0.005)
        out = gw.summary()["sources"][0]
    finally:
        s.close()
        gw.close()
    assert len(calls) > 3 and out["read_errors"] == 1
    assert any("internal error reading input: IndexError" in t for t in texts)
    # what the failed read held is lost; everything the source took went into the alignment
    assert gw.aligner.counters["samples_in"] == out["samples"] > 200


def test_the_attitude_read_is_timed_by_the_kernels_arrival_stamps(gateway):
    """With the newest sample's kernel arrival stamp (a UDP IMU), the listen window of the next
    attitude output opens ARRIVAL_LEAD_S before the first sample at or after its due time is
    expected (sample interval: the measured rate), planned once per output; without a stamp,
    a rate, or a recent clock, or for a backlog over ARRIVAL_BACKLOG_MAX_SAMPLES: the window at
    PREPUSH_S before the due time (None)."""
    from rocketalign.gateway import loop

    gw, st = gateway, gateway.inputs.states[0]
    now = time.monotonic()
    due = now + 0.0125
    for s in gw.schedule._sync_on:
        s.next_due = due
    st.rate_hz = 1000.0
    gw._sensor_clock = (41.0, now - 0.0003, False)  # stamped by our read, not the kernel
    assert gw._attitude_read_at(now) is None
    mono = now - 0.0003
    gw._sensor_clock = (41.0, mono, True)
    # newest sample arrived 0.3 ms ago; at 1 kHz the first at or after the due time is the 13th after it
    got = gw._attitude_read_at(now)
    assert got == pytest.approx(mono + 0.013 - loop.ARRIVAL_LEAD_S, abs=1e-9)
    gw._sensor_clock = (41.005, now, True)  # a newer clock: the plan for this output holds
    assert gw._attitude_read_at(now + 0.001) == got
    for s in gw.schedule._sync_on:  # the next output: a new plan, from the newer clock
        s.next_due = due + 0.005
    assert gw._attitude_read_at(now) == pytest.approx(now + 0.018 - loop.ARRIVAL_LEAD_S, abs=1e-9)
    for s in gw.schedule._sync_on:  # a sample due now: the window opens now, never in the past
        s.next_due = now + 0.00001
    assert gw._attitude_read_at(now + 0.002) == now + 0.002  # (its sample expected at now + 0.001)
    for s in gw.schedule._sync_on:
        s.next_due = due + 0.04
    st.rate_hz = 0.0
    assert gw._attitude_read_at(now) is None
    st.rate_hz = 1000.0
    assert gw._attitude_read_at(now + loop.ARRIVAL_CLOCK_MAX_AGE_S + 0.01) is None  # a silent source
    gw._sensor_clock = (41.0, now, True)
    for s in gw.schedule._sync_on:  # 26 samples to the due one at 1 kHz, 25 at 0.97 kHz
        s.next_due = now + 0.0255
    assert loop.ARRIVAL_BACKLOG_MAX_SAMPLES == 25 and gw._attitude_read_at(now) is None
    st.rate_hz = 970.0
    assert gw._attitude_read_at(now) == pytest.approx(now + 25 / 970.0 - loop.ARRIVAL_LEAD_S, abs=1e-9)


def test_the_gateways_own_attitude_latency_is_kept_for_the_summary(gateway):
    """Each output that carried a stamped sample read in its own wake-up notes the time from that
    sample's kernel arrival to the send; the summary gives p50, p99 and max over the last
    LATENCY_KEPT of them and counts those read with one wake-up."""
    from rocketalign.gateway import loop

    gw = gateway
    assert gw.latency_summary() == {"outputs": 0, "p50_ms": None, "p99_ms": None, "max_ms": None, "one_wake_outputs": 0}
    for k in range(loop.LATENCY_KEPT + 100):  # (the oldest 100 fall out: 1..100 ms)
        gw._note_latency(1e-3 * (k + 1), planned=k % 2 == 0)
    lat = gw.summary()["attitude_latency"]
    assert lat["outputs"] == loop.LATENCY_KEPT and lat["one_wake_outputs"] == (loop.LATENCY_KEPT + 100) // 2
    assert lat["max_ms"] == pytest.approx(loop.LATENCY_KEPT + 100.0)
    assert lat["p50_ms"] == pytest.approx(101.0 + loop.LATENCY_KEPT // 2)
    assert lat["p99_ms"] == pytest.approx(101.0 + int(0.99 * loop.LATENCY_KEPT))


def test_with_arrival_stamps_an_attitude_goes_out_with_a_sample_that_came_after_its_due_time(monkeypatch):
    """A UDP IMU at 1 kHz on loopback, the gateway in this process: every attitude output that
    went out before its sync wait ran out carries a sample whose kernel arrival stamp is at
    or after its due time (the backlog read as the window opens is not the output's), and the
    windows were timed by the stamps (planned for nearly every output). The window opens
    0.4 ms before the sample here, so that it mostly opens after the due time, with the
    backlog alone."""
    from rocketalign.gateway import loop
    from rocketalign.tools.bench.mavlink import _stream, make_frames
    from rocketalign.tools.cli.common import align_config_for

    monkeypatch.setattr(loop, "ARRIVAL_LEAD_S", 0.0004)
    sc, _, frames, hb = make_frames(1000.0, 6.0)
    cfg = Config()
    cfg.align = align_config_for(sc.replace(duration_s=900.0))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gw = Gateway(cfg, ["udpin:127.0.0.1:0"], [f"udpout:127.0.0.1:{gcs.getsockname()[1]}"])
    outputs = []
    emit = gw._emit_due

    def recorded(now, fresh):
        due, planned = gw.schedule.attitude_due(), gw._read_at is not None
        emit(now, fresh)
        if gw.schedule.attitude_due() != due and now < due + gw.schedule._sync_on[0].sync_wait_s():
            outputs.append((due, gw.inputs.states[0].arrival, planned))

    gw._emit_due = recorded
    sender = None
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        sender, _, _ = _stream(("127.0.0.1", port), frames, hb, 1000.0)
        gw.run(6.0)
    finally:
        if sender is not None:
            sender.join(10.0)
            if sender.is_alive():
                sender.terminate()
        gw.close()
        gcs.close()
    late = [o for o in outputs[50:] if o[1] is not None and o[2]]  # (after the first second: a measured rate)
    assert len(late) >= 100, (len(outputs), outputs[-3:])
    assert all(arrival >= due for due, arrival, _ in late)
    assert sum(planned for *_, planned in outputs[50:]) >= 0.9 * len(outputs[50:])
    # its own latency measured on (nearly) every output: positive, its median within the sync
    # wait (not its max: the kernel stamps on the wall clock, and a step of it mid-run is the
    # likely cause of one output 282 ms "late" in one CI run)
    lat = gw.latency_summary()
    assert lat["outputs"] >= 0.8 * len(outputs) and 0.0 < lat["p50_ms"] < 20.0
    assert lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"]
    assert lat["one_wake_outputs"] >= 0.8 * len(outputs[50:])
