"""Observability of the 10-state fine-alignment model (fixed and swaying base).

Two views:

* :func:`stripped_observability_matrix` stacks O_j = [H; H F_j; ...; H F_j^9] over
  piecewise-constant segments (Goshen-Meskin & Bar-Itzhack's SOM); its rank is the number of
  observable directions. On a fixed base it is 7 of 10: eps_E, nabla_E and nabla_N cannot be
  told from the tilts and heading they feed.
* :func:`degree_of_observability` runs the covariance recursion of the filter (no data is
  needed) and reports, per state, 1 - sigma_T/sigma_0: 0 for a state the measurements say
  nothing about, 1 for a state they pin down exactly. The recursion uses the same F, Q, R as
  the aligner, so sway's modulation of C_b^n shows up as the weak extra observability it is.

States are scaled by their prior sigmas and time by the segment length before the SVD so that
rank decisions are not an artefact of SI units (g ~ 10 against Omega ~ 7e-5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kalman import H_VELOCITY, N_STATES, STATE_NAMES, discretize


@dataclass
class ObservabilityReport:
    rank: int
    singular_values: np.ndarray
    unobservable_directions: np.ndarray  # (10, 10 - rank) in scaled units
    degree: np.ndarray  # per state, 0 .. 1
    sigma_final: np.ndarray  # SI
    p_final: np.ndarray  # SI covariance after the run
    nav_degree: dict  # the sensor errors' components in ENU: eps_E/N/U, nabla_E/N

    def table(self):
        return [
            {"state": n, "degree": float(d), "sigma_final": float(s)}
            for n, d, s in zip(STATE_NAMES, self.degree, self.sigma_final)
        ]


def stripped_observability_matrix(f_list, h=H_VELOCITY, scale=None, t_scale=1.0):
    """SOM over segments with system matrices ``f_list`` (scaled by prior sigmas ``scale``)."""
    s = np.ones(N_STATES) if scale is None else np.asarray(scale, dtype=float)
    blocks = []
    for f in f_list:
        fs = (np.asarray(f) / s[:, None]) * s[None, :] * t_scale
        hs = np.asarray(h) * s[None, :]
        row = hs
        for _ in range(N_STATES):
            blocks.append(row)
            row = row @ fs
    return np.vstack(blocks)


def som_rank(som, rtol=1e-9):
    u, sv, vt = np.linalg.svd(som)
    rank = int(np.sum(sv > rtol * sv[0]))
    return rank, sv, vt[rank:].T


def degree_of_observability(f_seq, q_psd, r_sigma, sigma0, dt):
    """Per-state 1 - sigma_T/sigma_0 from the Joseph-form covariance recursion."""
    s = np.asarray(sigma0, dtype=float)
    p = np.eye(N_STATES)
    h = H_VELOCITY * s[None, :]
    r = np.eye(2) * r_sigma**2
    q_cache = {}
    for f in f_seq:
        key = id(f)
        if key not in q_cache:
            phi, qd = discretize(f, q_psd, dt)
            q_cache[key] = ((phi / s[:, None]) * s[None, :], qd / np.outer(s, s))
        phi_s, q_s = q_cache[key]
        p = phi_s @ p @ phi_s.T + q_s
        sk = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(sk)
        ikh = np.eye(N_STATES) - k @ h
        p = ikh @ p @ ikh.T + k @ r @ k.T
    sig = np.sqrt(np.diag(p))
    return 1.0 - sig, sig * s, p * np.outer(s, s)


def nav_frame_degree(p_final, sigma0, c_b_n):
    """Degree of observability of the sensor errors' ENU components (drift east/north/up,
    accelerometer bias east/north), from the final and prior covariances."""
    s = np.asarray(sigma0, dtype=float)
    c = np.asarray(c_b_n, dtype=float)
    p0 = np.diag(s**2)
    out = {}
    pe, pe0 = c @ p_final[7:10, 7:10] @ c.T, c @ p0[7:10, 7:10] @ c.T
    for i, n in enumerate("ENU"):
        out[f"eps_{n}"] = float(1.0 - np.sqrt(pe[i, i] / pe0[i, i]))
    c2 = c[:2, :2]
    pa, pa0 = c2 @ p_final[5:7, 5:7] @ c2.T, c2 @ p0[5:7, 5:7] @ c2.T
    for i, n in enumerate("EN"):
        out[f"nabla_{n}"] = float(1.0 - np.sqrt(pa[i, i] / pa0[i, i]))
    return out


def analyse(f_segments, f_seq, q_psd, r_sigma, sigma0, dt, c_b_n=None, t_scale=600.0):
    """Rank of the SOM over ``f_segments`` and per-state degree over the sequence ``f_seq``."""
    som = stripped_observability_matrix(f_segments, scale=sigma0, t_scale=t_scale)
    rank, sv, null = som_rank(som)
    degree, sig, p = degree_of_observability(f_seq, q_psd, r_sigma, sigma0, dt)
    nav = nav_frame_degree(p, sigma0, np.eye(3) if c_b_n is None else c_b_n)
    return ObservabilityReport(rank, sv, null, degree, sig, p, nav)
