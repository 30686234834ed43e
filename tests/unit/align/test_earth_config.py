import math

import numpy as np
import pytest

from rocketalign.align import earth
from rocketalign.align.config import AlignConfig
from rocketalign.config import Config
from rocketalign.sim.scenario import Scenario


def test_normal_gravity_reference_values():
    assert earth.normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert earth.normal_gravity(math.pi / 2) == pytest.approx(9.8321849378, abs=1e-9)
    # 32°N at sea level, and the free-air gradient ~3.086e-6 /s^2 per m
    g = earth.normal_gravity(math.radians(32.0))
    assert 9.794 < g < 9.795
    dg = earth.normal_gravity(math.radians(32.0), 100.0) - g
    assert dg == pytest.approx(-3.086e-4, rel=2e-3)


def test_radii_and_rates():
    rm, rn = earth.radii_of_curvature(0.0)
    assert rn == pytest.approx(earth.WGS84_A)
    assert rm == pytest.approx(earth.WGS84_A * (1 - earth.WGS84_E2))
    w = earth.omega_ie_n(math.radians(32.0))
    assert np.linalg.norm(w) == pytest.approx(earth.OMEGA_IE)
    assert w[0] == 0.0
    # C_e^n maps the earth's axis to (0, cos L, sin L)
    c = earth.c_e_n(math.radians(32.0), math.radians(118.0))
    assert np.allclose(c @ [0, 0, 1], [0, math.cos(math.radians(32)), math.sin(math.radians(32))])


def test_align_config_validation():
    AlignConfig().validate()
    with pytest.raises(ValueError, match="poles"):
        AlignConfig(lat_deg=85.0).validate()
    with pytest.raises(ValueError):
        AlignConfig(lever_arm_mode="magic").validate()
    with pytest.raises(ValueError):
        AlignConfig(kf_rate_hz=3.0).validate()  # not a divisor of the epoch rate
    with pytest.raises(ValueError):
        AlignConfig(lat_deg=float("nan")).validate()
    with pytest.raises(ValueError, match="unknown"):
        AlignConfig.from_dict({"lat_deg": 10.0, "latitude": 3})


def test_scenario_refuses_non_finite_values_naming_the_key():
    Scenario().validate()
    for key in ("yaw0_deg", "pitch0_deg", "roll0_deg", "lat_deg", "gravity_anomaly_ug"):
        for bad in (float("nan"), float("inf")):
            with pytest.raises(ValueError, match=f"scenario.{key} must be a finite number"):
                Scenario.from_dict({key: bad})
    with pytest.raises(ValueError, match="sway_phase_rad"):
        Scenario(sway_phase_rad=(0.0, float("nan"), 0.0)).validate()


def test_config_file_round_trip(tmp_path):
    cfg = Config()
    cfg.align = cfg.align.replace(lat_deg=45.5, lever_arm_m=(0.1, 0.2, 30.0))
    p = tmp_path / "ra.toml"
    cfg.save(p)
    back = Config.load(p)
    assert back.align == cfg.align and back.scenario == cfg.scenario
    p.write_text("[align]\nlatitude = 3\n")
    with pytest.raises(ValueError, match="unknown"):
        Config.load(p)
    p.write_text("[align\n")
    with pytest.raises(ValueError, match="TOML"):
        Config.load(p)
