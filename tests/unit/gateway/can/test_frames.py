"""Our CAN frame set: the DBC, the precompiled decoding against cantools, the CRC, the
quantiser's residual carry, pairing and every counted irregularity, and the time assignment."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rocketalign.gateway.can import dbc_decoder, encoder, sampler, frames as cf
from rocketalign.align.units import DPH, UG

KINDS = (cf.KIND_X, cf.KIND_Y, cf.KIND_Z, cf.KIND_TIME, cf.KIND_FD)


def raw_fields(kind):
    return {k: f for k, f in cf.layouts()[kind].fields.items() if k != "crc"}


# ------------------------------------------------------------------------------------ DBC
def test_dbc_opens_in_cantools_with_the_documented_frames():
    db = cf.load_dbc()
    names = {m.name: m for m in db.messages}
    assert set(names) == set(cf.MESSAGE_NAMES.values())
    for kind in cf.CLASSIC_KINDS:
        m = names[cf.MESSAGE_NAMES[kind]]
        assert m.length == 8 and not m.is_fd and not m.is_extended_frame
    fd = names["RA_IMU_FD"]
    assert fd.is_fd and fd.length == 32
    for m in db.messages:  # every signal of the set is little-endian and none overlap
        bits = set()
        for s in m.signals:
            span = set(range(s.start, s.start + s.length))
            assert not (bits & span), (m.name, s.name)
            bits |= span
        assert max(bits) < 8 * m.length
    assert names["RA_IMU_X"].get_signal_by_name("DeltaAngleX").scale == 2.0**-33
    assert names["RA_IMU_X"].get_signal_by_name("DeltaVelocityX").scale == 2.0**-19


def _rand_values(rng, kind):
    vals = {}
    for key, f in raw_fields(kind).items():
        lo, hi = (-(1 << (f.length - 1)), (1 << (f.length - 1)) - 1) if f.signed else (0, f.mask)
        vals[key] = int(rng.integers(lo, hi, endpoint=True))
    if kind == cf.KIND_TIME:
        vals["counter"] = vals["count"] & 0xF
    return vals


@pytest.mark.parametrize("kind", KINDS)
def test_our_packing_and_cantools_agree_on_every_signal(kind):
    """Frames we pack decode in cantools to the same raw values, and frames cantools packs
    unpack to them in our (slow, general) path: the layouts are the DBC's."""
    db = cf.load_dbc()
    msg = db.get_message_by_name(cf.MESSAGE_NAMES[kind])
    names = cf._signal_names(kind)
    rng = np.random.default_rng(kind)
    fid = cf.frame_id(kind, 3)
    for _ in range(300):
        vals = _rand_values(rng, kind)
        data = cf.pack_frame(kind, fid, vals)
        got = msg.decode(data, scaling=False, decode_choices=False)
        assert {k: got[names[k]] for k in vals} == vals
        assert got[names["crc"]] == cf.frame_crc(kind, fid, data)
        enc = msg.encode({names[k]: v for k, v in {**vals, "crc": 0}.items()}, scaling=False)
        assert {k: v for k, v in cf.unpack_frame(kind, enc).items() if k != "crc"} == vals


def _sample_frames(rng, fd, node=1, n=1, t0_us=1000):
    """n consecutive samples with random increments (in steps); returns frames, truth."""
    enc = encoder.ImuFrameEncoder(node_id=node, fd=fd, first_count=int(rng.integers(0, 65536)))
    counts_da = rng.integers(-(1 << 31) + 1, (1 << 31) - 1, size=(n, 3))
    lim = (1 << 23) - 1 if fd else (1 << 19) - 1
    counts_dv = rng.integers(-lim, lim, size=(n, 3))
    t_end = (t0_us + 1000 * np.arange(n)) * 1e-6
    frames = enc.encode_increments(t_end, counts_da * cf.ANGLE_STEP_RAD, counts_dv * cf.VELOCITY_STEP_MPS)
    return frames, counts_da, counts_dv, t_end


@pytest.mark.parametrize("fd", [False, True])
def test_hot_decoder_reads_what_cantools_reads(fd):
    """The precompiled decoder (int.from_bytes and shifts from the DBC) against cantools."""
    db = cf.load_dbc()
    rng = np.random.default_rng(7 + fd)
    frames, da, dv, t_end = _sample_frames(rng, fd, node=5, n=400)
    dec = dbc_decoder.DbcImuDecoder(interval_s=1e-3)
    for s in frames:
        for fid, data in s:
            dec.feed(fid, data)
    b = dec.take()
    assert len(b) == 400 and dec.counters["frames_used"] == sum(len(s) for s in frames)
    # cantools' physical values, turned into rates the same way
    ang, vel = [], []
    for s in frames:
        d = {}
        for fid, data in s:
            d.update(db.decode_message(fid - 4, data, decode_choices=False))
        ang.append([d[f"DeltaAngle{a}"] for a in "XYZ"])
        vel.append([d[f"DeltaVelocity{a}"] for a in "XYZ"])
    np.testing.assert_array_equal(b.gyro, np.array(ang) / 1e-3)
    np.testing.assert_array_equal(b.accel, np.array(vel) / 1e-3)
    np.testing.assert_allclose(b.t, t_end - 0.5e-3, atol=1e-12)


# ------------------------------------------------------------------------------------ CRC
@pytest.mark.parametrize("kind", [cf.KIND_X, cf.KIND_FD])
def test_crc_detects_every_1_2_and_3_bit_error_of_the_frame(kind):
    """The DBC's claim: Hamming distance >= 4 over identifier (2 bytes) + whole frame. A CRC is
    linear, so an error pattern is missed iff its syndrome is zero: check single-bit syndromes
    are non-zero, distinct (2 bits), and no two XOR to a third (3 bits)."""
    lay = cf.layouts()[kind]
    fid = cf.frame_id(kind, 1)
    base = bytes(lay.length)
    nbits = 8 * lay.length
    c0 = cf.frame_crc(kind, fid, base)
    syn = []
    for i in range(nbits):  # data bits (the CRC field's own bits are their own syndrome)
        b = bytearray(base)
        b[i // 8] ^= 1 << (i % 8)
        if i < 8 * lay.crc_bytes:
            syn.append(1 << i)
        else:
            syn.append(cf.frame_crc(kind, fid, bytes(b)) ^ c0)
    for i in range(16):  # identifier bits
        syn.append(cf.frame_crc(kind, fid ^ (1 << i), base) ^ c0 if fid ^ (1 << i) < 2048 else
                   _crc_with_id(kind, fid ^ (1 << i), base) ^ c0)
    assert all(syn)
    assert len(set(syn)) == len(syn)
    s = set(syn)
    assert not any((a ^ b) in s for a, b in itertools.combinations(syn, 2))


def _crc_with_id(kind, ident, data):
    from fastcrc import crc8, crc16

    body = ident.to_bytes(2, "little") + bytes(data[cf.layouts()[kind].crc_bytes:])
    return crc16.ibm_3740(body) if kind == cf.KIND_FD else crc8.autosar(body)


@pytest.mark.parametrize("fd", [False, True])
def test_every_single_bit_flip_of_a_frame_is_rejected(fd):
    rng = np.random.default_rng(3)
    frames, *_ = _sample_frames(rng, fd, n=2)
    for fid, data in frames[0]:
        for bit in range(8 * len(data)):
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            dec = dbc_decoder.DbcImuDecoder()
            dec.feed(fid, bytes(b))
            assert dec.counters["crc_errors"] + dec.counters["bad_counter"] == 1
            assert dec.counters["frames_used"] == 0


# ------------------------------------------------------------------------------ quantiser
def test_resolution_is_well_below_the_papers_noise_at_100_hz():
    """The scaling's reason: step/sqrt(12) against the per-sample sigma at 100 Hz."""
    dt = 0.01
    gyro_sigma = 0.005 * DPH * dt  # rad per increment
    accel_sigma = 50 * UG * dt  # m/s per increment
    assert cf.ANGLE_STEP_RAD / math.sqrt(12) < 0.15 * gyro_sigma
    assert cf.VELOCITY_STEP_MPS / math.sqrt(12) < 0.15 * accel_sigma
    # and the ranges cover 1000 deg/s and 10 g at 100 Hz (classic), 100 g on CAN FD
    f = cf.layouts()[cf.KIND_X].fields
    assert f["da"].max * cf.ANGLE_STEP_RAD / dt > math.radians(1000)
    assert f["dv"].max * cf.VELOCITY_STEP_MPS / dt > 10 * 9.80665
    ffd = cf.layouts()[cf.KIND_FD].fields
    assert ffd["dv0"].max * cf.VELOCITY_STEP_MPS / dt > 100 * 9.80665


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-3, 1e4), st.integers(1, 3))
def test_residual_carry_keeps_every_running_sum_within_half_a_step(seed, scale, chunks):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, scale, size=(3000, 2))
    q = encoder.IncrementQuantizer([1.0, 0.5], [1 << 40, 1 << 40], [-(1 << 41), -(1 << 41)])
    parts = [q(c)[0] for c in np.array_split(x, chunks)]  # chunking must not matter
    sent = np.vstack(parts) * [1.0, 0.5]
    err = np.cumsum(sent, axis=0) - np.cumsum(x, axis=0)
    assert np.abs(err[:, 0]).max() <= 0.5 + 1e-9 * scale * 3000
    assert np.abs(err[:, 1]).max() <= 0.25 + 1e-9 * scale * 3000


def test_quantiser_nan_is_no_data_and_saturation_drops_the_excess():
    q = encoder.IncrementQuantizer([1.0], [100], [-128])
    counts, sat = q(np.array([[0.4], [np.nan], [0.4], [1000.0], [0.3], [0.3]]))
    # the excess over full scale (900 steps) is dropped; the carried fraction is kept
    assert counts[:, 0].tolist() == [0, -128, 1, 100, 0, 0]
    assert sat[:, 0].tolist() == [False, False, False, True, False, False]


def test_saturated_and_no_data_samples_reach_the_core_as_nan_and_are_counted():
    enc = encoder.ImuFrameEncoder(fd=True)
    g = np.zeros((6, 3))
    g[2, 1] = np.nan  # a NaN field (fault injection) -> "no data"
    g[4, 0] = 100.0  # 100 rad/s at 100 Hz: beyond +-0.25 rad per sample
    a = np.tile([0.0, 0.0, 9.8], (6, 1))
    frames = enc.encode_rates(np.arange(6) * 0.01, g, a, 0.01, sensor_fault=[0, 0, 0, 0, 0, 1])
    dec, b = _run([f for s in frames for f in s])
    assert np.isnan(b.gyro[2, 1]) and np.isfinite(b.gyro[2, [0, 2]]).all()
    assert np.isnan(b.gyro[4]).all() and np.isfinite(b.accel[4]).all()
    assert np.isnan(b.gyro[5]).all() and np.isnan(b.accel[5]).all()
    c = dec.counters
    assert (c["no_data_fields"], c["saturated_samples"], c["sensor_fault_samples"]) == (1, 1, 1)


# ------------------------------------------------------------------------ time assignment
def test_rates_are_mean_rates_at_the_interval_midpoints():
    """A sample covering (t_end - T, t_end] becomes rate = increment / T at t_end - T/2, so the
    core's trapezoids between midpoints sum exactly the increments sent."""
    rng = np.random.default_rng(0)
    n, T = 500, 0.004
    t_end = 12.0 + T * np.arange(1, n + 1)
    incr = rng.normal(0, 1e-4, (n, 3))
    enc = encoder.ImuFrameEncoder()
    frames = enc.encode_increments(t_end, incr, incr * 10)
    dec, b = _run([f for s in frames for f in s])
    np.testing.assert_allclose(b.t, t_end - T / 2, atol=1e-9)
    assert dec.timebase.nominal == pytest.approx(T, rel=1e-9)
    sent = b.gyro * T
    trap = 0.5 * (b.gyro[1:] + b.gyro[:-1]) * np.diff(b.t)[:, None]  # what the core integrates
    np.testing.assert_allclose(trap.sum(0), sent[1:-1].sum(0) + 0.5 * (sent[0] + sent[-1]), atol=1e-12)


def test_bad_stamps_pass_through_as_such_and_a_real_rate_change_re_anchors():
    tb = sampler.IncrementSampler()
    us = [0, 10000, 20000, 20000, 40000, 25000, 60000]  # repeat at 3, step back at 5
    for k, t in enumerate(us):
        tb.push(k, t, [1e-3] * 6)
    b = tb.take()
    np.testing.assert_allclose(b.t, np.array(us) * 1e-6 - 0.005)
    np.testing.assert_allclose(b.gyro, 0.1)  # every rate uses the measured 10 ms
    # the sensor switches to 200 Hz: three consistent samples adopt the new interval
    for k, t in zip(range(7, 13), range(65000, 95000, 5000)):
        tb.push(k, t, [1e-3] * 6)
    assert tb.nominal == pytest.approx(0.005) and tb.interval_changes == 1


# -------------------------------------------------------------------------- sequencing
def _stream(n=40, fd=False, node=1, seed=0):
    rng = np.random.default_rng(seed)
    enc = encoder.ImuFrameEncoder(node_id=node, fd=fd, first_count=65530)  # crosses the 16-bit wrap
    t = 5.0 + 0.01 * np.arange(n)
    g = rng.normal(0, 1e-3, (n, 3))
    a = rng.normal(0, 1e-3, (n, 3)) + [0, 0, 9.8]
    return enc.encode_rates(t, g, a, 0.01), t


def _run(frames, **kw):
    dec = dbc_decoder.DbcImuDecoder(**kw)
    for fid, d in frames:
        dec.feed(fid, d)
    dec.flush(end_of_stream=True)
    return dec, dec.take()


@pytest.mark.parametrize("fd", [False, True])
def test_clean_stream_across_the_count_wrap(fd):
    per, t = _stream(fd=fd)
    dec, b = _run([f for s in per for f in s])
    np.testing.assert_allclose(b.t, t, atol=1e-9)
    c = dec.counters
    assert c["samples_out"] == 40 and c["samples_missing"] == c["frames_missing"] == 0
    assert c["reordered_frames"] == c["duplicate_frames"] == c["late_frames"] == 0


@pytest.mark.parametrize("fd", [False, True])
def test_each_frame_position_dropped_is_counted_exactly(fd):
    per, t = _stream(fd=fd)
    flat = [f for s in per for f in s]
    for i in range(len(flat) // 2, len(flat) // 2 + 8):
        dec, b = _run(flat[:i] + flat[i + 1:])
        c = dec.counters
        assert (c["frames_missing"], c["samples_missing"]) == (1, 1), i
        assert len(b) == 39 and c["incomplete_samples"] == (0 if fd else 1)


@pytest.mark.parametrize("fd", [False, True])
def test_duplicates_anywhere_are_dropped_and_counted(fd):
    per, t = _stream(fd=fd)
    flat = [f for s in per for f in s]
    for i in range(20, 28):
        for gap in (0, 1, 3):  # right after, or a few frames later
            frames = flat[: i + 1 + gap] + [flat[i]] + flat[i + 1 + gap:]
            dec, b = _run(frames)
            c = dec.counters
            assert c["duplicate_frames"] == 1 and c["samples_missing"] == 0 and len(b) == 40, (i, gap)
            assert c["reordered_frames"] == (1 if gap else 0)


@pytest.mark.parametrize("fd", [False, True])
def test_adjacent_swaps_are_counted_and_lose_nothing(fd):
    per, t = _stream(fd=fd)
    flat = [f for s in per for f in s]
    for i in range(10, 18):
        frames = list(flat)
        frames[i], frames[i + 1] = frames[i + 1], frames[i]
        dec, b = _run(frames)
        c = dec.counters
        assert c["reordered_frames"] == 1 and c["samples_missing"] == 0 and c["late_frames"] == 0, i
        np.testing.assert_allclose(b.t, t, atol=1e-9)


def test_a_frame_arriving_after_its_sample_was_given_up_is_late():
    per, t = _stream(fd=True)
    flat = [f for s in per for f in s]
    frames = flat[:10] + flat[11:14] + [flat[10]] + flat[14:]  # 3 frames late: window is 1
    dec, b = _run(frames)
    c = dec.counters
    assert (c["late_frames"], c["samples_missing"], c["reordered_frames"]) == (1, 1, 1)
    dec, b = _run(frames, reorder_window_frames=4)  # a deeper window waits for it
    assert dec.counters["late_frames"] == 0 and len(b) == 40


@pytest.mark.parametrize("fd", [False, True])
def test_long_drop_out_is_counted_from_the_16_bit_count(fd):
    per, t = _stream(n=120, fd=fd)
    flat = [f for s in per for f in s]
    k = 1 if fd else 4
    frames = flat[: 30 * k] + flat[67 * k:]  # 37 samples: beyond what the 4-bit counter spans
    dec, b = _run(frames)
    c = dec.counters
    assert c["samples_missing"] == 37 and c["frames_missing"] == 37 * k
    assert len(b) == 120 - 37
    np.testing.assert_allclose(b.t, np.concatenate([t[:30], t[67:]]), atol=1e-9)


def test_counter_restart_resynchronises():
    a, _ = _stream(n=20, seed=1)
    enc = encoder.ImuFrameEncoder(first_count=0)
    b2 = enc.encode_rates(1.0 + 0.01 * np.arange(20), np.zeros((20, 3)), np.tile([0, 0, 9.8], (20, 1)), 0.01)
    dec, b = _run([f for s in a + b2 for f in s])
    assert dec.counters["counter_resyncs"] == 1 and len(b) == 40


def test_locks_on_to_one_node_and_counts_the_rest():
    a, _ = _stream(node=2, seed=1)
    b2, _ = _stream(node=7, seed=2)
    mixed = [f for pair in zip(a, b2) for s in pair for f in s]
    dec, b = _run(mixed)
    assert dec.node_id == 2 and len(b) == 40 and dec.counters["foreign_imu"] == 160
    dec, b = _run(mixed, node_id=7)
    assert dec.node_id == 7 and len(b) == 40


def test_unknown_ids_bad_lengths_and_the_other_format_are_counted_not_used():
    per, _ = _stream()
    fd_per, _ = _stream(fd=True)
    frames = [f for s in per for f in s]
    junk = [(0x7FF, b"\x00" * 8), (0x101, b"\x00" * 7), (0x100, b"\x00" * 8)] + [f for s in fd_per[:3] for f in s]
    dec, b = _run(frames[:8] + junk + frames[8:])
    c = dec.counters
    assert (c["unknown_ids"], c["bad_length"], c["other_format"]) == (2, 1, 3)
    assert dec.unknown_id_counts == {"7FF": 1, "100": 1} and len(b) == 40
    dec.feed(0x101, bytes(8), is_extended=True)
    assert dec.counters["unknown_ids"] == 3 and "00000101x" in dec.unknown_id_counts


def test_classic_and_fd_carry_identical_values():
    per_c, _ = _stream(fd=False, seed=4)
    per_f, _ = _stream(fd=True, seed=4)
    _, bc = _run([f for s in per_c for f in s])
    _, bf = _run([f for s in per_f for f in s])
    for x, y in ((bc.t, bf.t), (bc.gyro, bf.gyro), (bc.accel, bf.accel)):
        np.testing.assert_array_equal(x, y)
