"""Per-target lamp geometry in the joint covariance and the report (issue 27): a truck's
separation error, profiled beside lamp_geometry's Params, is a parameter of the chosen model's
joint covariance (diagnose.profiled_params via diagnose.identifiability) with its correlations,
and report.html shows it in the identifiability table and the ranking's fitted values.

Data: tests/test_targets.py's 16 frames (8 tracks of 2 behind a car, lamps 1.0 m, and a truck
declared 1.6 m whose lamps are really 1.7 m apart), sensor noise on. Expected: the joint
covariance re-derived here from forward differences of the residuals, each column built by
moving one value of the effect (its Params, or the truck's pair) by hand.
"""

import json

import numpy as np
import pytest

from _datasets import render_small
from test_targets import NOISE, TWO

pytestmark = pytest.mark.slow

KEY = "target_errors_m.truck.separation_error_m"


@pytest.fixture(scope="module")
def truck(tmp_path_factory):
    from diagnose.data import load
    from diagnose.fit import fit_effect
    from diagnose.problem import Problem

    root = tmp_path_factory.mktemp("trust_targets")
    wrong = {"separation_error_m": 0.0, "target_errors_m": {"truck": {"separation_error_m": 0.1}}}
    ds = render_small(root / "two", TWO, [{"name": "lamp_geometry", "params": wrong}, NOISE])
    prob = Problem(load(ds))
    return ds, prob, fit_effect(prob, "lamp_geometry")


def _effect(values: dict, target_errors: dict):
    from effects.library.lamp_geometry import LampGeometry

    return LampGeometry(**values, target_errors_m=target_errors)


def test_a_targets_profiled_pair_is_in_the_joint_covariance(truck):
    from diagnose.identifiability import identifiability

    _, prob, fr = truck
    ident = identifiability(prob, [], [fr])
    labels = ident["labels"]
    targets = fr.profiled["target_errors_m"]
    assert f"lamp_geometry.{KEY}" in labels, labels
    assert f"lamp_geometry.{KEY.replace('separation', 'height')}" in labels
    # the same covariance from forward differences written here
    names = ["separation_error_m", "height_error_m"]
    x0 = [fr.values[n] for n in names] + [targets["truck"][n] for n in names]
    steps = [1e-4] * 4

    def residual(x):
        e = _effect(dict(zip(names, x[:2])), {"truck": dict(zip(names, x[2:]))})
        return prob.evaluate([e])["r"]

    r0 = residual(np.array(x0))
    J = np.stack(
        [(residual(np.array(x0) + h * np.eye(4)[i]) - r0) / h for i, h in enumerate(steps)], 1
    )
    s2 = max(float(r0 @ r0) / (len(r0) - 4), 1.0)
    cov = np.linalg.inv(J.T @ J) * s2
    sd = np.sqrt(np.diag(cov))
    order = [labels.index(f"lamp_geometry.{n}") for n in names]
    order += [labels.index(f"lamp_geometry.target_errors_m.truck.{n}") for n in names]
    got_sd = np.array(ident["sigma"])[order]
    assert got_sd == pytest.approx(sd, rel=0.05), (got_sd, sd)
    corr = np.array(ident["correlation"])[np.ix_(order, order)]
    assert corr == pytest.approx(cov / np.outer(sd, sd), abs=0.05)
    row = next(p for p in ident["parameters"] if p["parameter"] == f"lamp_geometry.{KEY}")
    assert 1.6 + row["value"] == pytest.approx(1.7, rel=0.02)
    assert row["observable_from"], row  # (the truck's tracks)


def test_the_report_shows_each_targets_values_and_correlations(truck, tmp_path):
    from diagnose.cli import main

    ds, _, _ = truck
    out = tmp_path / "report"
    args = ["--dataset", str(ds), "--add", "lamp_geometry", "--images", "0", "--quiet"]
    assert main(args + ["--out", str(out)]) == 0
    result = json.loads((out / "diagnosis.json").read_text())
    labels = [p["parameter"] for p in result["identifiability"]["parameters"]]
    assert f"lamp_geometry.{KEY}" in labels, labels
    text = (out / "report.html").read_text()
    table = text.split('<table id="identifiability"', 1)[1].split("</table>", 1)[0]
    assert f"<td>lamp_geometry.{KEY}</td>" in table
    # (with --add only: the added model's joint covariance, no ranking table)
    assert "Ranking skipped" in text
    # a ranking row of the same fit (as a ranked run writes it): its fitted values +- 1 sigma
    # hold the truck's pair
    from diagnose.report import page

    row = result["added"][0]
    page.write_html(tmp_path, {**result, "ranking": [row], "ranking_done": True}, "", "", [])
    ranking = (tmp_path / "report.html").read_text().split('<table id="ranking"', 1)[1]
    cells = ranking.split("</table>", 1)[0]
    sep = row["profiled"]["target_errors_m"]["truck"]["separation_error_m"]
    assert f"{KEY} = {sep:.4g} \u00b1 " in cells, cells[:400]
