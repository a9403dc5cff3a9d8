"""A frame for the eye: linear radiance (W m^-2 sr^-1, docs/dataset-layout.md) mapped to display
sRGB, and PNGs written atomically. The log map shows three decades below the brightest pixel
without clipping (tail lamps stay red instead of white); ``v2v show`` (v2v/preview.py) draws its
annotated previews and contact sheets with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .atomic import atomic_path

DECADES = 3.0  # the log map shows this many decades below its white point


def tone_map(rgb: np.ndarray, white: float | None = None) -> np.ndarray:
    """Linear radiance (H, W, 3) -> display sRGB uint8 (H, W, 3), RGB order.

    y = log(1 + x / s) / log(1 + white / s) with s = white / 10^DECADES, the same for the three
    channels (hues kept), white = the brightest finite value unless given. Non-finite pixels
    show as magenta so that they are seen, not hidden.
    """
    x = np.asarray(rgb, dtype=np.float64)
    finite = np.isfinite(x).all(axis=-1)
    if white is None:
        white = float(x[finite].max()) if finite.any() else 1.0
    white = white if white > 0 else 1.0
    s = white / 10.0**DECADES
    y = np.log1p(
        np.clip(np.nan_to_num(x, nan=0.0, posinf=white, neginf=0.0), 0, None) / s
    ) / math.log1p(white / s)
    out = np.round(255 * np.clip(y, 0, 1)).astype(np.uint8)
    out[~finite] = (255, 0, 255)
    return out


def write_png(out: Path, img: np.ndarray) -> None:
    """Encode a BGR uint8 image as PNG and write it atomically (frames.atomic)."""
    import cv2

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{out}: PNG encoding failed")
    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(data.tobytes())
