"""The target-speed filter of the paper's compensation: a local linear least-squares slope
over a window of samples, and its weights (which estimate.crb propagates into the compensated
estimate's covariance)."""

from __future__ import annotations

import numpy as np


def local_velocity(t_s: np.ndarray, x_m: np.ndarray, window: int = 7) -> np.ndarray:
    """Speed at each sample from a local linear least-squares fit over ``window`` samples.

    Why this filter: over ~0.2 s (7 frames at 36 fps) a car's speed changes by < 0.5 m/s even
    braking hard, so a straight line fits; least squares is the unbiased minimum-variance
    estimate of the slope under white position noise (std sigma / dt * sqrt(12 / (N (N^2 - 1))),
    ~7 sigma_x per second at N = 7), a centred window has no lag and no bias from a constant
    acceleration, and unlike a recursive (alpha-beta / Kalman) filter it needs no tuning or
    start-up. Near the ends of a track the window is shifted, not shrunk. Returns NaN for a track
    of one sample (no speed can be measured).
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 2:
        return np.full(t.size, np.nan)
    return local_velocity_weights(t, window) @ np.asarray(x_m, dtype=np.float64)


def local_velocity_weights(t_s: np.ndarray, window: int = 7) -> np.ndarray:
    """(n, n) weights W of local_velocity: the speed at sample k is sum_j W[k, j] x_j (the
    least-squares slope over the window of k, shifted, not shrunk, near the track's ends:
    W[k, j] = (t_j - mean t) / sum (t - mean t)^2 inside it, 0 outside). n >= 2."""
    t = np.asarray(t_s, dtype=np.float64)
    n = t.size
    w = min(window, n)
    out = np.zeros((n, n))
    for k in range(n):
        lo = min(max(0, k - w // 2), n - w)
        tt = t[lo : lo + w]
        d = tt - tt.mean()
        out[k, lo : lo + w] = d / (d * d).sum()
    return out
