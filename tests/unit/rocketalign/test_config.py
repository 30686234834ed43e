"""Every bad configuration value ends in one line on stderr that names the file, the table and
key, the value and what is allowed, and exit status 2 - never a traceback.

Saving edits the user's TOML file in place: only the keys asked for change; comments, order,
the other keys and the file's mode stay; the file is replaced atomically."""

import os
import stat

import pytest

from rocketalign.config import Config, ConfigError
from rocketalign.tools.cli.main import main

CASES = [
    # (toml text, what the line must name)
    ("[align]\nlever_arm_m = 5\n", ["[align] lever_arm_m = 5", "list of 3 numbers"]),
    ('[align]\nlever_arm_m = "0.7,0.7,40"\n', ["[align] lever_arm_m = \"0.7,0.7,40\"", "list of 3 numbers"]),
    ("[align]\nlever_arm_m = [1.0, 2.0]\n", ["lever_arm_m = [1.0, 2.0]", "three"]),
    ("align = 5\n", ["align = 5", "table"]),
    ("[gateway]\nsigning_link_policy = 3\n", ["[gateway] signing_link_policy = 3", "table"]),
    ('[gateway]\nsigning_link_policy = { "udpin:127.0.0.1:1" = "off" }\n', ["signing_link_policy", "required"]),
    ('[gateway]\nimu_timeout_s = "x"\n', ['[gateway] imu_timeout_s = "x"', "number"]),
    ("[gateway]\nimu_timeout_s = 100.0\n", ["imu_timeout_s = 100.0", "[0.01, 60]"]),
    ("[gateway]\nrcvbuf_bytes = 1e99\n", ["[gateway] rcvbuf_bytes = 1e+99", "integer"]),
    ("[gateway]\nrcvbuf_bytes = 100000000000000\n", ["rcvbuf_bytes = 100000000000000", "1..2147483647"]),
    ('[gateway]\nimu = "udpin:127.0.0.1:14560"\n', ['[gateway] imu = "udpin:127.0.0.1:14560"', "list of strings"]),
    ('[gateway]\ngcs = ["bogus:1"]\n', ['gcs = ["bogus:1"]', "udpin:HOST:PORT"]),
    ("[gateway]\nsystem_id = 0\n", ["system_id = 0", "1..255"]),
    ("[gateway]\nattitude_hz = nan\n", ["attitude_hz = nan", "[0, 1000]"]),
    ("[align]\ncoarse_duration_s = 1000.0\n", ["coarse_duration_s = 1000.0", "alignment_duration_s = 900.0"]),
    ("[align]\nlat_deg = 95.0\n", ["lat_deg = 95.0", "80"]),
    ('[align]\ncoarse_method = "guess"\n', ['coarse_method = "guess"', "wahba_gravity"]),
    ("[align]\nhistory_max_s = true\n", ["history_max_s = true", "number"]),
    ("[can]\nnode_id = 99\n", ["[can] node_id = 99", "1..15"]),
    ('[can]\nformat = "x"\n', ['[can] format = "x"', "dronecan"]),
    ("[scenario]\nsway_amp_deg = 1\n", ["[scenario] sway_amp_deg = 1", "list of 3 numbers"]),
    ("[gateway]\ntypo = 1\n", ["[gateway] typo = 1", "unknown key"]),
    ("[gatway]\n", ["[gatway]", "unknown table"]),
    ("[gateway\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("text,needles", CASES, ids=[c[0].strip().replace("\n", " ")[:40] for c in CASES])
def test_bad_value_is_one_line_exit_2(tmp_path, capsys, text, needles):
    path = tmp_path / "C.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        Config.load(path)
    assert str(path) in str(e.value)
    # the gateway command: refuses to start, one line, exit 2 (the config is read before any socket)
    rc = main(["gateway", "--config", str(path), "--duration", "0", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(path) in err
    for n in needles:
        assert n in err, (n, err)


def test_same_check_for_the_offline_commands(tmp_path, capsys):
    path = tmp_path / "C.toml"
    path.write_text("[align]\nlever_arm_m = 5\n")
    csv = tmp_path / "run.csv"
    csv.write_text("t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,9.8\n")
    rc = main(["align", str(csv), "--config", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "lever_arm_m = 5" in err and str(path) in err


USER_FILE = """\
# pad 39A, IMU on the second stage
[align]
lat_deg = 28.6   # surveyed
lever_arm_m = [0.7, 0.7, 40.0]

[gateway]
# signed ground stations only
signing_passphrase_file = "pass.txt"
"""


def test_save_one_key_keeps_the_rest(tmp_path):
    path = tmp_path / "C.toml"
    path.write_text(USER_FILE)
    os.chmod(path, 0o644)
    cfg = Config.load(path)
    cfg.align.lat_deg = 28.5
    cfg.gateway.signing_policy = "permissive"  # changed in memory (as a command line does) ...
    cfg.save(path, keys=[("align", "lat_deg")])  # ... but only the parameter is written
    text = path.read_text()
    assert text == USER_FILE.replace("lat_deg = 28.6", "lat_deg = 28.5")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert not [p for p in os.listdir(tmp_path) if p != "C.toml"]  # no temporary left behind
    assert Config.load(path).gateway.signing_policy == "required"


def test_new_key_and_new_table_are_added_at_the_end(tmp_path):
    path = tmp_path / "C.toml"
    path.write_text(USER_FILE)
    os.chmod(path, 0o640)
    cfg = Config.load(path)
    cfg.align.lever_arm_m = (0.5, 0.7, 40.0)
    cfg.gateway.mounting_deg = (1.0, 0.0, 0.0)
    cfg.gateway.attitude_hz = 25.0
    cfg.save(path, keys=[("align", "lever_arm_m"), ("gateway", "mounting_deg"), ("gateway", "attitude_hz")])
    text = path.read_text()
    assert text.startswith("# pad 39A") and "lat_deg = 28.6   # surveyed" in text and "# signed ground stations only" in text
    assert text.count("\n") <= USER_FILE.count("\n") + 3
    back = Config.load(path)
    assert back.align.lever_arm_m == (0.5, 0.7, 40.0) and back.gateway.mounting_deg == (1.0, 0.0, 0.0)
    assert back.gateway.attitude_hz == 25.0 and back.align.lat_deg == 28.6
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_missing_file_is_created_with_just_the_keys(tmp_path):
    path = tmp_path / "new.toml"
    cfg = Config()
    cfg.align.lat_deg = 30.0
    cfg.save(path, keys=[("align", "lat_deg")])
    assert path.read_text().split() == ["[align]", "lat_deg", "=", "30.0"]
    old = os.umask(0o022)
    os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~old  # as any new file, not 0600


def test_whole_config_round_trips(tmp_path):
    path = tmp_path / "all.toml"
    cfg = Config()
    cfg.gateway.signing_link_policy = {"udpin:127.0.0.1:14550": "permissive"}
    cfg.save(path)
    assert Config.load(path) == cfg


def test_symlinked_config_stays_a_link(tmp_path):
    real = tmp_path / "real.toml"
    real.write_text(USER_FILE)
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    cfg = Config.load(link)
    cfg.align.lat_deg = 1.0
    cfg.save(link, keys=[("align", "lat_deg")])
    assert link.is_symlink() and Config.load(real).align.lat_deg == 1.0
