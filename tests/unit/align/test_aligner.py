"""One code path for streaming and batch, and every kind of bad input: counted, reported, and
never a silently wrong attitude."""

import math

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner, ImuBatch
from rocketalign.align.config import AlignConfig
from rocketalign.align.rotations import rotvec_from_dcm
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.paper.report import attitude_errors, scenario_floors

SC = preset("paper")
#: "the same result": the FIR now feeds the coarse loci too, and its output rounds differently
#: (1e-16 relative) with the push sizes; the heading's ill-conditioned fit turns that into up
#: to ~2e-12 rad (0.4 micro-arcsecond)
SAME_RAD = 1e-11


@pytest.fixture(scope="module")
def run():
    imu = SimulatedImu(SC, 3)
    return imu, imu.next_chunk(imu.n_total)


def cfg_short(**kw):
    # a 200 s alignment keeps the streaming tests quick; same pipeline
    return align_config_for(SC).replace(alignment_duration_s=200.0, **kw)


def ang(c1, c2):
    return float(np.linalg.norm(rotvec_from_dcm(c1 @ c2.T)))


def final_errors(al, imu):
    s = al.solution()
    return s, attitude_errors(s.c_b_n, imu.truth_at(s.time_s)[0][0])


def within_bounds(e, sc=SC):
    return (
        abs(e["pitch_arcsec"]) <= 3.0
        and abs(e["roll_arcsec"]) <= 3.0
        and abs(e["heading_arcmin"]) <= scenario_floors(sc)["heading_arcmin"] + 0.5
    )


def test_one_sample_pushes_equal_one_push_equal_random_chunks(run):
    imu, d = run
    n = int(230 * 100)
    t, g, a = d.t[:n], d.gyro[:n], d.accel[:n]
    big = Aligner(cfg_short())
    big.push(t, g, a)
    ones = Aligner(cfg_short())
    for i in range(n):
        ones.push(t[i], g[i], a[i])  # scalars and 1-d rows are accepted too
    rnd = Aligner(cfg_short())
    rng = np.random.default_rng(0)
    i = 0
    while i < n:
        j = min(n, i + int(rng.integers(1, 700)))
        rnd.push(ImuBatch(t[i:j], g[i:j], a[i:j]))
        i = j
    sb, so, sr = big.solution(), ones.solution(), rnd.solution()
    assert sb.phase == so.phase == sr.phase == "aligned"
    assert sb.time_s == so.time_s == sr.time_s
    for s in (so, sr):
        assert ang(s.c_b_n, sb.c_b_n) < SAME_RAD
        assert ang(s.coarse_c_b_n, sb.coarse_c_b_n) < SAME_RAD
        assert np.allclose(s.gyro_drift_dph, sb.gyro_drift_dph, rtol=0, atol=1e-10)
        assert np.allclose(s.gyro_drift_sigma_dph, sb.gyro_drift_sigma_dph, rtol=1e-9)
        assert s.counters == sb.counters
    ev = lambda al: [(e.kind, e.message, round(e.time_s, 6)) for e in al.events]
    assert ev(big) == ev(ones) == ev(rnd)
    assert [e[1] for e in ev(big) if e[0] == "phase"] == ["phase warmup", "phase coarse", "phase fine", "phase aligned"]


def test_the_coarse_fit_between_its_loci_does_not_depend_on_the_pushes(run):
    """The raw loci feed the coarse fit until the filtered ones hold as much data (~72 s here)
    and stop taking epochs once the filtered ones hold MIN_COARSE_DATA_S (~41 s): where they
    stop is counted epoch by epoch, so one push, a push per edge and pushes of five edges give
    the same fit in between (a push of several edges once carried the raw loci on to its end:
    6" off in pushes of five edges, 5.8' in one push, at 60 s)."""
    imu, d = run
    for t_s in (45.0, 65.0):
        n = int(t_s * SC.rate_hz)
        t, g, a = d.t[:n], d.gyro[:n], d.accel[:n]
        big = Aligner(cfg_short())
        big.push(t, g, a)
        sols = []
        for block_s in (0.1, 0.5):
            al, m = Aligner(cfg_short()), int(round(block_s * SC.rate_hz))
            for i in range(0, n, m):
                al.push(t[i:i + m], g[i:i + m], a[i:i + m])
                al.flush()
            assert al.ib0.loci_raw.j == big.ib0.loci_raw.j
            sols.append(al.solution())
        sb = big.solution()
        assert sb.phase == "coarse" and sb.attitude_source == "ib0"
        assert big.ib0.loci is big.ib0.loci_raw  # (the raw loci still feed the fit)
        for s in sols:
            assert s.time_s == sb.time_s
            assert ang(s.c_b_n, sb.c_b_n) < SAME_RAD
            assert np.allclose(s.attitude_sigma_rad, sb.attitude_sigma_rad, rtol=1e-9, atol=0)


def test_nan_and_inf_rows_are_dropped_counted_and_bridged(run):
    imu, d = run
    g, a = d.gyro.copy(), d.accel.copy()
    rng = np.random.default_rng(5)
    bad = np.zeros(d.t.size, bool)
    bad[rng.choice(np.arange(10, d.t.size - 10), size=d.t.size // 100, replace=False)] = True
    bad &= ~(np.roll(bad, 1) | np.roll(bad, -1) | np.roll(bad, 2) | np.roll(bad, -2))  # isolated drops
    cols = rng.integers(0, 6, d.t.size)
    for i in np.flatnonzero(bad):
        (g if cols[i] < 3 else a)[i, cols[i] % 3] = [np.nan, np.inf, -np.inf][i % 3]
    al = Aligner(align_config_for(SC))
    al.push(d.t, g, a)
    s, e = final_errors(al, imu)
    c = s.counters
    assert c["nonfinite"] == bad.sum()
    assert c["gaps_bridged"] == bad.sum() and c["samples_missing"] == bad.sum()
    assert c["gap_restarts"] == 0 and c["restarts"] == 0
    assert within_bounds(e), e
    assert any(ev.kind == "fault" and "NaN" in ev.message for ev in al.events)


def test_repeated_duplicated_and_backward_stamps(run):
    imu, d = run
    n = 23000
    t, g, a = d.t[:n].copy(), d.gyro[:n].copy(), d.accel[:n].copy()
    clean = Aligner(cfg_short())
    clean.push(t, g, a)
    # insert exact duplicates, repeated stamps with new values, and stamps that step back
    rows = []
    dup = rep = back = 0
    for i in range(n):
        rows.append((t[i], g[i], a[i]))
        if i % 97 == 5:
            rows.append((t[i], g[i], a[i]))
            dup += 1
        elif i % 89 == 7:
            rows.append((t[i], g[i] * 1.001, a[i]))
            rep += 1
        elif i % 83 == 9:
            rows.append((t[i] - 0.5, g[i], a[i]))
            back += 1
    tt = np.array([r[0] for r in rows])
    al = Aligner(cfg_short())
    al.push(tt, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]))
    c = al.counters
    assert (c["duplicates"], c["time_repeats"], c["time_backwards"]) == (dup, rep, back)
    assert c["samples_accepted"] == n and c["restarts"] == 0
    assert ang(al.solution().c_b_n, clean.solution().c_b_n) < SAME_RAD  # nothing of it reached the math


def test_source_clock_reset_restarts_on_the_new_clock(run):
    imu, d = run
    n1 = 5000
    al = Aligner(cfg_short())
    al.push(d.t[:n1], d.gyro[:n1], d.accel[:n1])
    # the IMU reboots: its time starts again at 0 (and its data continues)
    t2 = d.t[n1:] - d.t[n1]
    al.push(t2[:21000], d.gyro[n1 : n1 + 21000], d.accel[n1 : n1 + 21000])
    s = al.solution()
    assert s.counters["time_resets"] == 1 and s.restarts == 1
    assert s.phase == "aligned" and s.time_s == pytest.approx(209.9)  # propagating since 200 s
    assert s.coarse_time_s == pytest.approx(120.0)  # on the new clock
    assert any(e.kind == "restart" and "clock" in e.message for e in al.events)
    # the new alignment is a proper one
    e = attitude_errors(s.c_b_n, imu.truth_at(d.t[n1] + s.time_s)[0][0])
    assert abs(e["pitch_arcsec"]) < 5 and abs(e["roll_arcsec"]) < 5 and abs(e["heading_arcmin"]) < 4


def test_gaps_short_are_bridged_long_restart(run):
    imu, d = run
    keep = np.ones(d.t.size, bool)
    keep[3000:3004] = False  # 0.04 s missing: bridged
    keep[8000:8100] = False  # 1 s missing: the rotation in between is unknown -> restart
    al = Aligner(cfg_short())
    al.push(d.t[keep][:30000], d.gyro[keep][:30000], d.accel[keep][:30000])
    c = al.counters
    assert c["gaps_bridged"] == 1 and c["samples_missing"] == 4
    assert c["gap_restarts"] == 1 and c["restarts"] == 1
    s = al.solution()
    assert s.phase == "aligned"
    assert s.coarse_time_s == pytest.approx(81.0 + 120.0)  # the second alignment started after the gap
    e = attitude_errors(s.c_b_n, imu.truth_at(s.time_s)[0][0])
    assert abs(e["pitch_arcsec"]) < 5 and abs(e["heading_arcmin"]) < 4


def test_rate_change_is_reported_and_harmless():
    sc = preset("paper", rate_hz=200.0)
    imu = SimulatedImu(sc, 2)
    d = imu.next_chunk(imu.n_total)
    keep = np.ones(d.t.size, bool)
    keep[: 300 * 200 : 2] = False  # 100 Hz for the first 300 s, then 200 Hz
    al = Aligner(align_config_for(sc))
    al.push(d.t[keep], d.gyro[keep], d.accel[keep])
    s, e = final_errors(al, imu)
    assert s.counters["rate_changes"] == 1 and s.restarts == 0
    assert within_bounds(e, sc), e


def test_implausible_values_and_motion(run):
    imu, d = run
    g, a = d.gyro[:20000].copy(), d.accel[:20000].copy()
    g[1000] = [1e6, 0, 0]  # a stuck/garbage register
    a[2000] = [0, 0, 1e4]
    g[5000:5003] = [0.5, 0.0, 0.0]  # a knock: real motion beyond a swaying pad
    al = Aligner(cfg_short())
    al.push(d.t[:20000], g, a)
    c = al.counters
    assert c["implausible"] == 2 and c["motion_samples"] == 3
    assert any("motion" in e.message for e in al.events)


def test_wrong_shapes_and_bad_sites():
    al = Aligner()
    with pytest.raises(ValueError):
        al.push(np.zeros(3), np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        al.push(np.zeros((3, 1, 1)), np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(TypeError):
        al.push(np.zeros(3))
    for lat in (85.0, -89.0, 90.0):
        with pytest.raises(ValueError, match="poles"):
            Aligner(AlignConfig(lat_deg=lat))
    assert al.solution().phase == "waiting" and not al.solution().valid


def test_after_alignment_the_attitude_is_propagated_with_the_drift_removed():
    sc = preset("paper", duration_s=1500.0)
    imu = SimulatedImu(sc, 6)
    d = imu.next_chunk(imu.n_total)
    al = Aligner(align_config_for(sc).replace(alignment_duration_s=900.0))
    al.push(d.t, d.gyro, d.accel)
    s = al.solution()
    assert s.phase == "aligned" and s.time_s == pytest.approx(1500.0)
    e = attitude_errors(s.c_b_n, imu.truth_at(s.time_s)[0][0])
    # 600 s more of pure propagation: only the unobservable east drift (0.0037 °/h) acts
    assert abs(e["pitch_arcsec"]) < 3.5 and abs(e["roll_arcsec"]) < 3.5
    assert abs(e["heading_arcmin"]) < scenario_floors(sc)["heading_arcmin"] + 0.5
    # without drift removal the tilt would have walked off by ~0.01 °/h x 600 s = 6"
    latest = al.solution(latest=True)
    assert latest.time_s == pytest.approx(1500.0)


def test_restart_with_new_config_and_command(run):
    imu, d = run
    al = Aligner(cfg_short())
    al.push(d.t[:5000], d.gyro[:5000], d.accel[:5000])
    al.restart("operator", config=cfg_short(coarse_duration_s=60.0))
    assert al.phase == "waiting" and al.counters["restarts"] == 1
    al.push(d.t[5000:15000], d.gyro[5000:15000], d.accel[5000:15000])
    assert al.solution().coarse_time_s == pytest.approx(d.t[5000] + 60.0)


def test_pushed_buffers_may_be_reused_by_the_caller(run):
    imu, d = run
    n = 15000
    ref = Aligner(cfg_short())
    ref.push(d.t[:n], d.gyro[:n], d.accel[:n])
    al = Aligner(cfg_short())
    bt, bg, ba = np.empty(3), np.empty((3, 3)), np.empty((3, 3))  # one reused decode buffer
    for i in range(0, n, 3):
        bt[:], bg[:], ba[:] = d.t[i : i + 3], d.gyro[i : i + 3], d.accel[i : i + 3]
        al.push(bt, bg, ba)
    assert ang(al.solution().c_b_n, ref.solution().c_b_n) < SAME_RAD


def test_solution_now_carries_without_processing_and_leaves_the_samples_waiting(run):
    """solution_now(): the attitude at the newest pushed sample. Where no epoch edge waits,
    with no epoch work (the inbox stays for the next flush) and equal to solution(latest=True);
    where one waits, it is processed first, so the output is exact there too. NaN and backward
    rows are left out of the carry, and the alignment is the same as without it."""
    imu, ch = run
    n0 = int(130.0 * SC.rate_hz)  # in the fine phase
    ref, al = Aligner(cfg_short()), Aligner(cfg_short())
    for a in (ref, al):
        a.push(ImuBatch(ch.t[:n0], ch.gyro[:n0], ch.accel[:n0]))
        a.flush()
    same = crossed = 0
    for k in range(n0, n0 + 300, 7):  # 7 samples a time: some pushes cross an epoch edge, some not
        b = ImuBatch(ch.t[k:k + 7], ch.gyro[k:k + 7], ch.accel[k:k + 7])
        epochs = ref._counters["epochs"]
        ref.push(b)
        al.push(b)
        now = al.solution_now()
        want = ref.solution(latest=True)
        assert now.time_s == want.time_s == ch.t[k + 6]
        assert ang(now.c_b_n, want.c_b_n) < math.radians(0.01 / 3600)
        if ref._counters["epochs"] == epochs:  # no edge waited: nothing processed
            assert al._counters["epochs"] == epochs and al._inbox_n == 7
            assert now.counters["samples_in"] == want.counters["samples_in"] - 7  # counted as processed
            same += 1
        else:  # an edge waited: processed first, exactly what a reader gets
            crossed += 1
            assert al._counters["epochs"] == ref._counters["epochs"]
        al.flush()
    assert same >= 5 and crossed >= 5
    # hostile rows in the inbox: the carry skips them, the alignment counts them as always
    k = n0 + 301
    g = ch.gyro[k:k + 5].copy()
    g[2] = np.nan
    t = ch.t[k:k + 5].copy()
    t[3] = t[0]  # backwards
    for a in (ref, al):
        a.push(ImuBatch(t, g, ch.accel[k:k + 5]))
    now = al.solution_now()
    assert now.time_s == t[4] and np.isfinite(now.c_b_n).all()
    want = ref.solution(latest=True)
    assert (np.abs(rotvec_from_dcm(now.c_b_n @ want.c_b_n.T)) <= 3.0 * want.attitude_sigma_rad).all()
    al.flush()
    assert al.counters == ref.counters and ang(al.solution().c_b_n, ref.solution().c_b_n) == 0.0


def test_the_float_carry_equals_the_array_formulas_in_every_phase(run):
    """carry() runs eq. (1)'s products in plain floats (one attitude per output): against the
    same formulas on stacked numpy arrays, at edges of the coarse fit, the fine filter and the
    propagation after alignment, for carries of up to one epoch with and without drift."""
    from rocketalign.align import earth
    from rocketalign.align.carry import carry
    from rocketalign.align.rotations import quat_from_rotvec, quat_mul, quat_to_dcm

    imu, ch = run
    al = Aligner(cfg_short())
    rng = np.random.default_rng(11)
    phases = set()
    for t_stop in (30.0, 60.0, 130.0, 190.0, 230.0, 260.0):
        n = int(t_stop * SC.rate_hz)
        k0 = 0 if not al._counters["samples_in"] else al._counters["samples_in"]
        al.push(ImuBatch(ch.t[k0:n], ch.gyro[k0:n], ch.accel[k0:n]))
        al.flush()
        est = al.edge_estimate()
        assert est is not None
        phases.add(est.base.phase)
        for _ in range(5):
            dth, dt = rng.normal(0.0, 1e-3, 3), float(rng.uniform(0.0, 0.1))
            got = carry(est, dth, dt, {}, False)
            d = dth if est.drift_rad_s is None else dth - est.drift_rad_s * dt
            q = quat_mul(np.stack([est.q, est.q]), quat_from_rotvec(np.stack([d, d])))[0]  # (stacked: the array path)
            c_i_n = est.c_e_n @ earth.c_i_e(np.array([est.t_rel_s + dt] * 2))[0]
            c_b_ib0 = quat_to_dcm(np.stack([q, q]))[0]
            want = c_i_n @ est.c_ib0_i @ c_b_ib0
            if est.left is not None:
                want = est.left @ want
            assert type(got.c_b_n) is np.ndarray and ang(got.c_b_n, want) < 1e-14
            if est.c_ib0_fit is not None:
                assert ang(got.ib0_c_b_n, c_i_n @ est.c_ib0_fit @ c_b_ib0) < 1e-14
            assert got.time_s == est.t0 + est.t_rel_s + dt
    assert {"coarse", "fine", "aligned"} <= phases, phases


def test_the_carry_row_check_in_c_equals_the_array_check(monkeypatch):
    """_peek_rows with its clean-block test (_carry_sums.rows_clean, one C loop) and with the
    array path alone: the same rows kept, the same stop at a gap, on clean and hostile blocks
    (NaN and inf rates and stamps, rates at and beyond full scale, stamps stepping back, gaps;
    strided views of a decoder's (n, 7) block as well as plain arrays)."""
    from rocketalign.align import aligner as am

    al = Aligner(cfg_short())
    cfg = al.config
    rng = np.random.default_rng(4)
    kinds = clean = 0
    for trial in range(600):
        n = int(rng.integers(1, 60))
        t = 100.0 + np.cumsum(np.full(n, 0.001))
        g = rng.normal(0.0, 0.01, (n, 3))
        last = float(rng.choice([t[0] - 0.001, -math.inf, math.nan, t[0] + 0.01, t[0] - 2 * cfg.max_gap_s]))
        r = rng.random()
        if r < 0.15:
            g[rng.integers(n), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
        elif r < 0.3:
            t[rng.integers(n)] = rng.choice([np.nan, np.inf, t[0] - 1.0])
        elif r < 0.4:
            g[rng.integers(n), rng.integers(3)] = rng.choice([2.0, -2.0, 1.0, -1.0, 0.999]) * cfg.max_rate_rad_s
        elif r < 0.5 and n > 1:
            t[rng.integers(1, n):] += rng.choice([2.0, 1.0]) * cfg.max_gap_s
        if trial % 2:
            block = np.zeros((n, 7))
            block[:, 0], block[:, 1:4] = t, g
            t, g = block[:, 0], block[:, 1:4]  # (strided views, as ImuBatch.from_rows gives)
        with monkeypatch.context() as m:
            got = [al._peek_rows(t.copy(), g.copy(), last)]
            m.setattr(am, "rows_clean", lambda *a: False)
            got.append(al._peek_rows(t.copy(), g.copy(), last))
        (t1, g1, s1), (t2, g2, s2) = got
        assert s1 == s2 and t1.tobytes() == t2.tobytes() and g1.tobytes() == g2.tobytes()
        kinds += s1
        clean += am.rows_clean(t, g, last, cfg.max_gap_s, cfg.max_rate_rad_s)
    assert kinds > 10 and 30 < clean < 500  # (some blocks stopped at a gap; clean and unclean both met)


def test_rows_clean_refuses_what_is_not_float64_rows():
    from rocketalign.align._carry_sums import coning_sums, rows_clean

    t, g = np.arange(3.0), np.zeros((3, 3))
    for bad_t, bad_g in ((t.astype(np.float32), g), (t, g[:, :2]), (t[:2], g), (t.reshape(3, 1), g), (b"abc", g)):
        with pytest.raises((ValueError, TypeError)):
            rows_clean(bad_t, bad_g, 0.0, 1.0, 1.0)
        with pytest.raises((ValueError, TypeError)):
            coning_sums(bad_t, bad_g, *([0.0] * 10))
    assert rows_clean(t[:0], g[:0], 0.0, 1.0, 1.0) and not rows_clean(t, g, 0.0, 1.0, 1.0)  # (step 0 at t[0])
    # the bounds themselves: a step of exactly max_gap_s and a rate of exactly full scale are clean
    t, g = np.array([0.5, 1.0, 1.5]), np.array([[0.25, -0.25, 0.0]] * 3)
    assert rows_clean(t, g, 0.0, 0.5, 0.25) and not rows_clean(t, g, 0.0, 0.4999, 0.25)
    assert not rows_clean(t, g, 0.0, 0.5, 0.2499) and rows_clean(t, g, 0.0, 0.5, math.inf)
    g[1, 2] = math.inf
    assert not rows_clean(t, g, 0.0, 0.5, math.inf)  # (an infinite rate is never within full scale)


def test_peek_changes_no_result(run):
    """peek() between pushes (the gateway's, as a listen window opens) leaves every later
    solution_now and the alignment exactly as without it."""
    imu, ch = run
    n0 = int(40.0 * SC.rate_hz)
    a, b = Aligner(cfg_short()), Aligner(cfg_short())
    for al in (a, b):
        al.push(ImuBatch(ch.t[:n0], ch.gyro[:n0], ch.accel[:n0]))
        al.flush()
    for k in range(n0, n0 + 2000, 20):
        blk = ImuBatch(ch.t[k:k + 20], ch.gyro[k:k + 20], ch.accel[k:k + 20])
        for al in (a, b):
            al.push(blk)
        b.peek()
        sa, sb = a.solution_now(), b.solution_now()
        assert sa.time_s == sb.time_s and sa.c_b_n.tobytes() == sb.c_b_n.tobytes()
        if k % 100 == 0:
            a.flush()
            b.flush()
    a.flush()
    b.flush()
    assert a.counters == b.counters and a.solution().c_b_n.tobytes() == b.solution().c_b_n.tobytes()


def test_flush_leaves_the_edge_estimate_to_no_output(run, monkeypatch):
    """flush() (the gateway's, at each epoch edge, between outputs) computes the edge's
    estimates too, so no output after it does: every solution_now until the next edge only
    carries. Checked in the coarse and fine phases."""
    imu, ch = run
    al = Aligner(cfg_short())
    made = []
    real = Aligner._make_edge_estimate
    monkeypatch.setattr(Aligner, "_make_edge_estimate", lambda self: made.append(self.ib0.k) or real(self))
    phases = set()
    per = max(1, int(SC.rate_hz / 50))  # (a 50 Hz output's rows: most pushes reach no edge)
    for k in range(0, int(160.0 * SC.rate_hz), per):
        al.push(ImuBatch(ch.t[k:k + per], ch.gyro[k:k + per], ch.accel[k:k + per]))
        if al.edge_waiting():
            al.flush()
            continue
        before = len(made)
        sol = al.solution_now()
        phases.add(sol.phase)
        if sol.phase in ("coarse", "fine"):
            assert len(made) == before, f"an output computed the edge estimate ({sol.phase})"
    assert {"coarse", "fine"} <= phases


@pytest.fixture(scope="module", params=["sim", "independent"])
def stream_with_truth(request):
    """The paper run's first 230 s with the attitude truth per sample: from sim/, and from the
    independent generator (its own gravity, earth rate and numerically integrated truth) with
    sim's sensor errors added, sample for sample (as tests/accuracy does)."""
    from rocketalign.sim import independent

    n = int(230.0 * SC.rate_hz) + 1
    noisy = SimulatedImu(SC, 3).next_chunk(n)
    if request.param == "sim":
        return noisy.t, noisy.gyro, noisy.accel, noisy.c_b_n
    ideal = SimulatedImu(preset("ideal", duration_s=SC.duration_s), 3).next_chunk(n)
    pad = independent.IndependentPad(SC, 3)
    g = pad.omega_ib_b(noisy.t) + (noisy.gyro - ideal.gyro)
    a = pad.specific_force_b(noisy.t) + (noisy.accel - ideal.accel)
    return noisy.t, g, a, pad.integrated_truth(noisy.t)


def test_solution_now_edges_behind_carries_past_a_block_of_edges(stream_with_truth):
    """solution_now(edges_behind=k) (the gateway's, processing its epochs in blocks of k):
    while at most k edges wait nothing is processed, the estimates are those of the last
    processed edge and the attitude is carried by the gyros to the newest sample. Such an
    output is an older estimate, not a wrong one: against the truth it is as consistent with
    its own sigma as a reader's that processes every edge. Against that reader it lags by the
    refinement of those edges only (the most where the fit itself moves most: the coarse fit's
    switch to the filtered loci; 1 % of sigma and a few arc-seconds in the fine phase); the
    time is the newest sample's, and once every sample is processed the results are the same.
    More edges waiting than allowed are processed first."""
    t, gyro, accel, c_true = stream_with_truth
    k = 5
    ref, al = Aligner(cfg_short()), Aligner(cfg_short(), inbox_samples=4096)
    per = max(1, int(SC.rate_hz / 50))
    rows = []  # (phase, sample index, lagged C_b^n, its sigma, the reader's C_b^n, its sigma, carried)
    for i in range(0, int(170.0 * SC.rate_hz), per):
        b = ImuBatch(t[i:i + per], gyro[i:i + per], accel[i:i + per])
        ref.push(b)
        al.push(b)
        if ref.edge_waiting():
            ref.flush()
        kk = 1 if al.phase_processed in ("waiting", "warmup") else k
        if al.edge_waiting(kk):
            al.flush()
        epochs = al._counters["epochs"]
        now, want = al.solution_now(edges_behind=kk), ref.solution_now()
        assert al._counters["epochs"] == epochs  # (nothing processed for the output)
        assert now.time_s == want.time_s == t[i + per - 1]
        if now.c_b_n is not None and want.c_b_n is not None and want.phase in ("coarse", "fine"):
            rows.append((want.phase, i + per - 1, now.c_b_n, now.attitude_sigma_rad, want.c_b_n,
                         want.attitude_sigma_rad, al._inbox_n > 0))
    assert sum(r[6] for r in rows) > 1000  # (outputs carried past waiting samples)
    truth = c_true[[r[1] for r in rows]]
    for phase in ("coarse", "fine"):
        sel = [(r, c) for r, c in zip(rows, truth) if r[0] == phase]
        assert len(sel) > 500
        lag = np.array([np.abs(rotvec_from_dcm(r[2] @ r[4].T)) / r[5] for r, _ in sel])
        z_lagged = np.array([np.abs(rotvec_from_dcm(r[2] @ c.T)) / r[3] for r, c in sel])
        z_ref = np.array([np.abs(rotvec_from_dcm(r[4] @ c.T)) / r[5] for r, c in sel])
        assert lag.max() > 0.0  # (the lag is real: the test sees it)
        assert z_lagged.max() <= 1.05 * z_ref.max() + 0.05, (phase, z_lagged.max(0), z_ref.max(0))
        if phase == "coarse":
            assert lag.max() < 2.0, lag.max(0)
        else:
            assert lag.max() < 0.02, lag.max(0)
            h = [abs(rotvec_from_dcm(r[2] @ r[4].T)[2]) for r, _ in sel]
            assert max(h) < math.radians(5.0 / 3600)
    # more than k edges waiting: solution_now processes them, exactly what a reader gets
    n0 = int(170.0 * SC.rate_hz)
    n1 = n0 + int((k + 1.5) * al.dt_epoch * SC.rate_hz)
    for a in (ref, al):
        a.push(ImuBatch(t[n0:n1], gyro[n0:n1], accel[n0:n1]))
    now, want = al.solution_now(edges_behind=k), ref.solution(latest=True)
    assert al._inbox_n == 0 and ang(now.c_b_n, want.c_b_n) < SAME_RAD
    for a in (ref, al):
        a.push(ImuBatch(t[n1:], gyro[n1:], accel[n1:]))
    sa, sr = al.solution(), ref.solution()
    assert sa.phase == sr.phase == "aligned" and sa.time_s == sr.time_s
    assert ang(sa.c_b_n, sr.c_b_n) < SAME_RAD and sa.counters == sr.counters
    assert np.allclose(sa.gyro_drift_dph, sr.gyro_drift_dph, rtol=0, atol=1e-10)


def test_imu_batch_from_rows_is_the_constructor_on_views_of_one_block():
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(40, 7))
    rows[:, 0] = np.arange(40) * 0.01
    b, ref = ImuBatch.from_rows(rows), ImuBatch(rows[:, 0], rows[:, 1:4], rows[:, 4:7])
    for name in ("t", "gyro", "accel"):
        np.testing.assert_array_equal(getattr(b, name), getattr(ref, name))
        assert np.shares_memory(getattr(b, name), rows)  # (views: no copy)
    assert len(b) == 40 and isinstance(b, ImuBatch)
    a1, a2 = Aligner(), Aligner()
    a1.push(b)
    a2.push(ref)
    assert a1.solution().counters == a2.solution().counters
    for bad in (rows[:, :6], rows.astype(np.float32), rows[0]):
        with pytest.raises(ValueError):
            ImuBatch.from_rows(bad)
