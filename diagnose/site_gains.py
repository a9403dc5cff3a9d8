"""A colour mosaic's site gains as the frames show them (diagnose.data's re-measurement under a
pixel format a model believes: effects/library/color_filter_array.py, FrameModel.pixels).

Gains (R, G, B) are the lamps' response at each colour's sites relative to their own colour's
(frames.response.estimate_site_gains), dimensionless; measured over a recording's frames, not per
frame (the lamps' spectrum and the filters are the same in every frame).
"""

from __future__ import annotations

import numpy as np

from frames.errors import DatasetError
from frames.exr import read_signal
from frames.response import estimate_site_gains, linear_signal, pixel_format
from frames.sensor import saturation_threshold


def site_gains_of(paths, pixels: dict) -> tuple:
    """A mosaic's site gains (R, G, B) over a recording's frames: the median of each frame's
    (frames.response.estimate_site_gains, a frame's own scatter ~15 % at 2-4 px lamps), the
    stored values read under `pixels` (PixelFormat fields) over the header's; the lamps'
    spectrum and the filters are the same in every frame. (1, 1, 1) where no frame reads.
    Frames whose stored values reach the declared white level count only where every frame
    does: their gains are measured against a clipped colour (a red lamp at 2 x the well reads
    G 0.19, B 0.057 for 0.1, 0.03: right against each other, not against R), and a recording
    of both would read its unclipped lamps' flux 1.9 x off the clipped ones' per-site fit."""
    per_frame, clipped = [], []
    for path in paths:
        try:
            meta, signal = read_signal(path)
        except DatasetError:
            continue
        fmt = pixel_format(meta, **{**pixels, "cfa_pattern": "none"})
        linear = linear_signal(signal, fmt)
        per_frame.append(
            estimate_site_gains(linear, pixels["cfa_pattern"], pixels.get("lamp_colour", ""))
        )
        level = saturation_threshold(meta.white_level)
        clipped.append(level is not None and bool(np.nanmax(signal) >= level))
    if not per_frame:
        return (1.0, 1.0, 1.0)
    gains, clipped = np.array(per_frame), np.array(clipped)
    if clipped.any() and not clipped.all():
        gains = gains[~clipped]
    return tuple(float(g) for g in np.median(gains, axis=0))


# A mosaic's pixel-format fields (FrameModel.pixels, effects/library/color_filter_array.py).
MOSAIC_FIELDS = ("cfa_pattern", "site_gains", "lamp_colour")
# Site gains (R, G, B) all within this ratio of the largest: the frames show no mosaic (a red
# LED on an RGGB sensor reads G ~ 0.1, B ~ 0.03 of R; a grey sensor read as a mosaic ~ 1, 1, 1).
INVISIBLE_MOSAIC_RATIO = 0.7


def invisible_mosaic(pixels: dict) -> bool:
    """Whether `pixels` reads the frames as a mosaic whose sites the frames show responding
    alike (site gains within INVISIBLE_MOSAIC_RATIO): its image is the grey one up to a scale,
    so it is measured as the declared pixels. Measured per site, a grey frame's lamps were
    fitted where the declared ones took moments: a colour_filter_array candidate then changed
    the measurements, not the model, and came out significant on grey frames (dBIC 178 after
    the walk-through's clock offset)."""
    gains = pixels.get("site_gains")
    if pixels.get("cfa_pattern", "none") == "none" or gains is None:
        return False
    return min(gains) >= INVISIBLE_MOSAIC_RATIO * max(gains)


def pixels_to_read(pixels: dict, paths) -> dict:
    """The pixel format frames at `paths` are read under when a model believes `pixels`: a
    mosaic's site gains measured where it has none (with_site_gains), and a mosaic the frames
    show no sign of (invisible_mosaic) left out; {} where that leaves the declared pixels."""
    pixels = with_site_gains(pixels, paths)
    if invisible_mosaic(pixels):
        pixels = {k: v for k, v in pixels.items() if k not in MOSAIC_FIELDS}
    return pixels


def with_site_gains(pixels: dict, paths) -> dict:
    """pixels with a mosaic's site gains measured over the frames at paths where it has none
    (site_gains_of: the lamps' spectrum and filters are the same in every
    frame, a frame's own measure scatters ~15 %)."""
    if pixels.get("cfa_pattern", "none") != "none" and pixels.get("site_gains") is None:
        return {**pixels, "site_gains": site_gains_of(paths, pixels)}
    return pixels
