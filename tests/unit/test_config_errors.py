"""Every bad configuration value ends in one line on stderr that names the file, the table and
key, the value and what is allowed, and exit status 2 - never a traceback."""

import pytest

from rocketalign.config import Config, ConfigError
from rocketalign.tools.cli import main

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
