"""diagnose on a colour mosaic whose lamps saturate (issue 25): the clipped frames measured by the
per-site fit, the clipped sites censored, kept and flagged, and a hidden effect found on them.

A real Mitsuba render of the small preset (360 x 240) at 8 m: an RGGB mosaic declared in the
header (color_filter_array: site gains R 1, G 0.1, B 0.03), sensor noise, the well at half the
lamps' level without blooming (saturation: R clips, G and B do not) and a 5 ms clock offset
hidden (the header's stamps 5 ms off). Expected values from the truth: the offset, and the
lamps' image positions the truth's scene predicts with that offset (diagnose.predict of the
true model: the rendered trajectories, not a fit).
"""

import numpy as np
import pytest

from _datasets import diagnose_in_this_process, render_small

pytestmark = pytest.mark.slow

OFFSET_S = 0.005
SETS = [
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8]",
    "sweep.lateral_offsets_m=[0]",
    "sweep.n_frames=4",
    "camera.mount_height_m=1.2",
]
EFFECTS = [
    {"name": "color_filter_array", "params": {}},
    {"name": "sensor_noise", "params": {}},
    {"name": "saturation", "params": {"well_level": 0.5, "bloom": 0}},
    {"name": "clock_offset", "params": {"offset_s": OFFSET_S}},
]
CANDIDATES = ["clock_offset", "readout_time", "speedometer", "camera_attitude"]


def test_saturated_mosaic_frames_are_kept_and_the_hidden_offset_found(tmp_path):
    from diagnose.data import load
    from diagnose.fit import make_effect
    from diagnose.problem import Problem
    from diagnose.subsample import select_informed
    from frames.dataset import open_dataset
    from frames.exr import read_signal

    root = render_small(tmp_path / "clipped", SETS, EFFECTS)
    paths = open_dataset(root).frame_paths
    # The case: every frame's R sites reach the declared white level.
    for path in paths.values():
        meta, signal = read_signal(path)
        assert np.nanmax(signal) >= 0.999 * meta.white_level
    obs = load(root)
    # Kept (before: "no usable frame", every one dropped as saturated), each flagged.
    assert obs.n >= 6 and obs.saturated.all(), (obs.n, obs.dropped)
    assert len(obs.dropped) == len(paths) - obs.n
    assert all(why.startswith("saturated") for why in obs.dropped.values()), obs.dropped
    assert any(f"{obs.n} saturated_fitted" in n for n in obs.notes), obs.notes
    # Never the clipped values as linear (a clipped core read so loses the charge above the
    # well, half of it here, and reads flat): size and flux from the fit, checked below.
    assert np.isfinite(obs.m2).all() and np.isfinite(obs.flux).all()
    assert np.isnan(obs.ptc_sd[:, :2]).all()  # (no photon transfer inside a clipped core)
    prob = Problem(obs)
    truth = prob.evaluate([make_effect("clock_offset", {"offset_s": OFFSET_S})])
    miss = np.sqrt(np.mean((obs.uv - truth["pred"]["uv"]) ** 2))
    ignored = np.sqrt(np.mean((obs.uv - prob.evaluate([])["pred"]["uv"]) ** 2))
    assert miss < 0.05 and ignored > 5 * miss, (miss, ignored)
    # The size and flux the truth's scene predicts (the flux up to the camera's unknown scale).
    size = np.sqrt(obs.m2) / truth["pred"]["size"]
    assert np.abs(size - 1).max() < 0.05, size
    assert np.std(np.log(obs.flux / truth["pred"]["flux"])) < 0.05
    with diagnose_in_this_process():
        sel = select_informed(prob, [], names=CANDIDATES, n_null=2)
    assert [f.name for f in sel["chosen"]] == ["clock_offset"], sel["ranking"][:2]
    assert sel["chosen"][0].values["offset_s"] == pytest.approx(OFFSET_S, rel=0.05)
