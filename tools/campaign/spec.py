"""A campaign file: base ``[scenario]`` and ``[align]`` tables (the same keys as the CLI's
config, :mod:`rocketalign.config`), ``seeds``, a ``[sweep]`` grid and an optional ``[draw]``
of random parameters with ``samples``. Expanded run by run, lazily: run ``i`` is computed from
its index, so a campaign of 10^6 runs is never a list in memory.

    seeds = 4                          # or a list of seeds
    preset = "paper"                   # base scenario preset (default "paper")
    samples = 10                       # draws per grid point (default 1)
    draw_seed = 0                      # the draws' own random stream
    [scenario]                         # Scenario fields (sim/scenario.py)
    [align]                            # AlignConfig fields (align/config.py)
    [sweep]                            # dotted key -> list of values; every combination
    "scenario.yaw0_deg" = [0.0, 30.0]
    [[sweep.grade]]                    # a linked axis: each value sets several keys together
    label = "tactical"
    "scenario.preset" = "tactical"     # the scenario preset of this point (sim/scenario.py PRESETS)
    "align.grade" = "tactical"         # AlignConfig.for_grade: the filter's model of this IMU grade
    "align.kf_gyro_drift_sigma0_dph" = 2.0
    [sweep]
    case = "robustness"                # a linked axis from a table in the code: the robustness
                                       # command's cases (tools/paper/robustness.py CASES)
    [draw]                             # dotted key -> distribution
    "scenario.lat_deg" = { dist = "uniform", low = 0.0, high = 60.0 }
    "align.lever_arm_m" = { dist = "normal", mean = [0.7, 0.7, 40.0], std = [0.01, 0.01, 0.05] }
    "scenario.yaw0_deg" = { dist = "choice", values = [0.0, 90.0] }

Order of runs: grid point (last sweep key fastest), then sample, then seed. The aligner is
told the scenario's true site and lever arm (``align_config_for``) unless ``[align]`` or an
``align.`` sweep/draw key sets them: that is how a model mismatch is swept.

Two keys name a preset rather than a field, and apply first, as ``--scenario`` and ``--grade``
do on the command line: ``scenario.preset`` (instead of the top-level ``preset``), then
``[scenario]`` and the ``scenario.`` keys; ``align.grade`` (also ``grade`` in ``[align]``)
gives ``AlignConfig.for_grade``, then ``[align]`` and the ``align.`` keys. A linked axis from
a table in the code may leave a key unset for some of its values (an empty cell in the
results): that value keeps the base's setting, or the truth for the site and lever arm.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...align.config import SENSOR_GRADES, AlignConfig
from ...sim.scenario import PRESETS, Scenario
from ..cli.common import align_config_for

TOP_KEYS = {"name", "description", "preset", "seeds", "samples", "draw_seed", "scenario", "align", "sweep", "draw"}
TABLES = {"scenario": Scenario, "align": AlignConfig}
#: the alignment settings that default to the scenario's truth (a mismatch is an explicit key)
TOLD_TRUTH = ("lat_deg", "lon_deg", "height_m", "lever_arm_m")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",)}
#: keys that name a preset, not a field: key -> its known values
PRESET_KEYS = {"scenario.preset": lambda: sorted(PRESETS), "align.grade": lambda: sorted(SENSOR_GRADES)}


def _case_tables() -> dict:
    """Linked axes defined in the code, by the name a campaign file gives them (``case = NAME``)."""
    from ..paper import robustness

    return {"robustness": robustness.campaign_cases}


def _field_types(cls) -> dict:
    return {f.name: str(f.type) for f in dataclasses.fields(cls)}


def normalise_value(key: str, value):
    """A parameter value in its field's type (TOML ints in float fields become floats, vectors
    become lists of floats), so that equal settings hash and store alike."""
    table, name = split_key(key)
    if value is None:
        return None  # left unset (a linked axis from the code)
    if key in PRESET_KEYS:
        if value not in PRESET_KEYS[key]():
            raise ValueError(f"{key}: expected one of {PRESET_KEYS[key]()}, got {value!r}")
        return value
    ftype = _field_types(TABLES[table])[name]
    if "tuple" in ftype:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key}: expected a list of numbers, got {value!r}")
        return [float(v) for v in value]
    if ftype == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if ftype == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if ftype == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return value
    if ftype == "str":
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def split_key(key: str):
    table, _, name = key.partition(".")
    if table not in TABLES or not name:
        raise ValueError(f"parameter {key!r}: expected 'scenario.NAME' or 'align.NAME'")
    if key in PRESET_KEYS:
        return table, name
    if name not in _field_types(TABLES[table]):
        known = sorted(_field_types(TABLES[table]))
        raise ValueError(f"parameter {key!r}: {TABLES[table].__name__} has no setting {name!r}; known: {known}")
    return table, name


def canonical(obj) -> str:
    """JSON that is the same for the same values (floats by repr, keys sorted)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def short_hash(obj, n: int = 16) -> str:
    return hashlib.sha256(canonical(obj).encode()).hexdigest()[:n]


@dataclass(frozen=True)
class Draw:
    key: str
    dist: str
    args: dict

    def sample(self, draw_seed: int, sample: int):
        # one stream per (seed, sample, key): adding a draw key leaves the others' values alone
        rng = np.random.default_rng([draw_seed, sample, zlib.crc32(self.key.encode())])
        if self.dist == "uniform":
            lo, hi = np.asarray(self.args["low"], float), np.asarray(self.args["high"], float)
            v = np.asarray(rng.uniform(lo, hi))
        elif self.dist == "normal":
            m, s = np.asarray(self.args["mean"], float), np.asarray(self.args["std"], float)
            v = np.asarray(m + s * rng.standard_normal(np.broadcast(m, s).shape))
        else:
            vals = self.args["values"]
            return normalise_value(self.key, vals[int(rng.integers(len(vals)))])
        return normalise_value(self.key, v.tolist() if v.ndim else float(v))


@dataclass
class Campaign:
    """A parsed campaign file. ``run(i)`` gives run i's parameters; nothing is expanded ahead."""

    name: str = "campaign"
    description: str = ""
    preset: str = "paper"
    scenario: dict = field(default_factory=dict)
    align: dict = field(default_factory=dict)
    seeds: tuple = (1,)
    sweep: dict = field(default_factory=dict)  # key -> list of normalised values
    draws: tuple = ()
    samples: int = 1
    draw_seed: int = 0

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls, d: dict, name: str = "campaign", check: bool = True) -> "Campaign":
        unknown = set(d) - TOP_KEYS
        if unknown:
            raise ValueError(f"unknown campaign keys {sorted(unknown)}; known: {sorted(TOP_KEYS)}")
        preset = d.get("preset", "paper")
        if preset not in PRESETS:
            raise ValueError(f"unknown scenario preset {preset!r}; known: {sorted(PRESETS)}")
        seeds = d.get("seeds", 1)
        if isinstance(seeds, bool) or not isinstance(seeds, (int, list)):
            raise ValueError(f"seeds must be a count or a list of integers, got {seeds!r}")
        if isinstance(seeds, int):
            if seeds < 1:
                raise ValueError("seeds must be at least 1")
            seeds = tuple(range(1, seeds + 1))
        else:
            if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
                raise ValueError("seeds must be a non-empty list of integers")
            if len(set(seeds)) != len(seeds):
                raise ValueError("seeds repeat")
            seeds = tuple(seeds)
        tables = {}
        for t in TABLES:
            tab = d.get(t, {})
            if not isinstance(tab, dict):
                raise ValueError(f"[{t}] must be a table")
            if t == "scenario" and "preset" in tab:
                raise ValueError("[scenario] preset: the base scenario preset is the top-level 'preset' key "
                                 "(scenario.preset is for a sweep or a draw)")
            tables[t] = {k: normalise_value(f"{t}.{k}", v) for k, v in tab.items()}
        sweep = {}
        for k, vals in d.get("sweep", {}).items():
            if isinstance(vals, str) and "." not in k:  # a linked axis defined in the code
                tables_ = _case_tables()
                if vals not in tables_:
                    raise ValueError(f"sweep {k!r} = {vals!r}: no such case table; known: {sorted(tables_)}")
                vals = tables_[vals]()
            if not isinstance(vals, list) or not vals:
                raise ValueError(f"sweep {k!r}: expected a non-empty list of values")
            if "." in k:
                split_key(k)
                sweep[k] = [normalise_value(k, v) for v in vals]
            else:
                sweep[k] = _linked_axis(k, vals)
        seen = set()
        for k, vals in sweep.items():
            for inner in ([k] if "." in k else [x for x in vals[0] if x != "label"]):
                if inner in seen:
                    raise ValueError(f"{inner!r} is set by two sweep axes")
                seen.add(inner)
        draws = []
        for k, spec in d.get("draw", {}).items():
            split_key(k)
            if k in seen:
                raise ValueError(f"{k!r} is both swept and drawn")
            if not isinstance(spec, dict) or spec.get("dist") not in DISTRIBUTIONS:
                raise ValueError(f"draw {k!r}: expected {{ dist = one of {sorted(DISTRIBUTIONS)}, ... }}")
            need = DISTRIBUTIONS[spec["dist"]]
            args = {a: spec[a] for a in spec if a != "dist"}
            if set(args) != set(need):
                raise ValueError(f"draw {k!r}: dist {spec['dist']!r} takes exactly {list(need)}, got {sorted(args)}")
            if spec["dist"] == "choice" and (not isinstance(args["values"], list) or not args["values"]):
                raise ValueError(f"draw {k!r}: values must be a non-empty list")
            draws.append(Draw(k, spec["dist"], args))
        samples = d.get("samples", 1)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ValueError("samples must be a positive integer")
        if samples > 1 and not draws:
            raise ValueError("samples > 1 needs a [draw] table (repeat a run with more seeds instead)")
        c = cls(
            name=str(d.get("name", name)), description=str(d.get("description", "")), preset=preset,
            scenario=tables["scenario"], align=tables["align"], seeds=seeds, sweep=sweep,
            draws=tuple(draws), samples=samples, draw_seed=int(d.get("draw_seed", 0)),
        )
        if check:
            c.check()
        return c

    @classmethod
    def load(cls, path) -> "Campaign":
        path = Path(path)
        with open(path, "rb") as f:
            try:
                d = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"{path}: not valid TOML: {e}") from None
        try:
            return cls.from_dict(d, name=path.stem)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    def to_dict(self) -> dict:
        return {
            "name": self.name, "description": self.description, "preset": self.preset,
            "scenario": self.scenario, "align": self.align,
            # 1..N as the count: a task carries the campaign, and 10^5 seeds as a list is 0.6 MB
            "seeds": len(self.seeds) if self.seeds == tuple(range(1, len(self.seeds) + 1)) else list(self.seeds),
            "sweep": self.sweep, "samples": self.samples, "draw_seed": self.draw_seed,
            "draw": {d.key: {"dist": d.dist, **d.args} for d in self.draws},
        }

    def check(self):
        """Every grid point must make a valid scenario and alignment setting (fail before any
        run starts, not as a thousand failure rows). Drawn values are checked per run."""
        for p in range(self.n_points):
            self.resolve(self.point_params(p))

    # ------------------------------------------------------------------ runs
    @property
    def n_points(self) -> int:
        return math.prod(len(v) for v in self.sweep.values())

    @property
    def n_runs(self) -> int:
        return self.n_points * self.samples * len(self.seeds)

    @property
    def param_keys(self) -> list:
        """The result columns of the parameters: each sweep axis (a linked axis by its label,
        then its keys), then the drawn keys."""
        keys = []
        for k, vals in self.sweep.items():
            keys += [k] if "." in k else [k, *(x for x in vals[0] if x != "label")]
        return keys + [d.key for d in self.draws]

    def param_example(self, key: str):
        """A value of parameter ``key`` that is set (its column's type): the first grid point
        that sets it, or the first run's draw."""
        for p in range(self.n_points):
            v = self.point_params(p).get(key)
            if v is not None:
                return v
        return self.run(0)["params"][key]

    def base_hash(self) -> str:
        """What every run shares; part of each run_id."""
        return short_hash({"preset": self.preset, "scenario": self.scenario, "align": self.align,
                           "draw_seed": self.draw_seed, "draw": self.to_dict()["draw"]})

    def point_params(self, p: int) -> dict:
        out = {}
        for k in reversed(list(self.sweep)):
            vals = self.sweep[k]
            p, j = divmod(p, len(vals))
            out[k] = vals[j]
        params = {}
        for k in self.sweep:
            if "." in k:
                params[k] = out[k]
            else:  # linked axis: its label, then the values it sets together
                params[k] = out[k]["label"]
                params.update((x, v) for x, v in out[k].items() if x != "label")
        return params

    def run(self, i: int) -> dict:
        """Run i: its index, grid point, sample, seed and parameter values."""
        if not 0 <= i < self.n_runs:
            raise IndexError(i)
        n_seeds = len(self.seeds)
        rest, si = divmod(i, n_seeds)
        point, sample = divmod(rest, self.samples)
        params = self.point_params(point)
        for d in self.draws:
            params[d.key] = d.sample(self.draw_seed, sample)
        return {"run_index": i, "point": point, "sample": sample, "seed": self.seeds[si], "params": params}

    def run_id(self, run: dict, base_hash: str, code_version: str) -> str:
        ident = [base_hash, code_version, run["seed"], run["params"]]
        if self.draws:
            ident.append(run["sample"])  # a choice draw may repeat values across samples
        return short_hash(ident)

    def resolve(self, params: dict):
        """(Scenario, AlignConfig) of one run: preset, [scenario], scenario.* keys; then the
        aligner told the truth, [align], align.* keys."""
        sc_d = dict(self.scenario)
        al_d = dict(self.align)
        for k, v in params.items():
            if "." not in k or v is None:
                continue  # a linked axis' label, or a key this value leaves unset
            t, name = split_key(k)
            (sc_d if t == "scenario" else al_d)[name] = v
        sc = dataclasses.replace(PRESETS[sc_d.pop("preset", self.preset)], **{k: _tup(v) for k, v in sc_d.items()})
        sc.validate()
        grade = al_d.pop("grade", None)
        base = AlignConfig() if grade is None else AlignConfig().for_grade(grade)
        if "alignment_duration_s" in al_d and "coarse_duration_s" not in al_d:
            # as the align/replay commands do for --duration: a short alignment has a short coarse phase
            al_d["coarse_duration_s"] = min(base.coarse_duration_s, al_d["alignment_duration_s"])
        al = base.replace(**{k: _tup(v) for k, v in al_d.items()})
        told = align_config_for(sc, base=al)
        # explicit site or lever arm: the aligner is told that, not the truth (a mismatch)
        al = told.replace(**{k: _tup(al_d[k]) for k in TOLD_TRUTH if k in al_d})
        return sc, al

    def iter_runs(self, start: int = 0):
        for i in range(start, self.n_runs):
            yield self.run(i)


def _linked_axis(name: str, vals: list) -> list:
    """A sweep axis whose values set several keys together (``[[sweep.NAME]]`` tables, each
    with a ``label``): sensor grades, named robustness cases."""
    out = []
    for v in vals:
        if not isinstance(v, dict) or not isinstance(v.get("label"), str):
            raise ValueError(f"sweep axis {name!r} has no dot, so it is a linked axis: each value must be a table "
                             "with a string 'label' and dotted keys ([[sweep.NAME]])")
        out.append({"label": v["label"], **{k: normalise_value(k, x) for k, x in v.items() if k != "label"}})
    keys = [set(v) for v in out]
    if any(k != keys[0] for k in keys):
        raise ValueError(f"sweep axis {name!r}: every value must set the same keys (give the default where a case "
                         "keeps it)")
    if len({v["label"] for v in out}) != len(out):
        raise ValueError(f"sweep axis {name!r}: labels repeat")
    return out


def _tup(v):
    return tuple(v) if isinstance(v, list) else v

