"""Attitude from the first second: levelling before the i_b0 fit exists, the heading prior,
honest sigmas, and no jump beyond the reported 3-sigma at any phase change (against truth, on
several seeds, on the paper's pad and the no-sway control)."""

import math

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.align.coarse import triad
from rocketalign.align.levelling import UNKNOWN_HEADING_SIGMA_RAD, levelling_attitude
from rocketalign.align.rotations import attitude_error, dcm_from_euler, euler_from_dcm, heading_from_yaw, wrap_pi
from rocketalign.align.stages import LEVELLING_MIN_S
from rocketalign.align.units import ARCSEC
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for

SEEDS = (1, 2, 3)
RUN_S = 132.0  # through warmup -> coarse (10 s), coarse -> fine (120 s), fine -> aligned (130 s)
#: solutions are read every epoch in these windows [s] (levelling, and each phase change)
WATCH_S = ((0.0, 11.0), (119.0, 121.0), (129.0, 131.0))
_DATA = {}


def data(name, seed):
    if (name, seed) not in _DATA:
        imu = SimulatedImu(preset(name), seed)
        _DATA[name, seed] = (imu, imu.next_chunk(int(RUN_S * 100)))
    return _DATA[name, seed]


def true_heading_deg(imu, t):
    return math.degrees(float(heading_from_yaw(euler_from_dcm(imu.truth_at(t)[0][0])[2])))


def epoch_by_epoch(name, seed, **kw):
    """Push one epoch (10 samples) at a time; every solution at its edge with its errors
    (Euler differences est - true: pitch, roll, yaw [rad])."""
    imu, d = data(name, seed)
    sc = preset(name)
    al = Aligner(align_config_for(sc).replace(coarse_duration_s=120.0, alignment_duration_s=130.0, **kw))
    out = []
    n0 = 0
    for n in range(10, d.t.size + 1, 10):
        if not any(a <= n / 100.0 <= b for a, b in WATCH_S):
            continue  # between the phase changes one push (the result is the same)
        al.push(d.t[n0:n], d.gyro[n0:n], d.accel[n0:n])
        n0 = n
        s = al.solution()
        if s.c_b_n is not None:
            out.append((s, attitude_error(s.c_b_n, imu.truth_at(s.time_s)[0][0])[1]))
    return imu, out


CASES = [(name, seed, nominal) for name in ("paper", "still") for seed in SEEDS for nominal in (False, True)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-seed{c[1]}-{'nominal' if c[2] else 'no_prior'}")
def run(request):
    name, seed, nominal = request.param
    imu, _ = data(name, seed)
    kw = {"nominal_heading_deg": round(true_heading_deg(imu, 0.0) + 1.0, 1)} if nominal else {}  # a prior 1° off
    return (name, seed, nominal) + epoch_by_epoch(name, seed, **kw)


def test_first_attitude_after_half_a_second_from_levelling(run):
    name, seed, nominal, imu, out = run
    s = out[0][0]
    assert s.elapsed_s == pytest.approx(LEVELLING_MIN_S)
    assert s.phase == "warmup" and s.attitude_source == "levelling"
    if nominal:
        assert s.heading_source == "nominal" and s.attitude_sigma_rad[2] == pytest.approx(math.radians(2.0))
        assert s.heading_observable and s.attitude_good  # the prior is within the 5° limit
    else:  # nothing is known of the heading, and the solution says so
        assert s.heading_source == "unknown" and s.attitude_sigma_rad[2] == pytest.approx(UNKNOWN_HEADING_SIGMA_RAD)
        assert not s.heading_observable and not s.attitude_good


def test_levelling_tilt_against_truth_and_its_sigma(run):
    """Tilt while levelling: floor (10 µg / g = 2.06") plus noise; with no heading prior the
    earth's turn over the 1 s window, seen through the unknown heading, adds up to
    2 Omega cos L (t - t_mean) (about 13")."""
    name, seed, nominal, imu, out = run
    lev = [(s, e) for s, e in out if s.attitude_source == "levelling"]
    assert len(lev) == 95  # 0.5 s .. 9.9 s, every epoch
    bound = 6.0 if nominal else 15.0
    for s, e in lev:
        sig_tilt = max(s.attitude_sigma_rad[0], s.attitude_sigma_rad[1])
        assert abs(e[0]) / ARCSEC <= bound and abs(e[1]) / ARCSEC <= bound, (s.time_s, e / ARCSEC)
        assert abs(e[0]) <= 3.0 * sig_tilt and abs(e[1]) <= 3.0 * sig_tilt  # honest
        assert abs(e[2]) <= 3.0 * s.attitude_sigma_rad[2]
        assert sig_tilt / ARCSEC <= 60.0  # within the AHRS limit on this pad


def test_no_jump_beyond_the_reported_3_sigma_at_phase_changes(run):
    name, seed, nominal, imu, out = run
    changes = 0
    for (s0, e0), (s1, e1) in zip(out, out[1:]):
        if s1.phase == s0.phase and s1.attitude_source == s0.attitude_source:
            continue
        changes += 1
        jump = wrap_pi(e1 - e0)  # the change of the error: the sway itself is not a jump
        sig_tilt = max(s0.attitude_sigma_rad[0], s0.attitude_sigma_rad[1])
        assert abs(jump[0]) <= 3.0 * sig_tilt and abs(jump[1]) <= 3.0 * sig_tilt, (s0.phase, s1.phase, jump / ARCSEC)
        assert abs(jump[2]) <= 3.0 * s0.attitude_sigma_rad[2], (s0.phase, s1.phase, jump / ARCSEC)
    assert changes == 3  # warmup -> coarse, coarse -> fine, fine -> aligned
    sources = [s.attitude_source for s, _ in out]
    assert sources[0] == "levelling" and "ib0" in sources and "fine" in sources and sources[-1] == "propagated"


def test_levelling_streaming_equals_batch():
    imu, d = data("paper", 1)
    cfg = align_config_for(preset("paper"))
    n = 700  # 7 s: levelling only
    one = Aligner(cfg)
    one.push(d.t[:n], d.gyro[:n], d.accel[:n])
    many = Aligner(cfg)
    rng = np.random.default_rng(5)
    i = 0
    while i < n:
        j = min(n, i + int(rng.integers(1, 40)))
        many.push(d.t[i:j], d.gyro[i:j], d.accel[i:j])
        i = j
    a, b = one.solution(), many.solution()
    assert a.attitude_source == b.attitude_source == "levelling"
    assert np.max(np.abs(a.c_b_n - b.c_b_n)) < 1e-12
    assert np.allclose(a.attitude_sigma_rad, b.attitude_sigma_rad, rtol=0, atol=1e-15)


def test_levelling_attitude_recovers_a_known_attitude():
    """Analytic levelling written as TRIAD: a tilted body, any yaw."""
    for att_deg in ((3.0, -2.0, 30.0), (0.1, 0.15, -120.0), (-5.0, 4.0, 179.0)):
        c = dcm_from_euler(np.radians(att_deg))
        up_b = c.T @ np.array([0.0, 0.0, 9.8])  # what the accelerometers measure at rest
        est = levelling_attitude(up_b, np.array([0.0, 0.0, 1.0]), math.radians(att_deg[2]))
        assert np.max(np.abs(est - c)) < 1e-12
    # the anchor is matched exactly, the second vector only fixes the turn about it
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=3), rng.normal(size=3)
    c = dcm_from_euler(np.radians([10.0, -20.0, 70.0]))
    m = triad(c @ a, c @ b + 0.1 * rng.normal(size=3), a, b)
    assert np.allclose(m @ a / np.linalg.norm(a), c @ a / np.linalg.norm(a), atol=1e-12)


def test_heading_prior_is_validated():
    cfg = align_config_for(preset("paper"))
    with pytest.raises(ValueError):
        cfg.replace(nominal_heading_deg=float("nan"))
    with pytest.raises(ValueError):
        cfg.replace(nominal_heading_sigma_deg=0.0)
    assert cfg.replace(nominal_heading_deg=330.0).nominal_heading_deg == 330.0


@pytest.mark.parametrize("name", ["tactical", "vibration"])
def test_levelling_sigma_covers_what_the_model_does_not_know(name):
    """A tactical IMU (1 mg, ARW 0.1°/sqrt(h): eq. (9)'s lever-arm velocity from one noisy gyro
    sample at each edge of the window) and a vibrating pad (5 mg, a 12 Hz coning resonance,
    40 m lever arm): levelling is far worse there, and its sigma says so (within 3 sigma,
    measured worst 1.2 and 0.8 over 4 seeds)."""
    sc = preset(name)
    cfg = align_config_for(sc)
    if name == "tactical":
        cfg = cfg.for_grade("tactical")
    m = int(sc.rate_hz / 10)
    for seed in (1, 2):
        imu = SimulatedImu(sc, seed)
        d = imu.next_chunk(int(9.9 * sc.rate_hz))
        al = Aligner(cfg)
        for n in range(m, d.t.size + 1, m):
            al.push(d.t[n - m:n], d.gyro[n - m:n], d.accel[n - m:n])
            s = al.solution()
            if s.c_b_n is None:
                continue
            assert s.attitude_source == "levelling"
            e = attitude_error(s.c_b_n, imu.truth_at(s.time_s)[0][0])[1]
            sig = max(s.attitude_sigma_rad[0], s.attitude_sigma_rad[1])
            assert abs(e[0]) <= 3.0 * sig and abs(e[1]) <= 3.0 * sig, (s.time_s, e / ARCSEC, sig / ARCSEC)
            assert not s.attitude_good  # the tilt is not good to 60" here, nor is the heading known
