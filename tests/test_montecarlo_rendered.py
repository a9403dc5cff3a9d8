"""Issue 13 on Mitsuba renders: the bounds checked by Monte Carlo and every track's bias
against its per-frame bound, with the sensor_noise effect's chain (10 000 e- per unit radiance,
5 e- read noise, 16 bit) drawn over one noise-free render per track
(estimate.montecarlo.dataset_noise_draws), through `v2v montecarlo` as a user runs it. Two
cameras with the paper's optics: 1200 x 800 (f = 1166.7 px) at 60 m, lamps 1.0 px in radius,
and the paper's 3600 x 2400 (f = 3500 px) at 40 m, lamps 4.4 px; each in the own lane and in the
side lane (+3.5 m), closing at 20 m/s, 6 frames per track (the paper's 7-frame speed window then
holds its estimator within 1.30x of the per-frame bound: crb.compensated_cov; 2.1x on 3
frames).

The renders use 4096 samples per lamp pixel (render.spp) at 1200 x 800 and 16384 at 3600 x
2400: the render's own sampling noise is fixed per frame, the draws cannot average it out, and
it counts as bias. Measured 2026-12-17 (the same frames at two seeds, 12, 40 and 60 m, both
lanes, 1200 x 800): the RMS shift of the fitted lamp centres is 5.3x the sensor's sigma at the
default 64 spp, 0.82x at 1024, 0.39x at 4096 (0.16x at 60 m, 0.31x at 40 m, 0.58x at 12 m).
Through the paper's speed slope a track's mean error carries it at ~0.7x, so a 0.3x bias goal
is testable with 4096 spp at 60 m at 1200 x 800. At 3600 x 2400 (bigger lamps, more sampling
noise in units of the sensor's sigma) 4096 spp is not enough at 40 m: over render seeds 0-1,
with one lamp window for both lamps and with one per lamp, a noise-free track mean reached
0.33-0.50x in 3 of 4 renders (one passed); at 16384 spp, seeds 0-2, at most 0.16x noise-free
and 0.30x over the draws (2026-12-17). `make montecarlo` runs 20-60 m at both:
docs/estimation-results.md.
"""

import numpy as np
import pytest

from _datasets import render_preset
from scenes.presets import closing_track

pytestmark = pytest.mark.slow

SENSOR = dict(
    electrons_per_radiance=10000.0,
    read_noise_e=5.0,
    dark_current_e_per_s=0.0,
    full_well_e=60000.0,
    adc_bits=16.0,
)
N_FRAMES, N_DRAWS = 6, 30
GOAL = 0.3  # issue 13: every track's mean error <= 0.3 x per-frame bound


# camera width (3:2) -> the gap of its two tracks, m, and the samples per lamp pixel
CAMERAS = {1200: (60.0, 4096), 3600: (40.0, 16384)}
KEYS = [(w, lat) for w in CAMERAS for lat in (0.0, 3.5)]


def _track(gap_m, lateral_m):
    """Ego at 20 m/s behind a parked target, gap_m at the track's middle frame."""
    return closing_track(gap_m, lateral_m, N_FRAMES, 20.0)


def _arrays(x):
    """montecarlo.json's lists of numbers back to arrays (the checks below do arithmetic)."""
    if isinstance(x, dict):
        return {k: _arrays(v) for k, v in x.items()}
    if isinstance(x, list) and x and not isinstance(x[0], (dict, str)):
        return np.array(x, dtype=float)
    return x


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    """Each camera's two tracks rendered once, noise-free, then checked by `v2v montecarlo`
    (its default sensor is SENSOR, checked here) over N_DRAWS draws; keyed (width, lateral)."""
    import json
    from estimate.montecarlo_cli import DEFAULT_SENSOR, main

    assert DEFAULT_SENSOR == {k: v for k, v in SENSOR.items() if k != "dark_current_e_per_s"}
    out = {}
    for width, (gap, spp) in CAMERAS.items():
        where = tmp_path_factory.mktemp(f"mc_rendered_{width}")
        sets = [
            f"camera.width_px={width}",
            f"camera.height_px={width * 2 // 3}",
            f"render.spp={spp}",
            "render.spp_background=1",
            "render.pixel_type=float",
            "render.lamp_window_margin_px=6",
            "tracks=" + json.dumps([_track(gap, 0.0), _track(gap, 3.5)]),
        ]
        render_preset(where / "ds", "paper", sets)  # noise-free, rendered once
        assert (
            main(
                [
                    "--dataset",
                    str(where / "ds"),
                    "--draws",
                    str(N_DRAWS),
                    "--seed",
                    "0",
                    "--out",
                    str(where / "mc"),
                    "-q",
                ]
            )
            == 0
        )
        res = json.loads((where / "mc" / "montecarlo.json").read_text())["tracks"]
        assert sorted((round(r["range_m"]), r["lateral_m"]) for r in res) == [
            (gap, 0.0),
            (gap, 3.5),
        ]
        out.update({(width, r["lateral_m"]): _arrays(r) for r in res})
    return out


def test_every_track_every_draw_usable(tracks):
    assert sorted(tracks) == sorted(KEYS)
    for r in tracks.values():
        assert r["n_failed"] == 0, r["reasons"]


@pytest.mark.parametrize("key", KEYS)
def test_continuous_time_spread_is_its_bound(tracks, key):
    """Within 15 % at every frame, plus two Monte Carlo standard errors of a spread from n
    draws (1 / sqrt(2 n): 13 % at 30)."""
    c = tracks[key]["continuous"]
    lim = 0.15 + 2.0 / np.sqrt(2 * c["n"])
    assert np.all(np.abs(c["spread_over_bound"] - 1.0) <= lim), c["spread_over_bound"]


@pytest.mark.parametrize("key", KEYS)
def test_compensated_spread_is_its_closed_form_within_1p5_of_the_frame_bound(tracks, key):
    """The paper's estimator: its spread is crb.compensated_cov's, pooled over the track's
    frames within 15 % plus two Monte Carlo standard errors of one frame's (1 / sqrt(2 n): 13 %
    at 30 draws; the pooled one is smaller), each frame within 15 % plus three; that closed form
    is within 1.5x the per-frame bound at every frame of a 6-frame track (1.30x at the first
    frame for equal frames; on 3-frame tracks it is 2.1x, inherent), and so is the measured
    spread, plus two standard errors."""
    c = tracks[key]["compensated"]
    se = 1.0 / np.sqrt(2 * c["n"])
    closed_m = c["spread_m"] / c["spread_over_paper_cov"]
    pooled = np.sqrt(np.sum(c["spread_m"] ** 2) / np.sum(closed_m**2))
    assert abs(pooled - 1.0) <= 0.15 + 2 * se, (pooled, c["spread_over_paper_cov"])
    assert np.all(np.abs(c["spread_over_paper_cov"] - 1.0) <= 0.15 + 3 * se), c[
        "spread_over_paper_cov"
    ]
    closed_over_frame = closed_m / c["bound_m"]
    assert np.all(closed_over_frame <= 1.5), closed_over_frame
    assert np.all(c["spread_over_bound"] <= 1.5 * (1 + 2 * se)), c["spread_over_bound"]


@pytest.mark.parametrize("method", ["compensated", "continuous"])
@pytest.mark.parametrize("key", KEYS)
def test_every_tracks_mean_error_is_within_0p3_of_its_per_frame_bound(tracks, key, method):
    """The bias (x and y) against the per-frame bound: on the noise-free frames (no Monte Carlo
    error; what is left is the render's own sampling noise and the lamp model's limits) within
    0.3x, and over the draws within 0.3x plus 2.5 Monte Carlo standard errors (the spread over
    draws of a track's mean / sqrt(n): 0.06-0.13 of the bound at 30 draws)."""
    b = tracks[key]["track_bias"][method]
    assert np.all(np.abs(b["clean_ratio"]) <= GOAL), b
    assert np.all(np.abs(b["ratio"]) <= GOAL + 2.5 * b["se"]), b
