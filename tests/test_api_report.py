"""The README's Python API example, run as written; the tidy Parquet tables it leaves, checked
against the CSV, truth.csv and diagnosis.json; the interactive report it makes, loaded in a real
headless Chromium (Debian's chromium + chromium-driver, through Selenium).

One module-scoped run of the example (a real render, evaluate and diagnose) feeds every test."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _datasets import ROOT

pytestmark = pytest.mark.slow

# Columns that are counts, labels or ratios (no unit); every other numeric column names its unit.
UNITLESS = {
    "track",
    "frame_index",
    "n_blobs",
    "n_saturated",
    "usable",
    "background",
    "noise",
    "threshold",
    "rank",
    "step_index",
    "chi2_reduction",
    "delta_bic",
    "p_calibrated",
    "value",
    "sigma",
    "chi2_dof",
    "row_first",
    "row_last",
    "chosen",
    "p_is_lower_bound",
    "lateral_over_distance",
}  # m / m (diagnose.structure: the lamps' bearing)
UNIT_SUFFIXES = ("_px", "_m", "_s", "_mps")


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the Python API section has one example"
    return blocks[0]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    where = tmp_path_factory.mktemp("api")
    here = os.getcwd()
    os.chdir(where)
    try:
        ns: dict = {}
        exec(compile(readme_example(), "README.md (Python API)", "exec"), ns)
    finally:
        os.chdir(here)
    ns["where"] = where
    return ns


def test_readme_example_finds_the_hidden_clock_offset(example):
    dg, ev = example["dg"], example["ev"]
    assert dg.attributed == ["clock_offset"]
    fitted = dg.ranking.query("effect == 'clock_offset' and parameter == 'offset_s'")["value"]
    assert abs(float(fitted.iloc[0]) - 0.005) < 0.0005  # hidden: 5 ms
    assert list(dg.ladder["step"]) == ["model", "+ clock_offset"]
    assert dg.ladder["pos_rms_m"].iloc[1] < 0.2 * dg.ladder["pos_rms_m"].iloc[0]
    rms = ev.rms_by_method()
    assert rms["compensated"] < 0.1 * rms["uncompensated"]
    assert (
        len(example["worst"]) == 3 and (example["where"] / "t000_f00000.png").stat().st_size > 5000
    )
    assert dg.report == example["where"].resolve() / "results" / "diagnose" / "co" / "report.html"
    # evaluate names its folder after the dataset's name (the preset's, here), as the CLI does.
    assert dg.report.is_file() and ev.out == example["where"].resolve() / "results" / "small"


def _numeric_columns_have_units(df):
    for c in df.columns:
        if pd.api.types.is_numeric_dtype(df[c]) and c not in UNITLESS:
            assert c.endswith(UNIT_SUFFIXES), f"column {c!r} names no unit"


def test_evaluation_parquet_is_tidy_and_agrees_with_csv_and_truth(example):
    res = example["ev"].out
    with open(res / "frames.csv", newline="") as f:
        rows = {r["frame_id"]: r for r in csv.DictReader(f)}
    with open(example["where"] / "data" / "co" / "truth.csv", newline="") as f:
        truth = {r["frame_id"]: r for r in csv.DictReader(f)}
    frames, lamps, est = (
        pd.read_parquet(res / f"{n}.parquet") for n in ("frames", "lamps", "estimates")
    )
    assert len(frames) == len(rows) == 16 and frames["frame_id"].is_unique
    assert len(lamps) == 2 * len(rows) and set(lamps["lamp"]) == {"left", "right"}
    assert len(est) == 3 * len(rows) and not est.duplicated(["frame_id", "method"]).any()
    for t in (frames, lamps, est):
        _numeric_columns_have_units(t)
    for _, r in lamps.iterrows():
        assert r["u_px"] == pytest.approx(float(rows[r["frame_id"]][f"u_{r['lamp']}_px"]), abs=1e-9)
    # The error column is the estimate minus truth.csv's relative position, re-derived here.
    for _, r in est[est["method"] == "compensated"].iterrows():
        t = truth[r["frame_id"]]
        d = np.array([r["x_m"], r["y_m"], r["z_m"]]) - [float(t[f"rel_{k}_m"]) for k in "xyz"]
        assert r["err_m"] == pytest.approx(float(np.linalg.norm(d)), rel=1e-9, abs=1e-12)


def test_diagnosis_parquet_is_tidy_and_agrees_with_the_json(example):
    out = example["where"] / "results" / "diagnose" / "co"
    result = json.loads((out / "diagnosis.json").read_text())
    everything = pd.read_parquet(out / "residuals.parquet")
    # the model's rows, then the final model's on the same frames (where effects were added)
    final = result.get("frames_final", {"model": None, "frames": []})
    assert len(everything) == 2 * (len(result["frames"]) + len(final["frames"]))
    res = everything[everything["model"] == result["model"]]
    assert len(res) == 2 * len(result["frames"])
    for f in result["frames"]:
        mine = res[res["frame_id"] == f["frame_id"]].set_index("lamp")
        assert mine.loc["left", "residual_u_px"] == f["residual_px"][0][0]
        assert mine.loc["right", "residual_v_px"] == f["residual_px"][1][1]
        assert mine.loc["left", "distance_m"] == f["distance_m"]
    after = everything[everything["model"] == final["model"]]
    for f in final["frames"]:
        mine = after[after["frame_id"] == f["frame_id"]].set_index("lamp")
        assert mine.loc["right", "residual_u_px"] == f["residual_px"][1][0]
    ladder = pd.read_parquet(out / "ladder.parquet")
    assert list(ladder["pos_rms_m"]) == [s["pos_rms_m"] for s in result["ladder"]]
    strata = pd.read_parquet(out / "ladder_strata.parquet")
    assert len(strata) == sum(len(s["strata_pos_rms_m"]) for s in result["ladder"])
    ranking = pd.read_parquet(out / "ranking.parquet")
    assert len(ranking) == sum(max(1, len(r["values"])) for r in result["ranking"])
    for t in (res, ladder, strata, ranking, pd.read_parquet(out / "diagnose_frames.parquet")):
        _numeric_columns_have_units(t)


@pytest.mark.parametrize("rows, cols", [(1, 1), (2, 3), (2, 11), (3, 7)])
def test_subplot_grid_is_the_layout_plotly_lays_out(rows, cols):
    """The report builds its figures as plain dicts (plotly's figure objects cost seconds):
    the grid must be make_subplots' own, axis for axis, to the last bit."""
    from plotly.subplots import make_subplots
    import plotly.io as pio
    from diagnose.report.figures import subplot_grid

    ref = make_subplots(
        rows=rows, cols=cols, shared_yaxes="rows", horizontal_spacing=0.012, vertical_spacing=0.16
    )
    layout = json.loads(pio.to_json(ref, validate=False))["layout"]
    layout.pop("template")  # (plotly's default one; the report sets its own)
    assert subplot_grid(rows, cols, 0.012, 0.16) == layout


def test_report_figures_pass_plotlys_own_validation(example):
    """Every figure embedded in the report, rebuilt with plotly's validating figure object:
    an unknown or misspelt property raises there."""
    import plotly.graph_objects as go

    page = example["dg"].report.read_text()
    data = json.loads(
        re.search(r'id="v2v-data">(.*?)</script>', page, re.S).group(1).replace("<\\/", "</")
    )
    assert set(data["figures"]) == {"residual-plot", "position-plot"}
    for name, fig in data["figures"].items():
        checked = go.Figure(data=fig["data"], layout=fig["layout"])
        assert len(checked.data) == len(fig["data"]) > 0, name


def _browser():
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.fail(
            "the report's browser test needs Debian's chromium and chromium-driver "
            "(./setup.sh installs them with apt)"
        )
    os.environ.setdefault("SE_OFFLINE", "true")  # Selenium Manager must not download
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        "--allow-file-access-from-files",
    ):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=opts)


def test_report_in_a_headless_browser(example):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    report = example["dg"].report
    page = report.read_text()
    # Self-contained: no script, stylesheet or image fetched from anywhere.
    assert not re.search(r'<(script|img|link)[^>]+(src|href)="(https?:)?//', page)
    b = _browser()
    try:
        b.get(report.as_uri())
        wait = WebDriverWait(b, 60)
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#residual-plot .legend"))
        wait.until(
            lambda d: len(d.find_elements(By.CSS_SELECTOR, "#frame-view .panel .colorbar")) == 6
        )
        severe = [e for e in b.get_log("browser") if e["level"] == "SEVERE"]
        assert severe == [], severe
        assert "adding clock_offset brings it to" in b.find_element(By.ID, "verdict").text
        legend = b.find_element(By.CSS_SELECTOR, "#residual-plot .legend").text
        for name in (
            "left lamp, paper",
            "right lamp, paper",
            "right lamp, paper + clock_offset",
            "±2σ declared centroid noise",
        ):
            assert name in legend
        titles = [t.text for t in b.find_elements(By.CSS_SELECTOR, "#frame-view .gtitle")]
        worst = example["dg"].result["summary"]["worst_frame"]
        assert f"{worst}, left lamp: measured" in titles
        assert "left lamp: rendered prediction, model paper + clock_offset" in titles
        assert "right lamp: difference, measured − prediction" in titles
        legend = b.find_element(By.ID, "frame-legend").text
        for name in ("measured centroid", "predicted: paper", "predicted: paper + clock_offset"):
            assert name in legend
        bars = " ".join(t.text for t in b.find_elements(By.CSS_SELECTOR, "#frame-view .cbtitle"))
        assert "radiance, W m⁻² sr⁻¹" in bars and "measured − predicted" in bars
        # Hover data: each residual point carries its frame id.
        ids = b.execute_script("return document.getElementById('residual-plot').data[0].customdata")
        assert {i[0] for i in ids} == {f["frame_id"] for f in example["dg"].result["frames"]}
        # A frame without a rendered prediction says so instead of showing nothing.
        other = next(
            f["frame_id"] for f in example["dg"].result["frames"] if f["frame_id"] != worst
        )
        b.execute_script("window.v2vShowFrame(arguments[0])", other)
        assert b.find_elements(By.CSS_SELECTOR, "#frame-view .missing")
        assert other in b.find_element(By.ID, "frame-title").text
        # Sortable tables: clicking a header orders the rows by it, numbers as numbers.
        table = b.find_element(By.ID, "ranking")
        header = [
            th for th in table.find_elements(By.TAG_NAME, "th") if th.text.startswith("dBIC")
        ][0]
        col = [th.text for th in table.find_elements(By.TAG_NAME, "th")].index(header.text)
        header.click()
        vals = [
            float(tr.find_elements(By.TAG_NAME, "td")[col].text)
            for tr in table.find_elements(By.CSS_SELECTOR, "tbody tr")
        ]
        assert vals == sorted(vals) and len(vals) > 3
        assert [e for e in b.get_log("browser") if e["level"] == "SEVERE"] == []
        # The 1400 px wide screenshot a person looks at (kept beside the report).
        b.execute_script("window.v2vShowFrame(arguments[0])", worst)
        h = b.execute_script("return document.documentElement.scrollHeight")
        b.set_window_size(1400, min(int(h) + 100, 8000))
        shot = report.with_name("report_1400px.png")
        b.save_screenshot(str(shot))
        assert shot.stat().st_size > 50_000
        keep = os.environ.get("V2V_KEEP_REPORT_SHOT")
        if keep:
            shutil.copy(shot, keep)
    finally:
        b.quit()
    assert math.isfinite(example["dg"].ladder["chi2_dof"].iloc[-1])


def test_observability_table_is_shown_when_the_result_has_one(example, tmp_path):
    from diagnose.report import page

    result = dict(example["dg"].result)
    assert "observability" not in result
    page.write_html(tmp_path, result, "", "", [])
    assert 'id="observability"' not in (tmp_path / "report.html").read_text()
    result["observability"] = {
        "clock_offset": {"sigma_s": 2.6e-05, "confounded_with": "readout_time"}
    }
    page.write_html(tmp_path, result, "", "", [])
    page = (tmp_path / "report.html").read_text()
    table = page.split('<table id="observability" class="sortable">', 1)[1].split("</table>")[0]
    assert "<th>name</th><th>sigma_s</th><th>confounded_with</th>" in table
    assert "<td>clock_offset</td><td>2.6e-05</td><td>readout_time</td>" in table


def _report_files(folder: Path) -> dict:
    """What diagnose draws into its folder: the page and the PNGs (not the browser test's shot)."""
    return {
        p.name: p.read_bytes()
        for p in sorted(folder.iterdir())
        if p.suffix in (".html", ".png") and p.name != "report_1400px.png"
    }


def test_report_is_redrawn_from_diagnosis_json_alone(example, tmp_path):
    """``v2v report DIR``: the page and every figure back from diagnosis.json and the dataset
    it names, byte for byte what diagnose wrote (nothing fitted again; the worst frame
    re-rendered as ``images=1`` rendered it)."""
    import subprocess
    import sys

    drawn = _report_files(example["dg"].out)
    assert {"report.html", "residuals_vs_context.png", "histogram.png"} <= set(drawn)
    assert any(n.startswith("worst_") for n in drawn)
    copy = shutil.copytree(example["dg"].out, tmp_path / "co")
    for p in copy.iterdir():
        if p.suffix in (".html", ".png"):
            p.unlink()
    # From the folder diagnose ran in: diagnosis.json names the dataset as given ("data/co").
    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", "report", str(copy), "--images", "1"],
        cwd=example["where"],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"report: {copy / 'report.html'}"
    redrawn = _report_files(copy)
    assert sorted(redrawn) == sorted(drawn)
    for name, content in drawn.items():
        assert redrawn[name] == content, f"{name} differs from diagnose's"


def test_parameters_as_a_dataframe_and_in_the_report_when_the_result_has_them(example, tmp_path):
    import v2v
    from diagnose.report import page

    final = example["dg"].result["ladder"][-1]["effects"]  # paper + clock_offset, fitted
    table = v2v.parameters(final)
    assert list(table.columns) == [
        "effect",
        "parameter",
        "value",
        "unit",
        "lo",
        "hi",
        "role",
        "doc",
    ]
    row = table.query("effect == 'clock_offset' and parameter == 'offset_s'").iloc[0]
    assert row["role"] == "fitted" and row["unit"] == "s" and abs(row["value"] - 0.005) < 0.0005
    assert len(v2v.parameters("paper")) == len(
        v2v.parameters(example["dg"].result["ladder"][0]["effects"])
    )
    result = {k: v for k, v in example["dg"].result.items() if k != "parameters"}
    page.write_html(tmp_path, result, "", "", [])
    assert 'id="parameters"' not in (tmp_path / "report.html").read_text()
    result["parameters"] = table.to_dict("records")
    page.write_html(tmp_path, result, "", "", [])
    html_table = (
        (tmp_path / "report.html")
        .read_text()
        .split('<table id="parameters" class="sortable">', 1)[1]
        .split("</table>")[0]
    )
    assert "<th>effect</th><th>parameter</th><th>value</th><th>unit</th><th>lo</th>" in html_table
    assert (
        "<td>clock_offset</td><td>offset_s</td>" in html_table and "<td>fitted</td>" in html_table
    )
