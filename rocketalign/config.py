"""The one configuration model: a TOML file with one table per part.

    [align]     AlignConfig       (rocketalign.align.config)
    [scenario]  Scenario          (rocketalign.sim.scenario)
    [gateway]   GatewaySettings   (rocketalign.gateway.settings)
    [can]       CanSettings       (rocketalign.gateway.can.settings)

Unknown keys are errors (a typo must not silently fall back to a default), and so is a value of
the wrong type or out of range: :class:`ConfigError`, one line naming the file, the key, the
value and what is allowed.

Saving (:meth:`Config.save`) edits the user's file in place with tomlkit: only the keys asked
for are written, comments, order and the file's mode are kept, and the file is replaced
atomically. What a command line overrode for one run is never written.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

from .align.config import AlignConfig
from .durable import atomic_write
from .gateway.can.settings import CanSettings
from .gateway.settings import GatewaySettings
from .sim.scenario import Scenario

SECTIONS = {"align": AlignConfig, "scenario": Scenario, "gateway": GatewaySettings, "can": CanSettings}


class ConfigError(ValueError):
    """A bad configuration value: ``FILE: [table] key = value: what is allowed``."""


def _show(v) -> str:
    """A value as it would be written in TOML (short)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (str, int, float)):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_show(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _where(source, section, key=None, value=None) -> str:
    head = f"{source}: " if source else ""
    if key is None:
        return f"{head}[{section}]"
    return f"{head}[{section}] {key} = {_show(value)}"


_KIND_TEXT = {"bool": "true or false", "int": "an integer", "float": "a number", "str": "a string",
              "dict": "a table"}


def _is(kind: str, v) -> bool:
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "float":
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "dict":
        return isinstance(v, dict)
    return True


def _check_type(f, default, v) -> Optional[str]:
    """What is wrong with ``v`` for dataclass field ``f`` (None if its type is right)."""
    kind = str(f.type)
    optional = kind.startswith("Optional[")
    if optional:
        if v is None:
            return None
        kind = kind[len("Optional["):-1]
    if kind == "tuple":
        elems = default if isinstance(default, tuple) and default else ()
        ek = "str" if elems and isinstance(elems[0], str) else "float"
        what = f"a list of {'strings' if ek == 'str' else 'numbers'}"
        if elems and ek == "float":
            what = f"a list of {len(elems)} numbers"
        if not isinstance(v, (list, tuple)) or not all(_is(ek, x) for x in v):
            return f"must be {what}"
        return None
    if kind in _KIND_TEXT and not _is(kind, v):
        return f"must be {_KIND_TEXT[kind]}"
    return None


def section_from_dict(cls, d, section: str, source: str = ""):
    """One table -> its settings dataclass; every bad key or value is a :class:`ConfigError`."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source + ': ' if source else ''}{section} = {_show(d)}: must be a table ([{section}])")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    for k, v in d.items():
        f = fields.get(k)
        if f is None:
            raise ConfigError(f"{_where(source, section, k, v)}: unknown key; known: {', '.join(sorted(fields))}")
        why = _check_type(f, getattr(defaults, k), v)
        if why:
            raise ConfigError(f"{_where(source, section, k, v)}: {why}")
    obj = cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
    try:
        if hasattr(obj, "validate"):
            obj.validate()
    except (ValueError, TypeError, OverflowError) as e:
        msg = str(e)
        # name the key the check is about (the first setting the message mentions) and the
        # values of any other settings it mentions
        named = [name for _, name in sorted((m.start(), name) for name in fields
                                             for m in [re.search(rf"(?<![\w'\"-]){name}(?![\w'\"-])", msg)] if m)]
        if not named:
            raise ConfigError(f"{_where(source, section)}: {msg}") from None
        extra = "".join(f", {n} = {_show(getattr(obj, n))}" for n in named[1:])
        raise ConfigError(f"{_where(source, section, named[0], getattr(obj, named[0]))}{extra}: {msg}") from None
    return obj


def _plain_toml(v):
    if isinstance(v, tuple):
        return [_plain_toml(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain_toml(x) for k, x in v.items()}
    return v


@dataclass
class Config:
    align: AlignConfig = field(default_factory=AlignConfig)
    scenario: Scenario = field(default_factory=Scenario)
    gateway: GatewaySettings = field(default_factory=GatewaySettings)
    can: CanSettings = field(default_factory=CanSettings)
    #: (table, key) pairs the file set explicitly (a default can then be told from a choice)
    explicit: frozenset = field(default=frozenset(), compare=False, repr=False)

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "Config":
        unknown = set(d) - set(SECTIONS)
        if unknown:
            k = sorted(unknown)[0]
            raise ConfigError(f"{source + ': ' if source else ''}[{k}]: unknown table; known: {', '.join(sorted(SECTIONS))}")
        cfg = cls(**{k: section_from_dict(SECTIONS[k], d.get(k, {}), k, source) for k in SECTIONS})
        cfg.explicit = frozenset((k, key) for k in SECTIONS if isinstance(d.get(k), dict) for key in d[k])
        return cfg

    def to_dict(self) -> dict:
        return {k: getattr(self, k).to_dict() for k in SECTIONS}

    @classmethod
    def load(cls, path) -> "Config":
        with open(path, "rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ConfigError(f"{path}: not valid TOML: {e}") from None
        return cls.from_dict(data, str(path))

    def save(self, path, keys: Optional[Iterable[tuple]] = None) -> None:
        """Write ``keys`` (``(table, key)`` pairs; default: every setting) into the TOML file at
        ``path``, editing it in place: the rest of the file, its comments, order and mode stay as
        they are. Created if missing. Atomic: a crash mid-write leaves the old file or the new."""
        import tomlkit  # (only saving needs it: not on every start)

        path = Path(path)
        if path.is_symlink():
            path = path.resolve()  # edit the file the link points to, keep the link
        try:
            text = path.read_text(encoding="utf-8")
            mode = stat.S_IMODE(path.stat().st_mode)
        except FileNotFoundError:
            text, mode = "", None
        doc = tomlkit.parse(text)
        if keys is None:
            keys = [(s, k) for s in SECTIONS for k in getattr(self, s).to_dict()]
        for section, key in keys:
            value = _plain_toml(getattr(getattr(self, section), key))
            table = doc.get(section)
            if table is None:
                table = tomlkit.table()
                doc.add(section, table)
            if value is None:
                table.pop(key, None)
            else:
                table[key] = value
        atomic_write(path, tomlkit.dumps(doc).encode("utf-8"), mode)


def load_config(path=None) -> Config:
    return Config() if path is None else Config.load(path)
