"""diagnose on a colour mosaic: its centres from the per-site lamp fit, the fit's noise scaled to
its residuals, and the frames usable only under a found mosaic measured (issue 25, item 3).

The frames are drawn here, independently of the code under test: two sharp disk lamps on an
RGGB sensor (site gains R 1, G 0.1, B 0.03), each pixel's covered area from 16 x 16
sub-samples, a rolling shutter's skew (row i's disk shifted along u by skew (i + 1/2 - v0)), the
sensor's Poisson electrons plus 5 e- read noise, quantised at 5.87 e-/DN and clipped at DN 0 (no
pedestal: the dark sites read 0 and the frame's background MAD is 0), stored as radiance (4800
e- per unit) in a real EXR with the mosaic declared. Expected values: the drawn centres; the
variance of an R site at the lamp's level from the sensor's closed form.
"""

from functools import partial

import numpy as np
import pytest

from frames.header import FrameMeta

H, W = 30, 90
E_PER_RADIANCE, E_PER_DN, READ_E = 4800.0, 5.87, 5.0
GAINS = np.array([1.0, 0.1, 0.03])
RADIUS, SKEW, LAMP_E = 2.5, 0.3, 3000.0  # px, px of u per row, e- per covered R pixel
CENTRES = ((15.3, 14.6), (65.3, 14.7))  # (u, v) px: 50 px apart, the lamps' 0.1 m / 1 m


def site_gains(h, w):
    idx = np.array([[0, 1], [1, 2]])  # RGGB: R at (0, 0), B at (1, 1)
    return GAINS[idx[np.arange(h)[:, None] % 2, np.arange(w)[None, :] % 2]]


def covered(centres=CENTRES, radius=RADIUS, skew=SKEW, shape=(H, W), n=16):
    """(h, w) area of each pixel covered by the disks, from n x n sub-samples, row i's disk
    shifted along u by skew (i + 1/2 - v0): each row read at its own instant."""
    h, w = shape
    s = (np.arange(n) + 0.5) / n
    vv = (np.arange(h)[:, None] + s[None, :]).reshape(-1)[:, None]
    uu = (np.arange(w)[:, None] + s[None, :]).reshape(-1)[None, :]
    row = np.floor(vv) + 0.5
    hit = np.zeros((vv.size, uu.size))
    for u, v in centres:
        hit += (uu - u - skew * (row - v)) ** 2 + (vv - v) ** 2 <= radius**2
    return hit.reshape(h, n, w, n).mean(axis=(1, 3))


def meta(shape=(H, W), **kw):
    return FrameMeta(
        frame_id="f",
        t_frame_s=0.0,
        width_px=shape[1],
        height_px=shape[0],
        fx_px=100.0,
        fy_px=100.0,
        cx_px=shape[1] / 2,
        cy_px=shape[0] / 2,
        shutter_mode="rolling",
        readout_s=0.01,
        line_time_s=0.01 / H,
        line_time_convention="T/H",
        readout_direction="top_to_bottom",
        timestamp_ref="first_row_start",
        exposure_s=0.001,
        cfa_pattern="RGGB",
        **kw,
    )


def draws(tmp_path, n, light_e=None, seed=3, **header):
    """n frames of the lamps (light_e: (h, w) e- at each site; default the skewed pair at
    LAMP_E), DN clipped at 0 and at the ADC's 1023 or the header's white_level (radiance)."""
    from frames.exr import write_frame

    rng = np.random.default_rng(seed)
    light_e = covered() * LAMP_E * site_gains(H, W) if light_e is None else light_e
    top = min(1023, header.get("white_level", np.inf) * E_PER_RADIANCE / E_PER_DN)
    for k in range(n):
        e = rng.poisson(light_e) + rng.normal(0.0, READ_E, light_e.shape)
        dn = np.clip(np.round(e / E_PER_DN), 0, top)
        img = (dn * E_PER_DN / E_PER_RADIANCE).astype(np.float32)
        path = tmp_path / f"f{k}.exr"
        write_frame(path, meta(light_e.shape, **header), np.repeat(img[..., None], 3, axis=-1))
        yield path


def test_mosaic_centres_unbiased_with_the_fit_noise_scaled_to_its_residuals(tmp_path):
    """diagnose's measure on the mosaic without a pedestal: its centres are the drawn ones
    (bias < 0.05 px, the scatter ~0.01 px), where the fit under the unscaled relative noise
    model (1 at the peak: the first fit) is held near skew 0 and misses v by > 0.1 px (0.2).
    The settled model's variance at an R site's lamp level is the sensor's within 10 x, the
    unscaled one's ~5000 x: not closer, the relative model's shape is not the sensor's (its
    dark sites, clipped at DN 0, scatter far below its read noise: ~0.3 x here)."""
    from diagnose.measure import measure_image, settled_detection
    from estimate.detect import FIT_MAX_RADIUS_PX, detect_lamps
    from estimate.lamp_model import smear_per_skew_of
    from frames.exr import read_signal
    from frames.response import linear_frame, pixel_format
    from scenes.config import LampsConfig

    got, first, ratio = [], [], []
    level = LAMP_E / E_PER_RADIANCE  # a fully covered R site, radiance
    true_var = (READ_E**2 + E_PER_DN**2 / 12 + LAMP_E) / E_PER_RADIANCE**2
    for path in draws(tmp_path, 5):
        m = measure_image(path, LampsConfig())
        assert "dropped" not in m, m.get("dropped")
        got.append(m["uv"])
        fmeta, signal = read_signal(path)
        signal, sites = linear_frame(signal, pixel_format(fmeta))
        detect = partial(
            detect_lamps,
            signal,
            lamp_size_ratio=0.1,
            sites=sites,
            fit_max_radius_px=FIT_MAX_RADIUS_PX,
            smear_per_skew=smear_per_skew_of(fmeta),
        )
        det = detect()
        first.append([[b.fit.u, b.fit.v] for b in (det.left, det.right)])
        noise = settled_detection(detect).pixel_noise
        ratio.append(float(noise.variance(np.array(level))) / true_var)

    bias = np.mean(got, axis=0) - np.array(CENTRES)
    assert np.abs(bias).max() < 0.05, bias
    assert np.std(got, axis=0).max() < 0.03
    assert np.abs(np.mean(first, axis=0) - np.array(CENTRES))[:, 1].max() > 0.1  # the case
    assert 0.1 < np.median(ratio) < 10, ratio


@pytest.mark.parametrize("radius", [5.0, 9.0])
def test_clipped_mosaic_lamps_fitted_on_the_colours_they_do_not_clip(tmp_path, radius):
    """Lamps at 2 x the white level on R (G at 0.2 of it, B 0.06), 5 and 9 px in radius (above
    estimate.detect.FIT_MAX_RADIUS_PX = 6.5, where moments took over before), the site gains
    measured on the frame as `v2v evaluate` does: detected as the lamps (not another colour),
    fitted (`saturated_fitted`) on their unclipped G and B sites, centres within 0.05 px of the
    drawn ones; diagnose keeps the frame, flagged, its centres and size from that fit (the
    sharp disk's second moment r^2 / 4 + 1/12 px^2 per axis, where the frame's edge does not
    cut the lamp)."""
    from diagnose.measure import measure_image
    from estimate.detect import FIT_MAX_RADIUS_PX, detect_lamps
    from estimate.lamp_model import smear_per_skew_of
    from frames.exr import read_signal
    from frames.response import linearize_frame
    from frames.sensor import saturation_threshold
    from scenes.config import LampsConfig

    shape = (int(4 * radius) + 16, int(22 * radius) + 16)
    centres = ((2 * radius + 8.3, shape[0] / 2 + 0.4), (22 * radius + 8.3, shape[0] / 2 + 0.3))
    white = 1.0  # radiance: 4800 e-
    light_e = covered(centres, radius, 0.0, shape) * 2 * white * E_PER_RADIANCE
    for path in draws(tmp_path, 2, light_e * site_gains(*shape), white_level=white):
        fmeta, signal = read_signal(path)
        signal, sites = linearize_frame(signal, fmeta, saturation_threshold(white))
        det = detect_lamps(
            signal,
            lamp_size_ratio=0.1,
            sites=sites,
            fit_max_radius_px=FIT_MAX_RADIUS_PX,
            smear_per_skew=smear_per_skew_of(fmeta),
        )
        assert det.status == "saturated_fitted" and det.usable, det.reason
        got = np.array([[b.fit.u, b.fit.v] for b in (det.left, det.right)])
        assert np.abs(got - np.array(centres)).max() < 0.05, got - np.array(centres)
        m = measure_image(path, LampsConfig())
        assert m["saturated"] and "dropped" not in m, m.get("dropped")
        assert np.abs(np.array(m["uv"]) - np.array(centres)).max() < 0.05
        inside = np.sqrt(m["m2"][0])  # (the right lamp reaches past the frame's edge at 9 px)
        assert np.abs(inside - np.sqrt(radius**2 / 4 + 1 / 12)).max() < 0.03, inside


@pytest.mark.slow
def test_a_hidden_mosaic_read_as_found_measures_the_declared_frames(tmp_path):
    """A mosaic imported as grey (its headers rewritten to cfa_pattern "none"), loaded with the
    pixels color_filter_array would read it by: every frame of the declared twin, each with the
    declared twin's centres (the same pixels, the same site gains over the same frames), and
    at least the frames usable read as grey."""
    import dataclasses
    import shutil

    from _datasets import render_small
    from diagnose.data import load
    from frames.exr import read_frame, write_frame

    sets = ["sweep.ego_speeds_mps=[30]", "sweep.gaps_m=[14]", "sweep.lateral_offsets_m=[1.0]"]
    sets += ["sweep.target_speeds_mps=[0]", "sweep.n_frames=3", "camera.mount_height_m=1.2"]
    declared = render_small(tmp_path / "declared", sets, [{"name": "color_filter_array"}])
    hidden = shutil.copytree(declared, tmp_path / "hidden")
    for path in sorted((hidden / "frames").glob("*.exr")):
        fr = read_frame(path)
        meta_grey = dataclasses.replace(fr.meta, cfa_pattern="none")
        write_frame(path, meta_grey, fr.rgb, fr.layers, "float", fr.rendered_row_start_s)
    want = load(declared)
    grey = load(hidden)
    read = load(hidden, pixels={"cfa_pattern": "RGGB", "lamp_colour": "R"})
    assert list(read.frame_id) == list(want.frame_id)
    assert set(grey.frame_id) <= set(read.frame_id)
    np.testing.assert_allclose(read.uv, want.uv, atol=1e-9)
    assert any("every frame measured" in n for n in read.notes)
