"""diagnose at scale: the ranking on the frames that carry the candidates' information gives the
full ranking's verdict, a rerun with another model reads no frame, and the candidate fits on a
Dask cluster of two workers give the local run's results."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _datasets import render_small

# 2 ego speeds x 2 gaps, 6 frames each (360 x 240), the camera clock 12 ms late (hidden).
SETS = (
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[10,16]",
    "sweep.lateral_offsets_m=[0.5]",
    "sweep.n_frames=6",
    "camera.mount_height_m=1.2",
)
OFFSET = [{"name": "clock_offset", "params": {"offset_s": 0.012}}]
CANDIDATES = ["clock_offset", "lens_distortion", "readout_time"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return render_small(tmp_path_factory.mktemp("scale") / "co", SETS, OFFSET)


@pytest.fixture(scope="module")
def problem(dataset):
    from diagnose.data import load
    from diagnose.problem import Problem

    return Problem(load(dataset))


def test_choose_frames_keeps_the_share_of_every_column():
    from diagnose.subsample import choose_frames

    rng = np.random.default_rng(1)
    info = {("a", "x"): rng.exponential(size=40), ("b", "y"): rng.exponential(size=40) ** 4}
    idx = choose_frames(info, 0.9)
    for col in info.values():
        assert col[idx].sum() >= 0.9 * col.sum()
        # the fewest frames that reach it, counted independently (largest first) are all in
        need = np.searchsorted(np.cumsum(np.sort(col)[::-1]), 0.9 * col.sum()) + 1
        assert set(np.argsort(-col)[:need]) <= set(idx)
    # a concentrated column needs far fewer frames than a flat one
    assert len(choose_frames({("b", "y"): info[("b", "y")]}, 0.9)) < len(
        choose_frames({("a", "x"): info[("a", "x")]}, 0.9)
    )
    with pytest.raises(ValueError, match="share"):
        choose_frames(info, 0.0)


@pytest.mark.slow
def test_subsampled_ranking_gives_the_full_verdict(problem):
    from diagnose.select import select
    from diagnose.subsample import select_informed

    full = select(problem, [], n_null=1, names=CANDIDATES)
    sub = select_informed(problem, [], 0.8, names=CANDIDATES, n_null=1, min_frames=0)
    s = sub["subsampling"]
    assert s["applied"] and s["frames_ranked"] < s["frames"] == problem.obs.n
    assert min(s["information_kept"].values()) >= 0.8
    assert [f.name for f in sub["chosen"]] == [f.name for f in full["chosen"]] == ["clock_offset"]
    a, b = sub["chosen"][0], full["chosen"][0]
    # confirmed on all frames: the full fit's value within a tenth of its sigma, same sigma
    assert abs(a.values["offset_s"] - b.values["offset_s"]) < 0.1 * b.errors["offset_s"]
    assert a.errors["offset_s"] == pytest.approx(b.errors["offset_s"], rel=0.05)
    assert abs(a.values["offset_s"] - 0.012) < 5 * b.errors["offset_s"] + 2e-4
    row = s["confirmed_on_all_frames"][0]
    assert row["sigma_ratio"] >= 1.0 - 1e-9  # fewer frames never know it better
    off = select_informed(problem, [], None, names=CANDIDATES, n_null=1, min_frames=0)
    assert not off["subsampling"]["applied"] and off["subsampling"]["why"] == "turned off"


@pytest.mark.slow
def test_rerun_with_another_model_reads_no_frame(dataset, tmp_path, monkeypatch):
    from diagnose.pipeline import run

    monkeypatch.setenv("V2V_CACHE_DIR", str(tmp_path / "cache"))
    kw = dict(n_null=0, images=0, quiet=True, candidates=["clock_offset"])
    first = run(dataset, "paper", tmp_path / "a", **kw)
    assert first["summary"]["frames_measured_now"] == first["summary"]["frames"] == 24
    # the report and diagnosis.json say which frames the ranking ran on
    assert first["subsampling"]["why"] == "24 frames (< 240): all frames are ranked"
    assert "frames ranked" in (tmp_path / "a" / "report.html").read_text()
    model = tmp_path / "late.json"
    model.write_text(
        json.dumps(
            {"name": "late", "effects": [{"name": "clock_offset", "params": OFFSET[0]["params"]}]}
        )
    )
    second = run(dataset, model, tmp_path / "b", **kw)
    assert second["summary"]["frames_measured_now"] == 0
    assert second["summary"]["frames"] == 24
    # the model with the true offset fits: chi^2/dof far below the paper model's
    assert second["summary"]["chi2_dof"] < 0.1 * first["summary"]["chi2_dof"]


@pytest.mark.slow
def test_ranking_on_a_dask_cluster_equals_the_local_one(problem):
    from dask.distributed import LocalCluster

    from diagnose import parallel
    from diagnose.select import rank

    local = rank(problem, [], n_null=1, names=CANDIDATES[:2], workers=1)
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        parallel.on_cluster(cluster.scheduler_address),
    ):
        remote = rank(problem, [], n_null=1, names=CANDIDATES[:2])
    assert [f.row() for f in remote] == [f.row() for f in local]


def test_group_sums_are_the_one_hot_products():
    from effects.flicker_waveform import GROUP_SUMS_ABOVE, group_sums

    rng = np.random.default_rng(2)
    for n_groups in (3, GROUP_SUMS_ABOVE + 5):
        groups = rng.integers(0, n_groups - 1, size=300)  # (the last group has no member)
        x = rng.normal(size=(4, 2, 300))
        onehot = (groups[:, None] == np.arange(n_groups)[None]).astype(float)
        np.testing.assert_allclose(group_sums(x, groups, n_groups), x @ onehot, atol=1e-12)


def test_drift_sums_are_the_per_track_periodogram_at_each_drift():
    """drift_sums (each track's periodogram tabulated over its own frequency, interpolated)
    against the direct scan of every (frequency, drift) pair over every lamp (scan): the same
    at zero drift, within 1 % of the peak at drifts of 1 Hz/s over 0.15 s tracks 10 s
    apart; and track_members against a mask per track."""
    from effects.flicker_waveform import LampRows
    from effects.periodogram import Phasors, drift_sums, scan, track_members

    rng = np.random.default_rng(3)
    n_tracks, frames, n_rows = 30, 6, 5
    track = np.repeat(rng.permutation(n_tracks), 2 * frames)  # (ids out of order)
    # each track's frames about 1/36 s apart (+-3 ms: evenly spaced frames leave a track's two
    # amplitude components degenerate near half multiples of the frame rate, where its reduction
    # hangs on sub-cycle phases), the tracks 10 s apart; rows 30 us apart, 1 ms exposed
    jitter = np.repeat(rng.uniform(-3e-3, 3e-3, n_tracks * frames), 2)
    t_lamp = track * 10.0 + np.tile(np.repeat(np.arange(frames) / 36.0, 2), n_tracks) + jitter
    t = t_lamp[:, None] + 3e-5 * np.arange(n_rows)[None]
    f_true = 731.0
    y = (
        1.0
        + 0.05 * np.cos(2 * np.pi * (f_true * t_lamp + track * 0.37))
        + 0.01 * rng.normal(size=len(track))
    )
    rows = LampRows(
        W=np.full((len(track), n_rows), 1.0 / n_rows),
        t=t,
        exposure=np.full(len(track), 1e-3),
        y=y,
        w=np.full(len(track), 1e4),
        track=track,
        vv=np.zeros((len(track), n_rows)),
        rv=np.zeros(len(track)),
        sv=np.ones(len(track)),
    )
    members = track_members(track)
    assert [list(m) for m in members] == [list(np.flatnonzero(track == k)) for k in range(30)]
    band = (600.0, 900.0)
    ph = Phasors(rows, band)
    groups = np.unique(track, return_inverse=True)[1]
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    f1 = np.linspace(650.0, 850.0, 400)
    scale = float(np.average(y, weights=rows.w))
    for a1 in (np.array([0.0]), np.array([-1.0, 0.0, 1.0])):
        ff, aa = (x.ravel() for x in np.meshgrid(f1, a1, indexing="ij"))
        direct = scan(ph, rows, ff, aa, t_ref, groups, shared_scale=True)[0]
        direct = direct.reshape(len(f1), len(a1))
        fast = drift_sums(ph, rows, groups, f1, a1, t_ref, scale)
        tol = 1e-9 if len(a1) == 1 else 0.01
        np.testing.assert_allclose(fast, direct, atol=tol * direct.max())
        assert abs(f1[direct[:, a1 == 0].argmax()] - f_true) < 1.0  # (the scan finds it)
