"""IMU sample CSV files (``t,gx,gy,gz,ax,ay,az``) and the simulator's truth files.

Body axes x right, y forward, z up; seconds, rad/s, m/s^2. Written with 17 significant
digits so a file round-trips exactly. Reading is strict about structure (header, column
count, numbers) and reports the line of the first problem; NaN/inf values are passed on
for the aligner to count and drop.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ...durable import atomic_open, atomic_write

HEADER = "t,gx,gy,gz,ax,ay,az"
COLUMNS = HEADER.split(",")


class CsvFormatError(ValueError):
    pass


def _savetxt_atomic(path, data, header):
    """np.savetxt into the file in one step: a kill -9 mid-write leaves no half row."""
    with atomic_open(path) as f:
        np.savetxt(f, data, delimiter=",", header=header, comments="", fmt="%.17g")


def write_imu_csv(path, t, gyro, accel):
    _savetxt_atomic(path, np.column_stack([t, gyro, accel]), HEADER)


def read_imu_csv(path):
    """Return (t, gyro, accel) from an IMU CSV file."""
    path = Path(path)
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        first = f.readline()
    if not first:
        raise CsvFormatError(f"{path}: empty file")
    cols = [c.strip().lower() for c in first.strip().split(",")]
    if cols[:7] != COLUMNS:
        raise CsvFormatError(f"{path}:1: header must start with {HEADER!r}, got {first.strip()!r}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": said below
            data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(7), ndmin=2)
    except ValueError as e:
        raise CsvFormatError(f"{path}: {e}") from None
    if data.shape[0] == 0:
        raise CsvFormatError(f"{path}: no samples (only a header)")
    if not np.isfinite(data).all(axis=1).any():
        raise CsvFormatError(f"{path}: no valid samples: every one of the {data.shape[0]} rows holds NaN or inf")
    return data[:, 0], data[:, 1:4], data[:, 4:7]


def truth_paths(csv_path):
    p = Path(csv_path)
    stem = p.with_suffix("")
    return Path(f"{stem}.truth.csv"), Path(f"{stem}.truth.json")


def write_truth(csv_path, t, euler_rad, quat_wxyz, meta: dict):
    tcsv, tjson = truth_paths(csv_path)
    data = np.column_stack([t, np.degrees(euler_rad), quat_wxyz])
    _savetxt_atomic(tcsv, data, "t,pitch_deg,roll_deg,yaw_deg,qw,qx,qy,qz")
    atomic_write(tjson, json.dumps(meta, indent=2).encode())
    return tcsv, tjson


def read_truth(csv_path):
    """(t, euler_deg (n, 3), quat (n, 4), meta) written by :func:`write_truth`."""
    tcsv, tjson = truth_paths(csv_path)
    d = np.loadtxt(tcsv, delimiter=",", skiprows=1, ndmin=2)
    meta = json.loads(tjson.read_text()) if tjson.exists() else {}
    return d[:, 0], d[:, 1:4], d[:, 4:8], meta
