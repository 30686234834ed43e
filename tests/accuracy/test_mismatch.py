"""The world is not the aligner's model: the issue's mismatch cases, one at a time and all
together, on a few seeds (the full 8-seed x 2-yaw table is ``rocketalign robustness``).
Bounds: tilt <= 3" per axis or its floor + 1" (a tilted body's z bias), heading <= floor +
0.5' at 900 s and floor + 1.5' at 200 s, coarse at 120 s <= 5" / 4' where the floors allow;
the attitude errors inside the reported 2 sigma."""

import numpy as np
import pytest

from rocketalign.sim.scenario import preset
from rocketalign.tools.paper import robustness as rb

CASES = [
    "z accel bias 2 mg",
    "gravity anomaly +200 µg",
    "height 2 km told 0",
    "lever arm told +15 %",
    "lever arm told 10° off",
    "lever arm not given",
    "latitude 0°",
    "tilted 5° (pitch 3° roll 4°)",
    "all together",
]


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in CASES + ["nominal"]:
        base, sc_over, told = rb.CASES[name]
        rows = []
        for seed, yaw in ((1, 30.0), (2, 0.0)):
            sc = preset(base, yaw0_deg=yaw, **sc_over)
            rows.append((yaw, seed, rb.case_floors(sc), rb.run_one(sc, told, seed, (120.0, 200.0, 900.0))))
        out[name] = (rows, rb.summarise(rows, (120.0, 200.0, 900.0)))
    return out


@pytest.mark.parametrize("name", CASES)
def test_bounds_hold(results, name):
    rows, res = results[name]
    for dur in (200.0, 900.0):
        assert max(res[dur]["excess_worst"]) <= 0.0, (dur, res[dur])
        assert res[dur]["within_2sigma"] == 1.0, (dur, res[dur])


@pytest.mark.parametrize("name", CASES)
def test_coarse_at_120s(results, name):
    rows, res = results[name]
    for yaw, seed, fl, r in rows:
        c = r[120.0]["held"]["coarse"]
        assert abs(c["pitch_arcsec"]) <= max(5.0, fl["pitch_arcsec"] + 1.0), (seed, c)
        assert abs(c["roll_arcsec"]) <= max(5.0, fl["roll_arcsec"] + 1.0), (seed, c)
        assert abs(c["heading_arcmin"]) <= 4.0, (seed, c)


@pytest.mark.parametrize("name", ["z accel bias 2 mg", "gravity anomaly +200 µg", "height 2 km told 0", "lever arm told +15 %"])
def test_a_mismatch_the_model_absorbs_changes_almost_nothing(results, name):
    """Vertical specific-force errors and a wrong lever-arm length move the result by less
    than 0.1" / 0.05' from the nominal run on the same seeds (before the vertical channel
    was held at zero, a 1 mg z bias moved the tilt by 10-13")."""
    rows, _ = results[name]
    nom, _ = results["nominal"]
    for (_, _, _, r), (_, _, _, r0) in zip(rows, nom):
        a, b = r[900.0]["final"], r0[900.0]["final"]
        assert abs(a["pitch_arcsec"] - b["pitch_arcsec"]) < 0.1 and abs(a["roll_arcsec"] - b["roll_arcsec"]) < 0.1
        assert abs(a["heading_arcmin"] - b["heading_arcmin"]) < 0.05


def test_output_never_worse_than_the_best_held(results):
    """At 200 and 900 s the output is within 2 % (RMS over the runs) of the best of the
    i_b0 fit on all data and the drift-compensated recomputation."""
    for name in CASES + ["nominal"]:
        _, res = results[name]
        for dur in (200.0, 900.0):
            r = res[dur]
            # solutions at the same instant (the coarse one refers to 120 s; its heading is
            # printed beside these by ``rocketalign robustness``)
            best = min(r["held_rms"]["ib0"][2], r["held_rms"]["recomputed"][2])
            assert r["rms"][2] <= 1.02 * best + 0.02, (name, dur, r["rms"], r["held_rms"])
