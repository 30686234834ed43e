"""The alignment on data from the independent generator (its own gravity, earth rate, Euler
convention, numerically integrated truth): the same accuracy as on sim/'s data, and, given the
same sensor errors, the same result."""

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.sim import independent
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.paper.report import attitude_errors, scenario_floors

DURATION = 300.0


@pytest.fixture(scope="module", params=[(1, 30.0), (2, 0.0)])
def pair(request):
    seed, yaw = request.param
    sc = preset("paper", yaw0_deg=yaw, duration_s=DURATION)
    noisy = SimulatedImu(sc, seed).next_chunk(int(DURATION * 100) + 1)
    ideal = SimulatedImu(preset("ideal", yaw0_deg=yaw, duration_s=DURATION), seed).next_chunk(noisy.t.size)
    pad = independent.IndependentPad(sc, seed)
    t = noisy.t
    # the independent kinematics with sim's sensor errors, sample for sample
    g = pad.omega_ib_b(t) + (noisy.gyro - ideal.gyro)
    a = pad.specific_force_b(t) + (noisy.accel - ideal.accel)
    truth_ind = pad.integrated_truth(t)
    out = {}
    for name, (gg, aa, truth) in {"sim": (noisy.gyro, noisy.accel, noisy.c_b_n), "independent": (g, a, truth_ind)}.items():
        al = Aligner(align_config_for(sc))
        al.push(t, gg, aa)
        s = al.solution()
        i = int(round(s.time_s * 100))
        out[name] = attitude_errors(s.c_b_n, truth[i])
    return sc, out


def test_bounds_hold_on_both(pair):
    sc, out = pair
    floor = scenario_floors(sc)
    for name, e in out.items():
        assert abs(e["pitch_arcsec"]) <= 3.0 and abs(e["roll_arcsec"]) <= 3.0, (name, e)
        assert abs(e["heading_arcmin"]) <= floor["heading_arcmin"] + 1.5, (name, e)


def test_both_generators_give_the_same_alignment(pair):
    _, out = pair
    a, b = out["sim"], out["independent"]
    # measured: 0.002" and 1e-6'; the generators differ by 0.02 µg and 1e-11 rad/s
    assert a["pitch_arcsec"] == pytest.approx(b["pitch_arcsec"], abs=0.01)
    assert a["roll_arcsec"] == pytest.approx(b["roll_arcsec"], abs=0.01)
    assert a["heading_arcmin"] == pytest.approx(b["heading_arcmin"], abs=0.005)
