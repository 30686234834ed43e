"""The encoder of our frame set: IMU samples as increment frames, each sample's rounding
residual carried into the next (first-order noise shaping; README, "CAN")."""

from __future__ import annotations

import numpy as np

from .frames import (ANGLE_STEP_RAD, CLASSIC_KINDS, COUNT_MODULO, KIND_FD, KIND_TIME, KIND_X, KIND_Y, KIND_Z,
                     TIME_MODULO, VELOCITY_STEP_MPS, frame_id, layouts, pack_frame)


class IncrementQuantizer:
    """Rounds increments to integer steps, carrying each rounding residual into the next
    sample (so the running sum of what is sent stays within half a step of the true sum).

    A sample whose value is NaN sends ``no_data`` and leaves the residual alone; a value beyond
    the field's range is clipped, flagged, and its excess dropped (as a saturated sensor loses
    it), instead of leaking into the following samples."""

    def __init__(self, steps, max_counts, no_data):
        self.steps = np.asarray(steps, dtype=float)
        self.max_counts = np.asarray(max_counts, dtype=np.int64)
        self.no_data = np.asarray(no_data, dtype=np.int64)
        self.residual = np.zeros(self.steps.size)  # in steps, within [-0.5, 0.5]

    def __call__(self, x):
        """x (n, m) increments -> (counts (n, m) int64, saturated (n, m) bool)."""
        x = np.asarray(x, dtype=float) / self.steps
        n, m = x.shape
        valid = np.isfinite(x)
        counts = np.zeros((n, m), dtype=np.int64)
        sat = np.zeros((n, m), dtype=bool)
        for j in range(m):
            xv = np.where(valid[:, j], x[:, j], 0.0)
            s = self.residual[j] + np.cumsum(xv)
            while True:
                r = np.round(s)
                q = np.diff(np.concatenate([[0.0], r]))
                over = np.flatnonzero(np.abs(q) > self.max_counts[j])
                if over.size == 0:
                    break
                k = over[0]
                excess = q[k] - np.sign(q[k]) * self.max_counts[j]
                s[k:] -= excess  # the clipped part is lost, as in a saturated sensor
                sat[k, j] = True
            if n:
                self.residual[j] = s[-1] - r[-1]
            counts[:, j] = np.where(valid[:, j], q.astype(np.int64), self.no_data[j])
        return counts, sat


class ImuFrameEncoder:
    """Encodes IMU samples as frames of our set, as an increment-output IMU would.

    ``encode_rates`` takes the simulator's point samples (rate and force at t) and integrates
    each over the interval centred on its sample time (midpoint rule), stamped with the end of
    that interval; the receiver's midpoint time stamps then fall back on the simulator's grid.
    """

    def __init__(self, node_id: int = 1, fd: bool = False, first_count: int = 0):
        lay = layouts()
        self.fd = bool(fd)
        self.node_id = int(node_id)
        frame_id(KIND_X, self.node_id)  # validates the node id
        if self.fd:
            f = lay[KIND_FD].fields
            dv_field = f["dv0"]
        else:
            dv_field = lay[KIND_X].fields["dv"]
            f = lay[KIND_X].fields
        da_field = f["da0"] if self.fd else f["da"]
        self._quant = IncrementQuantizer(
            [ANGLE_STEP_RAD] * 3 + [VELOCITY_STEP_MPS] * 3,
            [da_field.max] * 3 + [dv_field.max] * 3,
            [da_field.no_data] * 3 + [dv_field.no_data] * 3,
        )
        self.count = int(first_count)
        self.ids = {k: frame_id(k, self.node_id) for k in (KIND_FD,) + CLASSIC_KINDS}

    def encode_rates(self, t, gyro, accel, interval_s, sensor_fault=None, counts=None):
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        t_end = np.asarray(t, dtype=float) + 0.5 * interval_s
        return self.encode_increments(t_end, gyro * interval_s, accel * interval_s, sensor_fault, counts)

    def encode_increments(self, t_end_s, dtheta, dv, sensor_fault=None, counts=None):
        """Frames of each sample, in send order: a list (one entry per sample) of lists of
        (arbitration_id, data). ``counts`` (optional) are the samples' own counts (a sensor's
        count runs on through samples that are not sent); default: consecutive."""
        t_end_s = np.asarray(t_end_s, dtype=float).reshape(-1)
        n = t_end_s.size
        q, sat = self._quant(np.hstack([np.asarray(dtheta, float).reshape(n, 3), np.asarray(dv, float).reshape(n, 3)]))
        t_us = np.round(t_end_s * 1e6).astype(np.int64) % TIME_MODULO
        if counts is None:
            counts = self.count + np.arange(n)
        counts = np.asarray(counts, dtype=np.int64)
        if n:
            self.count = int(counts[-1]) + 1
        fault = np.zeros(n, bool) if sensor_fault is None else np.asarray(sensor_fault, bool)
        gs = sat[:, :3].any(axis=1)
        as_ = sat[:, 3:].any(axis=1)
        out = []
        ids = self.ids
        for i in range(n):
            c = int(counts[i]) % COUNT_MODULO
            common = {"count": c, "counter": c & 0xF, "time": int(t_us[i]), "gyro_sat": int(gs[i]),
                      "accel_sat": int(as_[i]), "fault": int(fault[i])}
            qi = q[i]
            if self.fd:
                vals = dict(common, da0=qi[0], da1=qi[1], da2=qi[2], dv0=qi[3], dv1=qi[4], dv2=qi[5])
                out.append([(ids[KIND_FD], pack_frame(KIND_FD, ids[KIND_FD], vals))])
            else:
                frames = [
                    (ids[k], pack_frame(k, ids[k], {"counter": c & 0xF, "da": qi[k], "dv": qi[3 + k]}))
                    for k in (KIND_X, KIND_Y, KIND_Z)
                ]
                frames.append((ids[KIND_TIME], pack_frame(KIND_TIME, ids[KIND_TIME], common)))
                out.append(frames)
        return out
