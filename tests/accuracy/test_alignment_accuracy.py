"""The full pipeline against truth on the paper's scenario: 8 seeds, nominal yaw 30° and 0°,
bounds from the issue and the theoretical floors; a control case without sway."""

import math

import numpy as np
import pytest

from rocketalign.align import earth, floors
from rocketalign.align.aligner import Aligner
from rocketalign.align.rotations import dcm_from_euler, dcm_from_rotvec
from rocketalign.align.units import DPH, UG
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.paper.report import attitude_errors, scenario_floors

SEEDS = range(1, 9)


def expected_errors(sc):
    """Signed steady-state errors the floors predict, in the report's units."""
    lat = math.radians(sc.lat_deg)
    g = float(earth.normal_gravity(lat, sc.height_m))
    c = dcm_from_euler(np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg]))
    phi = floors.misalignment_floor(c @ (np.asarray(sc.accel_bias_ug) * UG), c @ (np.asarray(sc.gyro_drift_dph) * DPH), lat, g)
    c_est = dcm_from_rotvec(-phi) @ c  # C~ = (I - [phi x]) C
    return attitude_errors(c_est, c)


def run_case(name, seed, yaw):
    sc = preset(name, yaw0_deg=yaw)
    imu = SimulatedImu(sc, seed)
    d = imu.next_chunk(imu.n_total)
    al = Aligner(align_config_for(sc))
    n720 = int(720 * sc.rate_hz) + 1
    al.push(d.t[:n720], d.gyro[:n720], d.accel[:n720])
    s720 = al.solution()
    al.push(d.t[n720:], d.gyro[n720:], d.accel[n720:])
    s = al.solution()
    truth = lambda t: imu.truth_at(t)[0][0]
    return {
        "sc": sc,
        "sol": s,
        "final": attitude_errors(s.c_b_n, truth(s.time_s)),
        "coarse": attitude_errors(s.coarse_c_b_n, truth(s.coarse_time_s)),
        "s720": s720,
        "c720": truth(s720.time_s),
        "c900": truth(s.time_s),
    }


@pytest.fixture(scope="module")
def paper_cases():
    return {(seed, yaw): run_case("paper", seed, yaw) for yaw in (30.0, 0.0) for seed in SEEDS}


def test_issue_floor_numbers():
    assert scenario_floors(preset("paper"))["heading_arcmin"] == pytest.approx(0.98, abs=0.005)
    assert scenario_floors(preset("paper", yaw0_deg=0.0))["heading_arcmin"] == pytest.approx(2.67, abs=0.005)
    assert scenario_floors(preset("paper"))["pitch_arcsec"] == pytest.approx(2.06, abs=0.01)


@pytest.mark.parametrize("yaw", [30.0, 0.0])
def test_final_attitude_meets_bounds_and_sits_on_the_floors(paper_cases, yaw):
    for seed in SEEDS:
        c = paper_cases[(seed, yaw)]
        e, sc = c["final"], c["sc"]
        assert c["sol"].phase == "aligned" and c["sol"].time_s == pytest.approx(900.0)
        floor = scenario_floors(sc)
        assert abs(e["pitch_arcsec"]) <= 3.0, (seed, e)
        assert abs(e["roll_arcsec"]) <= 3.0, (seed, e)
        assert abs(e["heading_arcmin"]) <= floor["heading_arcmin"] + 0.5, (seed, e)
        # and against the theory: the signed errors are the floors' prediction
        x = expected_errors(sc)
        # measured: within 0.25" / 0.19" / 0.20' of what the floors predict on these 16 runs
        assert e["pitch_arcsec"] == pytest.approx(x["pitch_arcsec"], abs=0.35), (seed, e, x)
        assert e["roll_arcsec"] == pytest.approx(x["roll_arcsec"], abs=0.35), (seed, e, x)
        assert e["heading_arcmin"] == pytest.approx(x["heading_arcmin"], abs=0.25), (seed, e, x)


@pytest.mark.parametrize("yaw", [30.0, 0.0])
def test_coarse_alignment_at_120s(paper_cases, yaw):
    for seed in SEEDS:
        e = paper_cases[(seed, yaw)]["coarse"]
        assert paper_cases[(seed, yaw)]["sol"].coarse_time_s == pytest.approx(120.0)
        assert abs(e["heading_arcmin"]) <= 4.0, (seed, e)
        # the issue's bound is 5"; measured worst 2.84" / 1.73"
        assert abs(e["pitch_arcsec"]) <= 3.2 and abs(e["roll_arcsec"]) <= 3.2, (seed, e)


@pytest.mark.parametrize("yaw", [30.0, 0.0])
def test_drift_estimates(paper_cases, yaw):
    truth = np.array([0.01, 0.01, 0.01])
    for seed in SEEDS:
        c = paper_cases[(seed, yaw)]
        s720, s = c["s720"], c["sol"]
        # observable: the north component, within 0.001 °/h of truth by 720 s
        north = c["c720"][1]
        assert abs(north @ (s720.gyro_drift_dph - truth)) < 0.001, seed
        # every body-axis estimate within 2 sigma of truth (measured 1.25 sigma at worst)
        assert np.all(np.abs(s.gyro_drift_dph - truth) <= 2 * s.gyro_drift_sigma_dph), seed
        enu, enu_sig = s.gyro_drift_enu()
        enu_truth = c["c900"] @ truth
        # east: unobservable. Nothing is learned: the estimate stays at the prior mean (0, far
        # from the truth of 0.004-0.014 °/h) and the sigma at the prior, which covers the truth
        assert abs(enu[0]) < 0.002 and enu_sig[0] > 0.95 * 0.02 and abs(enu_truth[0]) < enu_sig[0], seed
        # north: pinned down, and the error inside 3 of its own small sigmas (measured 1.2)
        assert enu_sig[1] < 0.1 * 0.02 and abs(enu[1] - enu_truth[1]) <= 3 * enu_sig[1], seed
        # up: weakly observable (sigma 0.87 of the prior); error within 2 sigma (measured 1.07)
        assert enu_sig[2] < 0.95 * 0.02 and abs(enu[2] - enu_truth[2]) <= 2 * enu_sig[2], seed
        # the accelerometer biases are not separable from tilt: sigma stays near the prior
        assert np.all(s.accel_bias_sigma_ug[:2] > 0.9 * 20.0)


def test_control_case_without_sway_reaches_the_floors():
    for seed in (1, 2, 3):
        for yaw in (30.0, 0.0):
            c = run_case("still", seed, yaw)
            x = expected_errors(c["sc"])
            e = c["final"]
            assert e["pitch_arcsec"] == pytest.approx(x["pitch_arcsec"], abs=0.4)
            assert e["roll_arcsec"] == pytest.approx(x["roll_arcsec"], abs=0.4)
            assert e["heading_arcmin"] == pytest.approx(x["heading_arcmin"], abs=0.25)


def test_error_free_sensors_on_the_swaying_pad_align_exactly():
    # sway and lever arm but perfect sensors: every error left is the method's own
    c = run_case("ideal", 1, 30.0)
    assert abs(c["final"]["pitch_arcsec"]) < 0.05 and abs(c["final"]["roll_arcsec"]) < 0.05
    assert abs(c["final"]["heading_arcmin"]) < 0.01
    assert abs(c["coarse"]["heading_arcmin"]) < 0.05


def test_other_headings_and_a_southern_site():
    for sc_over in (dict(yaw0_deg=90.0), dict(yaw0_deg=200.0, lat_deg=-35.0, lon_deg=-70.0)):
        sc = preset("paper", **sc_over)
        imu = SimulatedImu(sc, 4)
        d = imu.next_chunk(imu.n_total)
        al = Aligner(align_config_for(sc))
        al.push(d.t, d.gyro, d.accel)
        s = al.solution()
        e = attitude_errors(s.c_b_n, imu.truth_at(s.time_s)[0][0])
        x = expected_errors(sc)
        assert abs(e["pitch_arcsec"]) <= 3.0 and abs(e["roll_arcsec"]) <= 3.0
        assert e["heading_arcmin"] == pytest.approx(x["heading_arcmin"], abs=0.3)
