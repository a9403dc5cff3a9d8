"""estimate.detect's pairing fallbacks and a colour mosaic's own colours in detection.

Synthetic frames (sharp disks by 16 x 16 sub-samples, numpy), pinhole camera 500 px, level,
lamps 1 m apart, 0.1 m across, at the camera's height (the pair on the horizon row v = 120):
- the geometry's pair is a sliver of rows (a lamp in pieces): the brightest level pair, whole,
  is taken instead, and said so;
- a linearised RGGB mosaic (a red LED: site gains R 1, G 0.1, B 0.03) paired without geometry
  (diagnose's fallback, the brightest level pair): a white lamp on the same row, lighting
  every site alike, wins that pairing on the grey image alone; the mosaic's colours
  (estimate.site_colour) leave it out, with a weak-site speck beside a lamp, both counted.
"""

import numpy as np
import pytest

from estimate.detect import detect_lamps
from estimate.pairing import PairGeometry
from frames.response import PixelFormat, linear_frame, linear_signal

H, W = 240, 360
GAINS = (1.0, 0.1, 0.03)


def disks(items, n=16):
    """(H, W) image of sharp disks: items (u, v, r, level), each pixel its covered area x level."""
    s = (np.arange(n) + 0.5) / n
    out = np.zeros((H, W))
    for u, v, r, level in items:
        i0, i1 = int(v - r) - 1, int(v + r) + 2
        j0, j1 = int(u - r) - 1, int(u + r) + 2
        y = (np.arange(i0, i1)[:, None] + s[None, :]).reshape(-1)
        x = (np.arange(j0, j1)[:, None] + s[None, :]).reshape(-1)
        hit = (x[None, :] - u) ** 2 + (y[:, None] - v) ** 2 <= r * r
        out[i0:i1, j0:j1] += level * hit.reshape(i1 - i0, n, j1 - j0, n).mean(axis=(1, 3))
    return out


def centroid(img, u, v, half=5):
    """Intensity-weighted centroid of img in a box around (u, v): the closed-form check."""
    i0, j0 = int(v) - half, int(u) - half
    box = img[i0 : i0 + 2 * half + 1, j0 : j0 + 2 * half + 1]
    vv, uu = np.mgrid[i0 : i0 + 2 * half + 1, j0 : j0 + 2 * half + 1] + 0.5
    return (uu * box).sum() / box.sum(), (vv * box).sum() / box.sum()


GEOMETRY = PairGeometry(
    fx_px=500.0,
    fy_px=500.0,
    cx_px=180.0,
    cy_px=120.0,
    R_world_cam=np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
    separation_m=1.0,
    lamp_height_m=0.8,
    diameter_m=0.1,
    camera_height_m=0.8,
)


def test_geometry_pair_of_slivers_falls_back_to_the_brightest_whole_pair():
    # The geometry's only pair: two one-row slivers 22 px apart on the horizon row (a pair at
    # 22.7 m, whose ~2.2 px lamps are too small for the size check); the whole lamps, 40 px
    # apart, sit 60 rows above it (1.5 m too high for their range: not a geometric pair).
    img = disks([(80.3, 60.4, 2.0, 1.0), (120.6, 60.5, 2.0, 1.0)])
    img[120, 238:241] = 0.5
    img[120, 260:263] = 0.5
    got_geo = GEOMETRY.R_world_cam @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(got_geo, [1.0, 0.0, 0.0])  # (camera z forward = world x)
    det = detect_lamps(img, geometry=GEOMETRY, lamp_size_ratio=0.1)
    assert det.usable and len(det.blobs) == 4
    assert "sliver" in det.reason, det.reason
    for b, (u, v) in zip((det.left, det.right), ((80.3, 60.4), (120.6, 60.5))):
        np.testing.assert_allclose((b.u, b.v), centroid(img, u, v), atol=1e-6)
    # without the whole pair the slivers are what the geometry has: cut short, not usable
    only = img.copy()
    only[50:72] = 0.0
    det = detect_lamps(only, geometry=GEOMETRY, lamp_size_ratio=0.1)
    assert det.status == "partial_lamps" and not det.usable


def mosaic_frame(gains, seed=0):
    """A stored RGGB mosaic: two red lamps (the left a little dimmer), a white lamp on their row
    lighting every site at a quarter of the red lamps' R level, a B-site speck 5 px from the
    left lamp, read noise 0.003."""
    red = disks([(100.3, 120.6, 2.5, 0.9), (150.8, 120.4, 2.5, 1.0)])
    white = disks([(200.2, 120.5, 2.5, 0.25)])
    col = np.array([[0, 1], [1, 2]])[np.arange(H)[:, None] % 2, np.arange(W)[None, :] % 2]
    stored = red * np.asarray(gains)[col] + white
    stored[121, 105] += 0.1  # (row odd, column odd: a B site)
    assert col[121, 105] == 2
    return stored + 0.003 * np.random.default_rng(seed).standard_normal((H, W))


@pytest.mark.parametrize(
    "gains, white_left_out_as",
    [(GAINS, "at the weaker sites only"), ((1.0, 0.3, 0.1), "of another colour")],
)
def test_linearised_mosaic_pairs_by_its_colours(gains, white_left_out_as):
    # (B 0.03: the white lamp's R sites stay under the threshold its B sites set (5 % of the
    # peak); B 0.1: they pass it, and the ratio of its G to its R sites gives it away)
    stored = mosaic_frame(gains)
    fmt = PixelFormat(cfa_pattern="RGGB", site_gains=gains)
    grey, sites = linear_frame(stored, fmt)
    np.testing.assert_array_equal(grey, linear_signal(stored, fmt))
    # On the grey image alone the brightest level pair takes the white lamp (the right red
    # lamp and it are the pair whose dimmer member is brightest).
    alone = detect_lamps(grey, lamp_size_ratio=0.1)
    assert alone.right.u > 190, (alone.left.u, alone.right.u)
    det = detect_lamps(grey, lamp_size_ratio=0.1, sites=sites)
    assert det.status == "ok" and det.usable and len(det.blobs) == 2, det.reason
    assert white_left_out_as in det.reason, det.reason
    parts = [w for w in det.reason.split("; ") if " blob(s) " in w]
    left_out = [int(w.split(" blob(s) ")[0].split()[-1]) for w in parts]
    assert sum(left_out) == 2, det.reason  # the white lamp and the speck, counted
    assert abs(det.left.u - 100.3) < 0.1 and abs(det.right.u - 150.8) < 0.1
