"""The report's frame crops: the measured frames around the lamps of the worst frames (PNGs,
beside the rendered prediction and the difference) and, for the interactive page, every
frame's crops around each lamp with the measured and predicted centroids (frame_views).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frames.dataset import frame_path
from frames.exr import read_signal_rows

from .figures import margins, pyplot, save


def _worst_rows(pu, height_px: int) -> tuple[int, int]:
    """The rows [r0, r1) of a worst-frame crop around both lamps predicted at pu (2, 2) px."""
    return int(max(0, pu[:, 1].min() - 10)), int(min(height_px, pu[:, 1].max() + 10))


def crop_frames(prob, ev, worst) -> dict:
    """The measured frames crops() draws, {frame id: signal}, only its rows decoded. Read here,
    not in the forked process that draws the figures: OpenEXR's thread pool does not survive
    a fork (a read there waits forever)."""
    return {
        prob.obs.frame_id[i]: read_signal_rows(
            frame_path(prob.obs.root, prob.obs.frame_id[i]),
            lambda st, meta, pu=ev["pred"]["uv"][i]: _worst_rows(pu, meta.height_px),
        )[1]
        for i in worst
    }


def crops(
    out: Path, prob, ev, worst, predicted_images: dict, model_label: str, measured: dict
) -> list[str]:
    """Measured and predicted crops around the lamps of the worst frames (+ difference), as PNGs.

    ev: the evaluation of the model that predicted_images were rendered with (model_label), so
    the predicted centroids drawn are that model's, the same as the rendered prediction's.
    measured: crop_frames(prob, ev, worst) (read by the caller: crops may run in a fork)."""
    plt = pyplot()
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
            panels += [
                (f"rendered prediction: {model_label}", p),
                ("difference: measured - prediction", panels[0][1] - p),
            ]
        fig, axs = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 2.8), squeeze=False)
        vmax = max(float(np.nanmax(a)) for _, a in panels[:2])
        for ax, (t, a) in zip(axs[0], panels):
            diff = t.startswith("difference")
            lim = float(np.nanmax(np.abs(a))) or 1.0
            im = ax.imshow(
                a,
                cmap="RdBu_r" if diff else "inferno",
                vmin=-lim if diff else 0,
                vmax=lim if diff else vmax,
                extent=(c0, c1, r1, r0),
                interpolation="nearest",
            )
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).set_label(
                "W m$^{-2}$ sr$^{-1}$", fontsize=7
            )
            ax.plot(
                prob.obs.uv[i, :, 0], prob.obs.uv[i, :, 1], "g+", ms=9, label="measured centroid"
            )
            ax.plot(pu[:, 0], pu[:, 1], "cx", ms=7, label=f"predicted: {model_label}")
            ax.set_title(f"{fid}: {t}", fontsize=8)
        axs[0, 0].legend(fontsize=6, loc="lower left")
        margins(fig, left=0.55, right=0.9, bottom=0.4, top=0.3, wspace=0.6)
        name = f"worst_{fid}.png"
        save(fig, out / name)
        files.append(name)
    return files


CROP_SEARCH_PX = 48


def crop_rows(v_px, height_px: int) -> tuple[int, int]:
    """The rows [y0, y1) that _crop_box can look at for lamps at rows v_px: its search window
    and margin (search + 4 px around the rounded v) with a row to spare."""
    reach = CROP_SEARCH_PX + 6
    v = np.asarray(v_px, dtype=float)
    return max(0, int(v.min()) - reach), min(height_px, int(v.max()) + reach)


def _crop_box(
    img: np.ndarray, u: float, v: float, search_px: int = CROP_SEARCH_PX, min_half_px: int = 8
):
    """A square around one lamp at (u, v): as large as the pixels above a tenth of its peak
    within search_px, plus a margin. Returns (r0, r1, c0, c1), clipped to the image."""
    h, w = img.shape
    cu, cv = int(round(u)), int(round(v))
    win = np.nan_to_num(
        img[
            max(0, cv - search_px) : cv + search_px + 1, max(0, cu - search_px) : cu + search_px + 1
        ]
    )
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
        a = np.round(a * 10.0**-e) / 10.0**-e if e < 0 else np.round(a / 10.0**e) * 10.0**e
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
    obs = prob.obs
    frames = {}
    for i, fid in enumerate(map(str, obs.frame_id)):
        img = read_signal_rows(
            frame_path(obs.root, fid), lambda st, meta: crop_rows(obs.uv[i, :, 1], meta.height_px)
        )[1]
        pred = predicted_images.get(fid)
        lamps = []
        for lamp in range(2):
            r0, r1, c0, c1 = _crop_box(img, *obs.uv[i, lamp])
            m = img[r0:r1, c0:c1]
            entry = {
                "r0": r0,
                "c0": c0,
                "measured": _rounded(m),
                "uv_measured": obs.uv[i, lamp].tolist(),
                "uv_model": ev_model["pred"]["uv"][i, lamp].tolist(),
                "uv_final": ev_final["pred"]["uv"][i, lamp].tolist(),
            }
            if pred is not None:
                p = pred[r0:r1, c0:c1]
                entry["predicted"], entry["difference"] = _rounded(p), _rounded(m - p)
            lamps.append(entry)
        frames[fid] = {
            "lamps": lamps,
            "rendered": pred is not None,
            "exr": frame_path(obs.root, fid).resolve().as_uri(),
        }
    res_final = obs.uv - ev_final["pred"]["uv"]
    return {
        "labels": {"model": labels[0], "final": labels[1]},
        "noise_band_px": [float(np.median(prob.sig_uv[..., a])) for a in range(2)],
        "residual_final_px": {
            fid: res_final[i].tolist() for i, fid in enumerate(map(str, obs.frame_id))
        },
        "frames": frames,
    }
