"""Lamp detection on analytic frames (estimate.synthetic): centroids, rows, statuses."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from estimate.detect import FIT_MAX_RADIUS_PX, detect_lamps
from estimate.synthetic import SynthSetup, SynthTrack, render_signal


def _frame(setup=SynthSetup(), track=SynthTrack(), t=0.0):
    return render_signal(setup, setup.meta("x", t), track)


def _analytic_uv(setup, gap, lateral=0.0):
    """Pinhole projection written out for zero attitude: u = cx - f y / x, v = cy - f z / x."""
    s = setup.separation_m / 2
    dz = setup.lamp_height_m - setup.camera_height_m
    cx, cy = setup.width_px / 2, setup.height_px / 2
    f = setup.f_px
    return np.array(
        [
            [cx - f * (lateral + s) / gap, cy - f * dz / gap],
            [cx - f * (lateral - s) / gap, cy - f * dz / gap],
        ]
    )


def test_static_centroids_match_projection_and_left_is_smaller_u():
    setup = SynthSetup()
    det = detect_lamps(_frame(setup, SynthTrack(gap_m=8.0, lateral_m=0.3)))
    assert det.status == "ok" and det.usable, det.reason
    uv = _analytic_uv(setup, 8.0, 0.3)
    got = np.array([[det.left.u, det.left.v], [det.right.u, det.right.v]])
    # Pixelisation of a 4.4 px disk biases a centroid by a few hundredths of a pixel at most.
    assert np.abs(got - uv).max() < 0.05
    assert det.left.u < det.right.u


def test_rows_span_the_disk_and_row_weights_add_up():
    setup = SynthSetup(lamp_height_m=0.5)
    img = _frame(setup, SynthTrack(gap_m=8.0))
    det = detect_lamps(img)
    v = _analytic_uv(setup, 8.0)[0, 1]
    r_px = setup.f_px * setup.diameter_m / 2 / 8.0
    half = img.shape[1] // 2
    for b, cols in ((det.left, slice(0, half)), (det.right, slice(half, None))):
        assert b.rows[0] <= np.floor(v - r_px) + 1 and b.rows[-1] >= np.floor(v + r_px) - 1
        # The rows' weights are the flux of the rows crossing the thresholded component (a
        # sliver of the disk in a row beyond it is in the flux, not in a row).
        assert np.isclose(b.row_w.sum(), img[b.rows, cols].astype(np.float64).sum(), rtol=1e-6)
        assert b.row_w.sum() <= b.flux * (1 + 1e-9)
        # Each row's centroid is the disk centre's u for a static symmetric disk.
        assert np.all(np.abs(b.row_u - b.u) < 0.1)


def test_background_and_noise_are_measured_from_the_frame():
    setup = SynthSetup(background=0.2, noise_sigma=0.01, seed=3)
    det = detect_lamps(_frame(setup))
    assert abs(det.background - 0.2) < 0.002
    assert abs(det.noise / 0.01 - 1) < 0.1
    assert det.status == "ok"
    assert det.threshold > 0.2 + 5 * 0.01


def test_no_lamps_and_one_lamp():
    blank = np.random.default_rng(0).normal(0.1, 0.01, (240, 360)).astype(np.float32)
    det = detect_lamps(blank)
    assert det.status == "no_lamps" and not det.usable and det.reason
    img = _frame()
    img[:, 180:] = 0.0  # hide the right lamp
    det = detect_lamps(img)
    assert det.status == "one_lamp" and not det.usable and det.left is None


def test_extra_blob_is_reported_and_the_level_pair_is_picked():
    img = _frame(SynthSetup(), SynthTrack(gap_m=8.0))
    yy, xx = np.mgrid[0:240, 0:360]
    img += (5.0 * np.exp(-((xx - 300.5) ** 2 + (yy - 30.5) ** 2) / 8.0)).astype(np.float32)
    det = detect_lamps(img)
    assert det.status == "extra_blobs" and det.usable, det.reason
    assert len(det.blobs) == 3
    assert abs(det.left.v - 120) < 0.1 and abs(det.right.v - 120) < 0.1
    assert "picked" in det.reason


def test_nan_inside_lamp_is_unusable_outside_is_flagged_only():
    img = _frame()
    ref = detect_lamps(img)
    far = img.copy()
    far[5, 5] = np.nan
    d = detect_lamps(far)
    assert d.status == "nan_pixels" and d.usable
    assert d.left.u == pytest.approx(ref.left.u, abs=1e-9)
    near = img.copy()
    near[int(ref.left.v), int(ref.left.u)] = np.nan
    d = detect_lamps(near)
    assert d.status == "nan_pixels" and not d.usable and "inside the lamp" in d.reason


def test_lamps_cut_to_a_sliver_of_rows_are_partial():
    # LED flicker's dark phase leaves one or two lit rows of a lamp ~9 rows tall: their
    # centroids are a chord's, not the lamp's. Whole lamps pass; without the geometry nothing
    # is judged.
    setup = SynthSetup()
    img = _frame(setup, SynthTrack(gap_m=8.0))
    ratio = setup.diameter_m / setup.separation_m
    whole = detect_lamps(img, lamp_size_ratio=ratio)
    assert whole.status == "ok" and whole.usable, whole.reason
    d_px = abs(whole.right.u - whole.left.u) * ratio
    assert d_px > 4
    cut = img.copy()
    keep = int(whole.left.v)
    cut[: keep - 1] = 0.0
    cut[keep + 1 :] = 0.0  # two rows lit
    d = detect_lamps(cut, lamp_size_ratio=ratio)
    assert d.status == "partial_lamps" and not d.usable and "row(s)" in d.reason, d.reason
    assert detect_lamps(cut).status == "ok"


def _disk_pair(shape, centres, radius, n_sub=8):
    """Two uniform disks (value 1) drawn here, box-filtered over n_sub x n_sub points per
    pixel; centres (u, v) in pixels, pixel (i, j) centred at (j + 0.5, i + 0.5)."""
    H, W = shape
    s = (np.arange(n_sub) + 0.5) / n_sub
    v = (np.arange(H)[:, None] + s[None, :]).ravel()
    u = (np.arange(W)[:, None] + s[None, :]).ravel()
    img = np.zeros((H * n_sub, W * n_sub))
    for cu, cv in centres:
        img += ((u[None, :] - cu) ** 2 + (v[:, None] - cv) ** 2 <= radius**2).astype(float)
    return img.reshape(H, n_sub, W, n_sub).mean(axis=(1, 3))


@pytest.mark.parametrize(
    "centres, edge",
    [
        ([(15.0, 38.5), (45.0, 38.5)], "last row"),
        ([(15.0, 2.0), (45.0, 2.0)], "first row"),
        ([(28.5, 20.0), (58.5, 20.0)], "last column"),
    ],
)
def test_a_lamp_cut_by_the_image_edge_is_partial(centres, edge):
    # A lamp going on past the frame's edge: the centroid of the part inside is pulled inwards
    # (0.3-0.5 px here, checked on the drawn image), so the pair is not usable; the same lamps
    # inside the frame are, and measured to 0.02 px.
    shape, r = (40, 60), 3.0
    inside = detect_lamps(_disk_pair(shape, [(15.0, 20.0), (45.0, 20.0)], r))
    assert inside.status == "ok" and abs(inside.left.v - 20.0) < 0.02, inside.reason
    img = _disk_pair(shape, centres, r)
    left = img[:, : shape[1] // 2] if edge != "last column" else img[:, shape[1] // 2 :]
    ii, jj = np.indices(left.shape)
    moment = np.array([(jj + 0.5) * left, (ii + 0.5) * left]).sum(axis=(1, 2)) / left.sum()
    true = np.array(centres[0] if edge != "last column" else centres[1])
    true[0] -= 0 if edge != "last column" else shape[1] // 2
    assert np.abs(moment - true).max() > 0.25  # the cut lamp's own centroid is off
    cut = detect_lamps(img)
    assert cut.status == "partial_lamps" and not cut.usable, cut.reason
    assert edge in cut.reason and "cut by the edge" in cut.reason, cut.reason


def test_saturation_level_and_inf():
    img = _frame()
    fit = {"fit_max_radius_px": FIT_MAX_RADIUS_PX}
    d0 = detect_lamps(img, **fit)
    assert detect_lamps(img, saturation_level=10.0).status == "ok"
    img2 = img.copy()
    img2[img2 == img2.max()] = np.inf
    # Clipped pixels (a declared white level, or +inf) are censored in the lamp fit, whose
    # centres rest on the unclipped edge pixels: modelled, flagged, still usable.
    for d in (detect_lamps(img, saturation_level=0.9, **fit), detect_lamps(img2, **fit)):
        assert d.status == "saturated_fitted" and d.usable and "modelled" in d.reason, d.reason
        for b, b0 in ((d.left, d0.left), (d.right, d0.right)):
            assert abs(b.fit.u - b0.fit.u) < 0.02 and abs(b.fit.v - b0.fit.v) < 0.02
            assert b.fit.n_censored == b.n_saturated > 0
    # Without the fit (the default) a clipped lamp is dropped with a reason.
    d3 = detect_lamps(img, saturation_level=0.9)
    assert d3.status == "saturated" and not d3.usable and "saturated pixel" in d3.reason
    allnan = np.full((20, 20), np.nan, np.float32)
    assert detect_lamps(allnan).status == "nan_pixels"


@settings(max_examples=25, deadline=None)
@given(u0=st.floats(20, 40), v0=st.floats(20, 40), sigma=st.floats(0.8, 3.0))
def test_gaussian_spot_centroid_is_subpixel(u0, v0, sigma):
    """A well-sampled Gaussian spot's intensity-weighted centroid is its centre (image coords:
    pixel centres at +0.5)."""
    yy, xx = np.mgrid[0:64, 0:128] + 0.5
    img = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / (2 * sigma**2))
    img += np.exp(-((xx - u0 - 60) ** 2 + (yy - v0) ** 2) / (2 * sigma**2))
    d = detect_lamps(img, peak_fraction=0.01, grow_px=int(3 * sigma) + 2)
    assert d.status == "ok"
    assert abs(d.left.u - u0) < 0.01 and abs(d.left.v - v0) < 0.01
    assert abs(d.right.u - u0 - 60) < 0.01
