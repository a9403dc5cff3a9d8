"""A declared H.264 video's noise on a red lamp (issues 24/25): the codec model
(effects.library.compression.codec_noise) against a Monte Carlo written here, which encodes a
moving red lamp through the pixel response and libx264 with PyAV directly (one recording: I, P
and B frames), decodes it and measures the lamp's moments in linear light. The lamp is drawn from
the disk's exact pixel areas (estimate.lamp_model's closed form, not the effect's supersampling)
and the sRGB curve is IEC 61966-2-1's, written here."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

SIZE = 64  # px, square frame
RADIUS_PX = 2.5
LEVEL = 0.6  # the lamp core's linear light, fraction of the white level
LAMP_RGB = np.array([1.0, 0.02, 0.01])  # a red tail lamp (scenes.config's default colour)


def _exact_disk(u0, v0, r):
    from estimate.lamp_model import ellipse_box_area

    e = np.arange(SIZE + 1.0)[None]
    return ellipse_box_area(np.array([u0]), np.array([v0]), np.array([r]), np.array([r]), e, e)[0]


def _srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _srgb_inverse(y):
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4))


def _through_pyav(codes: list) -> list:
    """uint8 RGB frames -> one libx264 stream (crf 18, its default preset) -> decoded."""
    import av

    buf = io.BytesIO()
    with av.open(buf, "w", format="h264") as out:
        s = out.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt, s.options = SIZE, SIZE, "yuv420p", {"crf": "18"}
        for c in codes:
            for p in s.encode(av.VideoFrame.from_ndarray(c, format="rgb24")):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    with av.open(io.BytesIO(buf.getvalue()), "r", format="h264") as d:
        return [f.to_ndarray(format="rgb24") for f in d.decode(video=0)]


def _monte_carlo(response: str, n: int = 80) -> dict:
    """The lamp walking (steps of 1.5 px sd) over a 16 px macroblock period, coded as one
    video: the moments' changes (linear light, a box of the lamp's extent + 2 px)."""
    rng = np.random.default_rng(7)
    pos = 24 + np.abs((np.cumsum(rng.normal(0, 1.5, (n, 2)), 0) + 8) % 32 - 16)
    curve, inverse = (_srgb, _srgb_inverse) if response == "srgb" else ((lambda x: x),) * 2
    lights = [_exact_disk(u, v, RADIUS_PX)[..., None] * LAMP_RGB * LEVEL for u, v in pos]
    codes = [np.round(255 * curve(x)).clip(0, 255).astype(np.uint8) for x in lights]
    decoded = _through_pyav(codes)
    du, df, dm2 = [], [], []
    m = math.ceil(RADIUS_PX) + 2
    for (u, v), before, after in zip(pos, codes, decoded):
        i0, j0 = int(v) - m, int(u) - m
        mom = []
        for img in (before, after):
            w = inverse(img[i0 : i0 + 2 * m + 1, j0 : j0 + 2 * m + 1, 0] / 255.0)
            cu, cv = np.arange(j0, j0 + 2 * m + 1) + 0.5, np.arange(i0, i0 + 2 * m + 1) + 0.5
            f = w.sum()
            mu, mv = (w.sum(0) * cu).sum() / f, (w.sum(1) * cv).sum() / f
            m2 = ((w.sum(0) * (cu - mu) ** 2).sum() / f, (w.sum(1) * (cv - mv) ** 2).sum() / f)
            mom.append((mu, mv, f, *m2))
        (u1, v1, f1, a1, b1), (u2, v2, f2, a2, b2) = mom
        du.append((u2 - u1, v2 - v1))
        df.append(f2 / f1 - 1)
        dm2 += [a2 - a1, b2 - b1]
    du = np.array(du)
    return {
        "centroid_sd_px": float(np.sqrt(du.var(0).mean())),
        "flux_bias": float(np.mean(df)),
        "flux_rel_sd": float(np.std(df)),
        "m2_change_px2": float(np.mean(dm2)),
    }


@pytest.mark.parametrize("response", ["srgb", "linear"])
def test_the_video_model_matches_a_red_lamp_coded_with_pyav_here(response):
    # Measured here: sRGB lifts the lamp's edge before the codec, so the chroma's half
    # resolution (a red lamp lives in Cr) widens it little (m2 +0.07 px^2 against +0.83
    # linear), but the averaged codes decode dimmer through the convex inverse curve (flux
    # -24 % against -1 %); the centroid moves 0.075 px (sRGB) and 0.069 px (linear).
    from effects.library.compression import codec_noise

    mc = _monte_carlo(response)
    model = codec_noise("h264", 18.0, RADIUS_PX, LEVEL, response, True)
    assert model["centroid_sd_px"] == pytest.approx(mc["centroid_sd_px"], rel=0.35)
    assert model["m2_change_px2"] == pytest.approx(mc["m2_change_px2"], rel=0.35, abs=0.03)
    assert model["flux_bias"] == pytest.approx(mc["flux_bias"], abs=0.05)
    assert model["flux_rel_sd"] == pytest.approx(mc["flux_rel_sd"], rel=0.6, abs=0.01)
    if response == "srgb":
        assert mc["m2_change_px2"] < 0.15 and mc["flux_bias"] < -0.1
    else:
        assert mc["m2_change_px2"] > 0.3 and abs(mc["flux_bias"]) < 0.08


def test_a_header_codec_finds_its_effect_by_kind():
    # estimate/ and diagnose/ name no effect: the registry's effect whose header_codecs lists
    # the kind, as the header says it (a video's I/P/B frames, intra frames, JPEG).
    from effects.loading import codec_effect

    assert codec_effect("", 1.0) is None
    video, intra = codec_effect("h264:18", 1.6, "srgb"), codec_effect("h264i:23", 1.25)
    assert (video.name, video.header_value, video.clip, video.response) == (
        "compression", "h264:18", True, "srgb",
    )  # fmt: skip
    assert (intra.header_value, intra.clip, intra["full_scale"]) == ("h264i:23", False, 1.25)
    assert codec_effect("jpeg:75", 1.0).header_value == "jpeg:75"
    with pytest.raises(ValueError, match="expected '' or jpeg:Q"):
        codec_effect("h265:20", 1.0)
