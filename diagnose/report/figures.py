"""The report's figures: the static PNGs (matplotlib, Agg) of the residuals, their histogram, the
flux and pixel noise and the position error, and the interactive plotly figures (plain dicts) of
the page. Each drawing function takes the evaluations it shows and reads no file.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from frames.atomic import atomic_path


def save(fig, path: Path):
    """Write a matplotlib figure as PNG (80 dpi) atomically and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=80)
    import matplotlib.pyplot as plt

    plt.close(fig)


def margins(fig, left=0.75, right=0.15, bottom=0.55, top=0.3, wspace=0.3, hspace=0.32):
    """Fixed margins, in inches: tight_layout measures every tick label, which costs as much
    as drawing them (a quarter of the report's plotting time)."""
    w, h = fig.get_figwidth(), fig.get_figheight()
    fig.subplots_adjust(
        left=left / w,
        right=1 - right / w,
        bottom=bottom / h,
        top=1 - top / h,
        wspace=wspace,
        hspace=hspace,
    )


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: seconds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def residual_grid(out: Path, prob, ev, ctx) -> list[str]:
    """The centroid residuals (u row, v row; measured - predicted, px) against every condition
    of ctx (diagnose.structure.context), with the +-2 sigma declared noise band."""
    plt = pyplot()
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
            for lamp, c in ((0, "C0"), (1, "C3")):
                ax.plot(
                    x, res[:, lamp, a], ".", color=c, ms=4, label=("left", "right")[lamp] + " lamp"
                )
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
    margins(fig, bottom=0.5, top=0.5)
    save(fig, out / "residuals_vs_context.png")
    return ["residuals_vs_context.png"]


def plots(out: Path, prob, ev, ctx, ev_final=None) -> list[str]:
    """ev: the model's evaluation (the histogram of its normalised residuals, the flux residuals,
    the position error); ev_final: with the chosen effects added (its photon-transfer curve is
    drawn when it has one)."""
    plt = pyplot()
    files = []
    fig, ax = plt.subplots(figsize=(5, 3.5))
    r = ev["uv"].ravel()
    ax.hist(r, bins=40, density=True, alpha=0.6, label="normalised uv residuals")
    g = np.linspace(-4, 4, 200)
    ax.plot(g, np.exp(-(g**2) / 2) / np.sqrt(2 * np.pi), "k", label="noise model N(0, 1)")
    ax.legend(fontsize=8)
    ax.set_xlabel("residual / declared sigma")
    margins(fig, left=0.6, top=0.15)
    save(fig, out / "histogram.png")
    files.append("histogram.png")
    files += _flux_and_noise(out, prob, ev, plt, ev_final or ev)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    e = np.linalg.norm(ev["est"]["err"], axis=1)
    ax.plot(ctx["distance_m"], e * 100, "o", ms=4)
    ax.set_xlabel("distance, m")
    ax.set_ylabel("position error, cm")
    margins(fig, left=0.6, top=0.15)
    save(fig, out / "position_error.png")
    files.append("position_error.png")
    return files


def _flux_and_noise(out: Path, prob, ev, plt, ev_final) -> list[str]:
    """What the centroids do not show: the lamps' flux residual against the distance from the
    principal point (vignetting falls off with it, flicker scatters it) and against the row, and
    the photon-transfer curve (pixel spread against level: sensor noise)."""
    obs = prob.obs
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.6))
    r_rel = np.hypot(
        obs.uv[..., 0] - obs.K[:, 2, None], obs.uv[..., 1] - obs.K[:, 3, None]
    ) / np.hypot(obs.W / 2, obs.H / 2)
    fr = ev["flux"] * prob.noise.flux_floor  # log(measured / predicted), scale removed
    for lamp, c in ((0, "C0"), (1, "C3")):
        axs[0].plot(
            r_rel[:, lamp] ** 2,
            100 * fr[:, lamp],
            ".",
            color=c,
            ms=4,
            label=("left", "right")[lamp] + " lamp",
        )
        axs[1].plot(obs.uv[:, lamp, 1], 100 * fr[:, lamp], ".", color=c, ms=4)
    axs[0].legend(fontsize=7)
    for ax, xl in ((axs[0], "(r / r_corner)^2 of the lamp"), (axs[1], "image row v, px")):
        ax.axhspan(
            -200 * prob.noise.flux_floor, 200 * prob.noise.flux_floor, color="0.85", zorder=0
        )
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel("flux residual, % (common scale removed)", fontsize=8)
    ok = (
        np.isfinite(obs.ptc_sd)
        & (np.nan_to_num(obs.ptc_level) > 0)
        & (np.nan_to_num(obs.ptc_sd) > 0)
    )
    if not ok.any():
        axs[2].text(
            0.5,
            0.5,
            "no pixel spread measured\n(noise-free frames)",
            ha="center",
            transform=axs[2].transAxes,
        )
    axs[2].loglog(obs.ptc_level[ok], obs.ptc_sd[ok], "o", ms=4, label="measured (pixel pairs)")
    for e, style, label in ((ev, "k-", "model"), (ev_final, "g--", "model + chosen effects")):
        pred = e["pred"]["pixel_sd"]
        if np.any(pred[ok] > 0):
            o = np.argsort(obs.ptc_level[ok])
            axs[2].loglog(obs.ptc_level[ok][o], pred[ok][o], style, label=label)
    from matplotlib.ticker import NullFormatter

    axs[2].xaxis.set_minor_formatter(NullFormatter())  # (labelled minor ticks overlap)
    axs[2].set_xlabel("pixel level (lamp interiors, background)", fontsize=8)
    axs[2].set_ylabel("pixel sd", fontsize=8)
    axs[2].legend(fontsize=7)
    axs[2].set_title("photon transfer", fontsize=9)
    fig.suptitle("lamp flux and pixel noise; grey = +-2 sigma declared flux noise", fontsize=9)
    margins(fig, left=0.6, top=0.45)
    save(fig, out / "flux_and_noise.png")
    return ["flux_and_noise.png"]


# What each condition of the residual plots is, with its unit (diagnose.structure.context).
CONDITION_LABELS = {
    "ego_speed_mps": "ego speed, m/s",
    "v_rel_mps": "relative speed, m/s",
    "distance_m": "distance, m",
    "lateral_m": "lateral offset, m",
    "row_px": "image row v, px",
    "col_px": "image column u, px",
    "track_time_s": "time in track, s",
    "inv_distance_per_m": "1 / distance, 1/m",
    "lateral_over_distance": "lateral / distance",
    "v_rel_over_distance_per_s": "relative speed / distance, 1/s",
    "recording_time_s": "time in the recording, s",
}
LAMP_COLOURS = ("#1f77b4", "#d62728")  # left, right lamp


def subplot_grid(rows: int, cols: int, h_spacing: float, v_spacing: float) -> dict:
    """Plotly layout axes of a rows x cols grid with the y axes shared along each row: what
    plotly.subplots.make_subplots(shared_yaxes="rows") lays out (tests compare the two), built
    as plain dicts because plotly's figure objects validate every property on every update
    (seconds for the residual figure's ~90 traces, most of a --add ladder's wall time)."""
    w = (1.0 - h_spacing * (cols - 1)) / cols
    h = (1.0 - v_spacing * (rows - 1)) / rows
    lay = {}
    for r in range(rows):  # r = 0: the top row; plotly counts from the bottom
        y0 = sum([h] * (rows - 1 - r)) + (rows - 1 - r) * v_spacing
        for c in range(cols):
            k = r * cols + c + 1
            s = "" if k == 1 else str(k)
            x0 = sum([w] * c) + c * h_spacing
            lay[f"xaxis{s}"] = {"anchor": f"y{s}", "domain": [x0, min(x0 + w, 1.0)]}
            lay[f"yaxis{s}"] = {"anchor": f"x{s}", "domain": [y0, min(y0 + h, 1.0)]}
            if c > 0:
                first = r * cols + 1
                lay[f"yaxis{s}"].update(
                    matches=f"y{'' if first == 1 else first}", showticklabels=False
                )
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
    conds += [
        k
        for k in (frames[0] if frames else {})
        if k not in conds and k not in ("frame_id", "residual_px", "pos_err_m")
    ]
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
            bands.append(
                dict(
                    type="rect",
                    xref=f"x{sx} domain",
                    yref=f"y{sx}",
                    x0=0,
                    x1=1,
                    y0=-band,
                    y1=band,
                    fillcolor="#bbbbbb",
                    opacity=0.35,
                    line={"width": 0},
                    layer="below",
                )
            )
            for lamp, side in enumerate(("left", "right")):
                for which, label, res, vis, sym in (
                    (
                        "model",
                        views["labels"]["model"],
                        [f["residual_px"][lamp][a] for f in frames],
                        True,
                        "circle",
                    ),
                    (
                        "final",
                        views["labels"]["final"],
                        [final[i][lamp][a] for i in ids],
                        "legendonly",
                        "x",
                    ),
                ):
                    if which == "final" and views["labels"]["final"] == views["labels"]["model"]:
                        continue
                    name = f"{side} lamp, {label}"
                    traces.append(
                        {
                            "type": "scattergl",
                            "x": x,
                            "y": _nulls(res),
                            "mode": "markers",
                            "name": name,
                            "legendgroup": name,
                            "showlegend": a == 0 and j == 1,
                            "visible": vis,
                            "marker": {"color": LAMP_COLOURS[lamp], "size": 6, "symbol": sym},
                            "customdata": custom,
                            "xaxis": f"x{sx}",
                            "yaxis": f"y{sx}",
                            "hovertemplate": (
                                f"frame %{{customdata[0]}}<br>{CONDITION_LABELS.get(c, c)} = "
                                f"%{{x:.4g}}<br>{axis} residual = %{{y:.4g}} px"
                                f"<extra>{html.escape(name)}</extra>"
                            ),
                        }
                    )
            layout[f"xaxis{sx}"]["title"] = {
                "text": CONDITION_LABELS.get(c, c),
                "font": {"size": 11},
            }
        first = a * len(conds) + 1
        layout[f"yaxis{'' if first == 1 else first}"]["title"] = {
            "text": f"{axis} residual, px<br>(measured - predicted)"
        }
    traces.append(
        {
            "type": "scatter",
            "x": [None],
            "y": [None],
            "mode": "markers",
            "name": "±2σ declared centroid noise",
            "hoverinfo": "skip",
            "marker": {"symbol": "square", "size": 12, "color": "#bbbbbb"},
        }
    )
    layout.update(
        shapes=bands,
        height=560,
        margin=dict(l=70, r=20, t=30, b=60),
        template=_template(),
        legend=dict(orientation="h", y=1.08, x=0),
        clickmode="event",
    )
    return {"data": traces, "layout": layout}


def position_figure(result: dict) -> dict:
    """Plotly figure (a dict): the model's position error per frame against distance, hover =
    frame."""
    frames = result["frames"]
    err = [100 * float(np.linalg.norm(f["pos_err_m"])) for f in frames]
    trace = {
        "type": "scattergl",
        "x": _nulls([f.get("distance_m") for f in frames]),
        "y": _nulls(err),
        "mode": "markers",
        "name": f"model {result['model']}",
        "customdata": [[f["frame_id"]] for f in frames],
        "marker": {"size": 7, "color": "#444"},
        "hovertemplate": (
            "frame %{customdata[0]}<br>distance = %{x:.3g} m<br>position error = "
            "%{y:.3g} cm<extra></extra>"
        ),
    }
    layout = {
        "height": 320,
        "template": _template(),
        "showlegend": True,
        "xaxis": {"title": {"text": "distance, m"}},
        "yaxis": {"title": {"text": "position error, cm"}},
        "margin": dict(l=70, r=20, t=20, b=50),
        "clickmode": "event",
    }
    return {"data": [trace], "layout": layout}
