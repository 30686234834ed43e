"""The worker's rows against truth, failure rows, the Parquet writer and the summary."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rocketalign.tools.paper import report
from rocketalign.tools.campaign import engine, jobs, results, runs, summary
from rocketalign.tools.campaign.spec import Campaign

SHORT = {
    "seeds": 2,
    "scenario": {"duration_s": 20.0},
    "align": {"alignment_duration_s": 20.0, "coarse_duration_s": 15.0},
    "sweep": {"scenario.yaw0_deg": [0.0, 30.0], "scenario.lever_arm_m": [[0.7, 0.7, 40.0]]},
}


@pytest.fixture(scope="module")
def campaign():
    return Campaign.from_dict(SHORT, name="short")


@pytest.fixture(scope="module")
def sim_rows(campaign):
    code = runs.code_version()
    items = []
    for i in range(campaign.n_runs):
        r = campaign.run(i)
        r["run_id"] = campaign.run_id(r, campaign.base_hash(), code)
        items.append(r)
    bad = dict(items[0], run_index=99, run_id="f" * 16, params={**items[0]["params"], "scenario.rate_hz": -100.0})
    return runs.run_sim_batch({"campaign": campaign.to_dict(), "code_version": code}, items + [bad])


def test_rows_hold_errors_against_truth_within_bounds_and_the_floors(campaign, sim_rows):
    good = [r for r in sim_rows if not r["error"]]
    assert len(good) == campaign.n_runs
    for r in good:
        sc, _ = campaign.resolve({k: r[k] for k in campaign.param_keys})
        f = report.scenario_floors(sc)
        assert r["floor_pitch_arcsec"] == f["pitch_arcsec"] and r["floor_heading_arcmin"] == f["heading_arcmin"]
        # a 15 s coarse alignment: tilt a few floors, heading within a couple of degrees
        assert abs(r["final_pitch_err_arcsec"]) < 6 * f["pitch_arcsec"]
        assert abs(r["final_roll_err_arcsec"]) < 6 * f["roll_arcsec"]
        assert abs(r["coarse_heading_err_arcmin"]) < 120.0
        assert r["phase"] == "aligned" and r["samples"] == 2001 and r["samples_rejected"] == 0
        assert r["gyro_drift_err_x_dph"] == pytest.approx(r["gyro_drift_x_dph"] - 0.01)
        assert r["sigma_azimuth_arcmin"] > 0 and r["duration_s"] == 20.0 and r["worker"]
        assert r["scenario.yaw0_deg"] in (0.0, 30.0) and r["scenario.lever_arm_m"] == [0.7, 0.7, 40.0]
        assert r["heading_observable"] == 1  # the paper's gyro: heading sigma well inside 5°


def test_a_mems_heading_is_declared_not_observable_in_its_row():
    """A MEMS gyro's east-drift floor is degrees of heading: the row says so (sigma > 5°)."""
    c = Campaign.from_dict({**SHORT, "sweep": {"grade": [
        {"label": "mems", "scenario.preset": "mems", "align.grade": "mems"}]}}, name="mems")
    sc, al = c.resolve(c.point_params(0))
    row = runs.simulate_and_align(sc, al, 1)
    assert row["heading_observable"] == 0 and row["sigma_azimuth_arcmin"] > 5 * 60


def test_a_run_that_raises_is_a_row_with_its_reason(sim_rows):
    bad = [r for r in sim_rows if r["error"]]
    assert len(bad) == 1
    r = bad[0]
    assert r["phase"] == "error" and "rate_hz must be in" in r["error"] and r["run_index"] == 99
    assert math.isnan(r["final_heading_err_arcmin"]) and r["samples"] == 0


def test_same_run_same_row_whatever_the_batch(campaign, sim_rows):
    code = runs.code_version()
    r = campaign.run(2)
    r["run_id"] = campaign.run_id(r, campaign.base_hash(), code)
    again = runs.run_sim_batch({"campaign": campaign.to_dict(), "code_version": code}, [r])[0]
    first = next(x for x in sim_rows if x["run_index"] == 2)
    for k, v in first.items():
        if k not in ("wall_s", "worker"):
            assert (v == again[k]) or (isinstance(v, float) and math.isnan(v) and math.isnan(again[k])), k


def test_a_worker_with_other_code_refuses_the_runs(campaign):
    r = dict(campaign.run(0), run_id="0" * 16)
    row = runs.run_sim_batch({"campaign": campaign.to_dict(), "code_version": "0.0.0+other"}, [r])[0]
    assert "same version on every worker" in row["error"]


def write_folder(out, campaign, rows, flush_rows=2):
    manifest = {"kind": "campaign", "campaign": campaign.to_dict(), "code_version": runs.code_version(),
                "param_keys": campaign.param_keys, "sweep_keys": list(campaign.sweep), "draw_keys": [],
                "n_runs": campaign.n_runs}
    results.write_manifest(out, manifest)
    w = results.ResultsWriter(out, jobs.campaign_schema(campaign), flush_rows=flush_rows, flush_s=1e9)
    for r in rows:
        w.add([r])
    w.close()
    return w


def test_writer_makes_whole_files_as_rows_come_and_resume_keys_read_back(tmp_path, campaign, sim_rows):
    out = tmp_path / "res"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / ".part-x.parquet.tmp").write_bytes(b"half a file")
    w = write_folder(out, campaign, sim_rows)
    assert w.files_written == 3 and w.rows_written == 5  # 2 + 2 + 1 (the last by close)
    assert results.clean_temporaries(out) == 1
    keys = results.existing_run_keys(out)
    assert keys.size == 5 and np.all(np.diff(keys.astype(np.float64)) > 0)
    for r in sim_rows:
        assert results.contains(keys, results.run_id_key(r["run_id"]))
    assert not results.contains(keys, results.run_id_key("1234567890abcdef"))
    t = results.read_table(out)
    assert t.num_rows == 5 and t.schema.field("scenario.lever_arm_m").type.value_type.bit_width == 64


def test_stats_and_two_sigma_share():
    s = summary.stats([3.0, -4.0, float("nan"), 0.0])
    assert s["n"] == 3 and s["rms"] == pytest.approx(math.sqrt(25 / 3)) and s["worst"] == 4.0
    c = summary.within_2sigma([1.0, -3.0, 0.5, 9.0], [1.0, 1.0, float("nan"), 5.0])
    assert c == {"n": 3, "share": pytest.approx(2 / 3)}


def test_summary_per_point_with_plots(tmp_path, campaign, sim_rows):
    out = tmp_path / "sum"
    write_folder(out, campaign, sim_rows)
    s = summary.write_campaign_summary(out, log=lambda *a: None)
    assert s["rows"] == 5 and s["failed"] == 1 and len(s["points"]) == 2
    for p in s["points"]:
        mine = [r["final_heading_err_arcmin"] for r in sim_rows
                if not r["error"] and r["point"] == p["point"]]
        e = p["errors"]["final_heading_err_arcmin"]
        assert e["rms"] == pytest.approx(float(np.sqrt(np.mean(np.square(mine)))))
        assert e["worst"] == pytest.approx(max(abs(x) for x in mine))
        assert p["floors"]["roll"] == pytest.approx(2.06, abs=0.02)
        assert p["heading_not_observable"] == 0
    assert json.loads((out / "summary.json").read_text())["failed"] == 1
    md = (out / "summary.md").read_text()
    assert "| scenario.yaw0_deg | scenario.lever_arm_m |" in md and "| 30 | (0.7, 0.7, 40) |" in md
    assert "ValueError" in md
    for name in ("error_cdf.png", "consistency.png", "error_vs_scenario_yaw0_deg.png"):
        assert (out / name).stat().st_size > 5000


def test_tasks_are_sized_from_the_measured_run_cost():
    b = engine.Batcher(iter(range(10_000)), 10_000, threads=2, target_task_s=2.0)
    assert len(b.next()) == 1  # nothing measured yet
    b.observe([{"wall_s": 0.4}] * 3)
    assert len(b.next()) == 5  # ~2 s of work per task
    cheap = engine.Batcher(iter(range(10_000)), 10_000, threads=2, target_task_s=2.0)
    cheap.observe([{"wall_s": 0.01}] * 10)
    assert cheap.size() == 200
    cheap.left = 40
    assert cheap.size() == 5  # the tail spreads over the workers
    assert engine.Batcher(iter(range(5)), 5, fixed=3).next() == [0, 1, 2]
