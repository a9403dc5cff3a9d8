"""The paper's finding on frames rendered by this project (small preset, Mitsuba): error grows
with speed without compensation and stays flat with it; the CLI's headline shows it."""

import math

import pytest

from scenes.config import apply_overrides, load_config
from scenes.presets import preset

pytestmark = pytest.mark.slow

render_dataset = pytest.importorskip("render.dataset").render_dataset

SETS = ["sweep.ego_speeds_mps=[0, 15, 30]", "sweep.n_frames=5"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("rendered") / "small"
    render_dataset(load_config(apply_overrides(preset("small"), SETS)), out, quiet=True)
    from estimate.evaluate import evaluate

    summary, res = evaluate(out, out.parent / "results")
    return out, summary, res


def test_every_rendered_frame_is_detected(rendered):
    _, s, _ = rendered
    assert s["status_counts"] == {"ok": 15} and s["n_usable"] == 15


def test_paper_finding_on_rendered_frames(rendered):
    _, s, _ = rendered
    unc, comp = s["methods"]["uncompensated"], s["methods"]["compensated"]
    # Lamps at the image's centre rows: seen ~ (119.5 rows * 0.1 s / 240 + 0.5 ms) after t_frame.
    delay = 119.5 * 0.1 / 240 + 0.0005
    assert unc["27.5-32.5"]["longitudinal"]["rms"] == pytest.approx(30 * delay, rel=0.10)
    assert unc["12.5-17.5"]["longitudinal"]["rms"] == pytest.approx(15 * delay, rel=0.10)
    assert unc["0-2.5"]["position"]["rms"] < 0.01
    assert comp["27.5-32.5"]["position"]["rms"] <= 1.5 * comp["0-2.5"]["position"]["rms"]
    ct = s["methods"]["continuous"]
    assert ct["27.5-32.5"]["position"]["rms"] < 0.01


def test_cli_headline_on_rendered_frames(rendered, tmp_path, capsys):
    from estimate import cli

    ds, _, _ = rendered
    assert cli.main(["--dataset", str(ds), "--out", str(tmp_path / "r"), "-q"]) == 0
    out = capsys.readouterr().out
    assert "ok 15" in out and "compensated" in out and "CRB" in out
    assert (tmp_path / "r" / "fig3_error_vs_speed.png").stat().st_size > 5000


def test_swapping_readout_direction_in_rendered_data_and_model_changes_nothing(tmp_path):
    """Rendered both ways with the camera pitched up 2 deg (lamps ~12 rows below the centre, so
    the two directions see them ~10 ms apart): compensated estimates agree, raw ones do not."""
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    res = {}
    for d in ("top_to_bottom", "bottom_to_top"):
        sets = [
            "sweep.ego_speeds_mps=[0, 30]",
            "sweep.n_frames=4",
            "camera.pitch_deg=2",
            f"shutter.direction={d}",
        ]
        out = tmp_path / d
        render_dataset(load_config(apply_overrides(preset("small"), sets)), out, quiet=True)
        ds = open_dataset(out)
        recs, _ = estimate_dataset(ds)
        score_records(recs, ds)
        res[d] = recs
    for a, b in zip(res["top_to_bottom"], res["bottom_to_top"]):
        assert a["status"] == b["status"] == "ok"
        for m in ("comp", "ct"):
            assert a[f"err_{m}_m"] < 0.01 and b[f"err_{m}_m"] < 0.01
            diff = math.dist([a[f"{m}_{c}_m"] for c in "xyz"], [b[f"{m}_{c}_m"] for c in "xyz"])
            assert diff < 0.01
        if a["frame_id"].startswith("t001"):  # ego at 30 m/s
            assert abs(a["unc_x_m"] - b["unc_x_m"]) > 0.15
