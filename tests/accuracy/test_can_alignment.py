"""The 900 s paper run over CAN: the same alignment whatever the way in, and the exact fault
accounting with the alignment still within the core's bounds.

Tolerance of "the same": the increments are quantised to 2^-33 rad and 2^-19 m/s with the
rounding residual carried, so any integrated angle differs from the in-memory run by at most
half a step (5.8e-11 rad = 1.2e-5 arcsec) and any integrated velocity by 9.5e-7 m/s (1e-3 of the
filter's 1e-3 m/s measurement sigma). We allow 0.01 arcsec level, 0.01 arcmin heading and
1e-4 deg/h drift: two to three orders of magnitude above what quantisation can do, and far
below any real difference (a sample lost or misplaced in time moves the result by arcseconds).
DroneCAN rounds to float32 instead (relative 6e-8; its float32 integration interval 0.01 s is
a 2.2e-8 scale factor, 0.02 ug on gravity): the same tolerance holds.
"""

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.gateway.can import dbc_decoder, encoder
from rocketalign.gateway.logs import canlog
from rocketalign.gateway.can.dronecan_imu import DroneCanImuDecoder, RawImuNode
from rocketalign.tools.sim_imu.can import FrameFaults
from rocketalign.sim.faults import FaultInjector, FaultSpec
from rocketalign.tools.paper import report
from rocketalign.tools.cli.common import align_config_for

TOL_LEVEL_ARCSEC = 0.01
TOL_HEADING_ARCMIN = 0.01
TOL_DRIFT_DPH = 1e-4


@pytest.fixture(scope="module")
def paper(paper_run_cache):
    sc, run = paper_run_cache("paper", 1, 30.0)
    cfg = align_config_for(sc)
    al = Aligner(cfg)
    al.push(run.t, run.gyro, run.accel)
    return sc, run, cfg, al.solution()


@pytest.fixture(scope="module")
def classic_frames(paper):
    sc, run, *_ = paper
    return encoder.ImuFrameEncoder().encode_rates(run.t, run.gyro, run.accel, 1.0 / sc.rate_hz)


def decode(frames, dec=None, extended=False):
    dec = dec or dbc_decoder.DbcImuDecoder()
    for s in frames:
        for fid, d in s:
            dec.feed(fid, d, extended)
    dec.flush(end_of_stream=True)
    return dec, dec.take()


def align(cfg, batches):
    al = Aligner(cfg)
    for b in batches:
        al.push(b)
    return al.solution()


def assert_same(sol, ref):
    e = report.attitude_errors(sol.c_b_n, ref.c_b_n)
    assert abs(e["pitch_arcsec"]) < TOL_LEVEL_ARCSEC and abs(e["roll_arcsec"]) < TOL_LEVEL_ARCSEC, e
    assert abs(e["heading_arcmin"]) < TOL_HEADING_ARCMIN, e
    np.testing.assert_allclose(sol.gyro_drift_dph, ref.gyro_drift_dph, atol=TOL_DRIFT_DPH)
    assert sol.phase == ref.phase == "aligned" and sol.time_s == pytest.approx(ref.time_s, abs=1e-6)


def test_classic_fd_and_candump_log_give_the_in_memory_alignment(paper, classic_frames, tmp_path):
    sc, run, cfg, ref = paper
    dec, b = decode(classic_frames)
    assert len(b) == run.t.size and dec.counters["samples_missing"] == 0
    np.testing.assert_allclose(b.t, run.t, atol=1e-9)  # the midpoints fall on the simulator's grid
    sol = align(cfg, [b])
    assert_same(sol, ref)
    # CAN FD carries the same values bit for bit, so its alignment is the classic one
    _, bf = decode(encoder.ImuFrameEncoder(fd=True).encode_rates(run.t, run.gyro, run.accel, 1.0 / sc.rate_hz))
    for x, y in ((b.t, bf.t), (b.gyro, bf.gyro), (b.accel, bf.accel)):
        np.testing.assert_array_equal(x, y)
    # a candump -L log of the run read back through python-can's LogReader: the same samples
    path = tmp_path / "paper.log"
    assert canlog.write_sim_candump(path, run) == 4 * run.t.size
    reader = canlog.read_imu_batches(path, "dbc", progress=False)
    batches = list(reader)
    lb = np.concatenate([x.t for x in batches])
    np.testing.assert_array_equal(lb, b.t)
    np.testing.assert_array_equal(np.vstack([x.gyro for x in batches]), b.gyro)
    rep = reader.status()
    assert rep["messages"] == 4 * run.t.size and rep["skipped_lines"] == 0 and rep["decoder"]["crc_errors"] == 0


def test_dronecan_gives_the_in_memory_alignment(paper):
    sc, run, cfg, ref = paper
    node = RawImuNode(42)
    frames = node.encode(run.t, run.gyro, run.accel, 1.0 / sc.rate_hz)
    dec, b = decode(frames, DroneCanImuDecoder(), extended=True)
    assert len(b) == run.t.size and dec.counters["samples_missing"] == 0
    assert_same(align(cfg, [b]), ref)


def _oracle(sent_objs, out):
    """What a perfect receiver must report, from object identity of what the injector sent:
    frames are (index, data) in send order; ``out`` is the injector's output."""
    index = {id(d): i for i, d in enumerate(sent_objs)}
    seen, max_i = set(), -1
    corrupt = dup = reord = 0
    for d in out:
        i = index.get(id(d))
        if i is None or sent_objs[i] is not d:
            corrupt += 1
            continue
        if i < max_i:
            reord += 1
        max_i = max(max_i, i)
        if i in seen:
            dup += 1
        seen.add(i)
    return {"crc_errors": corrupt, "duplicate_frames": dup, "reordered_frames": reord,
            "frames_missing": len(sent_objs) - len(seen)}


@pytest.mark.parametrize("fd", [False, True])
def test_injected_faults_are_counted_exactly_and_the_alignment_holds(paper, classic_frames, fd):
    """1 % of frames dropped, some duplicated, swapped and corrupted, on the 900 s run: the
    receiver's counters equal what was injected, and pitch/roll stay within 3 arcsec and
    heading within the floor + 0.5 arcmin."""
    sc, run, cfg, ref = paper
    frames = (encoder.ImuFrameEncoder(fd=True).encode_rates(run.t, run.gyro, run.accel, 1.0 / sc.rate_hz)
              if fd else classic_frames)
    inj = FaultInjector(FaultSpec(drop=0.01, duplicate=0.003, reorder=0.003, corrupt=0.002, seed=11))
    ff = FrameFaults(inj)
    sent, out = [], []
    for s in frames:
        sent.extend(d for _, d in s)
        out.extend(ff.apply(s))
    out.extend(ff.flush())
    dec = dbc_decoder.DbcImuDecoder()
    for fid, d in out:
        dec.feed(fid, d)
    dec.flush(end_of_stream=True)
    b = dec.take()
    c = dec.counters
    expect = _oracle(sent, [d for _, d in out])
    inj_c = inj.counters
    # the oracle agrees with the injector wherever the stream can show a fault at all
    assert expect["frames_missing"] == inj_c.dropped + inj_c.corrupted
    assert expect["crc_errors"] >= inj_c.corrupted and expect["duplicate_frames"] <= inj_c.duplicated
    assert inj_c.dropped > 0.009 * len(sent) and inj_c.reordered > 0 and inj_c.duplicated > 0
    for k, v in expect.items():
        assert c[k] == v, (k, c[k], v, inj_c.as_dict())
    assert c["late_frames"] == 0 and c["bad_counter"] == 0
    per = 1 if fd else 4
    assert c["samples_out"] + c["samples_missing"] == run.t.size
    assert c["frames_used"] == len(sent) - c["frames_missing"] and c["frames_missing"] <= per * c["samples_missing"]
    # the alignment still meets the core's bounds
    sol = align(cfg, [b])
    truth = lambda t: run.c_b_n[int(round((t - run.t[0]) * sc.rate_hz))]  # noqa: E731
    err = report.solution_errors(sol, truth, sc)
    floors = report.scenario_floors(sc)
    f = err["final"]
    assert sol.phase == "aligned" and sol.restarts == 0
    assert abs(f["pitch_arcsec"]) <= 3.0 and abs(f["roll_arcsec"]) <= 3.0, f
    assert abs(f["heading_arcmin"]) <= floors["heading_arcmin"] + 0.5, (f, floors)
