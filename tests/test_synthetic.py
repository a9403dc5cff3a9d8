"""estimate.synthetic's exact lamp images against closed forms and an independent brute-force
sampler (rays through a grid of points in each pixel, intersected with the disk)."""

import numpy as np
import pytest

from estimate.synthetic import SynthSetup, SynthTrack, render_signal, track_state, with_


def sampled_image(setup, meta, tr, rows, cols, n_sub=64, n_time=4):
    """Independent of synthetic's quadrature: the fraction of n_sub x n_sub points per pixel
    (midpoints) x n_time instants (midpoints of each row's exposure) whose ray from the camera
    meets a lamp disk (facing -x_W), for pixels rows x cols (slices); zero attitude."""
    f, cx, cy, r = meta.fx_px, meta.cx_px, meta.cy_px, setup.diameter_m / 2
    starts = meta.t_frame_s + meta.row_start_s()
    sub = (np.arange(n_sub) + 0.5) / n_sub
    j = np.arange(cols.start, cols.stop)
    u = (j[:, None] + sub[None, :]).ravel()
    img = np.zeros((rows.stop - rows.start, len(j)))
    for a, i in enumerate(range(rows.start, rows.stop)):
        v = i + sub
        for t in starts[i] + meta.exposure_s * (np.arange(n_time) + 0.5) / n_time:
            C, L = track_state(setup, tr, t)
            for p in L - C:  # camera axes: x = -y_W, y = -z_W, z = x_W
                # the ray (x_c, y_c, 1) meets the plane x_W = p_x at depth p_x
                hy = -(u[:, None] - cx) / f * p[0] - p[1]
                hz = -(v[None, :] - cy) / f * p[0] - p[2]
                inside = hy**2 + hz**2 < r * r
                img[a] += inside.reshape(len(j), n_sub, n_sub).mean(axis=(1, 2)) / n_time
    return setup.radiance * img


def test_a_still_lamp_head_on_covers_its_projected_disk():
    """Closed form: a disk facing the camera at depth Z, radius r, covers pi (f r / Z)^2 px^2."""
    setup = SynthSetup(radiance=1.0)
    tr = SynthTrack(gap_m=7.3, lateral_m=0.21)
    img = render_signal(setup, setup.meta("f", 0.0), tr).astype(np.float64)
    R = setup.f_px * setup.diameter_m / 2 / 7.3
    for half in (img[:, :180], img[:, 180:]):
        assert half.sum() == pytest.approx(np.pi * R * R, rel=2e-6)  # float32 pixels


def test_a_moving_growing_lamp_matches_a_brute_force_sampler():
    """Near track frame (closing 15 m/s at 9 m, lamps 0.3 m below the camera: the lamp moves
    0.02 px in v and grows 0.3 % over its rows' exposure): the sampler (64 x 64 points, 4
    instants) agrees within its own error, and the quadrature is converged (more nodes and
    instants change a lamp's centroid by < 1e-5 px; the sampler's own error is ~1e-4)."""
    setup = SynthSetup(radiance=1.0, lamp_height_m=0.5, width_px=240, height_px=160)
    tr = SynthTrack(ego_speed_mps=15.0, gap_m=9.0)
    meta = setup.meta("f", 1.0 / 36)
    img = render_signal(setup, meta, tr).astype(np.float64)
    rows, cols = slice(86, 97), slice(90, 108)  # the left lamp
    ref = sampled_image(setup, meta, tr, rows, cols)
    got = img[rows, cols]
    assert got.sum() > 10 and img[rows, :120].sum() == pytest.approx(got.sum(), rel=1e-9)
    assert np.abs(got - ref).max() < 2e-3

    def centroid(w):
        vv, uu = np.mgrid[rows, cols] + 0.5
        return np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()

    assert np.abs(centroid(got) - centroid(ref)).max() < 3e-4
    finer = render_signal(with_(setup, n_time=8, quad_nodes=12), meta, tr).astype(np.float64)
    assert np.abs(centroid(finer[rows, cols]) - centroid(got)).max() < 1e-5
