"""v2v compare-variants: the check a GPU session runs (CUDA against LLVM), exercised here with
two LLVM processes, which must agree exactly (same config, same seeds)."""

import pytest
import json
import subprocess

import numpy as np


def test_lamp_centroids_of_two_disks():
    from render.compare_variants import lamp_centroids

    v, u = np.mgrid[0:40, 0:80] + 0.5
    img = np.zeros((40, 80), np.float32)
    for cu in (20.3, 61.7):
        img[(u - cu) ** 2 + (v - 18.4) ** 2 < 16] = 1.0
    c = lamp_centroids(img, img)
    np.testing.assert_allclose(c, [[20.3, 18.4], [61.7, 18.4]], atol=0.1)  # binary r = 4 px disks


@pytest.mark.slow
def test_two_llvm_processes_agree_exactly(v2v_cmd, tmp_path):
    p = subprocess.run(
        v2v_cmd
        + [
            "compare-variants",
            "--variants",
            "llvm,llvm",
            "--preset",
            "small",
            "--frames",
            "2",
            "--tolerance-px",
            "0",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    rep = json.loads((tmp_path / "compare_variants.json").read_text())
    assert rep["pairs"][0]["max_centroid_diff_px"] == 0.0
    assert rep["timing"]["llvm_ad_rgb"]["next_frame_s"] > 0
    assert len(rep["results"][0]["frames"]) == 2
    assert "frames/s" in p.stdout


@pytest.mark.slow
def test_a_reference_run_is_compared_against(v2v_cmd, tmp_path):
    # What a GPU machine without LLVM does: compare its frames with LLVM results made here.
    base = ["compare-variants", "--preset", "small", "--frames", "2", "--tolerance-px", "0"]
    p = subprocess.run(
        v2v_cmd + base + ["--variants", "llvm", "--out", str(tmp_path / "ref")],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    p = subprocess.run(
        v2v_cmd
        + base
        + [
            "--variants",
            "llvm",
            "--out",
            str(tmp_path / "dev"),
            "--reference",
            str(tmp_path / "ref" / "compare_variants.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    rep = json.loads((tmp_path / "dev" / "compare_variants.json").read_text())
    assert len(rep["results"]) == 2 and rep["pairs"][0]["max_centroid_diff_px"] == 0.0
    p = subprocess.run(
        v2v_cmd
        + [
            "compare-variants",
            "--preset",
            "small",
            "--frames",
            "3",
            "--variants",
            "llvm",
            "--out",
            str(tmp_path / "x"),
            "--reference",
            str(tmp_path / "ref" / "compare_variants.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "was made with" in p.stderr
