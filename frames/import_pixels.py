"""An imported frame's stored values and their signal statistics, from the recorded codes.

Stored value = (code - black level) x radiance per DN (float64 arithmetic rounded to float32),
nothing else (frames.importer). For integer codes (8- to 16-bit) both the values and the
header's signal statistics (frames.signal_stats) come from a table with one entry per code:
an index per pixel instead of arithmetic, and the statistics from the codes (row maxima, the
subsample's order statistics) instead of a pass over floats. The results are exactly those of
the float path (tests/test_import_speed.py compares them with signal_stats on the stored plane).
"""

from __future__ import annotations

import numpy as np

from .exr import to_half
from .signal_stats import MAD_TO_SIGMA, SignalStats, subsample_step


def code_table(top: int, black_dn: float, radiance_per_dn: float) -> np.ndarray:
    """(top + 1,) float32: the stored value of every code 0..top."""
    codes = np.arange(top + 1, dtype=np.float64)
    return ((codes - black_dn) * radiance_per_dn).astype(np.float32)


def stored_values(dn: np.ndarray, black_dn: float, radiance_per_dn: float):
    """(stored, stats): stored is (H, W) for one plane (grey or a mosaic) or (H, W, 3), float16
    where every code's value is exact in half (to_half; e.g. 8-bit codes at a power-of-two
    radiance_per_dn: the same values in half the bytes), else float32. stats: the signal's
    SignalStats (the first plane) where they follow from the codes, else None (the writer
    computes them from the stored values)."""
    dn = np.asarray(dn)
    if not (dn.dtype.kind == "u" and dn.dtype.itemsize <= 2 and dn.size):
        values = (np.asarray(dn, dtype=np.float64) - black_dn) * radiance_per_dn
        return values.astype(np.float32), None
    table = code_table(int(dn.max()), black_dn, radiance_per_dn)
    half = to_half(table)
    exact = np.array_equal(half.astype(np.float32), table)
    stored = _look_up(dn, half if exact else table)
    rising = radiance_per_dn > 0  # the values then sort as the codes do
    stats = code_stats(dn if dn.ndim == 2 else dn[..., 0], table) if rising else None
    return stored, stats


def _look_up(dn: np.ndarray, table: np.ndarray) -> np.ndarray:
    """table[dn]; for 8-bit codes through OpenCV's LUT (about 4x numpy's indexing: a colour
    video frame's 2.9 M lookups), a half table as its 16-bit patterns (the same bits)."""
    if dn.dtype != np.uint8:
        return table[dn]
    import cv2

    full = np.resize(table, 256)  # codes above the frame's largest never occur
    bits = full.view(np.uint16) if full.dtype == np.float16 else full
    return cv2.LUT(np.ascontiguousarray(dn), bits).view(table.dtype)


def _histogram(codes: np.ndarray, size: int) -> np.ndarray:
    """(size,) int64 count of each code 0..size-1; 8-bit codes through OpenCV's calcHist (float32
    counts, exact below 2^24 pixels; about 5x numpy's bincount, which first casts each code to
    int64), others through bincount."""
    if codes.dtype != np.uint8 or codes.size >= 1 << 24:
        return np.bincount(codes.ravel(), minlength=size)
    import cv2

    hist = cv2.calcHist([np.ascontiguousarray(codes)], [0], None, [256], [0, 256])
    return hist.ravel().astype(np.int64)[:size]


def _order_values(values: np.ndarray, counts: np.ndarray, ks) -> np.ndarray:
    """The k-th smallest (0-based) of a sample given as distinct values and their counts."""
    order = np.argsort(values, kind="stable")
    ends = np.cumsum(counts[order])
    return values[order][np.searchsorted(ends, np.asarray(ks), side="right")]


def _median(values: np.ndarray, counts: np.ndarray) -> float:
    """numpy.median of the sample (the mean of its two middle values when their number is even,
    computed as numpy does, in the values' float32)."""
    n = int(counts.sum())
    middle = _order_values(values, counts, [(n - 1) // 2, n // 2])
    return float(np.median(middle if n % 2 == 0 else middle[:1]))


def code_stats(plane: np.ndarray, table: np.ndarray) -> SignalStats:
    """signal_stats of table[plane] for an (H, W) plane of codes and a non-decreasing table
    (float32, every code's value, all finite): row maxima and the strided subsample's median
    and MAD from the codes."""
    H, W = plane.shape
    step = subsample_step(H, W)
    counts = _histogram(plane[::step, ::step], table.size)
    present = np.flatnonzero(counts)
    values, weights = table[present], counts[present]
    bg = _median(values, weights)
    noise = MAD_TO_SIGMA * _median(np.abs(values - bg), weights)
    row_max = table[plane.max(axis=1)]
    return SignalStats(bg, noise, row_max, np.zeros(H, dtype=np.int64), step)
