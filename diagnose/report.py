"""Plots (PNG, matplotlib Agg), one HTML report and a JSON of the ranking, written atomically."""
from __future__ import annotations

import html
import io
import json
import math
from pathlib import Path

import numpy as np

from frames.atomic import atomic_path, write_text_atomic


def _save(fig, path: Path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    import matplotlib.pyplot as plt
    plt.close(fig)


def _margins(fig, left=0.75, right=0.15, bottom=0.55, top=0.3, wspace=0.3, hspace=0.32):
    """Fixed margins, in inches: tight_layout measures every tick label, which costs as much
    as drawing them (a quarter of the report's plotting time)."""
    w, h = fig.get_figwidth(), fig.get_figheight()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace, hspace=hspace)


def static_figures(out: Path, prob, ev, ev_final, ctx, cropped: list, predicted_images: dict,
                   final_label: str, measured: dict) -> list[tuple]:
    """Every PNG of the report as independent drawing tasks [(fn, args)], each returning its
    file names, in the order the page shows them (plots, then crops of the frames `cropped`,
    measured = crop_frames(prob, ev_final, cropped)). The residual grid alone costs about what
    all the others do, so two processes can draw them side by side. Reads no file."""
    return [(residual_grid, (out, prob, ev, ctx)),
            (plots, (out, prob, ev, ctx, ev_final)),
            (crops, (out, prob, ev_final, cropped, predicted_images, final_label, measured))]


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def residual_grid(out: Path, prob, ev, ctx) -> list[str]:
    """The centroid residuals (u row, v row; measured - predicted, px) against every condition
    of ctx (diagnose.fit.context), with the +-2 sigma declared noise band."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator
    res = prob.obs.uv - ev["pred"]["uv"]
    band = prob.sig_uv
    # One residual scale per row (the conditions compare at a glance) and a few ticks per axis:
    # tick labels are most of this figure's drawing time, so the shared y axes beside the
    # first column draw none (their scale is the first column's).
    fig, axs = plt.subplots(2, len(ctx), figsize=(3 * len(ctx), 5.5), squeeze=False, sharey="row")
    for j, (k, x) in enumerate(ctx.items()):
        for a, name in enumerate(("u", "v")):
            ax = axs[a, j]
            for l, c in ((0, "C0"), (1, "C3")):
                ax.plot(x, res[:, l, a], ".", color=c, ms=4, label=("left", "right")[l] + " lamp")
            s = np.median(band[..., a])
            ax.axhspan(-2 * s, 2 * s, color="0.85", zorder=0, label="+-2 sigma noise")
            ax.set_xlabel(k, fontsize=8)
            ax.xaxis.set_major_locator(MaxNLocator(4))
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel(f"{name} residual, px", fontsize=8)
            else:
                ax.tick_params(axis="y", which="both", left=False, labelleft=False)
    axs[0, 0].legend(fontsize=7)
    fig.suptitle("centroid residuals (measured - predicted); grey = +-2 sigma declared noise")
    _margins(fig, bottom=0.5, top=0.5)
    _save(fig, out / "residuals_vs_context.png")
    return ["residuals_vs_context.png"]


def plots(out: Path, prob, ev, ctx, ev_final=None) -> list[str]:
    """ev: the model's evaluation (the histogram of its normalised residuals, the flux residuals,
    the position error); ev_final: with the chosen effects added (its photon-transfer curve is
    drawn when it has one)."""
    plt = _pyplot()
    files = []
    fig, ax = plt.subplots(figsize=(5, 3.5))
    r = ev["uv"].ravel()
    ax.hist(r, bins=40, density=True, alpha=0.6, label="normalised uv residuals")
    g = np.linspace(-4, 4, 200)
    ax.plot(g, np.exp(-g**2 / 2) / np.sqrt(2 * np.pi), "k", label="noise model N(0, 1)")
    ax.legend(fontsize=8)
    ax.set_xlabel("residual / declared sigma")
    _margins(fig, left=0.6, top=0.15)
    _save(fig, out / "histogram.png")
    files.append("histogram.png")
    files += _flux_and_noise(out, prob, ev, plt, ev_final or ev)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    e = np.linalg.norm(ev["est"]["err"], axis=1)
    ax.plot(ctx["distance_m"], e * 100, "o", ms=4)
    ax.set_xlabel("distance, m")
    ax.set_ylabel("position error, cm")
    _margins(fig, left=0.6, top=0.15)
    _save(fig, out / "position_error.png")
    files.append("position_error.png")
    return files


def _flux_and_noise(out: Path, prob, ev, plt, ev_final) -> list[str]:
    """What the centroids do not show: the lamps' flux residual against the distance from the
    principal point (vignetting falls off with it, flicker scatters it) and against the row, and
    the photon-transfer curve (pixel spread against level: sensor noise)."""
    obs = prob.obs
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.6))
    r_rel = np.hypot(obs.uv[..., 0] - obs.K[:, 2, None], obs.uv[..., 1] - obs.K[:, 3, None]) / \
        np.hypot(obs.W / 2, obs.H / 2)
    fr = ev["flux"] * prob.noise.flux_floor              # log(measured / predicted), scale removed
    for l, c in ((0, "C0"), (1, "C3")):
        axs[0].plot(r_rel[:, l] ** 2, 100 * fr[:, l], ".", color=c, ms=4, label=("left", "right")[l] + " lamp")
        axs[1].plot(obs.uv[:, l, 1], 100 * fr[:, l], ".", color=c, ms=4)
    axs[0].legend(fontsize=7)
    for ax, xl in ((axs[0], "(r / r_corner)^2 of the lamp"), (axs[1], "image row v, px")):
        ax.axhspan(-200 * prob.noise.flux_floor, 200 * prob.noise.flux_floor, color="0.85", zorder=0)
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel("flux residual, % (common scale removed)", fontsize=8)
    ok = np.isfinite(obs.ptc_sd) & (np.nan_to_num(obs.ptc_level) > 0) & (np.nan_to_num(obs.ptc_sd) > 0)
    if not ok.any():
        axs[2].text(0.5, 0.5, "no pixel spread measured\n(noise-free frames)", ha="center",
                    transform=axs[2].transAxes)
    axs[2].loglog(obs.ptc_level[ok], obs.ptc_sd[ok], "o", ms=4, label="measured (pixel pairs)")
    for e, style, label in ((ev, "k-", "model"), (ev_final, "g--", "model + chosen effects")):
        pred = e["pred"]["pixel_sd"]
        if np.any(pred[ok] > 0):
            o = np.argsort(obs.ptc_level[ok])
            axs[2].loglog(obs.ptc_level[ok][o], pred[ok][o], style, label=label)
    from matplotlib.ticker import NullFormatter
    axs[2].xaxis.set_minor_formatter(NullFormatter())       # (labelled minor ticks overlap)
    axs[2].set_xlabel("pixel level (lamp interiors, background)", fontsize=8)
    axs[2].set_ylabel("pixel sd", fontsize=8)
    axs[2].legend(fontsize=7)
    axs[2].set_title("photon transfer", fontsize=9)
    fig.suptitle("lamp flux and pixel noise; grey = +-2 sigma declared flux noise", fontsize=9)
    _margins(fig, left=0.6, top=0.45)
    _save(fig, out / "flux_and_noise.png")
    return ["flux_and_noise.png"]


def _worst_rows(pu, height_px: int) -> tuple[int, int]:
    """The rows [r0, r1) of a worst-frame crop around both lamps predicted at pu (2, 2) px."""
    return int(max(0, pu[:, 1].min() - 10)), int(min(height_px, pu[:, 1].max() + 10))


def crop_frames(prob, ev, worst) -> dict:
    """The measured frames crops() draws, {frame id: signal}, only its rows decoded. Read here,
    not in the forked process that draws the figures: OpenEXR's thread pool does not survive
    a fork (a read there waits forever)."""
    from frames.dataset import frame_path
    from frames.exr import read_signal_rows
    return {prob.obs.frame_id[i]: read_signal_rows(
        frame_path(prob.obs.root, prob.obs.frame_id[i]),
        lambda st, meta, pu=ev["pred"]["uv"][i]: _worst_rows(pu, meta.height_px))[1] for i in worst}


def crops(out: Path, prob, ev, worst, predicted_images: dict, model_label: str,
          measured: dict) -> list[str]:
    """Measured and predicted crops around the lamps of the worst frames (+ difference), as PNGs.

    ev: the evaluation of the model that predicted_images were rendered with (model_label), so
    the predicted centroids drawn are that model's, the same as the rendered prediction's.
    measured: crop_frames(prob, ev, worst) (read by the caller: crops may run in a fork)."""
    plt = _pyplot()
    files = []
    for i in worst:
        fid = prob.obs.frame_id[i]
        img = measured[fid]
        pu = ev["pred"]["uv"][i]
        c0 = int(max(0, pu[:, 0].min() - 12))
        c1 = int(min(img.shape[1], pu[:, 0].max() + 12))
        r0, r1 = _worst_rows(pu, img.shape[0])
        panels = [("measured", img[r0:r1, c0:c1])]
        if fid in predicted_images:
            p = predicted_images[fid][r0:r1, c0:c1]
            panels += [(f"rendered prediction: {model_label}", p),
                       ("difference: measured - prediction", panels[0][1] - p)]
        fig, axs = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 2.8), squeeze=False)
        vmax = max(float(np.nanmax(a)) for _, a in panels[:2])
        for ax, (t, a) in zip(axs[0], panels):
            diff = t.startswith("difference")
            lim = float(np.nanmax(np.abs(a))) or 1.0
            im = ax.imshow(a, cmap="RdBu_r" if diff else "inferno", vmin=-lim if diff else 0,
                           vmax=lim if diff else vmax, extent=(c0, c1, r1, r0),
                           interpolation="nearest")
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).set_label(
                "W m$^{-2}$ sr$^{-1}$", fontsize=7)
            ax.plot(prob.obs.uv[i, :, 0], prob.obs.uv[i, :, 1], "g+", ms=9, label="measured centroid")
            ax.plot(pu[:, 0], pu[:, 1], "cx", ms=7, label=f"predicted: {model_label}")
            ax.set_title(f"{fid}: {t}", fontsize=8)
        axs[0, 0].legend(fontsize=6, loc="lower left")
        _margins(fig, left=0.55, right=0.9, bottom=0.4, top=0.3, wspace=0.6)
        name = f"worst_{fid}.png"
        _save(fig, out / name)
        files.append(name)
    return files


CROP_SEARCH_PX = 48


def crop_rows(v_px, height_px: int) -> tuple[int, int]:
    """The rows [y0, y1) that _crop_box can look at for lamps at rows v_px: its search window
    and margin (search + 4 px around the rounded v) with a row to spare."""
    reach = CROP_SEARCH_PX + 6
    v = np.asarray(v_px, dtype=float)
    return max(0, int(v.min()) - reach), min(height_px, int(v.max()) + reach)


def _crop_box(img: np.ndarray, u: float, v: float, search_px: int = CROP_SEARCH_PX, min_half_px: int = 8):
    """A square around one lamp at (u, v): as large as the pixels above a tenth of its peak
    within search_px, plus a margin. Returns (r0, r1, c0, c1), clipped to the image."""
    h, w = img.shape
    cu, cv = int(round(u)), int(round(v))
    win = np.nan_to_num(img[max(0, cv - search_px):cv + search_px + 1,
                            max(0, cu - search_px):cu + search_px + 1])
    half = min_half_px
    if win.size and win.max() > 0:
        ys, xs = np.nonzero(win > 0.1 * win.max())
        ys, xs = ys + max(0, cv - search_px) - cv, xs + max(0, cu - search_px) - cu
        half = max(min_half_px, int(np.abs(np.concatenate([ys, xs])).max()) + 4)
    return max(0, cv - half), min(h, cv + half + 1), max(0, cu - half), min(w, cu + half + 1)


def _rounded(a: np.ndarray) -> list:
    """A crop as nested lists with 4 significant digits (keeps the page small)."""
    a = np.asarray(a, dtype=np.float64)
    finite = np.isfinite(a)
    scale = float(np.abs(a[finite]).max()) if finite.any() else 0.0
    if scale > 0:
        # k x 10^e with integer k (|k| <= 10^4): dividing by the exact 10^-e (or multiplying
        # by 10^e) is correctly rounded, so each value is the double nearest its short decimal.
        e = int(np.floor(np.log10(scale))) - 3
        a = np.round(a * 10.0 ** -e) / 10.0 ** -e if e < 0 else np.round(a / 10.0 ** e) * 10.0 ** e
    if finite.all():
        return a.tolist()
    return np.where(finite, a, None).tolist()


def frame_views(prob, ev_model, ev_final, predicted_images: dict, labels: tuple) -> dict:
    """What the interactive report shows per frame: around each lamp, the measured crop, the
    rendered prediction and their difference (when that frame was rendered), the measured and
    predicted centroids of the model and of the model with the added effects; plus the declared
    centroid noise (the band of the residual plots) and the residuals with the effects added.

    labels: (name of the model, name of the model with the added effects: what
    predicted_images were rendered with). Reads every frame once."""
    from frames.dataset import frame_path
    from frames.exr import read_signal_rows
    obs = prob.obs
    frames = {}
    for i, fid in enumerate(map(str, obs.frame_id)):
        img = read_signal_rows(frame_path(obs.root, fid),
                               lambda st, meta: crop_rows(obs.uv[i, :, 1], meta.height_px))[1]
        pred = predicted_images.get(fid)
        lamps = []
        for lamp in range(2):
            r0, r1, c0, c1 = _crop_box(img, *obs.uv[i, lamp])
            m = img[r0:r1, c0:c1]
            entry = {"r0": r0, "c0": c0, "measured": _rounded(m),
                     "uv_measured": obs.uv[i, lamp].tolist(),
                     "uv_model": ev_model["pred"]["uv"][i, lamp].tolist(),
                     "uv_final": ev_final["pred"]["uv"][i, lamp].tolist()}
            if pred is not None:
                p = pred[r0:r1, c0:c1]
                entry["predicted"], entry["difference"] = _rounded(p), _rounded(m - p)
            lamps.append(entry)
        frames[fid] = {"lamps": lamps, "rendered": pred is not None,
                       "exr": frame_path(obs.root, fid).resolve().as_uri()}
    res_final = obs.uv - ev_final["pred"]["uv"]
    return {"labels": {"model": labels[0], "final": labels[1]},
            "noise_band_px": [float(np.median(prob.sig_uv[..., a])) for a in range(2)],
            "residual_final_px": {fid: res_final[i].tolist()
                                  for i, fid in enumerate(map(str, obs.frame_id))},
            "frames": frames}


def _table(rows, cols, table_id: str = "", sortable: bool = True):
    cls = ' class="sortable"' if sortable else ""
    tid = f' id="{html.escape(table_id)}"' if table_id else ""
    h = "<thead><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr></thead><tbody>"
    for r in rows:
        h += "<tr>" + "".join(f"<td>{html.escape(str(r.get(c, '')))}</td>" for c in cols) + "</tr>"
    return f"<table{tid}{cls}>{h}</tbody></table>"


def _verdict(summary: dict) -> str:
    v = summary["verdict"]
    left = ""
    if v["attributed"] and v["unexplained"]:
        s = (v["unexplained"].get("follows") or [{}])[0]
        left = (f" Not all: {v['unexplained']['message']}; it follows {s.get('condition')} "
                f"({s.get('residual')}, r = {s.get('r', 0):+.2f}).")
    if v["attributed"] and not v["model_fails"]:
        return (f"The model is within the declared noise overall (chi2/dof {v['chi2_dof_before']:.2f}), "
                f"but {', '.join(v['attributed'])} is significant and brings it to {v['chi2_dof_after']:.2f}." + left)
    if v["attributed"]:
        return (f"The model fails (chi2/dof {v['chi2_dof_before']:.2f}); adding "
                f"{', '.join(v['attributed'])} brings it to {v['chi2_dof_after']:.2f}." + left)
    if v.get("ranking_skipped"):
        return (f"Ranking skipped (--add without --rank): chi2/dof {v['chi2_dof_before']:.2f} for the "
                f"model, {v['chi2_dof_after']:.2f} with the effects added (see the ladder).")
    if v["unexplained"]:
        s = (v["unexplained"].get("follows") or [{}])[0]
        return (f"The model does not fit (chi2/dof {v['chi2_dof_before']:.2f}; "
                f"{v['unexplained']['message']}) and no library effect explains it; the residual "
                f"follows {s.get('condition')} ({s.get('residual')}, r = {s.get('r', 0):+.2f}).")
    return f"Nothing flagged: the model is consistent with the measurements (chi2/dof {v['chi2_dof_before']:.2f})."


def _fmt(x, nd=4):
    return f"{x:.{nd}g}" if isinstance(x, float) else str(x)


# What each condition of the residual plots is, with its unit (diagnose.fit.context).
CONDITION_LABELS = {"ego_speed_mps": "ego speed, m/s", "v_rel_mps": "relative speed, m/s",
                    "distance_m": "distance, m", "lateral_m": "lateral offset, m",
                    "row_px": "image row v, px", "col_px": "image column u, px",
                    "track_time_s": "time in track, s", "inv_distance_per_m": "1 / distance, 1/m",
                    "lateral_over_distance": "lateral / distance",
                    "v_rel_over_distance_per_s": "relative speed / distance, 1/s",
                    "recording_time_s": "time in the recording, s"}
LAMP_COLOURS = ("#1f77b4", "#d62728")       # left, right lamp


def subplot_grid(rows: int, cols: int, h_spacing: float, v_spacing: float) -> dict:
    """Plotly layout axes of a rows x cols grid with the y axes shared along each row: what
    plotly.subplots.make_subplots(shared_yaxes="rows") lays out (tests compare the two), built
    as plain dicts because plotly's figure objects validate every property on every update
    (seconds for the residual figure's ~90 traces, most of a --add ladder's wall time)."""
    w = (1.0 - h_spacing * (cols - 1)) / cols
    h = (1.0 - v_spacing * (rows - 1)) / rows
    lay = {}
    for r in range(rows):                     # r = 0: the top row; plotly counts from the bottom
        y0 = sum([h] * (rows - 1 - r)) + (rows - 1 - r) * v_spacing
        for c in range(cols):
            k = r * cols + c + 1
            s = "" if k == 1 else str(k)
            x0 = sum([w] * c) + c * h_spacing
            lay[f"xaxis{s}"] = {"anchor": f"y{s}", "domain": [x0, min(x0 + w, 1.0)]}
            lay[f"yaxis{s}"] = {"anchor": f"x{s}", "domain": [y0, min(y0 + h, 1.0)]}
            if c > 0:
                first = r * cols + 1
                lay[f"yaxis{s}"].update(matches=f"y{'' if first == 1 else first}", showticklabels=False)
    return lay


def _nulls(values) -> list:
    """Numbers for a figure's JSON, NaN and +-inf as null (a gap, as plotly's own encoder
    writes them; the page's JSON allows no NaN)."""
    return [v if v is None or math.isfinite(v) else None for v in values]


def _template(name: str = "plotly_white") -> dict:
    import plotly.io as pio
    return pio.templates[name].to_plotly_json()


def residual_figure(result: dict, views: dict) -> dict:
    """Plotly figure (a dict: data, layout): centroid residual (u top row, v bottom row) against
    every condition, one trace per lamp (and the same after the added effects, hidden until
    chosen in the legend), the +-2 sigma declared noise band; hover names the frame, click opens
    its crops."""
    frames = result["frames"]
    conds = [k for k in CONDITION_LABELS if frames and k in frames[0]]
    conds += [k for k in (frames[0] if frames else {}) if k not in conds and
              k not in ("frame_id", "residual_px", "pos_err_m")]
    layout = subplot_grid(2, len(conds), 0.012, 0.16)
    ids = [f["frame_id"] for f in frames]
    final = views["residual_final_px"]
    custom = [[fid] for fid in ids]
    traces, bands = [], []
    for a, axis in enumerate(("u", "v")):
        band = 2 * views["noise_band_px"][a]
        for j, c in enumerate(conds, 1):
            x = _nulls([f[c] for f in frames])
            k = a * len(conds) + j
            sx = "" if k == 1 else str(k)
            bands.append(dict(type="rect", xref=f"x{sx} domain", yref=f"y{sx}",
                              x0=0, x1=1, y0=-band, y1=band, fillcolor="#bbbbbb", opacity=0.35,
                              line={"width": 0}, layer="below"))
            for lamp, side in enumerate(("left", "right")):
                for which, label, res, vis, sym in (
                        ("model", views["labels"]["model"], [f["residual_px"][lamp][a] for f in frames], True, "circle"),
                        ("final", views["labels"]["final"], [final[i][lamp][a] for i in ids], "legendonly", "x")):
                    if which == "final" and views["labels"]["final"] == views["labels"]["model"]:
                        continue
                    name = f"{side} lamp, {label}"
                    traces.append({
                        "type": "scattergl", "x": x, "y": _nulls(res), "mode": "markers", "name": name,
                        "legendgroup": name, "showlegend": a == 0 and j == 1, "visible": vis,
                        "marker": {"color": LAMP_COLOURS[lamp], "size": 6, "symbol": sym},
                        "customdata": custom, "xaxis": f"x{sx}", "yaxis": f"y{sx}",
                        "hovertemplate": (f"frame %{{customdata[0]}}<br>{CONDITION_LABELS.get(c, c)} = "
                                          f"%{{x:.4g}}<br>{axis} residual = %{{y:.4g}} px"
                                          f"<extra>{html.escape(name)}</extra>")})
            layout[f"xaxis{sx}"]["title"] = {"text": CONDITION_LABELS.get(c, c), "font": {"size": 11}}
        first = a * len(conds) + 1
        layout[f"yaxis{'' if first == 1 else first}"]["title"] = {
            "text": f"{axis} residual, px<br>(measured - predicted)"}
    traces.append({"type": "scatter", "x": [None], "y": [None], "mode": "markers",
                   "name": "±2σ declared centroid noise", "hoverinfo": "skip",
                   "marker": {"symbol": "square", "size": 12, "color": "#bbbbbb"}})
    layout.update(shapes=bands, height=560, margin=dict(l=70, r=20, t=30, b=60),
                  template=_template(), legend=dict(orientation="h", y=1.08, x=0),
                  clickmode="event")
    return {"data": traces, "layout": layout}


def position_figure(result: dict) -> dict:
    """Plotly figure (a dict): the model's position error per frame against distance, hover =
    frame."""
    frames = result["frames"]
    err = [100 * float(np.linalg.norm(f["pos_err_m"])) for f in frames]
    trace = {"type": "scattergl", "x": _nulls([f.get("distance_m") for f in frames]), "y": _nulls(err),
             "mode": "markers", "name": f"model {result['model']}",
             "customdata": [[f["frame_id"]] for f in frames], "marker": {"size": 7, "color": "#444"},
             "hovertemplate": ("frame %{customdata[0]}<br>distance = %{x:.3g} m<br>position error = "
                               "%{y:.3g} cm<extra></extra>")}
    layout = {"height": 320, "template": _template(), "showlegend": True,
              "xaxis": {"title": {"text": "distance, m"}}, "yaxis": {"title": {"text": "position error, cm"}},
              "margin": dict(l=70, r=20, t=20, b=50), "clickmode": "event"}
    return {"data": [trace], "layout": layout}


def _img_data_uri(path: Path) -> str:
    import base64
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _json_for_script(x) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(x, default=float, allow_nan=False).replace("</", "<\\/")


def write_html(out: Path, summary: dict, ranking_text: str, ladder_text: str, images: list[str],
               views: dict | None = None):
    """One self-contained page (plotly.js and every image embedded; no server, no network):
    verdict, summary, interactive residual and position plots (hover: frame and values; click:
    the frame's measured / predicted / difference crops), the ranking, ladder and observability
    (when the result has one) as sortable tables, the static plots, the printed tables."""
    from plotly.offline import get_plotlyjs
    from .select import p_text
    sm = summary["summary"]
    keys = ("frames", "centroid_rms_px", "centroid_worst_px", "worst_frame", "outliers_3sigma",
            "chi2_dof", "pos_rms_m", "pos_worst_m")
    srows = [{"quantity": k, "value": _fmt(sm[k])} for k in keys if k in sm]
    srows.append({"quantity": "dropped frames", "value": str(len(sm.get("dropped", {})))})
    nf = sm.get("noise_floors")
    if nf:      # the sigmas every chi^2 above is measured against, and where they came from
        srows.append({"quantity": "noise floors (centroid px, size px, flux log)",
                      "value": f"{_fmt(nf['centroid_px'])}, {_fmt(nf['size_px'])}, {_fmt(nf['flux_log'])}"})
        srows.append({"quantity": "noise floors from", "value": nf["source"]})
    rrows = []
    for i, r in enumerate(summary["ranking"], 1):
        vals = ", ".join(f"{k} = {_fmt(v)} \u00b1 {_fmt(r['errors'].get(k, float('nan')), 2)}"
                         for k, v in r["values"].items())
        rrows.append({"rank": i, "effect": r["effect"], "chi2 reduction (%)": f"{100 * r['reduction']:.1f}",
                      "dBIC": f"{r['delta_bic']:.1f}", "p (calibrated)": p_text(r["p_calibrated"], not r.get("p_calibrated_is_lower_bound")),
                      "fitted values ± 1σ": vals, "flags": "; ".join(r["flags"])})
    lrows = [{"step": st["step"], "position RMS (cm)": f"{100 * st['pos_rms_m']:.2f}",
              "centroid RMS (px)": f"{st['centroid_rms_px']:.3f}", "chi2/dof": f"{st['chi2_dof']:.2f}",
              "flag": "WORSE: chi2/dof rose at this step" if st.get("worse_than_previous") else ""}
             for st in summary["ladder"]]
    body = [f"<h1>v2v diagnose: {html.escape(summary['dataset'])} vs model {html.escape(summary['model'])}</h1>",
            f"<p class=v id=verdict>{html.escape(_verdict(sm))}</p>",
            '<p class=files>Data: <a href="diagnosis.json">diagnosis.json</a>, '
            + ", ".join(f'<a href="{n}.parquet">{n}.parquet</a>' for n in
                        ("residuals", "diagnose_frames", "ranking", "ladder", "ladder_strata"))
            + " (tidy tables, estimate/tables.py, diagnose/tables.py)</p>",
            "<h2>Summary</h2>" + _table(srows, ["quantity", "value"], "summary", sortable=False)]
    figs = {}
    if views is not None:
        figs = {"residual-plot": residual_figure(summary, views), "position-plot": position_figure(summary)}
        body += ["<h2>Centroid residuals against every condition</h2><p>Hover a point for its "
                 "frame and values; click it to see that frame's crops below. Grey band: ±2σ "
                 "of the declared centroid noise. Legend entries switch traces on and off.</p>"
                 '<div id="residual-plot" class=plot></div>',
                 '<h2>Frame view</h2><p id="frame-title"></p><div id="frame-view"></div>',
                 "<h2>Position error of the model's estimate</h2>"
                 '<div id="position-plot" class=plot></div>']
    if summary.get("ranking_done", True):
        body += ["<h2>Which effect is missing</h2><p>Each library effect not in the model, fitted "
                 "alone; significant = calibrated p &lt; 1e-6, dBIC &gt; 10 and &gt; 5 % of chi2. "
                 "Click a column header to sort.</p>"
                 + _table(rrows, ["rank", "effect", "chi2 reduction (%)", "dBIC", "p (calibrated)",
                                  "fitted values ± 1σ", "flags"], "ranking")]
    else:
        body += ["<h2>Which effect is missing</h2><p>Ranking skipped (--add without --rank): "
                 "the ladder shows the effects given.</p>"]
    body += ["<h2>Ladder: the model, then each effect added at its fitted values</h2>"
             + _table(lrows, ["step", "position RMS (cm)", "centroid RMS (px)", "chi2/dof", "flag"],
                      "ladder")]
    obs_table = summary.get("observability")
    if isinstance(obs_table, dict):          # {name: {column: value}} -> rows
        obs_table = [{"name": k, **v} if isinstance(v, dict) else {"name": k, "value": v}
                     for k, v in obs_table.items()]
    if isinstance(obs_table, list) and obs_table and isinstance(obs_table[0], dict):
        cols = list(dict.fromkeys(k for r in obs_table for k in r))
        body.append("<h2>Observability</h2>"
                    + _table([{k: _fmt(v) for k, v in r.items()} for r in obs_table], cols, "observability"))
    body += ["<h2>More plots</h2>"]
    shown_above = {"residuals_vs_context.png", "position_error.png"} if views is not None else set()
    body += [f'<h3>{html.escape(f)}</h3><img alt="{html.escape(f)}" src="{_img_data_uri(out / f)}">'
             for f in images if (out / f).is_file() and f not in shown_above]
    body += ["<h2>As printed</h2><pre>" + html.escape(ranking_text + "\n\n" + ladder_text) + "</pre>"]
    data = {"figures": figs,
            "views": views, "worst_frame": sm.get("worst_frame")}
    script = (Path(__file__).with_name("report.js")).read_text()
    page = ("<!doctype html><html><head><meta charset=utf-8>"
            f"<title>v2v diagnose: {html.escape(summary['dataset'])}</title><style>{STYLE}</style>"
            f"<script>{get_plotlyjs()}</script></head><body>" + "\n".join(body)
            + f'<script type="application/json" id="v2v-data">{_json_for_script(data)}</script>'
            + f"<script>{script}</script></body></html>\n")
    write_text_atomic(out / "report.html", page)


STYLE = ("body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em}"
         "table{border-collapse:collapse;margin-bottom:1em}td,th{border:1px solid #bbb;"
         "padding:2px 6px;font-size:90%}th{background:#eee}table.sortable th{cursor:pointer}pre{overflow-x:auto}"
         "table.sortable th:after{content:' \\2195';color:#999}img{max-width:100%}"
         ".v{font-size:120%;font-weight:bold}#frame-view{display:grid;grid-template-columns:"
         "repeat(3,1fr);gap:4px}.panel{height:270px}.missing{display:flex;align-items:center;"
         "justify-content:center;color:#777;border:1px dashed #bbb;height:250px;padding:1em}")
