"""Whole-frame statistics of the signal channel (the one lamps are detected in), computed once.

The detector (estimate.detect) needs only these of the whole frame: the background level and
its noise (median and 1.4826 x MAD of a strided subsample), and per image row the largest
finite value and the count of non-finite pixels. Everything else it does happens on the rows
around the lamps. write_frame stores them in the EXR header (attributes ``v2v_signal_*``), so a
reader can decode only the rows that matter (frames.exr.read_signal_rows) and the detection is
the same as on the whole frame (tested). Frames without them (imported from elsewhere, older
files, a different subsample rule) are read whole.

Units: the signal's own (radiance, W m^-2 sr^-1, for rendered frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAD_TO_SIGMA = 1.4826  # MAD of a Gaussian is 0.6745 sigma
MAX_SAMPLES = 250_000  # the background's subsample: at most about this many pixels


def subsample_step(height_px: int, width_px: int) -> int:
    """Every step-th row and column feed the background statistics (5 at 3600 x 2400)."""
    return max(1, int(np.sqrt(height_px * width_px / MAX_SAMPLES)))


@dataclass(frozen=True)
class SignalStats:
    """What the detector needs of a whole frame's signal (H rows)."""

    background: float  # median of the subsample's finite pixels (nan: none finite)
    noise: float  # 1.4826 x their median absolute deviation
    row_max: np.ndarray  # (H,) float32: each row's largest finite value (-inf: none)
    row_nonfinite: np.ndarray  # (H,) int64: each row's NaN / +-inf pixels
    step: int  # the subsample's stride (subsample_step)

    @property
    def n_nonfinite(self) -> int:
        return int(self.row_nonfinite.sum())


def robust_background(img: np.ndarray, step: int) -> tuple[float, float]:
    """(median, 1.4826 x MAD) of the finite pixels img[::step, ::step]: the lamps cover a tiny
    fraction of the frame, so both are robust to them, and the subsample keeps it cheap."""
    sub = img[::step, ::step].ravel()
    sub = sub[np.isfinite(sub)]
    if sub.size == 0:
        return float("nan"), float("nan")
    bg = float(np.median(sub))
    return bg, MAD_TO_SIGMA * float(np.median(np.abs(sub - bg)))


def signal_stats(img: np.ndarray) -> SignalStats:
    """The statistics of an (H, W) signal (any float dtype, compared as float32)."""
    img = np.asarray(img).astype(np.float32, copy=False)
    H, W = img.shape
    step = subsample_step(H, W)
    bg, noise = robust_background(img, step)
    # A row sum is non-finite iff the row holds a NaN or an inf: the only full pass needed
    # on a clean frame besides the maxima.
    with np.errstate(invalid="ignore", over="ignore"):
        rowsum = img.sum(axis=1, dtype=np.float64)
    nonfinite = np.zeros(H, dtype=np.int64)
    bad_rows = np.flatnonzero(~np.isfinite(rowsum))
    if bad_rows.size == 0:
        row_max = img.max(axis=1)
    else:
        finite = np.isfinite(img[bad_rows])
        nonfinite[bad_rows] = (~finite).sum(axis=1)
        row_max = img.max(axis=1)
        row_max[bad_rows] = np.where(finite, img[bad_rows], -np.inf).max(axis=1)
    return SignalStats(bg, noise, np.ascontiguousarray(row_max, dtype=np.float32), nonfinite, step)


# Header attributes (write_frame / read_signal_rows).
HEADER_KEYS = (
    "v2v_signal_background",
    "v2v_signal_noise",
    "v2v_signal_row_max",
    "v2v_signal_row_nonfinite",
    "v2v_signal_step",
)


def to_header(s: SignalStats) -> dict:
    return {
        "v2v_signal_background": np.array([s.background], dtype=np.float64),
        "v2v_signal_noise": np.array([s.noise], dtype=np.float64),
        "v2v_signal_row_max": s.row_max.astype(np.float32),
        # counts as a float vector (the attribute types a reader knows): exact below 2^24
        "v2v_signal_row_nonfinite": s.row_nonfinite.astype(np.float32),
        "v2v_signal_step": int(s.step),
    }


def from_header(header: dict, height_px: int, width_px: int) -> SignalStats | None:
    """The stored statistics, or None where they are absent, of another size or of another
    subsample rule (the reader then decodes the whole frame)."""
    if not all(k in header for k in HEADER_KEYS):
        return None
    row_max = np.asarray(header["v2v_signal_row_max"], dtype=np.float32).reshape(-1)
    nonfinite = np.asarray(header["v2v_signal_row_nonfinite"], dtype=np.float64).reshape(-1)
    step = int(np.asarray(header["v2v_signal_step"]).reshape(-1)[0])
    if (
        row_max.shape != (height_px,)
        or nonfinite.shape != (height_px,)
        or step != subsample_step(height_px, width_px)
    ):
        return None
    scalar = lambda k: float(np.asarray(header[k], dtype=np.float64).reshape(-1)[0])  # noqa: E731
    return SignalStats(
        scalar("v2v_signal_background"),
        scalar("v2v_signal_noise"),
        row_max,
        nonfinite.astype(np.int64),
        step,
    )
