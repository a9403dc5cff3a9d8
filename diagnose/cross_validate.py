"""Cross-validation of a diagnosis (``v2v diagnose --cross-validate``): the chosen effects fitted
on one half of the recording predict the other half.

Halves: the tracks alternately by track id (which conditions each half holds follows the
recording's track order: a sweep's fastest-varying condition splits between the halves, the
others are in both), or, with a single track, its first and second half in time. Each half is
its own Problem with the full recording's noise floors. The chosen effects are fitted on each
half as the --add ladder fits them (diagnose.ladder.add_ladder: one by one, then jointly), and
the fit of each half scores the other:
  fit vs prediction     chi^2/dof of a half under its own fit and under the other half's; a
                        prediction far above the fit is a model that fits noise or the
                        half's own structure
  parameter differences (value_A - value_B) / sqrt(sigma_A^2 + sigma_B^2): a parameter beyond
                        DIFFERENCE_SIGMAS is not the same on both halves
  significance          each effect's chi^2 reduction in each half (the others at their joint
                        values), significant as the ranking's tests before the noise-only
                        calibration (select.significant with p from the chi^2 test); flagged
                        where significant in one half only
  periodic              an effect with a searchable or searched frequency (a Param in Hz that
                        a search chooses: led_pwm, camera_vibration) counts only where its
                        frequency reproduces across the halves within DIFFERENCE_SIGMAS or
                        the halves' frequencies are frame-rate aliases of one line (same_line;
                        issue 27: a flicker search is no sink for structured leftovers)
  prediction            the other half's fit must predict each half better than the model
                        alone (chi^2/dof below the model's): else nothing chosen counts
Without a reference (the trajectories fitted per track) the halves would not share a scene:
not cross-validated (said so).
"""

from __future__ import annotations

import copy

import numpy as np

from effects.frame_aliases import FOLD_ORDER, fold_kind
from effects.sinusoid_search import AMBIGUOUS_DCHI2

from .fit import full_effect
from .joint_fit import chi2_without
from .ladder import add_ladder
from .problem import Problem
from .significance import NOT_REPRODUCED, calibrate, significant, worth_adding

# Two halves' values of a parameter differ when they are further apart than this many of their
# combined sigmas (a 3-sigma test: 0.3 % of equal values fail it by chance).
DIFFERENCE_SIGMAS = 3.0
# The selection's periodic test (periodic_reproduces) needs this many tracks in each half: one
# track's few frames leave the comb of frame-rate aliases open (measured 2026-12-25: a 400 Hz
# flicker's 10-frame track alone searched to 2705 Hz), so such a half tests nothing.
MIN_HALF_TRACKS = 2
# Effects whose frequency is chosen by a search (the others' Hz parameters are not periodic).
PERIODIC = {"led_pwm": "freq_hz", "camera_vibration": "freq_hz"}


def halves(obs) -> tuple[np.ndarray, np.ndarray, str]:
    """Two boolean frame masks (N,) and how they were made (module docstring)."""
    ids = np.unique(obs.track)
    if len(ids) >= 2:
        a = np.isin(obs.track, ids[::2])
        return a, ~a, f"tracks alternately ({len(ids[::2])} and {len(ids[1::2])} tracks)"
    t = obs.t_log_s
    a = t <= np.median(t)
    return a, ~a, "the single track's first and second half in time"


def take(obs, sel: np.ndarray):
    """A copy of obs with the frames sel (N,) bool only (per-frame arrays and lists)."""
    out = copy.copy(obs)
    n = obs.n
    idx = np.flatnonzero(sel)
    for k, v in vars(obs).items():
        if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == n:
            setattr(out, k, v[idx])
        elif isinstance(v, list) and len(v) == n and k != "tracks":
            setattr(out, k, [v[i] for i in idx])
    return out


def _half_fit(prob, base, fits):
    """The chosen effects (FitResults) refitted on prob: the --add ladder's fits."""
    return add_ladder(prob, base, [(f.name, dict(f.held)) for f in fits])[1]


def _significance(prob, base, fits) -> dict:
    """name -> (delta chi^2, significant) of each fitted effect, the others at their values."""
    out = {}
    for j, fr in enumerate(fits):
        fr.chi2_0 = chi2_without(prob, base, fits, j)
        fr.rescored()
        calibrate(fr, [])  # (p from the chi^2 test: before a calibration, a lower bound)
        out[fr.name] = (float(fr.dchi2), bool(significant(fr)))
    return out


def _chi2_dof(prob, effects) -> float:
    ev = prob.evaluate(list(effects))
    return float(ev["chi2"] / len(ev["r"]))


def cross_validate(prob, base, chosen: list) -> dict:
    """The cross-validation of the chosen effects (FitResults) on prob's observations (module
    docstring): "split", per half "fit" (values, errors) and "chi2_dof_fit" / "chi2_dof_predicted"
    (this half under its own fit / the other half's), "differences" (parameter -> sigmas),
    "significant_one_half_only", "periodic_not_reproduced", "prediction_worse" (the halves the
    other's fit predicts worse than the model alone), "counted" (the chosen effects that pass:
    not periodic or reproduced, and predicting both halves) and "text"."""
    if prob.obs.reference == "none":
        return _skipped("no reference: the halves would not share a scene (trajectories fitted)")
    a, b, split = halves(prob.obs)
    if a.sum() < 2 or b.sum() < 2:
        return _skipped(f"too few frames to split ({int(a.sum())} and {int(b.sum())})")
    probs = [Problem(take(prob.obs, m), prob.noise, base) for m in (a, b)]
    fits = [_half_fit(p, base, chosen) if chosen else [] for p in probs]
    effects = [list(base) + [full_effect(f) for f in fs] for fs in fits]
    out = {"split": split, "frames": [int(a.sum()), int(b.sum())], "halves": []}
    for h, p in enumerate(probs):
        out["halves"].append(
            {
                "fit": [
                    {"effect": f.name, "values": f.values, "errors": f.errors} for f in fits[h]
                ],
                "chi2_dof_model": _chi2_dof(p, base),
                "chi2_dof_fit": _chi2_dof(p, effects[h]),
                "chi2_dof_predicted": _chi2_dof(p, effects[1 - h]),
                "significance": _significance(p, base, fits[h]) if fits[h] else {},
            }
        )
    diffs, not_reproduced, one_half = {}, [], []
    for fa, fb in zip(*fits):
        for name in fa.values:
            s = np.hypot(fa.errors.get(name, np.inf), fb.errors.get(name, np.inf))
            gap = fa.values[name] - fb.values[name]
            # (equal values: 0; a gap without a finite sigma: nan, which reproduces nothing)
            d = 0.0 if gap == 0 else gap / s if 0 < s < np.inf else np.nan
            diffs[f"{fa.name}.{name}"] = float(d)
        if PERIODIC.get(fa.name) in fa.values:
            key = PERIODIC[fa.name]
            fa_hz, fb_hz = fa.values[key], fb.values[key]
            alias = same_line(fa_hz, fb_hz, fa.aliases) or same_line(fb_hz, fa_hz, fb.aliases)
            if not abs(diffs[f"{fa.name}.{key}"]) <= DIFFERENCE_SIGMAS and alias is None:
                not_reproduced.append(fa.name)
        sig = [out["halves"][h]["significance"].get(fa.name, (0, False))[1] for h in (0, 1)]
        if sig[0] != sig[1]:
            one_half.append(fa.name)
    out["differences_sigma"] = diffs
    out["significant_one_half_only"] = one_half
    out["periodic_not_reproduced"] = not_reproduced
    # The other half's fit must predict this half better than the model alone, in both halves:
    # else what was fitted is each half's own structure (or noise), and nothing chosen counts.
    out["prediction_worse"] = (
        [
            "AB"[h]
            for h, half in enumerate(out["halves"])
            if half["chi2_dof_predicted"] >= half["chi2_dof_model"]
        ]
        if chosen
        else []
    )
    out["counted"] = (
        [f.name for f in chosen if f.name not in not_reproduced]
        if not out["prediction_worse"]
        else []
    )
    out["text"] = cross_validation_text(out)
    return out


def periodic_reproduces(prob, base, along, fr) -> dict:
    """Whether a searched periodic candidate `fr` (a FitResult of PERIODIC, fitted on prob
    beside the chosen effects `along`) reproduces on the halves (halves): fitted on each half
    with the chosen effects held at their values, at the whole recording's frequency it must be
    significant in both halves (the ranking's tests, p from the chi^2 test), and each half's
    own search must find the same frequency (within DIFFERENCE_SIGMAS) or fit that frequency
    alike (within AMBIGUOUS_DCHI2 of its own best: a half may take a frame-rate alias it cannot
    tell apart; a sink's halves each prefer their own frequency by the look-elsewhere gain), or
    find frame-rate aliases of one line (same_line). The
    automatic selection asks this before it counts a periodic effect (diagnose.select): a
    flicker search is no sink for structured leftovers (issue 27).
    Returns {"reproduced", "tested", "freq_hz" per half, "sigmas", "significant" per half}; not
    tested (reproduced True, said why) without a reference, with a half under 2 frames or, of a
    recording of several tracks, under MIN_HALF_TRACKS tracks."""
    from .fit import fit_effect

    key = PERIODIC.get(fr.name)
    if key is None or key not in fr.values:
        return {"reproduced": True, "tested": False, "why": "not a searched frequency"}
    if prob.obs.reference == "none":
        return {"reproduced": True, "tested": False, "why": "no reference"}
    a, b, _ = halves(prob.obs)
    if a.sum() < 2 or b.sum() < 2:
        return {"reproduced": True, "tested": False, "why": "too few frames to split"}
    per_half = [len(np.unique(prob.obs.track[m])) for m in (a, b)]
    if min(per_half) < MIN_HALF_TRACKS and len(np.unique(prob.obs.track)) > 1:
        return {
            "reproduced": True,
            "tested": False,
            "why": f"a half of {min(per_half)} track cannot fix a frequency over the recording",
        }
    fixed = list(base) + [full_effect(f) for f in along]
    own, held = [], []
    for m in (a, b):
        half = Problem(take(prob.obs, m), prob.noise, base)
        own.append(fit_effect(half, fr.name, fixed))
        held.append(calibrate_now(fit_effect(half, fr.name, fixed, hold={key: fr.values[key]})))
    f, s = [h.values[key] for h in own], [h.errors.get(key, np.inf) for h in own]
    sd = float(np.hypot(*s))
    gap = f[0] - f[1]
    d = 0.0 if gap == 0 else gap / sd if 0 < sd < np.inf else np.nan
    # chi^2 of the whole recording's frequency above the half's own best (in units of the
    # half's chi^2/dof where above 1): within AMBIGUOUS_DCHI2 the half cannot tell them apart
    worse = [
        (h.chi2_1 - o.chi2_1) / max(o.chi2_1 / max(o.n - o.k, 1), 1.0) for h, o in zip(held, own)
    ]
    sig = [bool(significant(h)) for h in held]
    # (the frame rate from the first alias set there is, about its own best)
    sets = [(h.aliases, h.values[key]) for h in own] + [(fr.aliases, fr.values[key])]
    alias = same_line(f[0], f[1], *next(((a, r) for a, r in sets if a), ([], None)))
    agree = abs(d) <= DIFFERENCE_SIGMAS or all(w <= AMBIGUOUS_DCHI2 for w in worse) or alias
    return {
        "reproduced": bool(agree and all(sig)),
        "tested": True,
        "freq_hz": [float(x) for x in f],
        "sigmas": float(d),
        "alias": alias,
        "dchi2_at_the_whole_frequency": [float(w) for w in worse],
        "significant": sig,
    }


def same_line(f_a: float, f_b: float, aliases, f_ref: float | None = None) -> str | None:
    """How half B's frequency f_b is half A's line f_a seen through the frame rate ("+2 x fps",
    "-1 x fps, folded": f_b = |f_a + k fps| within 1 % of fps for |k| <= FOLD_ORDER,
    effects.frame_aliases.fold_kind; "the same frequency"), None where it is another frequency
    or the alias set (searched about f_ref, default f_a) gives no frame rate. An alias on one
    half is the same line: a half's fewer rows per lamp may not tell the folds apart."""
    ref = f_a if f_ref is None else f_ref
    rates = [
        (a["freq_hz"] - ref) / int(a["kind"].split()[0])
        for a in aliases or []
        if a["kind"].endswith(" x fps") and a["kind"].split()[0].lstrip("+-").isdigit()
    ]
    rates = [r for r in rates if r > 0]
    if not rates:
        return None
    fps = float(np.median(rates))
    if abs(f_b - f_a) < 0.01 * fps:
        return "the same frequency"
    kind = fold_kind(f_b, f_a, fps)
    if kind == "minimum" or abs(int(kind.split()[0])) > FOLD_ORDER:
        return None
    return kind


def reproduces_on_halves(prob, base, along, fr) -> dict:
    """Whether any candidate `fr` (a FitResult fitted on prob beside the chosen effects `along`)
    is there in both halves (halves): fitted on each half with the chosen effects held at their
    values, it must be significant in each (the ranking's tests, p from the chi^2 test) and its
    parameters the same within DIFFERENCE_SIGMAS. The honest-leftover gate (issue 27, item 7;
    diagnose.select.honest_leftover) asks it of every effect chosen where no library effect
    explains the residual; a periodic one goes through periodic_reproduces as in the selection.
    Returns {"reproduced", "tested", "significant" per half, "sigmas" per parameter}; not tested
    (reproduced True, said why) as periodic_reproduces."""
    from .fit import fit_effect

    if fr.name in PERIODIC:
        return periodic_reproduces(prob, base, along, fr)
    if prob.obs.reference == "none":
        return {"reproduced": True, "tested": False, "why": "no reference"}
    a, b, _ = halves(prob.obs)
    if a.sum() < 2 or b.sum() < 2:
        return {"reproduced": True, "tested": False, "why": "too few frames to split"}
    fixed = list(base) + [full_effect(f) for f in along]
    own = [
        calibrate_now(fit_effect(Problem(take(prob.obs, m), prob.noise, base), fr.name, fixed))
        for m in (a, b)
    ]
    sigmas = {}
    for name in own[0].values:
        sd = float(np.hypot(own[0].errors.get(name, np.inf), own[1].errors.get(name, np.inf)))
        gap = own[0].values[name] - own[1].values[name]
        sigmas[name] = float(0.0 if gap == 0 else gap / sd if 0 < sd < np.inf else np.nan)
    sig = [bool(significant(h)) for h in own]
    same = all(abs(d) <= DIFFERENCE_SIGMAS for d in sigmas.values())
    return {
        "reproduced": bool(all(sig) and same),
        "tested": True,
        "significant": sig,
        "sigmas": sigmas,
        "values": [dict(h.values) for h in own],
    }


def calibrate_now(fr):
    """fr with its p from the chi^2 test (calibrate without noise-only runs: a lower bound)."""
    calibrate(fr, [])
    return fr


def reproduced_first(prob, base, chosen, table: list) -> list:
    """The ranking `table` (FitResults, best first) with a searched periodic effect at its head
    that does not reproduce on the halves (periodic_reproduces) flagged NOT_REPRODUCED (which
    makes select.worth_adding False) and moved to the end: structure one half's search finds
    at one frequency and the other's elsewhere is no periodic effect. Only a head worth adding
    is asked (each costs two searches)."""
    table = list(table)
    while table and worth_adding(table[0]) and table[0].aliases:
        check = periodic_reproduces(prob, base, chosen, table[0])
        if check["reproduced"]:
            break
        head = table.pop(0)
        head.flags.append(
            f"{NOT_REPRODUCED}: {head.name} at "
            + " and ".join(f"{f:.5g}" for f in check["freq_hz"])
            + f" Hz ({check['sigmas']:+.3g} sigma), significant {check['significant']}"
        )
        table.append(head)
    return table


def _skipped(why: str) -> dict:
    cv = {"skipped": why, "counted": None}
    return {**cv, "text": cross_validation_text(cv)}


def cross_validation_text(cv: dict) -> str:
    """The printed lines: the split, each half's fit and predicted chi^2/dof, the parameters'
    differences in sigmas and the flags."""
    if "skipped" in cv:
        return f"cross-validation skipped: {cv['skipped']}"
    lines = [f"cross-validation ({cv['split']}; {cv['frames'][0]} and {cv['frames'][1]} frames):"]
    for h, half in enumerate(cv["halves"]):
        lines.append(
            f"  half {'AB'[h]}: chi2/dof model {half['chi2_dof_model']:.3g}, its own fit "
            f"{half['chi2_dof_fit']:.3g}, predicted by half {'BA'[h]}'s fit "
            f"{half['chi2_dof_predicted']:.3g}"
        )
    if cv["differences_sigma"]:
        lines.append(
            "  A - B in sigmas: "
            + ", ".join(f"{k} {v:+.2f}" for k, v in cv["differences_sigma"].items())
        )
    if cv["significant_one_half_only"]:
        lines.append(
            "  significant in one half only: " + ", ".join(cv["significant_one_half_only"])
        )
    if cv.get("prediction_worse"):
        lines.append(
            "  the other half's fit predicts half "
            + " and ".join(cv["prediction_worse"])
            + " worse than the model alone: nothing chosen counts"
        )
    if cv["periodic_not_reproduced"]:
        lines.append(
            "  periodic fit not reproduced across the halves (not counted): "
            + ", ".join(cv["periodic_not_reproduced"])
        )
    return "\n".join(lines)
