"""Information first: rank the candidate effects on the frames that carry their information,
confirm the chosen ones on all frames.

Each frame's Fisher information for each candidate's parameters (frame_information: the
squared change of that frame's whitened residuals per unit of the parameter, from a forward
difference at the effect's realistic default magnitude, as the observability table takes its
Jacobian) chooses a subset of the frames (choose_frames) that keeps at least `share` (default
95 %) of every parameter's information, its diagonal Fisher information I_p = sum_f I_fp. The
forward selection (diagnose.select.select) runs on that subset, with the noise floors and
sigmas measured on all frames; the chosen effects are then refitted jointly on every frame
(diagnose.joint_fit.refit_jointly, from the subset's values), so the fitted values and errors
reported are the full data's. What it cost: each parameter's sigma on the subset against all
frames (the ranking's sigmas grow by about 1 / sqrt(share); measured ratios in the summary).

Where it applies: recordings of at least MIN_FRAMES usable frames (below, the ranking on all
frames is cheap and runs there), with a reference (truth.json or truth.csv; without one the
trajectories are fitted per track from all their frames). select_informed(share=None) or
`v2v diagnose --information-share 1` turns it off.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from effects.loading import load_library

from . import parallel
from .data import subset as subset_obs
from .fit import effect_at, full_effect, lsq_scale
from .joint_fit import chi2_without, refit_jointly
from .select import candidates, select

# Below this many usable frames the ranking runs on all of them (a few seconds anyway), so every
# small dataset's diagnosis is the one it always was.
MIN_FRAMES = 240
# The share of each candidate parameter's Fisher information the ranking's subset keeps.
DEFAULT_SHARE = 0.95
# Each track keeps at least this many frames in the subset (its three first ones, in time): a
# track's second differences (noise floors) and per-track phases need three.
MIN_TRACK_FRAMES = 3


def per_frame_chi2_terms(prob, effects) -> np.ndarray:
    """(N, m) whitened residuals of each frame under `effects` (every block of
    Problem.evaluate, each frame's entries side by side)."""
    ev = prob.evaluate(list(effects))
    n = prob.obs.n
    return np.concatenate([np.reshape(ev[b], (n, -1)) for b in prob.noise.blocks], axis=1)


def frame_information(prob, base, names) -> dict:
    """{(effect, parameter): (N,) Fisher information of each frame} for every fitted parameter
    of the candidate effects `names`, at the effect's default magnitude on top of `base`:
    sum over the frame's whitened residuals of (dr / dp)^2 (forward difference, the least
    squares' own step). A discrete fault (fit_choices) gets one column, its residual change.
    Non-finite residual changes carry no information (0)."""
    reg = load_library()
    out = {}
    for name in names:
        cls = reg[name]
        proto = cls()
        pnames = tuple(proto.fitted_names())
        if not pnames:
            continue
        vals = {**proto.null(), **{p.name: p.default for p in cls.params}}
        x0 = np.array([vals[p] for p in pnames], dtype=float)
        r0 = per_frame_chi2_terms(prob, list(base) + [effect_at(proto, pnames, x0, vals, prob)])
        if proto.fit_choices:
            rn = per_frame_chi2_terms(prob, list(base) + [proto.with_values(proto.null(), prob)])
            d = np.nan_to_num(r0 - rn, nan=0.0, posinf=0.0, neginf=0.0)
            out[(name, ", ".join(pnames))] = (d * d).sum(axis=1)
            continue
        lo, hi = cls.param_column("lo", pnames), cls.param_column("hi", pnames)
        steps = lsq_scale(proto, prob, pnames, lo, hi)
        for i, p in enumerate(pnames):
            x = x0.copy()
            h = steps[i] if x[i] + steps[i] <= hi[i] else -steps[i]
            x[i] += h
            r1 = per_frame_chi2_terms(prob, list(base) + [effect_at(proto, pnames, x, vals, prob)])
            d = np.nan_to_num((r1 - r0) / h, nan=0.0, posinf=0.0, neginf=0.0)
            out[(name, p)] = (d * d).sum(axis=1)
    return out


def choose_frames(info: dict, share: float, track=None) -> np.ndarray:
    """Sorted frame indices keeping at least `share` of every column's information: per column
    the fewest most informative frames whose sum reaches share x its total, united over the
    columns (a column without information chooses none); with `track` (N,) each track's first
    MIN_TRACK_FRAMES frames too."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"information share = {share!r}: expected 0 < share <= 1")
    cols = list(info.values())
    n = len(cols[0]) if cols else (len(track) if track is not None else 0)
    keep = np.zeros(n, dtype=bool)
    for col in cols:
        total = float(col.sum())
        if total <= 0:
            continue
        order = np.argsort(-col, kind="stable")
        csum = np.cumsum(col[order])
        m = int(np.searchsorted(csum, share * total * (1 - 1e-12))) + 1
        keep[order[:m]] = True
    if track is not None:
        track = np.asarray(track)
        for k in np.unique(track):
            keep[np.flatnonzero(track == k)[:MIN_TRACK_FRAMES]] = True
    return np.flatnonzero(keep)


def kept_shares(info: dict, idx) -> dict:
    """Each column's information share kept by the frames idx."""
    return {
        f"{e}.{p}": float(col[idx].sum() / col.sum()) if col.sum() > 0 else 1.0
        for (e, p), col in info.items()
    }


def subset_problem(prob, idx):
    """The problem on frames idx: their observations, their sigmas (measured on all frames) and
    the same noise floors."""
    q = prob.with_obs(subset_obs(prob.obs, idx))
    q.sig_uv, q.sig_pos = prob.sig_uv[idx], prob.sig_pos[idx]
    if np.ndim(prob.pos_offset):
        q.pos_offset = prob.pos_offset[idx]
    return q


def applies(prob, share, min_frames: int = MIN_FRAMES) -> bool:
    return (
        share is not None
        and share < 1.0
        and prob.obs.n >= min_frames
        and prob.obs.reference != "none"
    )


def confirm(prob, base, chosen: list) -> tuple[list, list]:
    """The chosen FitResults refitted jointly on all frames of `prob` from their values
    (refit_jointly; each one's chi2_0 the model without it), and their calibration carried
    over. Returns (confirmed, rows: per parameter the subset's and all frames' value and sigma)."""
    if not chosen:
        return [], []
    full = refit_jointly(prob, base, list(chosen))
    if len(full) == 1:  # (refit_jointly of one effect leaves chi2_0 as the subset's)
        full[0] = dataclasses.replace(full[0], chi2_0=chi2_without(prob, base, full, 0))
    out, rows = [], []
    for sub, fr in zip(chosen, full):
        fr = dataclasses.replace(
            fr,
            null_dchi2=sub.null_dchi2,
            calibrated=sub.calibrated,
            p_cal=sub.p_cal,
            trials=sub.trials,
            joint=[],
        ).rescored()
        out.append(fr)
        for p in fr.values:
            s_sub, s_all = sub.errors.get(p, np.nan), fr.errors.get(p, np.nan)
            rows.append(
                {
                    "effect": fr.name,
                    "parameter": p,
                    "value_subset": float(sub.values[p]),
                    "value_all_frames": float(fr.values[p]),
                    "sigma_subset": float(s_sub),
                    "sigma_all_frames": float(s_all),
                    "sigma_ratio": float(s_sub / s_all) if s_all > 0 else float("nan"),
                    "shift_in_sigma": float(abs(sub.values[p] - fr.values[p]) / s_all)
                    if s_all > 0
                    else float("nan"),
                }
            )
    return out, rows


def select_informed(
    prob, base, share=DEFAULT_SHARE, names=None, min_frames: int = MIN_FRAMES, **kw
) -> dict:
    """select(prob, base, names=..., **kw) (diagnose.select.select) on the frames that keep
    `share` of every candidate parameter's information, the chosen effects confirmed on all
    frames (module docstring); the result's "subsampling" says what was subsampled and what it
    cost in sigma. share None or 1, fewer than MIN_FRAMES frames or no reference: select on
    all frames ("subsampling": {"applied": False, "why": ...}); min_frames: MIN_FRAMES."""
    parallel.keep_freed_memory()  # (the ranking's thousands of evaluations reuse their pages)
    parallel.one_blas_thread()  # (its processes and threads, not BLAS's, use the cores)
    if not applies(prob, share, min_frames):
        why = (
            "turned off"
            if share is None or share >= 1.0
            else f"{prob.obs.n} frames (< {min_frames}): all frames are ranked"
            if prob.obs.n < min_frames
            else "no reference: the trajectories are fitted from all frames"
        )
        sel = select(prob, base, names=names, **kw)
        sel["subsampling"] = {"applied": False, "why": why, "frames": prob.obs.n}
        return sel
    names = names or candidates([e.name for e in base])
    info = frame_information(prob, base, names)
    idx = choose_frames(info, share, prob.obs.track)
    if len(idx) == prob.obs.n:  # (the information is in every frame: nothing to confirm)
        sel = select(prob, base, names=names, **kw)
        chosen, rows = sel["chosen"], []
    else:
        sel = select(subset_problem(prob, idx), base, names=names, **kw)
        chosen, rows = confirm(prob, base, sel["chosen"])
    sel["chosen"] = chosen
    sel["final_effects"] = list(base) + [full_effect(f) for f in chosen]
    sel["subsampling"] = {
        "applied": True,
        "share": share,
        "frames": int(prob.obs.n),
        "frames_ranked": int(len(idx)),
        "frame_ids_ranked": [str(f) for f in prob.obs.frame_id[idx]],
        "information_kept": kept_shares(info, idx),
        "confirmed_on_all_frames": rows,
        "what": (
            f"ranked on {len(idx)} of {prob.obs.n} frames keeping >= {share:.0%} of every "
            "candidate parameter's Fisher information; the chosen effects refitted on all frames"
            if len(idx) < prob.obs.n
            else f"keeping >= {share:.0%} of every candidate parameter's Fisher information "
            f"takes all {prob.obs.n} frames: all ranked"
        ),
    }
    return sel
