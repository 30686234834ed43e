"""Saving edits the user's TOML file in place: only the keys asked for change; comments, order,
the other keys and the file's mode stay; the file is replaced atomically."""

import os
import stat

from rocketalign.config import Config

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
