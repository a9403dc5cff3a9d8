"""Compression: the frame stored as JPEG or H.264 at a quality, through the real codec.

Stage (ISETCam): image processor, last (after the pixel response): what a dashcam or phone
writes. Physics: the stored values (the frame's units) are scaled to 8 bits with full_scale ->
255, written as 8-bit RGB and encoded: JPEG (OpenCV imencode at `quality`, libjpeg's YCbCr with
4:2:0 chroma: a red lamp lives mostly in Cr, stored at half resolution) or H.264 (PyAV libx264
at constant rate factor `crf`, yuv420p; the render face one intra frame per frame); decoded and
scaled back. Both quantise DCT coefficients of 8 x 8 (JPEG) or 4 x 4 / 16 x 16 (H.264) blocks,
which moves a small lamp's centroid by an amount that depends on where it sits in the block
grid: noise over many frames, deterministic in one.
Model side: the noise the codec adds, measured once per setting by storing lamps drawn here
(disks of the lamp's radius at random sub-pixel and block positions, the lamp colour (1, 0.02,
0.01)) as the header says the camera stored them (codec_noise, cached per process): through the
header's pixel response first (a dashcam's sRGB lifts a lamp's edge before the codec sees it:
the chroma's half resolution then widens a red lamp by +0.07 px^2 instead of +0.8 linear, and
the averaged codes decode 24 % dimmer through the convex inverse curve), then 8 bits, the codec,
and back to linear light. "h264" is a video file's codec, so its lamps are coded as one
recording (libx264's default preset: I, P and B frames, the lamp moving between frames; measured
on a dashcam-like MP4: P and B frames add ~10 % centroid and ~60 % flux noise over intra
frames); the render face codes each frame alone (one intra frame: frames are rendered one by
one) and says so, "h264i", which the model measures frame by frame. Measured: the centroid's sd
(px, per axis), the flux's relative sd and mean change, the size's sd and mean widening, the
pixels' rms error and a lamp interior's pixel spread (linear light), the ringing's reach.
pixel_stats gets the pixels' error added to the noise it predicts (tests/test_camera_limits.py
checks codec_noise against an independent Monte Carlo through the codec for JPEG,
tests/test_codec_video.py for an sRGB red lamp through libx264 with PyAV). Declared (the
header's codec, white_level = full_scale: declared()), the codec is taken by every reader, which
finds this effect by the codec's kind (header_codecs, effects.loading.codec_effect): detection
leaves its ringing out, the bound adds the centroid noise this package's detection measures
through it (estimate/codec.py), diagnose's floors add its noise and its model the widening and
interior spread (diagnose/codec.py).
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
_CLIP_STEP_PX = 2.0  # px, sd per axis of a calibration lamp's step between a clip's frames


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
    if codec == "h264":  # one intra frame
        options = {"crf": str(int(quality)), "preset": "ultrafast", "tune": "zerolatency"}
        return _h264_roundtrip([rgb8], options)[0]
    raise ValueError(f"compression: codec {codec!r}: expected 'jpeg' or 'h264'")


def roundtrip(rgb: np.ndarray, codec: str, quality: float, full_scale: float) -> np.ndarray:
    """A float frame (H, W, 3, stored units) stored through the codec: scaled so that
    full_scale is 255, rounded to 8 bits (clipped), encoded, decoded and scaled back."""
    out = encode_decode(to_codes(rgb, full_scale), codec, quality)
    return (out.astype(np.float32) * np.float32(full_scale / 255.0)).astype(np.float32)


def to_codes(rgb: np.ndarray, full_scale: float) -> np.ndarray:
    """Stored values (H, W, 3) -> the 8-bit codes the codec is given (full_scale -> 255)."""
    rgb8 = np.clip(np.round(np.asarray(rgb, np.float64) * (255.0 / full_scale)), 0, 255)
    return rgb8.astype(np.uint8)


def encode_decode_clip(clip8: list, codec: str, quality: float) -> list:
    """A list of (H, W, 3) uint8 RGB frames through the codec as one recording: H.264 as a
    video file is written (PyAV libx264 at its default preset, medium: I, P and B frames, each
    predicted from its neighbours by motion search), JPEG frame by frame. Returns the decoded
    frames in order."""
    if codec != "h264":
        return [encode_decode(f, codec, quality) for f in clip8]
    return _h264_roundtrip(clip8, {"crf": str(int(quality))})


def _h264_roundtrip(clip8: list, options: dict) -> list:
    """(H, W, 3) uint8 RGB frames -> one libx264 stream (yuv420p: even width and height; the
    encoder's options) -> the decoded frames. ValueError when not every frame comes back."""
    import av

    h, w = clip8[0].shape[:2]
    out = io.BytesIO()
    with av.open(out, "w", format="h264") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = options
        for f in clip8:
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), "rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    with av.open(io.BytesIO(out.getvalue()), "r", format="h264") as d:
        frames = [f.to_ndarray(format="rgb24") for f in d.decode(video=0)]
    if len(frames) != len(clip8):
        raise ValueError(f"compression: H.264 round trip of {len(clip8)} frames gave {len(frames)}")
    return frames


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


def calibration_lamps(
    codec: str, quality: float, radius_px: float, peak_fraction: float, response: str, clip: bool
):
    """_CAL_LAMPS lamps (disks of radius_px, the lamp colour, linear light at peak_fraction of
    the white level in the core) at random sub-pixel positions over a 16 px block period (seed
    0), each on a dark (_CAL_SIZE, _CAL_SIZE) frame, stored as the camera stores them: through
    the pixel response (frames.response.encode: a dashcam's sRGB lifts a lamp's edge before the
    codec sees it), 8 bits, the codec, decoded and made linear again. clip: the frames coded as
    one recording (encode_decode_clip: H.264's P and B frames), the lamp moving a random step
    (sd _CLIP_STEP_PX per axis, reflected into the block period) between frames, as a lamp
    moves between a video's frames; else each frame coded alone (one intra frame).
    Returns [(u0, v0, cover, before, after)]: centre (px), coverage, the linear red channel
    of the 8-bit frame before the codec and after it (fractions of the white level)."""
    rng = np.random.default_rng(0)
    phase = rng.uniform(0, 16, 2)
    lamps, lights = [], []
    for _ in range(_CAL_LAMPS):
        if clip:  # a random walk over the block period
            phase = np.abs(phase + rng.normal(0.0, _CLIP_STEP_PX, 2))
            phase = np.where(phase > 16.0, 32.0 - phase, phase)
        else:
            phase = rng.uniform(0, 16, 2)
        u0, v0 = _CAL_LO + phase
        cover = disk_image(_CAL_SIZE, u0, v0, radius_px)
        lamps.append((u0, v0, cover))
        lights.append(cover[..., None] * np.asarray(LAMP_RGB) * peak_fraction)
    stored = store_frames(lights, codec, quality, response, clip)
    return [(*lamp, b, a) for lamp, (b, a) in zip(lamps, stored)]


def store_frames(
    lights: list, codec: str, quality: float, response: str, clip: bool, full_scale: float = 1.0
) -> list:
    """Linear-light RGB frames (each (H, W, 3), stored units) stored as a camera stores them:
    through the pixel response at white level full_scale (frames.response.encode), 8 bits
    (full_scale -> 255), the codec (clip: as one recording, encode_decode_clip; else each frame
    alone) and back to linear light. Returns [(before, after)]: the red plane (float64, stored
    units) of the 8-bit frame before the codec and of the decoded one."""
    from frames.response import decode, encode

    codes = [to_codes(encode(x, response, full_scale), full_scale) for x in lights]
    if clip:
        coded = encode_decode_clip(codes, codec, quality)
    else:
        coded = [encode_decode(c, codec, quality) for c in codes]
    scale = full_scale / 255.0
    return [
        tuple(
            decode(img[..., 0] * scale, response, full_scale).astype(np.float64) for img in (c, g)
        )
        for c, g in zip(codes, coded)
    ]


@functools.lru_cache(maxsize=64)
def codec_noise(
    codec: str,
    quality: float,
    radius_px: float,
    peak_fraction: float,
    response: str = "linear",
    clip: bool = False,
) -> dict:
    """The noise the codec adds to one lamp of radius_px whose core is peak_fraction of the
    white level in linear light, stored through `response` (frames.header.PIXEL_RESPONSES):
    the lamps of calibration_lamps (clip: coded as one recording), each lamp's moments after
    the codec compared with the same lamp's before it, both over the lamp's extent + _GROW_PX,
    in linear light (as detection and diagnose measure it).
    {"centroid_sd_px": per-axis sd (u and v pooled), "centroid_bias_px": (u, v) mean shifts,
    "flux_rel_sd", "flux_bias": the flux's mean relative change, "size_sd_px": sd of the
    change of sqrt(second moment) per axis, "m2_change_px2": the second moment's mean change
    per axis (linear response: the codec widens a lamp, chroma at half resolution, ringing in
    the box; sRGB: the edge lifted before the codec, so far less), "pixel_rms": rms error of the
    lamp's pixels in units of the white level, "ringing_fraction": the brightest pixel the codec
    lights outside the lamp (more than 1.5 px beyond its edge) over the lamp's peak, largest over
    the lamps (JPEG q 75: 0.21), "ringing_reach_px": how far from the lamp's centre (Chebyshev,
    px) the codec lights pixels above 2 % of its peak (8 x 8 / 16 x 16 blocks: ~17 px), "n"}."""
    du, dv, df, dp, ds, dm2, ring, reach = [], [], [], [], [], [], [0.0], [0.0]
    pair_d = []  # the codec's error's differences of horizontal neighbours in lamp interiors
    yy, xx = np.mgrid[:_CAL_SIZE, :_CAL_SIZE] + 0.5  # pixel centres, px
    cal = calibration_lamps(codec, quality, radius_px, peak_fraction, response, clip)
    for u0, v0, cover, ref, red in cal:
        m = int(np.ceil(radius_px)) + _GROW_PX
        box = (int(v0) - m, int(v0) + m + 1, int(u0) - m, int(u0) + m + 1)
        u1, v1, f1 = _moments(ref, box)
        u2, v2, f2 = _moments(red, box)
        du.append(u2 - u1)
        dv.append(v2 - v1)
        df.append(f2 / f1 - 1.0)
        size_out = np.sqrt(_second_moments(red, box, u2, v2, f2))
        m2_in = np.array(_second_moments(ref, box, u1, v1, f1))
        ds.extend(size_out - np.sqrt(m2_in))
        dm2.extend(size_out**2 - m2_in)
        lit = cover > 0
        dp.append(np.mean((red[lit] - ref[lit]) ** 2))
        # diagnose.measure.photon_transfer's flat interior (r - 0.75 px) and pair spread
        inner = np.hypot(xx - u0, yy - v0) < radius_px - 0.75
        err = red - ref
        both = inner[:, 1:] & inner[:, :-1]
        pair_d.extend((err[:, 1:] - err[:, :-1])[both])
        top = float(ref.max())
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
        "flux_bias": float(np.mean(df)),
        "size_sd_px": float(np.std(ds)),
        "m2_change_px2": float(np.mean(dm2)),
        "pixel_rms": float(np.sqrt(np.mean(dp))),
        # a lamp interior's pixel-to-pixel spread the codec adds (sqrt(mean d^2 / 2) of
        # horizontal neighbours, diagnose's photon-transfer measure) over the core's level;
        # nan for a lamp without an interior (radius < ~1.3 px)
        "interior_sd_rel": (
            float(np.sqrt(np.mean(np.square(pair_d)) / 2) / peak_fraction)
            if pair_d and peak_fraction > 0
            else float("nan")
        ),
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
        Param("codec", 0.0, "1", 0.0, 1.0, "0: JPEG (OpenCV), 1: H.264 (PyAV libx264)"),
        Param("quality", 75.0, "1", 1.0, 100.0, "JPEG quality (1-100) or H.264 crf (0-51)"),
        Param("full_scale", 1.25, "W m^-2 sr^-1", 1e-6, 1e6, "stored value written as 255"),
        Param("declared", 1.0, "1", 0.0, 1.0, "1: the header says the codec (its codec attribute)"),
        # H.264 only: rendered frames are made one by one, so the render face codes each alone
        Param("intra", 1.0, "1", 0.0, 1.0, "H.264: 1 every frame intra (h264i), 0 I/P/B (h264)"),
    )
    fittable = False  # the codec's setting is the file's, not a residual's: declared, not fitted
    # The header codec kinds (frames.header.CODECS) this effect models: a reader of the header
    # finds it through effects.loading.codec_effect, by kind, not by name.
    header_codecs = ("jpeg", "h264", "h264i")

    @property
    def codec(self) -> str:
        return "h264" if self["codec"] >= 0.5 else "jpeg"

    @property
    def header_value(self) -> str:
        """The frame header's codec (frames.header.CODECS): "jpeg:75", "h264i:23" (intra
        frames), "h264:18" (a video's I, P and B frames)."""
        kind = self.codec + ("i" if self.codec == "h264" and self["intra"] >= 0.5 else "")
        return f"{kind}:{self['quality']:g}"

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

    # The pixel response the frames were stored with before the codec (the header's
    # pixel_response, frames.header.PIXEL_RESPONSES): for_header sets it.
    response = "linear"

    @classmethod
    def for_header(cls, codec: str, full_scale: float, response: str = "linear") -> "Compression":
        """The effect a frame header declares: its codec ("jpeg:75", "h264:18",
        frames.header.codec_setting), full scale (the white level, stored units) and pixel
        response."""
        from frames.header import codec_setting

        name, quality = codec_setting(codec)
        h264 = name.startswith("h264")
        c = cls(
            codec=float(h264), quality=quality, full_scale=full_scale, intra=float(name == "h264i")
        )
        c.response = response
        return c

    @property
    def clip(self) -> bool:
        """Whether the codec's noise is measured on a recording rather than frame by frame:
        a video file's H.264 ("h264": P and B frames predicted from their neighbours, measured
        noisier than intra frames on a moving lamp), not intra H.264 ("h264i") or JPEG."""
        return self.codec == "h264" and self["intra"] < 0.5

    lamp_rgb = LAMP_RGB  # the colour its calibration lamps are drawn in

    def store(self, lights: list) -> list:
        """store_frames with this effect's codec, quality, response and full scale: a list of
        linear-light frames -> [(before, after)] red planes, linear light (stored units)."""
        return store_frames(
            lights, self.codec, self["quality"], self.response, self.clip, self["full_scale"]
        )

    def noise(self, radius_px: float, peak: float) -> dict:
        """codec_noise for lamps of radius_px whose core is `peak` in linear light (the frame's
        units), stored through this effect's response, in the frame's units (centroids px,
        pixel_rms linear light)."""
        pf = float(np.clip(peak / self["full_scale"], 0.0, 1.0))
        n = codec_noise(
            self.codec,
            self["quality"],
            round(float(radius_px), 2),
            round(pf, 3),
            self.response,
            self.clip,
        )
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
