"""PNG plots of a results folder (matplotlib, Agg backend: no display needed).

fig3_error_vs_speed.png: the seed paper's Fig. 3, positioning error against |v_rel| with and
without rolling-shutter compensation, plus the continuous-time estimator and its Cramér-Rao
bound. error_long_lat.png: longitudinal and lateral errors separately. error_vs_distance.png:
RMS and bias (|mean error|) of the range error by distance bin, with both Cramér-Rao bounds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frames.atomic import atomic_path

from .scoring import DISTANCE_EDGES, SPEED_EDGES

STYLE = {
    "unc": ("uncompensated (paper Eq. 1)", "tab:red", "o"),
    "comp": ("compensated (paper)", "tab:blue", "s"),
    "ct": ("continuous-time (all rows)", "tab:green", "^"),
}


def _speed(records):
    v = np.array([r["true_v_rel_mps"] for r in records], dtype=np.float64)
    est = np.array([r["v_rel_est_mps"] for r in records], dtype=np.float64)
    return np.abs(np.where(np.isfinite(v), v, est))


def _binned(speed, values, edges=None, mean=False):
    """(bin centres, RMS) over the estimate.scoring.SPEED_EDGES bins (or edges) that have data;
    mean=True: |mean| instead of the RMS (a bias)."""
    edges = SPEED_EDGES if edges is None else edges
    cs, out = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (speed >= lo) & (speed < hi) & np.isfinite(values)
        if m.any():
            cs.append(float(np.mean(speed[m])))
            out.append(
                abs(float(np.mean(values[m]))) if mean else float(np.sqrt(np.mean(values[m] ** 2)))
            )
    return np.array(cs), np.array(out)


def _finish(ax, xlabel: str, ylabel: str, title: str):
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def _save(fig, path: Path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def write_plots(records: list[dict], summary: dict, out: Path) -> list[str]:
    """Write the PNGs into out; returns their file names. Nothing is written without truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = [r for r in records if r["usable"] and np.isfinite(r["true_x_m"])]
    if not rs:
        return []
    speed = _speed(rs)
    names = []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (label, color, marker) in STYLE.items():
        err = np.array([r[f"err_{k}_m"] for r in rs], dtype=np.float64)
        ax.scatter(speed, np.maximum(err, 1e-6), s=10, color=color, marker=marker, alpha=0.35)
        c, rms = _binned(speed, err)
        ax.plot(c, np.maximum(rms, 1e-6), color=color, marker=marker, label=f"{label}, RMS")
    crb = np.array([r["crb_ct_pos_m"] for r in rs], dtype=np.float64)
    c, rms = _binned(speed, crb)
    if c.size:
        ax.plot(c, np.maximum(rms, 1e-6), "k--", label="Cramér-Rao bound (continuous-time)")
    sig = summary.get("measured_centroid_noise", {}).get("sigma_px")
    _finish(
        ax,
        "|v_rel| = |v_target - v_ego|  [m/s]",
        "position error at t_frame  [m]",
        f"{summary['dataset']}: error vs speed (cf. Do & Yoo Fig. 3)"
        + (f"\nmeasured pixel-noise scale {sig:.3g}" if sig else ""),
    )
    fig.tight_layout()
    _save(fig, out / "fig3_error_vs_speed.png")
    plt.close(fig)
    names.append("fig3_error_vs_speed.png")

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, comp, title in (
        (axes[0], "x", "longitudinal |x error|"),
        (axes[1], "y", "lateral |y error|"),
    ):
        for k, (label, color, marker) in STYLE.items():
            err = np.abs(np.array([r[f"err_{k}_{comp}_m"] for r in rs], dtype=np.float64))
            c, rms = _binned(speed, err)
            ax.plot(c, np.maximum(rms, 1e-6), color=color, marker=marker, label=label)
        crb = np.array([r[f"crb_ct_{comp}_m"] for r in rs], dtype=np.float64)
        c, rms = _binned(speed, crb)
        if c.size:
            ax.plot(c, np.maximum(rms, 1e-6), "k--", label="CRB (continuous-time)")
        ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("|v_rel|  [m/s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS error  [m]")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / "error_long_lat.png")
    plt.close(fig)
    names.append("error_long_lat.png")

    dist = np.abs(np.array([r["true_x_m"] for r in rs], dtype=np.float64))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k in ("comp", "ct"):
        label, color, marker = STYLE[k]
        err = np.array([r[f"err_{k}_x_m"] for r in rs], dtype=np.float64)
        c, rms = _binned(dist, err, DISTANCE_EDGES)
        ax.plot(c, np.maximum(rms, 1e-7), color=color, marker=marker, label=f"{label}, RMS")
        c, bias = _binned(dist, err, DISTANCE_EDGES, mean=True)
        ax.plot(
            c,
            np.maximum(bias, 1e-7),
            color=color,
            marker=marker,
            ls=":",
            mfc="none",
            label=f"{label}, |bias|",
        )
    for col, style, label in (
        ("crb_frame_x_m", "k--", "bound, per frame"),
        ("crb_ct_x_m", "k-.", "bound, continuous-time"),
    ):
        c, b = _binned(dist, np.array([r[col] for r in rs], dtype=np.float64), DISTANCE_EDGES)
        if c.size:
            ax.plot(c, np.maximum(b, 1e-7), style, label=label)
    _finish(
        ax,
        "distance |x|  [m]",
        "range (x) error at t_frame  [m]",
        f"{summary['dataset']}: range error vs distance, with the Cramér-Rao bounds",
    )
    fig.tight_layout()
    _save(fig, out / "error_vs_distance.png")
    plt.close(fig)
    names.append("error_vs_distance.png")
    return names
