"""The bench's write-path and evaluate parts run end to end (small frames: the figures
themselves come from `make bench` at full resolution)."""

from __future__ import annotations

import pytest
import math

from bench.pipeline import bench_evaluate, bench_write_path


def test_write_path_and_evaluate_parts(tmp_path):
    w = bench_write_path(frames_per_block=2, rounds=1, preset_name="small")
    assert len(w["render_alone_s"]) == len(w["end_to_end_s"]) == 2
    assert (w["width_px"], w["height_px"]) == (360, 240)
    assert w["end_to_end_over_render"] == w["end_to_end_median_s"] / w["render_alone_median_s"]
    assert w["one_frame_sequential"]["file_bytes"] > 1000
    assert math.isfinite(w["cpu_end_to_end_over_render"])
    ds = tmp_path / "small"
    v = bench_evaluate(ds, preset_name="small")
    from scenes.config import load_config
    from scenes.presets import preset
    from scenes.track import frame_schedule

    n = len(frame_schedule(load_config(preset("small"))))
    assert v["frames"] == v["frames_rendered_now"] == n > 2 and v["marginal_frames_per_s"] > 0
    again = bench_evaluate(ds, preset_name="small")  # the dataset is reused, not re-rendered
    assert again["frames_rendered_now"] == 0 and again["dataset_render_wall_s"] is None


@pytest.mark.slow
def test_diagnose_part_times_the_ladder_and_the_ranking(tmp_path):
    from bench.pipeline import bench_diagnose

    # (two candidates, not the library: the figures come from `make bench`)
    g = bench_diagnose(
        tmp_path / "small", preset_name="small", candidates=["clock_offset", "readout_time"]
    )
    assert (
        0 < g["ladder_given_values_s"] and 0 < g["full_ranking_s"] and 0 < g["first_measurement_s"]
    )
    assert g["workers"] >= 1 and g["ranking_speedup_of_workers"] > 0
    assert g["add"].startswith("clock_offset:") and g["candidates"] == [
        "clock_offset",
        "readout_time",
    ]


def test_an_only_run_keeps_the_other_parts_and_says_which_run_measured_each():
    from bench.cli import merged

    full = merged(
        None,
        {
            "machine": {"cpus": 2},
            "render": {"r": 1},
            "estimate": {"e": 1},
            "write": {"w": 1},
            "end_to_end_over_render": 1.1,
            "evaluate": {"v": 1},
            "diagnose": {"d": 1},
        },
        ("render", "write", "evaluate", "diagnose"),
        {"utc": "t0", "commit": "a"},
    )
    again = merged(
        full,
        {"machine": {"cpus": 2}, "diagnose": {"d": 2}},
        ("diagnose",),
        {"utc": "t1", "commit": "b"},
    )
    assert again["diagnose"] == {"d": 2} and again["end_to_end_over_render"] == 1.1
    assert again["render"] == {"r": 1} and again["estimate"] == {"e": 1}
    assert again["measured"]["diagnose"] == {
        "utc": "t1",
        "commit": "b",
        "parts_in_that_run": ["diagnose"],
    }
    assert again["measured"]["write"]["utc"] == "t0"
    assert again["measured"]["write"]["parts_in_that_run"] == [
        "render",
        "write",
        "evaluate",
        "diagnose",
    ]
    # A part run again replaces all of its keys (none of the old run's left behind).
    redo = merged(again, {"write": {"w": 3}}, ("write",), {"utc": "t2", "commit": "c"})
    assert "end_to_end_over_render" not in redo and redo["write"] == {"w": 3}
