"""The fine stage's vertical channel: held at zero, a vertical specific-force mismatch (a 1 mg
z bias) leaves the tilt and the drift estimate where they are; integrated freely it did not."""

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.paper.report import attitude_errors


@pytest.fixture(scope="module")
def runs():
    sc = preset("paper", accel_bias_ug=(10.0, 10.0, 1000.0))
    imu = SimulatedImu(sc, 1)
    d = imu.next_chunk(imu.n_total)
    out = {}
    for vert in ("zero", "free"):
        al = Aligner(align_config_for(sc).replace(kf_vertical=vert))
        al.push(d.t, d.gyro, d.accel)
        s = al.solution()
        out[vert] = (s, attitude_errors(s.c_b_n, imu.truth_at(s.time_s)[0][0]), imu.truth_at(s.time_s)[0][0])
    return out


def test_held_at_zero_the_z_bias_changes_nothing(runs):
    s, e, c = runs["zero"]
    assert abs(e["pitch_arcsec"]) < 3.0 and abs(e["roll_arcsec"]) < 3.0
    north_truth = (c @ np.full(3, 0.01))[1]
    assert abs(s.gyro_drift_enu()[0][1] - north_truth) < 0.001


def test_integrated_freely_it_leaks_into_the_east_channel(runs):
    """The failure the issue measured: 12-15" of tilt and the north drift with the wrong sign."""
    s, e, c = runs["free"]
    assert max(abs(e["pitch_arcsec"]), abs(e["roll_arcsec"])) > 10.0
    assert s.gyro_drift_enu()[0][1] < 0 < (c @ np.full(3, 0.01))[1]
