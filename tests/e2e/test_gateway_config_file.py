"""The gateway and the user's config file: a one-run command-line option is never written into
it (a parameter write saves only its own key, in place, comments and mode kept); a weaker
signing policy than the default is announced at start, on stderr and by STATUSTEXT; a config
that cannot be saved leaves the parameter at the value in force, said by STATUSTEXT."""

import os
import stat

from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.tools.harness import GatewayProcess

ml = dialect.load()
PASSPHRASE = "launch pad 39A"
USER_FILE = """\
# our pad
[align]
lat_deg = 28.6  # surveyed
"""


def start(tmp_path, *extra):
    return GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--quiet", *extra], tmp_path)


def test_cli_override_is_not_saved_and_weak_policy_is_announced(tmp_path):
    cfg_path = tmp_path / "C.toml"
    cfg_path.write_text(USER_FILE + f'\n[gateway]\nsigning_state_file = "{tmp_path / "state.json"}"\n')
    os.chmod(cfg_path, 0o644)
    (tmp_path / "pass.txt").write_text(PASSPHRASE + "\n")
    os.chmod(tmp_path / "pass.txt", 0o600)  # (readable by others would be warned about too)
    common = ["--config", cfg_path, "--signing-passphrase-file", tmp_path / "pass.txt"]
    gw = start(tmp_path, *common, "--signing-policy", "permissive", "--can-format", "dronecan")
    cl = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}")
    try:
        cl.heartbeat()
        warn = cl.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.severity == ml.MAV_SEVERITY_WARNING, 5)
        assert warn is not None  # re-announced to the ground station heard after the start
        assert any("permissive" in t and "unsigned" in t for _, t in cl.statustexts)
        pv = cl.param_set("ALN_LAT_DEG", 28.5)  # unsigned, accepted under the one-run policy
        assert pv is not None and abs(pv.param_value - 28.5) < 1e-5
    finally:
        gw.stop()
        cl.close()
    err = gw.proc.stderr.read().decode()
    assert "warning: signing policy permissive (--signing-policy)" in err
    text = cfg_path.read_text()
    assert text.startswith("# our pad\n[align]\nlat_deg = 28.5  # surveyed\n")
    assert "signing_policy" not in text and "format" not in text and "[can]" not in text
    assert stat.S_IMODE(cfg_path.stat().st_mode) == 0o644
    # the next start with the same file and passphrase requires signatures again
    gw = start(tmp_path, *common)
    cl = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}")
    try:
        cl.heartbeat()
        assert cl.param_set("ALN_LAT_DEG", 20.0, 1.5) is None
    finally:
        gw.stop()
        cl.close()
    assert "warning" not in gw.proc.stderr.read().decode()
    assert gw.summary()["gcs"][0]["unsigned"] >= 1
    assert Config.load(cfg_path).align.lat_deg == 28.5


def test_unsaveable_config_keeps_the_value_in_force(tmp_path):
    folder = tmp_path / "cfg"
    folder.mkdir()
    gw = start(tmp_path, "--config", folder / "C.toml")
    cl = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}")
    try:
        folder.rmdir()  # the folder goes away while the gateway runs: the save must fail
        cl.heartbeat()
        pv = cl.param_set("ALN_LAT_DEG", 30.0)
        assert pv is not None and abs(pv.param_value - 32.0) < 1e-5  # the value in force, not 30
        err = cl.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.severity == ml.MAV_SEVERITY_ERROR, 3)
        assert err is not None or any("not saved" in t for _, t in cl.statustexts)
        assert abs(cl.param_read("ALN_LAT_DEG").param_value - 32.0) < 1e-5
    finally:
        gw.stop()
        cl.close()
    assert gw.summary()["vehicle"]["param_save_errors"] == 1


def test_config_in_missing_folder_is_refused_at_start(tmp_path, capsys):
    from rocketalign.tools.cli.main import main

    rc = main(["gateway", "--config", str(tmp_path / "nope" / "C.toml"), "--duration", "0", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "does not exist" in err and err.count("\n") == 1
