"""``v2v report DIR``: redraw a diagnose report (report.html and its PNGs) from DIR/diagnosis.json
and the dataset it names, without fitting anything again.

  v2v report DIR [--dataset PATH] [--images N]

As mrcal keeps its solver's inputs beside the solution, diagnosis.json keeps what the report is
drawn from: the model and every ladder step's effects at their fitted values, the noise floors
the residuals are measured against, the ranking and ladder rows. The report re-evaluates the
model (the ladder's first step) and the model with the added effects (its last step) on the
dataset's frames, as ``diagnose`` does after its fits, and draws the same page and figures.

DIR: a ``diagnose --out`` folder. --dataset: the dataset when it has moved (default: the path
diagnosis.json names, relative to the current folder if it is relative). --images N: the worst
frames re-rendered at image level, as ``diagnose --images`` (default: diagnosis.json's "images"
when it has one, else diagnose's default, 2). Exit status: 0 written, 2 bad arguments or a
folder without a readable diagnosis.json.

(The module is v2v.redraw, not v2v.report: importing a submodule named report would replace
the function v2v.report on the package.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

from diagnose.cli import count_arg  # (diagnose --images' argument type: the same message)
from frames.errors import DatasetError

# diagnose --images' default, used when diagnosis.json does not say how many were rendered.
DEFAULT_IMAGES = 2


class ReportError(ValueError):
    """DIR holds no readable diagnosis.json."""


# What rebuild() reads of a diagnosis.json (diagnose.pipeline.run writes them all).
REQUIRED_KEYS = ("dataset", "model", "summary", "ranking", "ladder")


def read_diagnosis(out: Path) -> dict:
    """DIR/diagnosis.json; ReportError naming the file when it is missing, not JSON, or lacks
    what the report is drawn from."""
    path = Path(out) / "diagnosis.json"
    try:
        result = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ReportError(
            f"{path}: no readable diagnosis.json ({e}); expected a diagnose --out folder"
        ) from None
    missing = [k for k in REQUIRED_KEYS if not isinstance(result, dict) or k not in result]
    if missing or not result["ladder"]:
        raise ReportError(
            f"{path}: lacks {', '.join(missing) or 'ladder steps'}: expected the diagnosis.json "
            "that v2v diagnose writes"
        )
    return result


def ranking_rows_as_fits(result: dict) -> dict:
    """The selection diagnose.text.ranking_text prints, from diagnosis.json's ranking rows
    (FitResult.row): the attributes it and select.significant read, under the same names."""
    from diagnose.fit import reported_values

    fits = [
        SimpleNamespace(
            name=r["effect"],
            values=r["values"],
            errors=r["errors"],
            reported_values=lambda r=r: reported_values(
                r["values"], r.get("profiled") or {}, r["errors"]
            ),
            dchi2=r["delta_chi2"],
            chi2_0=r["chi2_before"],
            dbic=r["delta_bic"],
            p_cal=r["p_calibrated"],
            calibrated=not r["p_calibrated_is_lower_bound"],
            flags=r["flags"],
        )
        for r in result["ranking"]
    ]
    return {"ranking": fits, "skipped": not result.get("ranking_done", True)}


def rebuild(out, dataset=None, images: int | None = None) -> Path:
    """Redraw OUT's report from OUT/diagnosis.json (module docstring); returns report.html's
    path. Raises ReportError for a folder without diagnosis.json, DatasetError (frames) for a
    dataset that cannot be read."""
    # The stages are imported here, after the arguments parse: `v2v report --help` stays instant.
    from diagnose import data
    from diagnose.noise import Noise
    from diagnose.pipeline import make_problem, render_predictions, worst_frames
    from diagnose.text import ladder_text, ranking_text
    from diagnose.structure import context
    from diagnose.report import crops, page
    from effects.loading import load_effect

    out = Path(out)
    result = read_diagnosis(out)
    images = result.get("images", DEFAULT_IMAGES) if images is None else images
    steps, summary = result["ladder"], result["summary"]
    base = [load_effect(dict(e)) for e in steps[0]["effects"]]
    final = [load_effect(dict(e)) for e in steps[-1]["effects"]]
    obs = data.load(Path(dataset or result["dataset"]), without_reference=True)
    noise = Noise.described(summary["noise_floors"])
    prob = make_problem(obs, noise, base)
    # The order diagnose.pipeline.run evaluates in: the model, its context, then the final model.
    ev0 = prob.evaluate(base)
    ctx = context(prob, ev0)
    _, worst = worst_frames(obs, ev0, images)
    pred_imgs = {}
    if images > 0 and obs.renderable and "image_prediction" not in summary:
        pred_imgs = render_predictions(obs, final, [obs.frame_id[i] for i in worst[:images]])
    ev_final = prob.evaluate(final)
    model = result["model"]
    labels = (model, " + ".join([model] + [e.name for e in final[len(base) :]]))
    tasks = page.static_figures(out, prob, ev0, ev_final, ctx, worst, images, pred_imgs, labels[1])
    drawn = [f for fn, args in tasks for f in fn(*args)]
    views = crops.frame_views(prob, ev0, ev_final, pred_imgs, labels)
    page.write_html(
        out,
        result,
        ranking_text(ranking_rows_as_fits(result), result["ranking"]),
        ladder_text(steps),
        drawn,
        views=views,
    )
    return out / "report.html"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="v2v report",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "dir", type=Path, metavar="DIR", help="a diagnose --out folder (diagnosis.json)"
    )
    ap.add_argument(
        "--dataset",
        type=Path,
        default=None,
        metavar="PATH",
        help="the dataset (default: the one diagnosis.json names)",
    )
    ap.add_argument(
        "--images",
        type=count_arg,
        default=None,
        metavar="N",
        help=f"worst frames re-rendered (default: as diagnosis.json says, else {DEFAULT_IMAGES})",
    )
    a = ap.parse_args(argv)
    try:
        path = rebuild(a.dir, a.dataset, a.images)
    except (ReportError, DatasetError) as e:
        print(f"v2v report: error: {e}", file=sys.stderr)
        return 2
    print(f"report: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
