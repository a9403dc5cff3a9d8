"""render-dataset over a real Dask cluster (two worker processes) gives the local run's bytes."""

from __future__ import annotations

import warnings

import pytest

from _datasets import SMALL_SETS, frame_bytes, reference, render_args, v2v
from frames.verify import verify_dataset


pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def _small_cfg():
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the small preset keeps the paper's readout overrun
        return load_config(apply_overrides(preset("small"), list(SMALL_SETS)))


def test_cluster_render_is_byte_identical_to_a_local_one(cluster, tmp_path):
    from render.dataset import render_dataset

    out = tmp_path / "ds"
    rep = render_dataset(_small_cfg(), out, quiet=True, scheduler=cluster.scheduler_address)
    assert not rep.failed and len(rep.rendered) == 8
    ref = reference()
    assert frame_bytes(out) == frame_bytes(ref)
    assert (out / "checksums.sha256").read_bytes() == (ref / "checksums.sha256").read_bytes()
    assert verify_dataset(out).ok
    log = (out / "render.log").read_text()
    assert f"on the Dask cluster at {cluster.scheduler_address}" in log


def test_frames_are_spread_over_both_workers_and_failures_stay_per_frame(cluster, tmp_path):
    from render.dataset import prepare
    from render.distributed import render_on_cluster
    from scenes.track import FrameRef

    cfg = _small_cfg()
    out = tmp_path / "ds"
    frames, _ = prepare(cfg, out)
    bogus = FrameRef("t099_f00000", 99, 0, 0.0)  # a track the config does not have
    results = dict(render_on_cluster(cfg, out, frames + [bogus], cluster.scheduler_address))
    assert set(results) == {f.frame_id for f in frames} | {"t099_f00000"}
    assert isinstance(results.pop("t099_f00000"), Exception)  # reported, not raised
    workers = {info["worker"] for _, _, info in results.values()}
    assert workers == set(cluster.scheduler_info["workers"]) and len(workers) == 2


def test_cli_scheduler_option_resumes_on_the_cluster(cluster, tmp_path):
    """The CLI path: a dataset with two frames missing is completed by the cluster."""
    from render.dataset import render_dataset

    out = tmp_path / "ds"
    render_dataset(_small_cfg(), out, quiet=True)
    for p in sorted((out / "frames").iterdir())[2:4]:
        p.unlink()
    res = v2v(*render_args(out), "--scheduler", cluster.scheduler_address, check=True)
    assert "2 rendered now, 6 already complete, 0 failed" in res.stdout
    assert frame_bytes(out) == frame_bytes(reference())


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    res = v2v(*render_args(tmp_path / "ds"), "--scheduler", "tcp://127.0.0.1:1", timeout=120)
    assert res.returncode == 2
    assert "tcp://127.0.0.1:1" in res.stderr and "dask scheduler" in res.stderr.lower()


def test_evaluation_on_the_cluster_matches_a_local_one(cluster, tmp_path):
    """estimate.evaluate with --scheduler: the per-frame detection runs on the workers and the
    results table is the same as a local run's."""
    from estimate.evaluate import evaluate

    ref = reference()
    _, local = evaluate(ref, tmp_path / "local", plots=False)
    _, remote = evaluate(ref, tmp_path / "remote", plots=False, scheduler=cluster.scheduler_address)
    assert (local / "frames.csv").read_bytes() == (remote / "frames.csv").read_bytes()
    assert "ok" in (local / "frames.csv").read_text()


def test_bench_scale_part_times_frames_here_and_on_the_cluster(cluster):
    """`v2v bench`'s scale part on the small preset (its figures come from `make bench` on the
    paper sweep): a rate for each side, the extrapolation that rate implies, memory per worker."""
    from bench.scale import scale, summary_lines
    from scenes.presets import preset
    from scenes.track import frame_schedule
    from scenes.config import load_config

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        n_frames = len(frame_schedule(load_config(preset("small"))))
    res = scale("small", n=2, scheduler=cluster.scheduler_address)
    assert res["frames_in_preset"] == n_frames and res["wall_time"].startswith("extrapolated")
    assert res["dask"]["workers"] == 2 and len(res["dask"]["peak_rss_bytes_per_worker"]) == 2
    for side in ("local", "dask"):
        r = res[side]
        assert r["frames"] == 2 and r["s_per_frame"] > 0
        assert r["extrapolated_hours"] == r["s_per_frame"] * n_frames / 3600
    assert res["local"]["peak_rss_bytes"] > 50 * 2**20
    assert all(b > 50 * 2**20 for b in res["dask"]["peak_rss_bytes_per_worker"])
    assert len(summary_lines(res)) == 2
