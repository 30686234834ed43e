"""The command line of the core: sim -> CSV (+ truth) -> align -> JSON, on files of ours and
on a file this project did not write; the paper and observability commands.

Numbers on the command line are checked by argparse: NaN, inf, negative durations and
probabilities outside [0, 1] are refused with exit status 2 before anything runs."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from rocketalign.gateway.logs.csvlog import HEADER, CsvFormatError, read_imu_csv
from rocketalign.tools.cli.main import main


def test_sim_then_align_with_truth(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["sim", "--scenario", "paper", "--seed", "2", "--duration", "300", "--out", str(out)]) == 0
    assert out.read_text().splitlines()[0] == HEADER
    assert (tmp_path / "run.truth.csv").exists() and (tmp_path / "run.truth.json").exists()
    js = tmp_path / "res.json"
    rc = main(["align", str(out), "--lat", "32", "--lon", "118", "--lever-arm", "0.7,0.7,40", "--json", str(js)])
    assert rc == 0
    r = json.loads(js.read_text())
    for k in ("pitch_deg", "roll_deg", "yaw_deg", "heading_deg", "quaternion_wxyz"):
        assert k in r["attitude"]
    assert r["attitude"]["heading_deg"] == pytest.approx((-r["attitude"]["yaw_deg"]) % 360.0)
    assert len(r["gyro_drift_dph"]) == 3 and len(r["gyro_drift_sigma_dph"]) == 3
    assert r["accel_bias_ug"][2] is None  # z is not a state
    assert r["coarse"]["time_s"] == pytest.approx(120.0)
    assert r["phase"] == "aligned" and r["time_s"] == pytest.approx(300.0)
    e = r["errors"]["final"]
    assert abs(e["pitch_arcsec"]) < 4 and abs(e["roll_arcsec"]) < 4 and abs(e["heading_arcmin"]) < 2.5
    q = np.array(r["attitude"]["quaternion_wxyz"])
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert "phase aligned" in capsys.readouterr().out


def test_align_a_foreign_file(tmp_path):
    # a file written by someone else: different float formatting, a still IMU, no truth files
    lat = math.radians(45.0)
    t = np.arange(0.0, 150.0, 0.02)
    w = 7.2921151467e-5 * np.array([0.0, math.cos(lat), math.sin(lat)])  # level, facing north
    g = np.tile(w, (t.size, 1))
    a = np.tile([0.0, 0.0, 9.806], (t.size, 1))
    p = tmp_path / "bench.csv"
    with open(p, "w") as f:
        f.write("t,gx,gy,gz,ax,ay,az\n")
        for i in range(t.size):
            f.write(f"{t[i]:.3f},{g[i, 0]:.6e},{g[i, 1]:.6e},{g[i, 2]:.6e},{a[i, 0]:.4f},{a[i, 1]:.4f},{a[i, 2]:.4f}\n")
    js = tmp_path / "r.json"
    assert main(["align", str(p), "--lat", "45", "--lon", "7", "--lever-arm", "0,0,0", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert "errors" not in r
    # error-free data: measured 7.5e-5" / 2.7e-6" / 2e-7'; allowed 0.01" and 0.001'
    assert abs(r["attitude"]["pitch_deg"]) * 3600 < 0.01 and abs(r["attitude"]["roll_deg"]) * 3600 < 0.01
    assert min(r["attitude"]["heading_deg"], 360 - r["attitude"]["heading_deg"]) * 60 < 0.001


def test_bad_csv_files_give_clear_errors(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("time,x\n1,2\n")
    with pytest.raises(CsvFormatError, match="header"):
        read_imu_csv(p)
    p.write_text(HEADER + "\n0,0,0,0,0,0,9.8\n0.01,0,0,zz,0,0,9.8\n")
    with pytest.raises(CsvFormatError):
        read_imu_csv(p)
    p.write_text("")
    assert main(["align", str(p), "--lat", "32", "--lon", "118"]) == 2
    assert "empty" in capsys.readouterr().err
    p.write_text(HEADER + "\n0,0,0,0,0,0,9.8\n0.01,nan,0,0,0,0,9.8\n")
    t, g, a = read_imu_csv(p)  # NaN values are data: the aligner counts and drops them
    assert np.isnan(g[1, 0])


def test_paper_command_small(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "--seeds", "1", "--yaws", "30", "--out", str(out), "--step", "10", "--duration", "400",
                 "--no-progress"]) == 0
    for name in ("fig5_drift_yaw30.png", "fig6_fir.png", "fig7_heading_yaw30.png", "fig8_pitch_yaw30.png",
                 "fig9_roll_yaw30.png", "summary.md", "summary.json"):
        assert (out / name).stat().st_size > 1000, name
    s = json.loads((out / "summary.json").read_text())["yaw30"]
    lv = s["levels"]
    # the levels are ordered as the paper claims: lever-arm compensation first (at 120 s),
    # drift compensation then in tilt (at the end)
    assert lv["ours/ib0"]["120s"]["heading_arcmin_rms"] < 0.5 * lv["none/ib0"]["120s"]["heading_arcmin_rms"]
    tilt = lambda k: math.hypot(lv[k]["400s"]["pitch_arcsec_rms"], lv[k]["400s"]["roll_arcsec_rms"])
    assert tilt("ours/final") < tilt("ours/ib0")


def test_observability_command(capsys):
    assert main(["observability"]) == 0
    out = capsys.readouterr().out
    assert "fixed base: rank 7 of 10" in out and "swaying base: rank 10 of 10" in out


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "rocketalign", "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "rocketalign" in r.stdout


def test_scenario_from_a_toml_file_and_options(tmp_path):
    from rocketalign.gateway.logs.csvlog import read_truth

    cfg = tmp_path / "sc.toml"
    cfg.write_text("[scenario]\nlat_deg = 45.0\nyaw0_deg = 10.0\nrate_hz = 50.0\nduration_s = 20.0\n"
                   "gyro_drift_dph = [0.02, 0.0, 0.0]\n")
    out = tmp_path / "r.csv"
    assert main(["sim", "--config", str(cfg), "--yaw", "20", "--out", str(out)]) == 0
    t, eul, q, meta = read_truth(out)
    assert meta["scenario"]["lat_deg"] == 45.0 and meta["scenario"]["rate_hz"] == 50.0
    assert meta["scenario"]["yaw0_deg"] == 20.0  # the command line wins over the file
    assert meta["gyro_drift_dph"] == [0.02, 0.0, 0.0]
    assert t.size == 20 * 50 + 1
    cfg.write_text("[scenario]\nlatitude = 3\n")
    assert main(["sim", "--config", str(cfg), "--out", str(out)]) == 2


BAD = [
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--speed", "nan"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--drop", "2"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--nan", "-0.1"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--pause", "inf"],
    ["sim", "--duration", "-5", "--out", "x.csv"],
    ["sim", "--rate", "0", "--out", "x.csv"],
    ["gateway", "--duration", "-5"],
    ["replay", "x.tlog", "--speed", "inf"],
    ["replay", "x.tlog", "--lat", "nan"],
    ["align", "x.csv", "--duration", "0"],
    ["demo", "--speed", "0"],
    ["monitor", "--refresh", "0"],
    ["paper", "--step", "nan"],
    ["observability", "--yaw", "inf"],
    ["bench-can", "--seconds", "-1"],
    ["bench-mavlink", "--duration", "0"],
    ["bench-mavlink", "--repeat", "0"],
    ["bench-tlog", "--rate", "nan"],
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a[:1] + a[-2:]) for a in BAD])
def test_bad_number_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error: argument" in err and "Traceback" not in err


def test_bench_mavlink_skeleton_needs_the_loop_profile(capsys):
    assert main(["bench-mavlink", "--skeleton"]) == 2
    assert "--skeleton goes with --profile-loop" in capsys.readouterr().err


def test_a_command_imports_only_its_own_module_and_help_lists_them_all():
    """`rocketalign logdump ...` must not pay for scipy.signal and the simulator (1.3 s here,
    10-20 s on the vcan lane's guest): only the chosen command's module is imported. The
    table of commands matches what the modules register."""
    code = ("import sys; from rocketalign.tools.cli.main import main\n"
            "try:\n    main(['dialect', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('scipy', 'rocketalign.sim.imu', 'rocketalign.align.aligner') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr
    from rocketalign.tools.cli.main import COMMANDS, build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(COMMANDS)
    for name, module in COMMANDS.items():
        assert sorted(next(a for a in build_parser(name)._actions if a.dest == "command").choices) == sorted(
            n for n, m in COMMANDS.items() if m == module)
