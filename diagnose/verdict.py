"""The verdict on a model: does it fail, which chosen effects explain what was wrong, and is an
excess left after them (against the data's own frame-to-frame noise level).
"""

from __future__ import annotations

import math

import numpy as np

from scenes.config import TIMESTAMP_REFS

from .select import CONSISTENT_CHI2_DOF
from .significance import MOSTLY_EXPLAINED, attributable  # noqa: F401 (its threshold, here before)
from .structure import EXCESS_RATIO, noise_level, structure


def verdict(prob, sel, ev0, ev1) -> dict:
    excess0 = ev0["chi2"] - len(ev0["r"])
    dof = len(ev1["r"])
    explained = (ev0["chi2"] - ev1["chi2"]) / excess0 if excess0 > 0 else 0.0
    fails = ev0["chi2"] / len(ev0["r"]) > CONSISTENT_CHI2_DOF
    out = {
        "model_fails": bool(fails),
        "chi2_dof_before": ev0["chi2"] / len(ev0["r"]),
        "chi2_dof_after": ev1["chi2"] / dof,
        "excess_explained": float(explained),
        "attributed": [],
        "unexplained": None,
        "ranking_skipped": bool(sel.get("skipped")),
    }
    if sel.get("skipped"):
        return out  # nothing ranked, nothing to attribute: the ladder tells
    clock = next((f for f in sel["chosen"] if f.name == "clock_offset"), None)
    if clock is not None:
        out["timestamp_convention"] = clock_offset_in_camera_terms(
            clock.values["offset_s"], clock.errors["offset_s"], prob.obs
        )
    # An effect chosen by the selection passed the significance tests (select.worth_adding); on data
    # the model already fits within the declared noise overall (a subtle effect, e.g. a flux falloff
    # against a 3 % flux floor) that is enough, otherwise it must explain most of the excess.
    if sel["chosen"] and attributable(ev0["chi2"], ev1["chi2"], dof):
        out["attributed"] = [f.name for f in sel["chosen"]]
    # What is left after the chosen effects, against the data's own frame-to-frame noise
    # level (diagnose.structure.noise_level), not a fixed chi2/dof.
    left = noise_level(prob, ev1)
    flagged = math.isfinite(left["ratio"]) and left["ratio"] > EXCESS_RATIO
    out["excess_after"] = {**left, "flag_ratio": EXCESS_RATIO, "flagged": bool(flagged)}
    if (fails and not out["attributed"]) or flagged:
        after = f" after {', '.join(out['attributed'])}" if out["attributed"] else ""
        out["unexplained"] = {
            "message": (
                f"an excess is left{after}: chi2/dof {left['chi2_dof']:.3g} is "
                f"{left['ratio']:.3g} x the data's own frame-to-frame noise "
                f"level ({left['noise_chi2_dof']:.3g})"
            )
            if flagged
            else "no library effect explains the residual structure",
            "follows": structure(prob, ev1)[:3],
            "candidates_tried": [f.name for f in sel["chosen"]],
            # the residual "follows" describes is the final model's: after these too
            "after_unattributed": [
                f.name for f in sel["chosen"] if f.name not in out["attributed"]
            ],
            # a parameter pressed against its range: the data want a value the effect cannot be
            # item 7: each effect kept here fitted on both halves of the recording
            # (select.honest_leftover); those dropped for not being there in both
            "halves": sel.get("leftover_halves", []),
            "pinned_at_bound": [
                f"{f.name}: {fl[len('at bound: ') :]}"
                for f in sel["chosen"]
                for fl in f.flags
                if fl.startswith("at bound: ")
            ],
        }
    return out


def follows_text(unexplained: dict) -> str:
    """What the residual left follows, as the verdict lines print it ("follows C (R, r = +0.83)"),
    and where the model it is left by holds effects fitted but not attributed, that it is the
    residual after them (verdict's "after_unattributed")."""
    s = (unexplained.get("follows") or [{}])[0]
    text = f"follows {s.get('condition')} ({s.get('residual')}, r = {s.get('r', 0):+.2f})"
    after = unexplained.get("after_unattributed") or []
    pinned = unexplained.get("pinned_at_bound") or []
    halves = {h["effect"]: h for h in unexplained.get("halves") or []}
    kept = [h for n, h in halves.items() if n in after and h.get("tested")]
    dropped = [n for n, h in halves.items() if not h["reproduced"]]
    return (
        text
        + (f", after fitting {', '.join(after)} (not attributed)" if after else "")
        + (
            "; each fitted on both halves of the recording, significant and the same there: "
            + ", ".join(f"{h['effect']} {halves_text(h)}" for h in kept)
            if kept
            else ""
        )
        + (
            f"; left out, not significant and the same on both halves: {', '.join(dropped)}"
            if dropped
            else ""
        )
        + (f"; pinned at a range limit: {'; '.join(pinned)}" if pinned else "")
    )


def halves_text(check: dict) -> str:
    """ "(sigma_px 0.665 and 0.739, -2.9 sigma)": a halves check's values (cross_validate.
    reproduces_on_halves) of its first parameter."""
    if not check.get("values"):
        return ""
    name = next(iter(check["values"][0]))
    a, b = (v[name] for v in check["values"])
    return f"({name} {a:.4g} and {b:.4g}, {check['sigmas'][name]:+.2g} sigma)"


# A fitted clock offset is read as a timestamp convention when it lies within this many of its
# sigmas of what the convention would give.
CONVENTION_SIGMAS = 2.0
# What the frame stamps mark under each convention (scenes.config.TIMESTAMP_REFS).
_MARKS = {
    "first_row_start": "the first row's exposure start",
    "mean_row_mid": "mid-frame (the rows' mean mid-exposure)",
    "last_row_end": "the last row's exposure end: end of frame",
}
_IN_TERMS = {
    ("first_row_start", "mean_row_mid"): "(readout + exposure)/2",
    ("first_row_start", "last_row_end"): "readout + exposure",
    ("mean_row_mid", "last_row_end"): "(readout + exposure)/2",
}


def convention_offsets(line_time_s, exposure_s, height_px, declared_ref) -> dict:
    """The clock offset (s, camera stamp minus vehicle clock, clock_offset's offset_s) that
    frames stamped under each other convention of TIMESTAMP_REFS produce when the header
    declares `declared_ref`: off(true) - off(declared), off = 0, (last + T)/2, last + T with
    last = (H - 1) x line time the last row's start and T the exposure (scenes.shutter.
    row_start_at): a model that believes the declared reference places every row's exposure
    there only with the stamp moved by that much. ref -> (offset s, in words)."""
    last = (int(height_px) - 1) * float(line_time_s)
    at = dict(zip(TIMESTAMP_REFS, (0.0, (last + exposure_s) / 2.0, last + exposure_s)))
    out = {}
    for ref in TIMESTAMP_REFS:
        if ref == declared_ref:
            continue
        pair = tuple(sorted((ref, declared_ref), key=TIMESTAMP_REFS.index))
        sign = "" if TIMESTAMP_REFS.index(ref) > TIMESTAMP_REFS.index(declared_ref) else "-"
        out[ref] = (at[ref] - at[declared_ref], sign + _IN_TERMS[pair])
    return out


def clock_offset_in_camera_terms(offset_s: float, sigma_s: float, obs) -> dict:
    """A fitted clock offset said in the camera's terms: which timestamp convention (the
    stamps marking the first row's start, mid-frame or the end of frame) it equals within
    CONVENTION_SIGMAS of its sigma, given the header's declared convention, readout (H x line
    time) and exposure (the frames' medians). {"offset_s", "sigma_s", "declared", "readout_s",
    "exposure_s", "candidates": [{ref, offset_s, terms, sigmas}], "match": ref or None,
    "message"}."""
    line = float(np.median(obs.line_time_s))
    exposure = float(np.median(obs.exposure_s))
    refs, counts = np.unique(np.asarray(obs.ts_ref, dtype=int), return_counts=True)
    declared = TIMESTAMP_REFS[int(refs[np.argmax(counts)])]
    sig = float(sigma_s) if math.isfinite(sigma_s) and sigma_s > 0 else math.inf
    cands = [
        {
            "ref": ref,
            "offset_s": off,
            "terms": terms,
            "sigmas": abs(offset_s - off) / sig if math.isfinite(sig) else math.nan,
        }
        for ref, (off, terms) in convention_offsets(line, exposure, obs.H, declared).items()
    ]
    best = min(cands, key=lambda c: abs(offset_s - c["offset_s"]))
    match = best if abs(offset_s - best["offset_s"]) <= CONVENTION_SIGMAS * sig else None
    head = f"offset {1e3 * offset_s:+.1f} +- {1e3 * sigma_s:.1f} ms"
    if match is not None:
        message = (
            f"{head} = {match['terms']} ({1e3 * match['offset_s']:+.1f} ms, within "
            f"{match['sigmas']:.1f} sigma): the stamps likely mark {_MARKS[match['ref']]}, "
            f"not {_MARKS[declared]} as the header declares (import with timestamp_ref="
            f"{match['ref']})"
        )
    else:
        message = (
            f"{head} matches no timestamp convention (nearest: {best['terms']} = "
            f"{1e3 * best['offset_s']:+.1f} ms): a clock offset, not a stamp convention"
        )
    return {
        "offset_s": float(offset_s),
        "sigma_s": float(sigma_s),
        "declared": declared,
        "readout_s": obs.H * line,
        "exposure_s": exposure,
        "candidates": cands,
        "match": None if match is None else match["ref"],
        "message": message,
    }
