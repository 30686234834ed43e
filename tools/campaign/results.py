"""The campaign's results on disk: a Parquet dataset (one row per run) under ``DIR/runs/``,
written as runs finish, plus ``DIR/campaign.json`` that says what the rows belong to.

Each flush writes one complete Parquet file (its rows as row groups), under a temporary name
renamed into place: a driver killed at any moment leaves only whole files, and loses at most
the rows it had not flushed yet (the runs in flight, which ``--resume`` runs again). The
driver keeps no more than one flush of rows in memory.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

RUNS_DIR = "runs"
MANIFEST = "campaign.json"


def arrow_type(value):
    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, int):
        return pa.int64()
    if isinstance(value, float):
        return pa.float64()
    if isinstance(value, str):
        return pa.string()
    if isinstance(value, (list, tuple)):
        return pa.list_(pa.float64())
    raise TypeError(f"no column type for {value!r}")


def schema_for(first: dict, order: list) -> pa.Schema:
    return pa.schema([(k, arrow_type(first[k])) for k in order])


def run_id_key(run_id: str) -> int:
    """The 64-bit number a 16-hex-digit run_id stands for (resume keeps these, not strings)."""
    return int(run_id[:16], 16)


class ResultsWriter:
    """Rows in, Parquet files out, every ``flush_rows`` rows or ``flush_s`` seconds."""

    def __init__(self, out_dir, schema: pa.Schema, flush_rows: int = 1000, flush_s: float = 10.0,
                 row_group_rows: int = 256):
        self.dir = Path(out_dir) / RUNS_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.schema = schema
        self.flush_rows = flush_rows
        self.flush_s = flush_s
        self.row_group_rows = row_group_rows
        self.session = uuid.uuid4().hex[:8]
        self._rows: list = []
        self._last = time.monotonic()
        self._k = 0
        self.rows_written = 0
        self.files_written = 0

    def add(self, rows):
        self._rows.extend(rows)
        if len(self._rows) >= self.flush_rows or time.monotonic() - self._last >= self.flush_s:
            self.flush()

    def flush(self):
        self._last = time.monotonic()
        if not self._rows:
            return
        rows, self._rows = self._rows, []
        table = pa.Table.from_pylist(rows, schema=self.schema)
        name = f"part-{time.strftime('%Y%m%dT%H%M%S')}-{self.session}-{self._k:05d}.parquet"
        self._k += 1
        tmp = self.dir / f".{name}.tmp"
        pq.write_table(table, tmp, row_group_size=self.row_group_rows, compression="zstd")
        os.replace(tmp, self.dir / name)
        self.rows_written += len(rows)
        self.files_written += 1

    def close(self):
        self.flush()


def part_files(out_dir) -> list:
    d = Path(out_dir) / RUNS_DIR
    if not d.is_dir():
        return []
    return sorted(p for p in d.glob("part-*.parquet"))


def existing_run_keys(out_dir) -> np.ndarray:
    """Sorted 64-bit keys of the run_ids already in DIR (only that column is read)."""
    keys = []
    for p in part_files(out_dir):
        col = pq.read_table(p, columns=["run_id"]).column("run_id").to_pylist()
        keys.append(np.fromiter((run_id_key(r) for r in col), dtype=np.uint64, count=len(col)))
    return np.unique(np.concatenate(keys)) if keys else np.zeros(0, dtype=np.uint64)


def contains(sorted_keys: np.ndarray, key: int) -> bool:
    if sorted_keys.size == 0:
        return False
    i = int(np.searchsorted(sorted_keys, np.uint64(key)))
    return i < sorted_keys.size and int(sorted_keys[i]) == key


def read_table(out_dir, columns=None) -> pa.Table:
    """The dataset (or some of its columns) as one table; for summaries, not for the run loop."""
    files = part_files(out_dir)
    if not files:
        raise ValueError(f"{out_dir}: no results (no {RUNS_DIR}/part-*.parquet)")
    import pyarrow.dataset as ds

    return ds.dataset([str(p) for p in files], format="parquet").to_table(columns=columns)


def clean_temporaries(out_dir) -> int:
    """Remove half-written files a killed driver left behind."""
    n = 0
    d = Path(out_dir) / RUNS_DIR
    if d.is_dir():
        for p in d.glob(".part-*.tmp"):
            p.unlink()
            n += 1
    return n


def write_manifest(out_dir, manifest: dict):
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    path = Path(out_dir) / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    # keys in their order: the order of the sweep axes numbers the grid points
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp, path)


def read_manifest(out_dir):
    path = Path(out_dir) / MANIFEST
    if not path.exists():
        return None
    return json.loads(path.read_text())
