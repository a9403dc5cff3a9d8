"""A bloomed lamp on a colour mosaic (issue 25, item 2): detection keeps it, the lamp fit models
its spill on every site, and evaluate's error stays near its bound; diagnose measures the frames
by that fit.

Closed forms: a red lamp on RGGB whose charge ran along its R columns (the G sites between its
clipped R ones at the well) is the target's colour, a white light clipping its G sites in the
columns with no R site is not (estimate.site_colour); the mosaic bloom model conserves the
charge of the lamp's sites (frames.sensor.bloom) and puts the stored site values at g L area
below the well. Render: the small preset (360 x 240) at 8 m, RGGB declared (gains R 1, G 0.1,
B 0.03), sensor noise, the well at half the lamps' level with blooming; expected positions the
truth's (estimate.scoring).
"""

import numpy as np
import pytest

from _datasets import render_small


def _components(stored, pattern_gains, well):
    """detect's inputs for one bright square: labels, stats, the equalised mosaic (+inf where
    clipped), the gain map."""
    import cv2

    H, W = stored.shape
    rows, cols = np.indices((H, W))
    gain = np.asarray(pattern_gains)[2 * (rows % 2) + (cols % 2)]
    eq = np.where(stored >= well, np.inf, stored / gain)
    mask = (np.where(np.isfinite(eq), eq, 1e9) > 0.05).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return labels, stats, n, eq.astype(np.float32), gain.astype(np.float32)


def test_a_bloomed_red_lamp_is_kept_and_a_clipped_white_light_is_not():
    from estimate.site_colour import judge_components

    gains = (1.0, 0.1, 0.1, 0.03)  # RGGB: (even, even) R, (odd, odd) B
    well = 1.0
    red = np.zeros((12, 12))
    red[4:8, 4:8] = (
        2.0
        * np.array([1.0, 0.1, 0.1, 0.03])[
            2 * (np.arange(4, 8)[:, None] % 2) + (np.arange(4, 8)[None, :] % 2)
        ]
    )
    red[2:10, 4] = red[2:10, 6] = well  # the R columns' charge ran along them: G sites full
    red = np.minimum(red, well)
    verdict = judge_components(*_components(red, gains, well), background=0.0)
    assert verdict.keep == (1,) and verdict.off_colour == 0
    white = np.zeros((12, 12))
    white[4:8, 4:8] = 2.0 * well  # a white light: every site past the well
    white = np.minimum(white, well)
    verdict = judge_components(*_components(white, gains, well), background=0.0)
    assert verdict.keep == () and verdict.off_colour == 1


def test_the_mosaic_bloom_model_conserves_the_sites_charge():
    from estimate.lampfit_bloom import bloomed_lamp, site_classes
    from estimate.lamp_model import ellipse_box_area

    rows, cols = np.indices((20, 20))
    gain = np.array([1.0, 0.1, 0.1, 0.03])[2 * (rows % 2) + (cols % 2)]  # RGGB
    classes, g0 = site_classes(gain)
    assert list(g0) == pytest.approx([0.1, 0.03])
    q = np.array([10.3, 9.7, 2.0, 3.0, 0.0, 0.1, 0.1, 0.03])
    edges = np.arange(21.0)
    out = bloomed_lamp(q, edges, edges, 1.0, classes)
    area = ellipse_box_area(
        np.array([10.3]),
        np.array([9.7]),
        np.array([2.0]),
        np.array([2.0]),
        edges[None],
        edges[None],
    )[0]
    light = 3.0 * area * gain  # each site's own charge, g L area
    assert out.max() <= 1.0 + 1e-12 and (light > 1.0).any()
    assert out.sum() == pytest.approx(light.sum(), rel=1e-9)
    below = (light < 1.0) & (np.abs(np.arange(20)[None] - 10) > 3)  # off the bloomed columns
    assert np.allclose(out[below], light[below])


@pytest.mark.slow
def test_bloomed_mosaic_frames_are_fitted_near_their_bound(tmp_path):
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    root = render_small(
        tmp_path / "bloomed",
        [
            "sweep.ego_speeds_mps=[10]",
            "sweep.target_speeds_mps=[0]",
            "sweep.gaps_m=[8]",
            "sweep.lateral_offsets_m=[0]",
            "sweep.n_frames=4",
            "camera.mount_height_m=1.2",
        ],
        [
            {"name": "color_filter_array", "params": {}},
            {"name": "sensor_noise", "params": {}},
            {"name": "saturation", "params": {"well_level": 0.5, "bloom": 1}},
        ],
    )
    ds = open_dataset(root)
    records, _ = estimate_dataset(ds)
    score_records(records, ds)
    # Before: 3 of the 4 frames' lamps judged another colour (their G sites clipped), 1 fitted.
    use = [r for r in records if r["usable"]]
    assert len(use) >= 3, [(r["status"], r["reason"]) for r in records]
    assert all(r["status"] == "saturated_fitted" for r in use)
    assert all("bloomed on the mosaic" in r["reason"] for r in use)
    err = np.array([r["err_comp_m"] for r in use])
    bound = np.array([r["crb_frame_pos_m"] for r in use])
    assert np.sqrt(np.mean(err**2)) < 0.03, err  # (before: 9 cm over the frames kept)
    ratio = np.sqrt(np.mean((err / bound) ** 2))
    assert 0.2 < ratio < 2.0, (err, bound)
    # diagnose measures the same frames by the same fit, flagged saturated, counted.
    from diagnose.data import load
    from diagnose.problem import Problem

    obs = load(root)
    assert obs.n == len(use) and obs.saturated.all(), (obs.n, obs.dropped)
    assert len(obs.dropped) == len(records) - obs.n
    truth = Problem(obs).evaluate([])["pred"]  # (nothing hidden: the true model)
    miss = np.sqrt(np.mean((obs.uv - truth["uv"]) ** 2))
    assert miss < 0.06, miss  # px (0.029 measured)
    # The size the truth's scene predicts, from the fitted lamp drawn unclipped.
    assert np.abs(np.sqrt(obs.m2) / truth["size"] - 1).max() < 0.05
