"""The pixel chain: a tone curve (pixel_response) and a colour mosaic (color_filter_array).

Closed forms re-derived here: the IEC 61966-2-1 sRGB curve and its 8-bit quantisation, a power
law, a Bayer mosaic made by hand from a linear frame with numpy. Rendered (small preset, sensor
noise on, slow): a recording stored as 8-bit sRGB or as a raw RGGB mosaic, each declared (the
estimator linearises it: the error as clean) and hidden (imported as linear grey: diagnose
ranks the right effect first, the curve's slope at mid-level within 20 %, the pattern right,
the error after within 1.5 x clean); `v2v evaluate` on the declared mosaic, its lamps fitted
site by site (tests/test_mosaic_fit.py has that fit's closed-form checks).
"""

import math

import numpy as np
import pytest

from frames.header import FrameMeta
from frames.response import (
    PixelFormat,
    encode,
    equalise,
    estimate_site_gains,
    linear_signal,
    linearize,
    slope_at_mid_level,
)


def srgb_closed_form(x):
    """IEC 61966-2-1, written out again: 12.92 x up to 0.0031308, else 1.055 x^(1/2.4) - 0.055."""
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_inverse(v):
    """The closed form's inverse: v / 12.92 up to 0.04045, else ((v + 0.055) / 1.055)^2.4."""
    v = np.clip(v, 0, 1)
    return np.where(v <= 12.92 * 0.0031308, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def meta(**kw):
    base = dict(
        frame_id="f",
        t_frame_s=0.0,
        width_px=8,
        height_px=6,
        fx_px=100.0,
        fy_px=100.0,
        cx_px=4.0,
        cy_px=3.0,
        shutter_mode="rolling",
        readout_s=0.01,
        line_time_s=0.01 / 6,
        line_time_convention="T/H",
        readout_direction="top_to_bottom",
        timestamp_ref="first_row_start",
        exposure_s=0.001,
    )
    return FrameMeta(**{**base, **kw})


def lamp_frame(H=24, W=32, u=13.3, v=11.6, sigma=1.6, peak=0.9):
    """A linear grey frame: one Gaussian lamp of std sigma px at (u, v) px (pixel centres at
    j + 0.5, i + 0.5), on a black background."""
    vv, uu = np.mgrid[0:H, 0:W] + 0.5
    return (peak * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma**2))).astype(np.float32)


def disk_frame(H=24, W=64, centres=((20.3, 11.6), (43.8, 11.7)), r=1.7, level=0.9):
    """A linear grey frame of sharp lamp disks of radius r px: each pixel's covered area
    (16 x 16 sub-samples) times level."""
    s = (np.arange(16) + 0.5) / 16
    vv = (np.arange(H)[:, None] + s[None, :]).reshape(-1)
    uu = (np.arange(W)[:, None] + s[None, :]).reshape(-1)
    hit = np.zeros((vv.size, uu.size))
    for u, v in centres:
        hit += ((uu[None, :] - u) ** 2 + (vv[:, None] - v) ** 2) <= r * r
    return (level * hit.reshape(H, 16, W, 16).mean(axis=(1, 3))).astype(np.float32)


def test_srgb_8_bit_encoding_is_the_iec_curve_quantised():
    white = 1.25
    light = np.linspace(0.0, white, 4001)
    want = np.round(srgb_closed_form(light / white) * 255) / 255 * white
    np.testing.assert_allclose(encode(light, "srgb", white, 8), want, rtol=0, atol=2e-7)
    # a 2.2 power law, unquantised
    np.testing.assert_allclose(
        encode(light, "gamma:2.2", white), white * (light / white) ** (1 / 2.2), rtol=1e-6
    )


def test_srgb_frame_linearised_equals_the_linear_frame_within_quantisation():
    white = 1.25
    light = lamp_frame(peak=1.2)
    stored = encode(light, "srgb", white, 8)
    back = linearize(stored, meta(pixel_response="srgb", white_level=white))
    # within the light that half an 8-bit code step either side of the pixel's code stands for
    c, d = srgb_closed_form(light / white), 0.5 / 255
    bound = white * np.maximum(
        np.abs(srgb_inverse(c + d) - light / white), np.abs(srgb_inverse(c - d) - light / white)
    )
    assert np.all(np.abs(back - light) <= bound * 1.001 + 1e-7)
    assert np.abs(back - light).max() > 0  # (quantised: not the identity)
    # a linear grey frame is handed back untouched (no copy, same bytes)
    assert linearize(light, meta()) is light


def test_slope_at_mid_level_closed_forms():
    x = ((0.5 + 0.055) / 1.055) ** 2.4
    assert slope_at_mid_level("srgb") == pytest.approx(1.055 / 2.4 * x ** (1 / 2.4 - 1), rel=1e-6)
    assert slope_at_mid_level("gamma:2.2") == pytest.approx(2 ** (2.2 - 1) / 2.2, rel=1e-6)
    assert slope_at_mid_level("linear") == 1.0


def hand_mosaic(light, pattern, gains):
    """The mosaic by hand: pixel (i, j) gets the gain of colour pattern[2 (i % 2) + (j % 2)]."""
    g = dict(zip("RGB", gains))
    out = np.empty_like(light)
    for a in range(2):
        for b in range(2):
            out[a::2, b::2] = light[a::2, b::2] * g[pattern[2 * a + b]]
    return out


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_mosaic_render_face_and_its_inverse(pattern):
    from effects.library.color_filter_array import ColorFilterArray

    light = lamp_frame()
    gains = (1.0, 0.1, 0.03)
    code = 1 + ["RGGB", "BGGR", "GRBG", "GBRG"].index(pattern)
    rgb = np.repeat(light[..., None], 3, axis=-1)
    out = ColorFilterArray(pattern=code).image(rgb, meta(), np.random.default_rng(0))
    want = hand_mosaic(light, pattern, gains)
    for c in range(3):  # one plane, in R, G and B alike
        np.testing.assert_allclose(out[..., c], want, rtol=1e-6, atol=0)
    # declared gains: the site-gain map divided out gives the grey frame back
    np.testing.assert_allclose(equalise(want, pattern, gains), light, rtol=1e-5, atol=1e-7)
    # and with the weak sites' background gated (what readers use): the same lamp centroid
    back = linear_signal(want, PixelFormat(cfa_pattern=pattern, site_gains=gains))
    vv, uu = np.mgrid[0 : light.shape[0], 0 : light.shape[1]] + 0.5
    for img_c in (((uu * back).sum() / back.sum(), (vv * back).sum() / back.sum()),):
        want_c = ((uu * light).sum() / light.sum(), (vv * light).sum() / light.sum())
        np.testing.assert_allclose(img_c, want_c, atol=0.005)
    # measured gains: within 10 % of the true ones on a 1.6 px lamp (the strong colour's
    # neighbour mean under-reads a peaked lamp: G +4 %, B +8 % here)
    np.testing.assert_allclose(estimate_site_gains(want, pattern), gains, rtol=0.1)


def test_encoded_and_mosaic_headers_are_honoured_by_the_detector():
    """A lamp stored as an RGGB mosaic through 8-bit sRGB: linearised by what the header
    declares, its centroid is the linear grey frame's (within 0.02 px); read as stored, the
    curve and the mosaic move it."""
    from estimate.detect import detect_lamps

    white = 1.25
    light = disk_frame()
    stored = encode(hand_mosaic(light, "RGGB", (1.0, 0.1, 0.03)), "srgb", white, 8)
    m = meta(width_px=64, height_px=24, pixel_response="srgb", cfa_pattern="RGGB")
    m = m.__class__(**{**m.__dict__, "white_level": white})
    ref = detect_lamps(light)
    got = detect_lamps(linearize(stored, m))
    raw = detect_lamps(stored)
    for r, g, s in zip((ref.left, ref.right), (got.left, got.right), (raw.left, raw.right)):
        assert math.hypot(g.u - r.u, g.v - r.v) < 0.02
        assert math.hypot(s.u - r.u, s.v - r.v) > 0.05


# ---- Rendered (slow): small preset, 2 frames x 8 tracks, sensor noise on --------------------

BASE = [
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8,14]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=2",
    "camera.mount_height_m=1.2",
]
NOISE = {"name": "sensor_noise", "params": {}}
# Stage order (ISETCam): the mosaic before the sensor's noise and ADC, the tone curve after.
RENDERS = {
    "clean": [NOISE],
    "srgb": [NOISE, {"name": "pixel_response", "params": {"declared": 0}}],
    "srgb_declared": [NOISE, {"name": "pixel_response", "params": {}}],
    "bayer": [{"name": "color_filter_array", "params": {"declared": 0}}, NOISE],
    "bayer_declared": [{"name": "color_filter_array", "params": {}}, NOISE],
    # the lamp's light on the R sites only, of a GBRG sensor (R at row 1, column 0)
    "r_only": [
        {
            "name": "color_filter_array",
            "params": {"pattern": 4, "gain_g": 0.0, "gain_b": 0.0, "declared": 0},
        },
        NOISE,
    ],
}
# The candidates ranked: the two pixel effects and those the issue saw misattributed on such
# frames (a blur, the track's timing); the flicker search is left out for time.
CANDIDATES = [
    "pixel_response",
    "color_filter_array",
    "optical_blur",
    "clock_offset",
    "readout_time",
    "principal_point",
]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from _datasets import render_small

    root = tmp_path_factory.mktemp("pixel_chain")
    return {name: render_small(root / name, BASE, fx) for name, fx in RENDERS.items()}


def _problem(ds):
    from diagnose.data import load
    from diagnose.problem import Problem

    return Problem(load(ds))


def _pos_rms(prob, effects=()):
    from diagnose.ladder import ladder

    return ladder(prob, [], list(effects))[-1]["pos_rms_m"]


@pytest.fixture(scope="module")
def clean_rms(rendered):
    return _pos_rms(_problem(rendered["clean"]))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["srgb_declared", "bayer_declared"])
def test_declared_pixels_are_linearised_before_measuring(rendered, clean_rms, name):
    assert _pos_rms(_problem(rendered[name])) <= 1.5 * clean_rms


def _evaluate_rms(ds):
    """`v2v evaluate`'s (estimate.evaluate.estimate_dataset) compensated and continuous-time
    position RMS over the usable frames, m, each one's RMS of error / bound, and the count."""
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    d = open_dataset(ds)
    records, _ = estimate_dataset(d)
    score_records(records, d)
    use = [r for r in records if r["usable"]]
    out = {"usable": len(use), "frames": len(records)}
    for key, crb in (("comp", "crb_frame_pos_m"), ("ct", "crb_ct_pos_m")):
        e = np.array([r[f"err_{key}_m"] for r in use], dtype=float)
        b = np.array([r[crb] for r in use], dtype=float)
        out[key] = float(np.sqrt(np.mean(e**2)))
        out[f"{key}_over_bound"] = float(np.sqrt(np.mean((e / b) ** 2)))
    return out


@pytest.mark.slow
def test_declared_mosaic_evaluate_fits_every_site_by_its_gain(rendered):
    """`v2v evaluate` on the declared RGGB mosaic: every frame usable (weak-site specks and
    other colours left out of the pairing, estimate.site_colour) and the lamp fit weighing
    each site by its gain (estimate.lampfit): the continuous-time error as clean's within
    1.5 x, the compensated within 2 x (this 2-frame track's error is mostly its speed's), both
    within 1.5 x of their bounds. Weighing every site alike gave 7.0 x / 2571 x clean on 32
    frames, 10 unusable (tools/mosaic_costs.py, 2026-12-25). The bound's floor on a mosaic is
    higher: R sites alone carry a red lamp's information, 2.5-3.5 x the grey sd in the closed
    form of tests/test_mosaic_fit.py for 1.3-2.3 px lamps; these errors are not all noise."""
    clean, bayer = _evaluate_rms(rendered["clean"]), _evaluate_rms(rendered["bayer_declared"])
    assert bayer["usable"] == bayer["frames"] == clean["usable"]
    assert bayer["ct"] <= 1.5 * clean["ct"], (bayer, clean)
    assert bayer["comp"] <= 2.0 * clean["comp"], (bayer, clean)
    assert bayer["comp_over_bound"] <= 1.5 and bayer["ct_over_bound"] <= 1.5, bayer


def _ranked(prob):
    from diagnose.fit import full_effect
    from diagnose.select import rank

    ranked = rank(prob, [], n_null=0, names=CANDIDATES, workers=1)
    return ranked, full_effect(ranked[0])


@pytest.mark.slow
def test_hidden_srgb_found_with_its_slope_and_fixed(rendered, clean_rms):
    prob = _problem(rendered["srgb"])
    ranked, top = _ranked(prob)
    assert top.name == "pixel_response", [(f.name, f.dbic) for f in ranked]
    x = ((0.5 + 0.055) / 1.055) ** 2.4  # sRGB's slope at mid-level, from the closed form
    true_slope = 1.055 / 2.4 * x ** (1 / 2.4 - 1)
    slope = ranked[0].row()["derived"]["slope_at_mid_level"]  # as diagnosis.json lists it
    assert abs(slope - true_slope) <= 0.2 * true_slope
    assert _pos_rms(prob) > 1.5 * clean_rms  # it matters
    assert _pos_rms(prob, [top]) <= 1.5 * clean_rms  # and the model fixes it


@pytest.mark.slow
def test_hidden_bayer_mosaic_found_with_its_pattern_and_fixed(rendered, clean_rms):
    prob = _problem(rendered["bayer"])
    ranked, top = _ranked(prob)
    assert top.name == "color_filter_array", [(f.name, f.dbic) for f in ranked]
    assert top.pattern == "RGGB"
    assert _pos_rms(prob) > 2 * clean_rms
    assert _pos_rms(prob, [top]) <= 1.5 * clean_rms


@pytest.mark.slow
def test_lamp_on_r_sites_only_gives_the_pattern(rendered):
    from diagnose.fit import fit_effect, full_effect

    fr = fit_effect(_problem(rendered["r_only"]), "color_filter_array")
    assert full_effect(fr).pattern == "GBRG"


@pytest.mark.slow
def test_pixel_formats_measured_once_before_the_candidates_fork(rendered):
    """The pixel-format candidates' grids (four mosaic patterns; sRGB and six gammas: 11 formats,
    counted from the effects' docstrings) are measured in the ranking's parent process and kept
    there (diagnose/pixel_formats.py): a forked worker's own re-measurements die with it, so
    each later ranking would measure them again. Two workers rank as one does, row for row."""
    from diagnose.select import rank

    names = ["pixel_response", "color_filter_array", "clock_offset"]
    forked = _problem(rendered["bayer"])
    two = rank(forked, [], n_null=0, names=names, workers=2)
    assert len(forked.remeasured) == 4 + 1 + 6
    one = rank(_problem(rendered["bayer"]), [], n_null=0, names=names, workers=1)
    assert [(f.name, f.dbic, f.values) for f in two] == [(f.name, f.dbic, f.values) for f in one]


@pytest.mark.slow
def test_a_grey_sensor_read_as_a_mosaic_changes_no_measurement(rendered):
    """A grey sensor's sites all respond alike: read as an RGGB mosaic, the lamps' light at its
    G sites is twice that at its R sites (two G per R; computed here from the pixels), so
    color_filter_array must change no measurement (diagnose.site_gains.invisible_mosaic).
    Measured per site, the grey lamps were fitted where the declared pixels took moments: the
    candidate reduced chi^2 by 66 on the walk-through's grey frames, dBIC 178 after its clock
    offset, an attribution of a mosaic to a grey sensor."""
    from diagnose.fit import fit_effect
    from frames.dataset import open_dataset
    from frames.exr import read_frame

    frame = read_frame(next(iter(open_dataset(rendered["clean"]).frame_paths.values())))
    img = np.asarray(frame.signal, dtype=float)
    img = (img if img.ndim == 2 else img[..., 0]) - np.median(img)
    rows, cols = np.indices(img.shape)
    near = np.abs(img) > 0.05 * img.max()  # (the lamps and their edges, not the background)
    r_site, g_site = (rows % 2 == 0) & (cols % 2 == 0), (rows % 2) != (cols % 2)
    ratio = img[near & g_site].sum() / (2 * img[near & r_site].sum())
    assert ratio == pytest.approx(1.0, abs=0.2)  # a grey frame: no mosaic to see
    assert fit_effect(_problem(rendered["clean"]), "color_filter_array").dchi2 == 0.0
    # ... and so must load(..., pixels=...), the other way a mosaic model re-reads the frames
    from diagnose.data import load

    declared = load(rendered["clean"])
    as_mosaic = load(rendered["clean"], pixels={"cfa_pattern": "RGGB", "lamp_colour": "R"})
    assert np.array_equal(as_mosaic.uv, declared.uv)
    assert not any("pixels read as" in n for n in as_mosaic.notes)
