"""What goes into the core: a batch of IMU samples (times, rates, specific forces), checked
for shape and type, body axes x right / y forward / z up, SI units."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ImuBatch:
    """A block of IMU samples: sensor time [s], rate omega_ib^b [rad/s], specific force [m/s^2],
    body axes x right, y forward, z up."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        if t.ndim > 1 and not (t.ndim == 2 and t.shape[1] == 1):
            raise ValueError(f"ImuBatch needs t of shape (n,) or (n, 1), got {t.shape}")
        self.t = t.reshape(-1)
        self.gyro = np.asarray(self.gyro, dtype=float)
        self.accel = np.asarray(self.accel, dtype=float)
        n = self.t.size
        if self.gyro.shape != (n, 3) or self.accel.shape != (n, 3):
            raise ValueError(
                f"ImuBatch needs t (n,), gyro (n, 3), accel (n, 3); got {self.t.shape}, "
                f"{self.gyro.shape}, {self.accel.shape}"
            )

    def __len__(self):
        return self.t.size

    @classmethod
    def from_rows(cls, rows: np.ndarray) -> "ImuBatch":
        """A batch as views of one float64 block of shape (n, 7): per sample t, gyro xyz, accel
        xyz (the layout a decoder fills in one pass). Only the block's shape and type are checked,
        in three comparisons: the per-field conversions of the constructor are not needed."""
        if rows.ndim != 2 or rows.shape[1] != 7 or rows.dtype != np.float64:
            raise ValueError(f"ImuBatch.from_rows needs a float64 block (n, 7), got {rows.dtype} {rows.shape}")
        return cls.checked(rows[:, 0], rows[:, 1:4], rows[:, 4:7])

    @classmethod
    def checked(cls, t, gyro, accel) -> "ImuBatch":
        """A batch of arrays the caller has already checked (float64, t (n,), gyro and accel
        (n, 3)), without the constructor's conversions: the hot path of small pushes."""
        b = object.__new__(cls)
        b.t, b.gyro, b.accel = t, gyro, accel
        return b
