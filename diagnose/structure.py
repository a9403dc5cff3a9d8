"""What a residual follows, and whether an excess is left: for what no library effect explains.

Conditions (per frame, CONTEXT): speeds, distance d and 1/d, lateral offset, the range-scaled
terms lateral / d (the lamps' bearing) and v_rel / d (how fast the image grows), the lamps'
image row and column, time in the track and time in the recording; for the position error
also speeds, lateral offset and times x d (RANGE_SCALED: an angular or timing fault moves the
estimate by range x fault).

Residual components (per frame, COMPONENTS), one or more from every block of the residual
(diagnose.problem.Problem: centroid, position, size, shape, flux, pixel spread), each in its own unit with
its declared sigma: the lamps' mean u and v, their separation, the position error x, y, z, the
mean size per axis, the shape (v size - u size), the mean log flux and its right-left
difference, the pixel spread in the lamps and in the background.

Structure: each component is regressed on [1, condition] weighted by 1 / sigma^2 (a straight
line in the condition, in the component's own unit), for every condition; the chi^2 the slope
removes beyond a constant says how much of the component the condition explains. Each
component is named by its best condition, most explained chi^2 first, except that the position
error's component with the most leads when the position error carries structure: it is what
the estimate gets wrong (a magnification's position error proportional to distance is named
distance, though the lamps' separation error of the same fault goes as 1 / distance and their
u error as the image column; both follow in the list).

Excess: the residual's chi^2/dof against the dataset's own noise level, measured from the
residual itself: half the mean square difference of consecutive frames of a track (a smooth
structure cancels in the differences, frame-to-frame noise does not; the von Neumann ratio).
"""

from __future__ import annotations

import numpy as np

from .frame_model import world_state

CONTEXT = (
    "ego_speed_mps",
    "v_rel_mps",
    "distance_m",
    "inv_distance_per_m",
    "lateral_m",
    "lateral_over_distance",
    "v_rel_over_distance_per_s",
    "row_px",
    "col_px",
    "track_time_s",
    "recording_time_s",
)

# A component's structure counts when its best condition removes at least this chi^2 (a 5 sigma
# slope for one degree of freedom).
MIN_DELTA_CHI2 = 25.0
# An excess is flagged where the residual's chi^2/dof is this many times the data's own
# frame-to-frame noise level (noise_level; measured on clean 360 x 240 renders: 1.6, six tracks
# of three frames; the smooth part of a clean residual, pixel locking, also counts there).
EXCESS_RATIO = 4.0


def context(prob, ev: dict) -> dict:
    """Per-frame conditions (N,) of each frame for stratifying residuals (CONTEXT)."""
    obs = prob.obs
    _, _, vt, ve = world_state(obs, ev["fm"], ev["fm"].t_claim_s)
    t0 = np.array([obs.tracks[t]["t0_s"] for t in obs.track])
    d, lat = ev["est"]["truth"][:, 0], ev["est"]["truth"][:, 1]
    v_rel = vt - ve
    return {
        "ego_speed_mps": ve,
        "v_rel_mps": v_rel,
        "distance_m": d,
        "inv_distance_per_m": 1.0 / d,
        "lateral_m": lat,
        "lateral_over_distance": lat / d,
        "v_rel_over_distance_per_s": v_rel / d,
        "row_px": obs.uv[..., 1].mean(1),
        "col_px": obs.uv[..., 0].mean(1),
        "track_time_s": obs.t_log_s - t0,
        "recording_time_s": obs.t_log_s - obs.t_log_s.min(),
    }


# Faults in timing or attitude move the estimate by (range x fault): for the position error,
# these conditions also enter scaled by the distance ("<condition>_x_distance").
RANGE_SCALED = ("ego_speed_mps", "v_rel_mps", "lateral_m", "track_time_s", "recording_time_s")


def components(prob, ev: dict) -> dict:
    """name -> (block, z (N,) residual / sigma, sigma (N,) in the component's unit)."""
    obs, nz = prob.obs, prob.noise
    uv = ev["uv"] * prob.sig_uv  # px
    su = prob.sig_uv
    pair = lambda s: np.sqrt(s[:, 0] ** 2 + s[:, 1] ** 2)  # noqa: E731  sigma of a sum
    out = {}
    for a, ax in enumerate("uv"):
        s = pair(su[..., a])
        out[f"{ax}_px"] = ("uv", uv[:, :, a].sum(1) / s, s / 2)
    s = pair(su[..., 0])
    out["separation_px"] = ("uv", (uv[:, 1, 0] - uv[:, 0, 0]) / s, s)
    pos = ev["pos"]
    for a, ax in enumerate("xyz"):
        out[f"pos_{ax}_m"] = ("pos", pos[:, a], prob.sig_pos[:, a])
    size = ev["size"]  # (N, 2 lamps, 2 axes) / size floor
    for a, ax in enumerate("uv"):
        out[f"size_{ax}_px"] = (
            "size",
            size[:, :, a].sum(1) / np.sqrt(2),
            np.full(obs.n, nz.size_floor_px / np.sqrt(2)),
        )
    out["shape_v_minus_u_px"] = (
        "size",
        (size[..., 1] - size[..., 0]).sum(1) / 2,
        np.full(obs.n, nz.size_floor_px),
    )
    fl = ev["flux"]
    out["flux_log"] = ("flux", fl.sum(1) / np.sqrt(2), np.full(obs.n, nz.flux_floor / np.sqrt(2)))
    out["flux_right_minus_left_log"] = (
        "flux",
        (fl[:, 1] - fl[:, 0]) / np.sqrt(2),
        np.full(obs.n, nz.flux_floor * np.sqrt(2)),
    )
    ps = ev["pixel_sd"]  # (N, 3) already per sigma
    out["pixel_sd_lamps"] = ("pixel_sd", ps[:, :2].sum(1) / np.sqrt(2), np.ones(obs.n))
    out["pixel_sd_background"] = ("pixel_sd", ps[:, 2], np.ones(obs.n))
    return {k: v for k, v in out.items() if v[0] in nz.blocks}


def _line_fit(z, s, c):
    """Weighted straight line y = a + b c of y = z s (weights 1 / s^2): (chi^2 a constant
    leaves, chi^2 the line leaves, slope b in y's unit per unit of c)."""
    w = 1.0 / s
    const = w * (z @ w) / (w @ w)
    chi2_const = float(((z - const) ** 2).sum())
    X = np.stack([w, w * (c - c.mean())], 1)
    coef, *_ = np.linalg.lstsq(X, z, rcond=None)
    chi2_line = float(((z - X @ coef) ** 2).sum())
    return chi2_const, chi2_line, float(coef[1])


def structure(prob, ev: dict) -> list[dict]:
    """Which condition each residual component follows, the leading one first (module
    docstring). One entry per component with structure (its best condition removes at least
    MIN_DELTA_CHI2; all components when none has): residual, block, condition, r (the weighted
    correlation, signed), slope (the component's unit per unit of the condition), delta_chi2
    (what the slope removes), share (of what a constant leaves), and the runner-up condition
    with its delta_chi2, so that a near tie shows."""
    ctx = {k: np.asarray(v, dtype=float) for k, v in context(prob, ev).items()}
    ctx = {k: v for k, v in ctx.items() if np.all(np.isfinite(v)) and np.ptp(v) > 0}
    rows = []
    for name, (block, z, s) in components(prob, ev).items():
        z, s = np.nan_to_num(z), np.maximum(np.nan_to_num(s, nan=1.0), 1e-30)
        fits = []
        conds = dict(ctx)
        if block == "pos" and "distance_m" in ctx:
            conds.update(
                {f"{k}_x_distance": ctx[k] * ctx["distance_m"] for k in RANGE_SCALED if k in ctx}
            )
        for cn, c in conds.items():
            c0, c1, slope = _line_fit(z, s, c)
            if c0 <= 0:
                continue
            fits.append((c0 - c1, cn, c0, slope))
        if not fits:
            continue
        fits.sort(key=lambda f: -f[0])
        d, cn, c0, slope = fits[0]
        rows.append(
            {
                "residual": name,
                "block": block,
                "condition": cn,
                "r": float(np.sign(slope) * np.sqrt(max(d, 0.0) / c0)),
                "slope": slope,
                "delta_chi2": float(d),
                "share": float(d / c0),
                "runner_up": fits[1][1] if len(fits) > 1 else None,
                "runner_up_delta_chi2": float(fits[1][0]) if len(fits) > 1 else 0.0,
            }
        )
    rows.sort(key=lambda r: -r["delta_chi2"])
    strong = [r for r in rows if r["delta_chi2"] >= MIN_DELTA_CHI2] or rows
    lead = [r for r in strong if r["block"] == "pos"][:1]
    return lead + [r for r in strong if r not in lead]


def noise_level(prob, ev: dict) -> dict:
    """The residual's chi^2/dof and the dataset's own noise level in the same units: half the
    mean square difference of the normalised residual vectors of consecutive frames of a track
    (in time order). Returns {"chi2_dof", "noise_chi2_dof", "ratio", "pairs"}; ratio nan when no
    track has two frames."""
    obs = prob.obs
    Z = np.concatenate([ev[b].reshape(obs.n, -1) for b in prob.noise.blocks], axis=1)
    diffs = []
    for k in np.unique(obs.track):
        idx = np.flatnonzero(obs.track == k)
        idx = idx[np.argsort(obs.t_log_s[idx])]
        if idx.size > 1:
            diffs.append(np.diff(Z[idx], axis=0))
    chi2_dof = float((Z**2).mean())
    if not diffs:
        return {
            "chi2_dof": chi2_dof,
            "noise_chi2_dof": float("nan"),
            "ratio": float("nan"),
            "pairs": 0,
        }
    D = np.concatenate(diffs)
    level = float((D**2).mean() / 2)
    return {
        "chi2_dof": chi2_dof,
        "noise_chi2_dof": level,
        "ratio": chi2_dof / level if level > 0 else float("inf"),
        "pairs": int(D.shape[0]),
    }
