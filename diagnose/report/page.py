"""The report page: one self-contained HTML file (plotly.js, every figure and image embedded)
with the verdict, the summary, the interactive residual and position plots, the frame view, the
ranking, ladder, parameters and observability tables and the static plots; static_figures lists
the PNGs it embeds, in the order it shows them. report.js (beside this file) runs the page.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from frames.atomic import write_text_atomic

from ..fit import reported_values
from ..select import p_text
from ..verdict import follows_text
from .crops import crop_frames, crops
from .figures import plots, position_figure, residual_figure, residual_grid
from .trust import cross_validation_section, identifiability_section, ranking_cells


def static_figures(
    out: Path,
    prob,
    ev,
    ev_final,
    ctx,
    worst: list,
    images: int,
    predicted_images: dict,
    final_label: str,
) -> list[tuple]:
    """Every PNG of the report as independent drawing tasks [(fn, args)], each returning its
    file names, in the order the page shows them (plots, then crops of the `images` worst
    frames, at least one: `worst` lists frame indices worst first). The residual grid alone
    costs about what all the others do, so two processes can draw them side by side. The
    cropped frames' rows are read here, in the calling process (crop_frames: why); the tasks
    read no file."""
    cropped = worst[: max(images, 1)]
    measured = crop_frames(prob, ev_final, cropped)
    return [
        (residual_grid, (out, prob, ev, ctx)),
        (plots, (out, prob, ev, ctx, ev_final)),
        (crops, (out, prob, ev_final, cropped, predicted_images, final_label, measured)),
    ]


def _table(rows, cols, table_id: str = "", sortable: bool = True):
    cls = ' class="sortable"' if sortable else ""
    tid = f' id="{html.escape(table_id)}"' if table_id else ""
    h = "<thead><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr></thead><tbody>"
    for r in rows:
        h += "<tr>" + "".join(f"<td>{html.escape(str(r.get(c, '')))}</td>" for c in cols) + "</tr>"
    return f"<table{tid}{cls}>{h}</tbody></table>"


def _verdict(summary: dict) -> str:
    v = summary["verdict"]
    stamps = v.get("timestamp_convention")
    if stamps:
        return _verdict_only(summary) + f" Clock offset in the camera's terms: {stamps['message']}."
    return _verdict_only(summary)


def _verdict_only(summary: dict) -> str:
    v = summary["verdict"]
    left = ""
    if v["attributed"] and v["unexplained"]:
        left = f" Not all: {v['unexplained']['message']}; it {follows_text(v['unexplained'])}."
    if v["attributed"] and not v["model_fails"]:
        return (
            f"The model is within the declared noise overall (chi2/dof {v['chi2_dof_before']:.2f}), "
            f"but {', '.join(v['attributed'])} is significant and brings it to {v['chi2_dof_after']:.2f}."
            + left
        )
    if v["attributed"]:
        return (
            f"The model fails (chi2/dof {v['chi2_dof_before']:.2f}); adding "
            f"{', '.join(v['attributed'])} brings it to {v['chi2_dof_after']:.2f}." + left
        )
    if v.get("ranking_skipped"):
        return (
            f"Ranking skipped (--add without --rank): chi2/dof {v['chi2_dof_before']:.2f} for the "
            f"model, {v['chi2_dof_after']:.2f} with the effects added (see the ladder)."
        )
    if v["unexplained"]:
        return (
            f"The model does not fit (chi2/dof {v['chi2_dof_before']:.2f}; "
            f"{v['unexplained']['message']}) and no library effect explains it; the residual "
            f"{follows_text(v['unexplained'])}."
        )
    return f"Nothing flagged: the model is consistent with the measurements (chi2/dof {v['chi2_dof_before']:.2f})."


def _fmt(x, nd=4):
    return f"{x:.{nd}g}" if isinstance(x, float) else str(x)


# The columns of effects.base.traverse's rows, in the order the parameters table shows them.
PARAMETER_COLUMNS = ("effect", "parameter", "value", "unit", "lo", "hi", "role", "doc")


def _parameters_section(parameters) -> str:
    """The chosen model's parameters (diagnosis.json's "parameters": effects.base.traverse's
    rows, or {label: rows} for several models) as sortable tables, one per model."""
    groups = parameters.items() if isinstance(parameters, dict) else [("", parameters)]
    h = (
        "<h2>Parameters of the chosen model</h2><p>Every parameter of its effects: fitted ones "
        "at their fitted values, held ones as given.</p>"
    )
    for k, (label, rows) in enumerate(groups):
        rows = [r for r in rows if isinstance(r, dict)]
        cols = [c for c in PARAMETER_COLUMNS if any(c in r for r in rows)]
        cols += [c for c in dict.fromkeys(c for r in rows for c in r) if c not in cols]
        h += (f"<h3>{html.escape(str(label))}</h3>" if label else "") + _table(
            [{c: _fmt(v) for c, v in r.items()} for r in rows],
            cols,
            "parameters" if k == 0 else f"parameters-{k}",
        )
    return h


def rendering_text(result: dict, views: dict) -> tuple[str, str]:
    """What the frame view shows of rendered predictions, said as it was done: (the line under
    its heading, the text of an unrendered frame's prediction panels). Counts the frames views
    holds a rendering of; with none, gives the summary's "image_prediction" reason or --images 0.
    """
    n = sum(bool(f.get("rendered")) for f in views.get("frames", {}).values())
    markers = "the markers on the measured crops show the predicted centroids"
    if n:
        done = f"diagnose rendered the prediction of the {n} worst frame{'s' if n > 1 else ''} only"
        return (
            f"Rendered predictions: {done} (--images N); for the other frames {markers}.",
            f"No rendered prediction for this frame: {done} (--images N); {markers}.",
        )
    reason = result.get("summary", {}).get("image_prediction")
    if reason:
        why = reason.removeprefix("not rendered: ")
    elif result.get("images") == 0:
        why = "none was asked for (--images 0)"
    else:
        why = "none of the frames could be rendered"
    line = f"No frame's prediction was rendered: {why}; {markers}."
    return line, line


def _img_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _json_for_script(x) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(x, default=float, allow_nan=False).replace("</", "<\\/")


def write_html(
    out: Path,
    summary: dict,
    ranking_text: str,
    ladder_text: str,
    images: list[str],
    views: dict | None = None,
):
    """One self-contained page (plotly.js and every image embedded; no server, no network):
    verdict, summary, interactive residual and position plots (hover: frame and values; click:
    the frame's measured / predicted / difference crops), the ranking, ladder, the chosen
    model's parameters and observability (those two when the result has them) as sortable
    tables, the static plots, the printed tables."""
    from plotly.offline import get_plotlyjs

    sm = summary["summary"]
    keys = (
        "frames",
        "centroid_rms_px",
        "centroid_worst_px",
        "worst_frame",
        "outliers_3sigma",
        "chi2_dof",
        "pos_rms_m",
        "pos_worst_m",
    )
    srows = [{"quantity": k, "value": _fmt(sm[k])} for k in keys if k in sm]
    srows.append({"quantity": "dropped frames", "value": str(len(sm.get("dropped", {})))})
    sub = sm.get("subsampling")
    if sub:  # which frames the ranking ran on, what it cost (diagnose.subsample)
        srows.append({"quantity": "frames ranked", "value": sub.get("what") or sub.get("why", "")})
    nf = sm.get("noise_floors")
    if nf:  # the sigmas every chi^2 above is measured against, and where they came from
        srows.append(
            {
                "quantity": "noise floors (centroid px, size px, flux log)",
                "value": f"{_fmt(nf['centroid_px'])}, {_fmt(nf['size_px'])}, {_fmt(nf['flux_log'])}",
            }
        )
        srows.append({"quantity": "noise floors from", "value": nf["source"]})
    rrows = []
    for i, r in enumerate(summary["ranking"], 1):
        vals = ", ".join(
            f"{k} = {_fmt(v)} \u00b1 {_fmt(r['errors'].get(k, float('nan')), 2)}"
            # (and the profiled values with an error: lamp_geometry's per target)
            for k, v in reported_values(r["values"], r.get("profiled"), r["errors"]).items()
        )
        rrows.append(
            {
                "rank": i,
                "effect": r["effect"],
                "chi2 reduction (%)": f"{100 * r['reduction']:.1f}",
                "dBIC": f"{r['delta_bic']:.1f}",
                "p (calibrated)": p_text(
                    r["p_calibrated"], not r.get("p_calibrated_is_lower_bound")
                ),
                "fitted values ± 1σ": vals,
                "flags": "; ".join(r["flags"]),
                **ranking_cells(r),
            }
        )
    lrows = [
        {
            "step": st["step"],
            "position RMS (cm)": f"{100 * st['pos_rms_m']:.2f}",
            "centroid RMS (px)": f"{st['centroid_rms_px']:.3f}",
            "chi2/dof": f"{st['chi2_dof']:.2f}",
            "flag": "WORSE: chi2/dof rose at this step" if st.get("worse_than_previous") else "",
        }
        for st in summary["ladder"]
    ]
    body = [
        f"<h1>v2v diagnose: {html.escape(summary['dataset'])} vs model {html.escape(summary['model'])}</h1>",
        f"<p class=v id=verdict>{html.escape(_verdict(sm))}</p>",
        '<p class=files>Data: <a href="diagnosis.json">diagnosis.json</a>, '
        + ", ".join(
            f'<a href="{n}.parquet">{n}.parquet</a>'
            for n in ("residuals", "diagnose_frames", "ranking", "ladder", "ladder_strata")
        )
        + " (tidy tables, estimate/tables.py, diagnose/tables.py)</p>",
        "<h2>Summary</h2>" + _table(srows, ["quantity", "value"], "summary", sortable=False),
    ]
    figs, no_prediction = {}, ""
    if views is not None:
        rendered, no_prediction = rendering_text(summary, views)
        figs = {
            "residual-plot": residual_figure(summary, views),
            "position-plot": position_figure(summary),
        }
        body += [
            "<h2>Centroid residuals against every condition</h2><p>Hover a point for its "
            "frame and values; click it to see that frame's crops below. Grey band: ±2σ "
            "of the declared centroid noise. Legend entries switch traces on and off.</p>"
            '<div id="residual-plot" class=plot></div>',
            f'<h2>Frame view</h2><p id="frame-rendering">{html.escape(rendered)}</p>'
            '<p id="frame-title"></p><div id="frame-view"></div>',
            "<h2>Position error of the model's estimate</h2>"
            '<div id="position-plot" class=plot></div>',
        ]
    if summary.get("ranking_done", True):
        body += [
            "<h2>Which effect is missing</h2><p>Each library effect not in the model, fitted "
            "alone; significant = calibrated p &lt; 1e-6, dBIC &gt; 10 and &gt; 5 % of chi2. "
            "Click a column header to sort.</p>"
            + _table(
                rrows,
                [
                    "rank",
                    "effect",
                    "chi2 reduction (%)",
                    "dBIC",
                    "p (calibrated)",
                    "fitted values ± 1σ",
                    "flags",
                    *ranking_cells({}),
                ],
                "ranking",
            )
        ]
    else:
        body += [
            "<h2>Which effect is missing</h2><p>Ranking skipped (--add without --rank): "
            "the ladder shows the effects given.</p>"
        ]
    # (the chosen or the added model's: diagnose computes both with or without the ranking)
    body.append(identifiability_section(summary, _table))
    body.append(cross_validation_section(summary))
    body += [
        "<h2>Ladder: the model, then each effect added at its fitted values</h2>"
        + _table(
            lrows, ["step", "position RMS (cm)", "centroid RMS (px)", "chi2/dof", "flag"], "ladder"
        )
    ]
    if summary.get("parameters"):
        body.append(_parameters_section(summary["parameters"]))
    obs_table = summary.get("observability")
    if isinstance(obs_table, dict):  # {name: {column: value}} -> rows
        obs_table = [
            {"name": k, **v} if isinstance(v, dict) else {"name": k, "value": v}
            for k, v in obs_table.items()
        ]
    if isinstance(obs_table, list) and obs_table and isinstance(obs_table[0], dict):
        cols = list(dict.fromkeys(k for r in obs_table for k in r))
        body.append(
            "<h2>Observability</h2>"
            + _table([{k: _fmt(v) for k, v in r.items()} for r in obs_table], cols, "observability")
        )
    body += ["<h2>More plots</h2>"]
    shown_above = {"residuals_vs_context.png", "position_error.png"} if views is not None else set()
    body += [
        f'<h3>{html.escape(f)}</h3><img alt="{html.escape(f)}" src="{_img_data_uri(out / f)}">'
        for f in images
        if (out / f).is_file() and f not in shown_above
    ]
    body += [
        "<h2>As printed</h2><pre>" + html.escape(ranking_text + "\n\n" + ladder_text) + "</pre>"
    ]
    data = {
        "figures": figs,
        "views": views,
        "worst_frame": sm.get("worst_frame"),
        "no_prediction": no_prediction,
    }
    script = (Path(__file__).with_name("report.js")).read_text()
    page = (
        "<!doctype html><html><head><meta charset=utf-8>"
        f"<title>v2v diagnose: {html.escape(summary['dataset'])}</title><style>{STYLE}</style>"
        f"<script>{get_plotlyjs()}</script></head><body>"
        + "\n".join(body)
        + f'<script type="application/json" id="v2v-data">{_json_for_script(data)}</script>'
        + f"<script>{script}</script></body></html>\n"
    )
    write_text_atomic(out / "report.html", page)


STYLE = (
    "body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin-bottom:1em}td,th{border:1px solid #bbb;"
    "padding:2px 6px;font-size:90%}th{background:#eee}table.sortable th{cursor:pointer}pre{overflow-x:auto}"
    "table.sortable th:after{content:' \\2195';color:#999}img{max-width:100%}"
    ".v{font-size:120%;font-weight:bold}#frame-view{display:grid;grid-template-columns:"
    "repeat(3,1fr);gap:4px}.panel{height:270px}.missing{display:flex;align-items:center;"
    "justify-content:center;color:#777;border:1px dashed #bbb;height:250px;padding:1em}"
)
