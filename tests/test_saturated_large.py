"""Saturated lamps above the lamp fit's size (issue 25): rendered lamps of ~7 px radius at
twice the well, drained or bloomed, measured on their unclipped edge (estimate.lampfit_bloom)
and scored against the render's truth: every frame usable and near the clean frames' error.

A 240 x 160 camera with the default dataset's pixel pitch (10 um, 35 mm lens) at a 25 m gap:
the lamps are 0.05 m * 35 mm / 25 m / 10 um = 7.0 px in radius, above FIT_MAX_RADIUS_PX."""

from __future__ import annotations

import numpy as np
import pytest

from _datasets import render_preset
from test_camera_limits import NOISE  # shot and read noise, a 16-bit ADC that does not clip

pytestmark = pytest.mark.slow

SETS = [
    "camera.width_px=240",
    "camera.height_px=160",
    "camera.sensor_width_mm=2.4",
    "camera.sensor_height_mm=1.6",
    "sweep.gaps_m=[25]",
    "sweep.ego_speeds_mps=[0]",
    "sweep.target_speeds_mps=[0,15]",
    "sweep.n_frames=3",
]


def _errors(root, saturation_level=None):
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    ds = open_dataset(root)
    records, _ = estimate_dataset(ds, saturation_level=saturation_level)
    score_records(records, ds)
    e = np.array([r["err_comp_m"] for r in records if r["usable"]], float)
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan"), records


def test_large_saturated_lamps_are_measured_near_the_clean_error(tmp_path):
    from estimate.detect import FIT_MAX_RADIUS_PX

    clean, recs = _errors(render_preset(tmp_path / "clean", "paper", SETS, [NOISE]))
    assert {r["status"] for r in recs} == {"ok"}
    for bloom in (0.0, 1.0):
        sat = {"name": "saturation", "params": {"well_level": 0.5, "bloom": bloom}}
        root = render_preset(tmp_path / f"sat{bloom:g}", "paper", SETS, [NOISE, sat])
        err, recs = _errors(root)
        assert {r["status"] for r in recs} == {"saturated_fitted"}, [r["reason"] for r in recs]
        assert all(r["n_saturated"] > 0 for r in recs)
        # Each lamp's blob is larger than the plain fit takes: only the clipped edge fit did.
        assert all(r["lamp_centres"] == "fit" for r in recs)
        assert err < 1.5 * clean, (bloom, err, clean)
        if bloom:
            assert all("charge centroid" in r["reason"] for r in recs)
    assert FIT_MAX_RADIUS_PX < 7.0
