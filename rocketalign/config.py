"""The one configuration model: a TOML file with one table per part.

    [align]     AlignConfig       (rocketalign.align.config)
    [scenario]  Scenario          (rocketalign.sim.scenario)
    [gateway]   GatewaySettings   (rocketalign.gateway.settings)
    [can]       CanSettings       (rocketalign.gateway.can.settings)

Unknown keys are errors (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from .align.config import AlignConfig
from .gateway.can.settings import CanSettings
from .gateway.settings import GatewaySettings
from .sim.scenario import Scenario

SECTIONS = {"align": AlignConfig, "scenario": Scenario, "gateway": GatewaySettings, "can": CanSettings}


@dataclass
class Config:
    align: AlignConfig = field(default_factory=AlignConfig)
    scenario: Scenario = field(default_factory=Scenario)
    gateway: GatewaySettings = field(default_factory=GatewaySettings)
    can: CanSettings = field(default_factory=CanSettings)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        unknown = set(d) - set(SECTIONS)
        if unknown:
            raise ValueError(f"unknown config tables: {sorted(unknown)}; known: {sorted(SECTIONS)}")
        return cls(**{k: SECTIONS[k].from_dict(d.get(k, {})) for k in SECTIONS})

    def to_dict(self) -> dict:
        return {k: getattr(self, k).to_dict() for k in SECTIONS}

    @classmethod
    def load(cls, path) -> "Config":
        with open(path, "rb") as f:
            try:
                return cls.from_dict(tomllib.load(f))
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"{path}: not valid TOML: {e}") from None

    def save(self, path) -> None:
        """Write atomically (a crash mid-write must not leave half a config)."""
        path = Path(path)
        data = tomli_w.dumps(self.to_dict()).encode()
        fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def load_config(path=None) -> Config:
    return Config() if path is None else Config.load(path)
