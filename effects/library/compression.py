"""Compression: the frame stored as JPEG or H.264 at a quality, through the real codec.

Stage (ISETCam): image processor, last (after the pixel response): what a dashcam or phone
writes. Physics: the stored values (the frame's units) are scaled to 8 bits with full_scale
-> 255, written as 8-bit RGB and encoded: JPEG (OpenCV imencode at `quality`, libjpeg's
YCbCr with 4:2:0 chroma: a red lamp lives mostly in Cr, stored at half resolution) or H.264
(PyAV libx264, one intra frame per encode at constant rate factor `crf`, yuv420p); decoded and
scaled back. Both quantise DCT coefficients of 8 x 8 (JPEG) or 4 x 4 / 16 x 16 (H.264) blocks,
which moves a small lamp's centroid by an amount that depends on where it sits in the block
grid: noise over many frames, deterministic in one.
Model side: the noise the codec adds, measured once per setting by encoding lamps rendered
here (disks of the lamp's radius at random sub-pixel and block positions, the lamp colour
(1, 0.02, 0.01)) through the same codec (codec_noise, cached per process): the centroid's
sd (px, per axis), the flux's relative sd, the size's sd and mean widening, the pixels' rms
error (stored units) and the ringing's reach. pixel_stats gets the pixels' error added to the
noise it predicts (tests/test_camera_limits.py checks codec_noise against an independent Monte
Carlo through the codec). Declared (the header's codec, white_level = full_scale: declared()),
the codec is taken by every reader: detection leaves its ringing out, the bound adds the
centroid noise this package's detection measures through it (estimate/codec.py), diagnose's
floors add its noise and its model the widening (diagnose/codec.py).
Default magnitude: JPEG quality 75 (libjpeg's and OpenCV's default is 95, phone cameras 80-95,
dashcams 70-85 to save space); H.264 crf 23 (libx264's default).
"""

from __future__ import annotations

import functools
import io

import numpy as np

import frames.av_fork  # noqa: F401 (forked workers must not reuse PyAV's converter)
from effects.base import Effect, Param, register

LAMP_RGB = (1.0, 0.02, 0.01)  # the tail lamps' colour (scenes.config LampsConfig.radiance_rgb)
_CAL_LAMPS = 96  # lamps per calibration setting
_CAL_SIZE = 64  # px, square calibration image (ringing reaches ~17 px from a lamp's centre)
_CAL_LO = 24.0  # px, the lamps' centres lie in [_CAL_LO, _CAL_LO + 16) on both axes
_GROW_PX = 2  # px measured around the lamp's extent (estimate.detect's grow_px)


def encode_decode(rgb8: np.ndarray, codec: str, quality: float) -> np.ndarray:
    """(H, W, 3) uint8 RGB through the codec and back: "jpeg" (OpenCV, quality 1-100) or
    "h264" (PyAV libx264 intra frame, crf 0-51, yuv420p: even width and height). Raises
    ValueError for another codec or an encoder that fails."""
    if codec == "jpeg":
        import cv2

        ok, buf = cv2.imencode(".jpg", rgb8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise ValueError(f"compression: OpenCV could not encode a JPEG at quality {quality}")
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
    if codec == "h264":
        import av

        h, w = rgb8.shape[:2]
        out = io.BytesIO()
        with av.open(out, "w", format="h264") as c:
            s = c.add_stream("libx264", rate=30)
            s.width, s.height, s.pix_fmt = w, h, "yuv420p"
            s.options = {"crf": str(int(quality)), "preset": "ultrafast", "tune": "zerolatency"}
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb8), "rgb24")):
                c.mux(p)
            for p in s.encode():
                c.mux(p)
        with av.open(io.BytesIO(out.getvalue()), "r", format="h264") as d:
            frames = [f.to_ndarray(format="rgb24") for f in d.decode(video=0)]
        if len(frames) != 1:
            raise ValueError(f"compression: H.264 round trip gave {len(frames)} frames, not 1")
        return frames[0]
    raise ValueError(f"compression: codec {codec!r}: expected 'jpeg' or 'h264'")


def roundtrip(rgb: np.ndarray, codec: str, quality: float, full_scale: float) -> np.ndarray:
    """A float frame (H, W, 3, stored units) stored through the codec: scaled so that
    full_scale is 255, rounded to 8 bits (clipped), encoded, decoded and scaled back."""
    rgb8 = np.clip(np.round(np.asarray(rgb, np.float64) * (255.0 / full_scale)), 0, 255)
    out = encode_decode(rgb8.astype(np.uint8), codec, quality)
    return (out.astype(np.float32) * np.float32(full_scale / 255.0)).astype(np.float32)


def disk_image(size: int, u0: float, v0: float, radius_px: float, sub: int = 8) -> np.ndarray:
    """(size, size) coverage of each pixel by the disk (centre u0, v0 px, image frame: pixel
    (i, j) is [j, j+1] x [i, i+1]), sub x sub samples per pixel."""
    s = (np.arange(sub) + 0.5) / sub
    x = (np.arange(size)[:, None] + s[None, :]).ravel()  # (size * sub,)
    inside = ((x[None, :] - u0) ** 2 + (x[:, None] - v0) ** 2) <= radius_px**2
    return inside.reshape(size, sub, size, sub).mean(axis=(1, 3))


def _moments(sig: np.ndarray, box: tuple) -> tuple[float, float, float]:
    """(u, v, flux) of the first moments of a background-free image over box (i0, i1, j0, j1),
    px (pixel centres j + 0.5): as detection measures a lamp, its pixels grown by a margin
    (estimate.detect's grow_px), not the whole frame's ringing."""
    i0, i1, j0, j1 = box
    w = sig[i0:i1, j0:j1]
    f = float(w.sum())
    u = float((w.sum(axis=0) * (np.arange(j0, j1) + 0.5)).sum() / f)
    return u, float((w.sum(axis=1) * (np.arange(i0, i1) + 0.5)).sum() / f), f


def _second_moments(sig, box, u, v, f) -> tuple[float, float]:
    """Per-axis second central moments (px^2) of sig over box about (u, v), flux f."""
    i0, i1, j0, j1 = box
    w = sig[i0:i1, j0:j1]
    cu, cv = np.arange(j0, j1) + 0.5 - u, np.arange(i0, i1) + 0.5 - v
    return float((w.sum(axis=0) * cu**2).sum() / f), float((w.sum(axis=1) * cv**2).sum() / f)


@functools.lru_cache(maxsize=64)
def codec_noise(codec: str, quality: float, radius_px: float, peak_fraction: float) -> dict:
    """The noise the codec adds to one lamp of radius_px whose core stores at peak_fraction of
    full scale: _CAL_LAMPS lamps at random sub-pixel positions over a 16 px block period (seed
    0: the same numbers every run), each encoded alone on a dark frame, its moments compared
    with the same lamp's before the codec, both over the lamp's extent + _GROW_PX.
    {"centroid_sd_px": per-axis sd (u and v pooled), "centroid_bias_px": (u, v) mean shifts,
    "flux_rel_sd", "size_sd_px": sd of the change of sqrt(second moment) per axis,
    "m2_change_px2": the second moment's mean change per axis (the codec widens a lamp: chroma
    at half resolution, ringing in the box), "pixel_rms": rms error of the lamp's pixels in
    units of full scale, "ringing_fraction": the brightest pixel the codec lights outside the
    lamp (more than 1.5 px beyond its edge) over the lamp's peak, largest over the lamps (JPEG
    q 75: 0.21), "ringing_reach_px": how far from the lamp's centre (Chebyshev, px) the codec
    lights pixels above 2 % of its peak (8 x 8 / 16 x 16 blocks: ~17 px), "n"}."""
    rng = np.random.default_rng(0)
    du, dv, df, dp, ds, dm2, ring, reach = [], [], [], [], [], [], [0.0], [0.0]
    yy, xx = np.mgrid[:_CAL_SIZE, :_CAL_SIZE] + 0.5  # pixel centres, px
    for _ in range(_CAL_LAMPS):
        u0, v0 = _CAL_LO + rng.uniform(0, 16), _CAL_LO + rng.uniform(0, 16)
        cover = disk_image(_CAL_SIZE, u0, v0, radius_px)
        rgb = cover[..., None] * np.asarray(LAMP_RGB) * peak_fraction
        out = roundtrip(rgb, codec, quality, 1.0)
        ref = np.clip(np.round(rgb * 255.0), 0, 255) / 255.0  # the 8-bit frame before the codec
        m = int(np.ceil(radius_px)) + _GROW_PX
        box = (int(v0) - m, int(v0) + m + 1, int(u0) - m, int(u0) + m + 1)
        red = out[..., 0].astype(np.float64)
        u1, v1, f1 = _moments(ref[..., 0], box)
        u2, v2, f2 = _moments(red, box)
        du.append(u2 - u1)
        dv.append(v2 - v1)
        df.append(f2 / f1 - 1.0)
        size_out = np.sqrt(_second_moments(red, box, u2, v2, f2))
        m2_in = np.array(_second_moments(ref[..., 0], box, u1, v1, f1))
        ds.extend(size_out - np.sqrt(m2_in))
        dm2.extend(size_out**2 - m2_in)
        lit = cover > 0
        dp.append(np.mean((red[lit] - ref[..., 0][lit]) ** 2))
        top = float(ref[..., 0].max())
        outside = np.hypot(xx - u0, yy - v0) > radius_px + 1.5
        if top > 0 and outside.any():
            ring.append(float(red[outside].max()) / top)
            lit_far = outside & (red > 0.02 * top)
            cheb = np.maximum(np.abs(xx - u0), np.abs(yy - v0))
            reach.append(float(cheb[lit_far].max()) if lit_far.any() else 0.0)
    du, dv = np.array(du), np.array(dv)
    return {
        "centroid_sd_px": float(np.sqrt(0.5 * (du.var() + dv.var()))),
        "centroid_bias_px": (float(du.mean()), float(dv.mean())),
        "flux_rel_sd": float(np.std(df)),
        "size_sd_px": float(np.std(ds)),
        "m2_change_px2": float(np.mean(dm2)),
        "pixel_rms": float(np.sqrt(np.mean(dp))),
        "ringing_fraction": max(ring),
        "ringing_reach_px": max(reach),
        "n": _CAL_LAMPS,
    }


@register
class Compression(Effect):
    name = "compression"
    summary = "frames stored as 8-bit JPEG (quality) or H.264 (crf), through the real codec"
    source = "JPEG q 75 (dashcams 70-85), H.264 crf 23 (libx264's default)"
    params = (
        Param("codec", 0.0, "1", 0.0, 1.0, "0: JPEG (OpenCV), 1: H.264 intra (PyAV libx264)"),
        Param("quality", 75.0, "1", 1.0, 100.0, "JPEG quality (1-100) or H.264 crf (0-51)"),
        Param("full_scale", 1.25, "W m^-2 sr^-1", 1e-6, 1e6, "stored value written as 255"),
        Param("declared", 1.0, "1", 0.0, 1.0, "1: the header says the codec (its codec attribute)"),
    )
    fittable = False  # the codec's setting is the file's, not a residual's: declared, not fitted

    @property
    def codec(self) -> str:
        return "h264" if self["codec"] >= 0.5 else "jpeg"

    @property
    def header_value(self) -> str:
        """The frame header's codec (frames.header.CODECS): "jpeg:75", "h264:23"."""
        return f"{self.codec}:{self['quality']:g}"

    def image(self, rgb, meta, rng):
        return roundtrip(rgb, self.codec, self["quality"], self["full_scale"])

    def declared(self, meta_kwargs: dict) -> dict:
        """The header's codec and white level (the 8-bit file's 255; or a lower one
        already declared, as saturation does)."""
        if self["declared"] < 0.5:
            return meta_kwargs
        w = float(meta_kwargs.get("white_level", np.nan))
        fs = self["full_scale"]
        return {
            **meta_kwargs,
            "codec": self.header_value,
            "white_level": min(w, fs) if w == w else fs,
        }

    def noise(self, radius_px: float, peak: float) -> dict:
        """codec_noise for lamps of radius_px whose core stores `peak` (the frame's units),
        in the frame's units (centroids px, pixel_rms stored units)."""
        pf = float(np.clip(peak / self["full_scale"], 0.0, 1.0))
        n = codec_noise(self.codec, self["quality"], round(float(radius_px), 2), round(pf, 3))
        return {**n, "pixel_rms": n["pixel_rms"] * self["full_scale"]}

    def model(self, fm) -> None:
        inner = fm.pixel_stats
        if inner is None:  # a noise-free model: no spread to add the codec's to
            return
        # The lamps' size and level from the observations (median over frames).
        m2 = float(np.median(np.asarray(fm.obs.m2, float)))  # (N, lamp, axis) px^2
        radius = 2.0 * np.sqrt(max(m2 - 1.0 / 12.0, 0.04))
        rms = self.noise(radius, 0.8 * self["full_scale"])["pixel_rms"]

        def stats(level, exposure_s):
            m, s = inner(level, exposure_s)
            return m, np.sqrt(s**2 + rms**2)

        fm.pixel_stats = stats
