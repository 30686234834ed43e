"""Any alignment duration from 60 s up: never worse than the solutions it holds, the reported
sigma honest; a 200 s alignment meets tilt <= 3" and heading <= floor + 1.5'; the same with
pad vibration."""

import pytest

from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.paper import robustness as rb

DURS = (60.0, 120.0, 200.0, 300.0)


@pytest.fixture(scope="module")
def rows():
    out = []
    for seed, yaw in ((3, 30.0), (4, 0.0)):
        sc = preset("paper", yaw0_deg=yaw, duration_s=300.0)
        out.append((yaw, seed, rb.case_floors(sc), rb.run_one(sc, {}, seed, DURS)))
    return out


def test_200s_bounds_and_sigma_at_every_duration(rows):
    res = rb.summarise(rows, DURS)
    assert max(res[200.0]["excess_worst"]) <= 0.0, res[200.0]
    for d in DURS:
        assert res[d]["within_2sigma"] == 1.0, (d, res[d])


def test_never_worse_than_the_held_solutions(rows):
    for yaw, seed, fl, r in rows:
        for d in DURS:
            out = abs(r[d]["final"]["heading_arcmin"])
            ib0 = abs(r[d]["held"]["ib0"]["heading_arcmin"])
            assert out <= ib0 + 0.02, (seed, d, out, ib0)  # the fit's heading is output until 450 s


def test_200s_alignment_with_pad_vibration():
    sc = preset("vibration", duration_s=200.0)
    r = rb.run_one(sc, {}, 5, (200.0,))
    res = rb.summarise([(30.0, 5, rb.case_floors(sc), r)], (200.0,))
    assert max(res[200.0]["excess_worst"]) <= 0.0 and res[200.0]["within_2sigma"] == 1.0, res


def test_vibration_is_in_the_data():
    sc = preset("vibration", duration_s=2.0)
    a = SimulatedImu(sc, 1).next_chunk(401).accel
    b = SimulatedImu(sc.replace(vibration_rms_mg=0.0, resonance_coning_urad=0.0, resonance_sculling_mg=0.0), 1).next_chunk(401).accel
    rms_mg = ((a - b).std(axis=0) / 9.80665e-3)
    assert all(4.5 < x < 6.0 for x in rms_mg), rms_mg
