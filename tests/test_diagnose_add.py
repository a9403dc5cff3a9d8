"""The ``--add`` ladder as a user runs it (``v2v diagnose --add A --add B``, a fresh process) on
a small render (360x240, 32 frames) with two hidden effects: each step fits the added effect
on the model so far and refits the additions jointly, so the position error falls step by
step to the clean data's level; given values stay; bad values are refused before any work."""

import json
import os
import re

import pytest

from _datasets import v2v
from test_diagnose_hidden import HIDDEN, HIDDEN_MILD, _model_pos_rms, _render

TWO = [
    {"name": "clock_offset", "params": HIDDEN["clock_offset"]},
    {"name": "lens_distortion", "params": HIDDEN_MILD["lens_distortion"][0]},
]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("add")
    return {"clean": _render(root, "clean", []), "two": _render(root, "two", TWO), "root": root}


def _diagnose(datasets, name, *args):
    out = datasets["root"] / f"report_{name}"
    p = v2v(
        "diagnose",
        "--dataset",
        str(datasets["two"]),
        "--out",
        str(out),
        "--images",
        "0",
        *args,
        timeout=300,
        check=True,
    )
    return p, json.loads((out / "diagnosis.json").read_text()), (out / "report.html").read_text()


@pytest.mark.slow
def test_add_ladder_falls_monotonically_to_the_clean_error(datasets):
    p, d, html = _diagnose(datasets, "add", "--add", "clock_offset", "--add", "lens_distortion")
    steps = d["ladder"]
    assert [s["step"] for s in steps] == ["model", "+ clock_offset", "+ lens_distortion"]
    pos = [s["pos_rms_m"] for s in steps]
    chi2 = [s["chi2_dof"] for s in steps]
    assert pos[0] > pos[1] > pos[2] and chi2[0] > chi2[1] > chi2[2], (pos, chi2)
    assert not any(s["worse_than_previous"] for s in steps)
    clean = _model_pos_rms(datasets["clean"])
    assert pos[0] > 5 * clean  # the two effects matter
    assert pos[-1] <= 1.5 * clean, (pos, clean)  # and the ladder's end fixes them
    # the last step's effects are the joint fit: the clock offset refitted beside the lens
    final = {e["name"]: e["params"] for e in steps[-1]["effects"]}
    assert abs(final["clock_offset"]["offset_s"] - 0.005) <= 0.2 * 0.005, final
    assert final["lens_distortion"]["k1"] < 0
    assert [a["effect"] for a in d["added"]] == ["clock_offset", "lens_distortion"]
    # --add without --rank: no ranking, and every output says so
    assert d["ranking_done"] is False and d["ranking"] == [] and d["chosen"] == []
    assert d["summary"]["verdict"]["ranking_skipped"]
    assert "ranking skipped" in p.stdout and "Ranking skipped" in html
    assert "diagnose: ranking" not in p.stderr
    # progress on stderr (frames.progress), one line per stage step (not a terminal: no CR)
    assert re.search(
        r"diagnose: --add step 2/2 \(lens_distortion\) \[#+\] 2/2 .* fits/s", p.stderr
    ), p.stderr
    assert "\r" not in p.stderr
    # the noise floors every chi^2 used, measured on these frames, and where they came from
    nf = d["summary"]["noise_floors"]
    assert (
        nf["source"].startswith("measured") and nf["measured"]["combinations"]["centroid"] >= 4
    ), nf
    assert (
        0 < nf["centroid_px"] <= 0.02 and 0 < nf["size_px"] <= 0.035 and 0 < nf["flux_log"] <= 0.03
    )
    assert f"noise floors: centroid {nf['centroid_px']:.3g} px" in p.stdout
    assert "noise floors from" in html and "measured: 2.5 x the robust scatter" in html


@pytest.mark.slow
def test_given_values_stay_fixed(datasets):
    # 4 ms given where the data hold 5 ms: the value stays at 4 ms through every step, the
    # lens is fitted around it, and nothing is printed (--quiet).
    p, d, _ = _diagnose(
        datasets,
        "hold",
        "--add",
        "clock_offset:offset_s=0.004",
        "--add",
        "lens_distortion",
        "--quiet",
    )
    assert p.stdout == "" and p.stderr == ""
    for s in d["ladder"][1:]:
        clock = next(e for e in s["effects"] if e["name"] == "clock_offset")
        assert clock["params"]["offset_s"] == 0.004
    rows = {a["effect"]: a for a in d["added"]}
    assert (
        rows["clock_offset"]["held"] == {"offset_s": 0.004} and rows["clock_offset"]["values"] == {}
    )
    assert set(rows["lens_distortion"]["values"]) == {"k1", "p1", "p2"}
    pos = [s["pos_rms_m"] for s in d["ladder"]]
    assert pos[0] > pos[1] > pos[2], pos


@pytest.mark.slow
def test_a_step_that_worsens_chi2_is_flagged(datasets):
    # Every value given (nothing fitted): a strong lens on data without one makes it worse.
    p, d, html = _diagnose(
        datasets,
        "worse",
        "--add",
        "clock_offset:offset_s=0.005",
        "--add",
        "lens_distortion:k1=0.3,p1=0,p2=0",
    )
    steps = d["ladder"]
    assert [s["worse_than_previous"] for s in steps] == [False, False, True]
    assert steps[2]["chi2_dof"] > steps[1]["chi2_dof"]
    assert re.search(r"\+ lens_distortion .*WORSE", p.stdout), p.stdout
    assert "WORSE: chi2/dof rose at this step" in html


@pytest.mark.parametrize(
    "spec, message",
    [
        ("clock_ofset", "unknown effect 'clock_ofset'; did you mean 'clock_offset'?"),
        ("lens_distortion:k3=0.1", "effect 'lens_distortion' has no parameter 'k3'"),
        (
            "lens_distortion:k1=0.9",
            "lens_distortion.k1 = 0.9 is out of range: expected -0.5 <= k1 <= 0.5",
        ),
        (
            "clock_offset:offset_s=soon",
            "clock_offset.offset_s = 'soon': expected offset_s=NUMBER s",
        ),
    ],
)
def test_bad_add_is_refused_before_any_work(tmp_path, spec, message):
    # The dataset does not even exist: the --add value is checked first.
    p = v2v("diagnose", "--dataset", str(tmp_path / "nothing"), "--add", spec, timeout=60)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert message in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and not os.path.exists(tmp_path / "nothing")
