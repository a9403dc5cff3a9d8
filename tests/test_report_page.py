"""The report page's text from a minimal result (diagnose.report.page.write_html, no dataset):
what it says it did is what was done."""

import html
import json

import pytest

from diagnose.report import page


def _result(images: int, image_prediction: str | None = None) -> dict:
    """A diagnosis.json of two frames, the model alone, nothing flagged."""
    verdict = {"attributed": [], "unexplained": None, "model_fails": False, "chi2_dof_before": 1.0}
    summary = {"frames": 2, "worst_frame": "t000_f00000", "verdict": verdict}
    if image_prediction:
        summary["image_prediction"] = image_prediction
    frames = [
        {"frame_id": f"t000_f0000{i}", "distance_m": 8.0 + i, "residual_px": [[0.0, 0.0]] * 2}
        | {"pos_err_m": [0.01, 0.0, 0.0]}
        for i in range(2)
    ]
    return {"dataset": "data/x", "model": "paper", "summary": summary, "ranking": []} | {
        "ladder": [],
        "frames": frames,
        "images": images,
    }


def _views(rendered: set) -> dict:
    lamp = {"r0": 0, "c0": 0, "measured": [[0.0]], "uv_measured": [0.0, 0.0]}
    lamp |= {"uv_model": [0.0, 0.0], "uv_final": [0.0, 0.0]}
    ids = ("t000_f00000", "t000_f00001")
    return {
        "labels": {"model": "paper", "final": "paper"},
        "noise_band_px": [0.02, 0.02],
        "residual_final_px": {fid: [[0.0, 0.0]] * 2 for fid in ids},
        "frames": {
            fid: {"lamps": [lamp, lamp], "rendered": fid in rendered, "exr": "file:///x.exr"}
            for fid in ids
        },
    }


def _page(tmp_path, result, views) -> tuple[str, str]:
    """The frame view's line under its heading and the text of its missing-prediction panels."""
    page.write_html(tmp_path, result, "", "", [], views=views)
    text = (tmp_path / "report.html").read_text()
    line = html.unescape(text.split('<p id="frame-rendering">', 1)[1].split("</p>", 1)[0])
    data = json.loads(text.split('id="v2v-data">', 1)[1].split("</script>", 1)[0])
    assert "diagnose renders the worst frames" not in text
    return line, data["no_prediction"]


@pytest.mark.parametrize(
    "images, reason, said",
    [
        (0, None, "none was asked for (--images 0)"),
        (
            2,
            "not rendered: the truth is a sampled reference (truth.csv), not a scene the "
            "renderer can replay",
            "the truth is a sampled reference (truth.csv), not a scene the renderer can replay",
        ),
    ],
)
def test_the_frame_view_says_no_frame_was_rendered_when_none_was(tmp_path, images, reason, said):
    line, missing = _page(tmp_path, _result(images, reason), _views(set()))
    assert line == missing
    assert line.startswith(f"No frame's prediction was rendered: {said};")
    assert "rendered the prediction of the" not in line


def test_the_frame_view_says_how_many_worst_frames_were_rendered(tmp_path):
    line, missing = _page(tmp_path, _result(1), _views({"t000_f00000"}))
    assert line.startswith("Rendered predictions: diagnose rendered the prediction of the 1 worst")
    assert missing.startswith("No rendered prediction for this frame: diagnose rendered the")
