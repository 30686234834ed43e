"""Campaign files: the grid, the draws, the mismatch rule, run ids, and hostile files."""

from __future__ import annotations

import tomllib

import pytest

from rocketalign.align.config import SENSOR_GRADES, AlignConfig
from rocketalign.sim.scenario import preset
from rocketalign.tools.campaign.spec import Campaign
from rocketalign.tools.cli.common import align_config_for
from rocketalign.tools.paper import robustness as rb
from rocketalign.tools.cli.cmd_campaign import SHIPPED, campaign_path

ISSUE_EXAMPLE = """
seeds = 4
[scenario]
duration_s = 150.0
[align]
alignment_duration_s = 150.0
[sweep]
"scenario.yaw0_deg" = [0.0, 30.0]
"scenario.lever_arm_m" = [[0.7, 0.7, 40.0], [0.0, 0.0, 20.0]]
"""


def load(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return Campaign.load(p)


def test_the_issue_example_is_16_runs_with_its_swept_columns(tmp_path):
    c = load(tmp_path, ISSUE_EXAMPLE)
    assert c.n_runs == 16 and c.n_points == 4 and c.seeds == (1, 2, 3, 4)
    assert c.param_keys == ["scenario.yaw0_deg", "scenario.lever_arm_m"]
    runs = [c.run(i) for i in range(c.n_runs)]
    combos = {(r["params"]["scenario.yaw0_deg"], tuple(r["params"]["scenario.lever_arm_m"]), r["seed"]) for r in runs}
    assert len(combos) == 16
    sc, al = c.resolve(runs[5]["params"])
    assert sc.duration_s == 150.0 and al.alignment_duration_s == 150.0
    # the aligner is told the scenario's true lever arm and site
    assert al.lever_arm_m == sc.lever_arm_m and (al.lat_deg, al.height_m) == (sc.lat_deg, sc.height_m)
    ids = {c.run_id(r, c.base_hash(), "v1") for r in runs}
    assert len(ids) == 16 and all(len(i) == 16 for i in ids)


def test_an_align_key_is_a_mismatch_the_aligner_is_told(tmp_path):
    c = load(tmp_path, """
seeds = 1
[align]
height_m = 30.0
[sweep]
"align.lever_arm_m" = [[0.7, 0.7, 40.0], [0.7, 0.7, 39.0]]
"scenario.lat_deg" = [10.0, 50.0]
""")
    for i in range(c.n_runs):
        r = c.run(i)
        sc, al = c.resolve(r["params"])
        assert al.lever_arm_m == tuple(r["params"]["align.lever_arm_m"])
        assert sc.lever_arm_m == (0.7, 0.7, 40.0)
        assert al.lat_deg == sc.lat_deg == r["params"]["scenario.lat_deg"]  # not overridden: told the truth
        assert al.height_m == 30.0 and sc.height_m == 0.0


def test_run_ids_depend_on_seed_parameters_and_code(tmp_path):
    c = load(tmp_path, ISSUE_EXAMPLE)
    r0, r1 = c.run(0), c.run(1)
    b = c.base_hash()
    assert c.run_id(r0, b, "v1") == c.run_id(c.run(0), b, "v1")  # stable
    assert c.run_id(r0, b, "v1") != c.run_id(r1, b, "v1")  # seed
    assert c.run_id(r0, b, "v1") != c.run_id(r0, b, "v2")  # code version
    other = load(tmp_path, ISSUE_EXAMPLE.replace("duration_s = 150.0", "duration_s = 120.0"), "o.toml")
    assert other.base_hash() != b


def test_draws_are_reproducible_in_range_and_independent_per_key(tmp_path):
    text = """
seeds = 2
samples = 20
draw_seed = 3
[draw]
"scenario.lat_deg" = { dist = "uniform", low = 10.0, high = 20.0 }
"align.lever_arm_m" = { dist = "normal", mean = [0.7, 0.7, 40.0], std = [0.0, 0.0, 0.1] }
"scenario.yaw0_deg" = { dist = "choice", values = [0, 90] }
"""
    c = load(tmp_path, text)
    assert c.n_runs == 40
    runs = [c.run(i) for i in range(c.n_runs)]
    lats = [r["params"]["scenario.lat_deg"] for r in runs]
    assert all(10.0 <= x <= 20.0 for x in lats) and len(set(lats)) == 20  # one draw per sample, both seeds
    assert {r["params"]["scenario.yaw0_deg"] for r in runs} <= {0.0, 90.0}
    la = [r["params"]["align.lever_arm_m"] for r in runs]
    assert all(v[:2] == [0.7, 0.7] for v in la) and len({v[2] for v in la}) == 20
    assert [r["params"] for r in runs] == [load(tmp_path, text, "again.toml").run(i)["params"] for i in range(40)]
    fewer = load(tmp_path, text.replace('"scenario.yaw0_deg" = { dist = "choice", values = [0, 90] }\n', ""), "f.toml")
    assert [fewer.run(i)["params"]["scenario.lat_deg"] for i in range(40)] == lats
    assert len({c.run_id(r, c.base_hash(), "v") for r in runs}) == 40


@pytest.mark.parametrize("text, match", [
    ("seeds = 2\n[sweep]\n\"scenario.yaw_deg\" = [1.0]\n", "no setting 'yaw_deg'"),
    ("seeds = 2\n[sweep]\n\"gateway.port\" = [1]\n", "expected 'scenario.NAME'"),
    ("seed = 2\n", "unknown campaign keys"),
    ("seeds = 0\n", "at least 1"),
    ("[scenario]\nduration_s = -1.0\n", "duration_s must be positive"),
    ("[sweep]\n\"scenario.yaw0_deg\" = [0.0, nan]\n", "yaw0_deg must be a finite number"),
    ("[sweep]\n\"scenario.yaw0_deg\" = []\n", "non-empty list"),
    ("[sweep]\n\"scenario.yaw0_deg\" = [\"north\"]\n", "expected a number"),
    ("[sweep]\n\"scenario.lat_deg\" = [10.0, 95.0]\n", "lat_deg"),
    ("[align]\nlever_arm_m = 3.0\n", "list of numbers"),
    ("samples = 3\n", "needs a \\[draw\\]"),
    ("[draw]\n\"scenario.lat_deg\" = { dist = \"uniform\", low = 1.0 }\n", "takes exactly"),
    ("[draw]\n\"scenario.lat_deg\" = { dist = \"cauchy\", x0 = 1.0 }\n", "dist = one of"),
    ("seeds = [1, 1]\n", "repeat"),
    ("seeds = 2\n[sweep\n", "not valid TOML"),
])
def test_bad_campaign_files_are_refused_with_the_reason(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        load(tmp_path, text)


def test_the_shipped_campaign_files_load():
    names = sorted(p.stem for p in SHIPPED.glob("*.toml"))
    assert {"paper", "sensor-grade", "robustness"} <= set(names)
    for n in names:
        c = Campaign.load(campaign_path(n))
        assert c.n_runs >= 1
    quick = Campaign.load(campaign_path("quick"))  # the issue's example, as it stands
    assert {**quick.to_dict(), "name": ""} == {**Campaign.from_dict(tomllib.loads(ISSUE_EXAMPLE)).to_dict(), "name": ""}
    paper = Campaign.load(campaign_path("paper"))
    assert paper.seeds == tuple(range(1, 9)) and paper.sweep["scenario.yaw0_deg"] == [30.0, 0.0, 90.0]


def test_the_sensor_grade_campaign_is_the_core_grade_model_as_align_grade_uses_it():
    c = Campaign.load(campaign_path("sensor-grade"))
    assert c.param_keys == ["scenario.yaw0_deg", "grade", "scenario.preset", "align.grade"]
    seen = set()
    for p in range(c.n_points):
        params = c.point_params(p)
        sc, al = c.resolve(params)
        g = params["align.grade"]
        seen.add(g)
        # the simulated IMU is the preset of that grade, the filter the core's model of it
        assert sc == preset(params["scenario.preset"], yaw0_deg=params["scenario.yaw0_deg"])
        assert al == align_config_for(sc, AlignConfig().for_grade(g))
    assert seen == set(SENSOR_GRADES)
    tac = next(c.resolve(c.point_params(p)) for p in range(c.n_points) if c.point_params(p)["align.grade"] == "tactical")
    assert tac[0].gyro_drift_dph == (1.0, -1.0, 1.0) and tac[1].kf_gyro_drift_sigma0_dph == 2.0


def test_the_robustness_campaign_resolves_every_case_as_the_robustness_command_does():
    c = Campaign.load(campaign_path("robustness"))
    assert c.n_points == len(rb.CASES) * 2 * len(rb.DURATIONS)
    assert [v["label"] for v in c.sweep["case"]] == list(rb.CASES)
    for p in range(c.n_points):
        params = c.point_params(p)
        base, sc_over, told = rb.CASES[params["case"]]
        dur, yaw = params["scenario.duration_s"], params["scenario.yaw0_deg"]
        sc, al = c.resolve(params)
        sc_rb = preset(base, yaw0_deg=yaw, **sc_over)
        assert sc == sc_rb.replace(duration_s=dur)  # the command cuts one 900 s record, the campaign simulates dur
        assert al == rb.told_config(sc_rb, told, dur)
    cases = {c.point_params(p)["case"]: c.resolve(c.point_params(p)) for p in range(c.n_points)}
    sc, al = cases["lever arm not given"]
    assert sc.lever_arm_m == (0.7, 0.7, 40.0) and al.lever_arm_m == (0.0, 0.0, 0.0)
    sc, al = cases["height 2 km told 0"]
    assert (sc.height_m, al.height_m) == (2000.0, 0.0)
    sc, al = cases["latitude 70°"]
    assert sc.lat_deg == al.lat_deg == 70.0  # a case that leaves the told site alone: the truth


def test_preset_keys_are_checked_and_a_linked_axis_from_the_code_must_exist(tmp_path):
    with pytest.raises(ValueError, match="align.grade: expected one of"):
        load(tmp_path, '[sweep]\n"align.grade" = ["strategic"]\n')
    with pytest.raises(ValueError, match="scenario.preset: expected one of"):
        load(tmp_path, '[sweep]\n"scenario.preset" = ["moon"]\n')
    with pytest.raises(ValueError, match="top-level 'preset'"):
        load(tmp_path, '[scenario]\npreset = "mems"\n')
    with pytest.raises(ValueError, match="no such case table"):
        load(tmp_path, '[sweep]\ncase = "robustnes"\n')
    c = load(tmp_path, '[align]\ngrade = "mems"\nkf_gyro_drift_sigma0_dph = 30.0\n')
    _, al = c.resolve(c.point_params(0))  # the grade first, then the keys written beside it
    assert al.kf_gyro_drift_sigma0_dph == 30.0 and al.kf_accel_bias_sigma0_ug == SENSOR_GRADES["mems"]["kf_accel_bias_sigma0_ug"]


@pytest.mark.parametrize("sweep, match", [
    ('[[sweep.case]]\nlabel = "a"\n"scenario.lat_deg" = 1.0\n[[sweep.case]]\nlabel = "b"\n"scenario.lon_deg" = 1.0\n',
     "same keys"),
    ('[[sweep.case]]\n"scenario.lat_deg" = 1.0\n', "label"),
    ('[sweep]\n"scenario.lat_deg" = [1.0]\n[[sweep.case]]\nlabel = "a"\n"scenario.lat_deg" = 1.0\n', "two sweep axes"),
])
def test_bad_linked_axes_are_refused(tmp_path, sweep, match):
    with pytest.raises(ValueError, match=match):
        load(tmp_path, sweep)


def test_the_manifest_keeps_the_sweep_order_that_numbers_the_points(tmp_path):
    from rocketalign.tools.campaign import results

    c = load(tmp_path, ISSUE_EXAMPLE)
    results.write_manifest(tmp_path / "out", {"campaign": c.to_dict()})
    again = Campaign.from_dict(results.read_manifest(tmp_path / "out")["campaign"])
    assert [again.point_params(p) for p in range(4)] == [c.point_params(p) for p in range(4)]
