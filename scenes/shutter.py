"""Rolling-shutter row timing: when each image row starts integrating light.

Conventions (written into every frame, see docs/dataset-layout.md):
- Readout order index k: k = i for ``top_to_bottom`` (image row i, 0 = top), k = H-1-i for
  ``bottom_to_top``.
- Line time: T_r / H (``T/H``, the last row starts one line before the readout ends) or
  T_r / (H-1) (``T/(H-1)``, the last row starts exactly T_r after the first).
- Row k starts its exposure at t_frame + k * line_time - ref_offset and integrates for
  exposure_s. ``timestamp_ref`` says which instant the frame timestamp t_frame names:
  ``first_row_start`` (ref_offset = 0), ``mean_row_mid`` (the mean over rows of mid-exposure),
  ``last_row_end`` (end of the last row's exposure).
- Global shutter: every row starts at the same instant (k * line_time replaced by 0).
- Bands: rows are rendered ``band_rows`` at a time; every row of a band is given its band's mean
  start time, so band_rows = 1 is exact and the error is at most (band_rows - 1)/2 lines.
"""

from __future__ import annotations

import numpy as np

from .config import ShutterConfig


def line_time_from(
    readout_s: float, height_px: int, convention: str, mode: str = "rolling"
) -> float:
    """Time between the starts of consecutive rows, seconds: readout / H (``T/H``) or
    readout / (H - 1) (``T/(H-1)``); 0 for a global shutter. The one line-time formula (config,
    synthetic frames and imported cameras)."""
    if mode == "global":
        return 0.0
    n = height_px if convention == "T/H" else height_px - 1
    return readout_s / max(n, 1)


def line_time_s(shutter: ShutterConfig, height_px: int) -> float:
    """Time between the starts of consecutive rows of a configured shutter, seconds."""
    return line_time_from(shutter.readout_s, height_px, shutter.line_time_convention, shutter.mode)


def row_start_at(row, height_px: int, line_time_s, exposure_s, top_to_bottom, timestamp_ref):
    """Exposure start of image row(s) relative to the frame timestamp, seconds; the one formula
    behind the config's timing, a frame header's and a diagnosed model's.

    row: image row index, 0 = top, possibly fractional (continuous v - 0.5); arrays broadcast,
    timestamp_ref may be an array of names (one per frame). line_time_s is 0 for a global shutter.
    """
    row = np.asarray(row, dtype=np.float64)
    k = np.where(top_to_bottom, row, height_px - 1 - row)  # readout order index
    last_start = (height_px - 1) * np.asarray(line_time_s, dtype=np.float64)
    ref = np.asarray(timestamp_ref)
    offset = np.select(
        [ref == "first_row_start", ref == "mean_row_mid", ref == "last_row_end"],
        [0.0 * last_start, last_start / 2 + np.asarray(exposure_s) / 2, last_start + exposure_s],
        np.nan,
    )
    return k * line_time_s - offset


def readout_index(shutter: ShutterConfig, height_px: int) -> np.ndarray:
    """k for each image row i, shape (H,)."""
    i = np.arange(height_px)
    return i if shutter.direction == "top_to_bottom" else height_px - 1 - i


def exact_row_start_s(shutter: ShutterConfig, height_px: int) -> np.ndarray:
    """Exposure start of each image row relative to the frame timestamp, seconds, shape (H,)."""
    return row_start_at(
        np.arange(height_px),
        height_px,
        line_time_s(shutter, height_px),
        shutter.exposure_s,
        shutter.direction == "top_to_bottom",
        shutter.timestamp_ref,
    )


def rendered_row_start_s(shutter: ShutterConfig, height_px: int) -> np.ndarray:
    """Start times the renderer uses: exact ones averaged over each band of readout order."""
    exact = exact_row_start_s(shutter, height_px)
    b = shutter.band_rows
    if b == 1 or shutter.mode == "global":
        return exact
    k = readout_index(shutter, height_px)
    band = k // b
    sums = np.bincount(band, weights=exact)
    counts = np.bincount(band)
    return (sums / counts)[band]
