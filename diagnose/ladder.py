"""The ladder: the model's errors, then with each addition in turn, on the same frames (ladder),
and the --add ladder's fits (add_ladder). Its printed table: diagnose.text.ladder_text.
"""

from __future__ import annotations

import numpy as np

from .fit import fit_effect, full_effect, open_bar
from .joint_fit import refit_jointly
from .structure import context


def add_ladder(prob, base, adds, progress=None):
    """The --add ladder: at each step the added effect is fitted on the model so far (base and
    the previous additions at their current values), then every addition is refitted jointly
    (diagnose.joint_fit.refit_jointly: one least-squares fit of them all, as the automatic selection
    does); given values stay as given.
    adds: parse_adds' list. Returns (the additions at each step, their final fits)."""
    fits, rungs = [], []
    for k, (name, given) in enumerate(adds):
        bar = open_bar(progress, f"--add step {k + 1}/{len(adds)} ({name})", 2 if k else 1)
        fits.append(fit_effect(prob, name, list(base) + [full_effect(f) for f in fits], hold=given))
        bar.step()
        if k:  # (one effect alone: its conditional fit is already its joint fit)
            fits = refit_jointly(prob, base, fits, progress=bar)
        bar.finish()
        rungs.append([full_effect(f) for f in fits])
    return rungs, fits


def _strata(ctx, err):
    e = np.linalg.norm(err, axis=1)
    out = {}
    for key, bins in (("ego_speed_mps", None), ("distance_m", None), ("lateral_m", None)):
        x = np.round(ctx[key], 0)
        for val in sorted(set(x.tolist())):
            sel = x == val
            out[f"{key}={val:g}"] = float(np.sqrt((e[sel] ** 2).mean()))
    return out


# A step whose chi2/dof exceeds the step before by more than this share is flagged as worse.
WORSE_SHARE = 1e-6


def ladder(prob, base, additions, rungs=None):
    """Errors for model, model + a1, model + a1 + a2, ... on the same frames. rungs: the
    additions at each step instead (add_ladder refits earlier ones at every step). A step that
    raises chi2/dof is flagged (worse_than_previous)."""
    rungs = rungs if rungs is not None else [additions[: i + 1] for i in range(len(additions))]
    steps, ctx = [], None
    seq = [("model", [])] + [(f"+ {r[-1].name}", list(r)) for r in rungs]
    for label, added in seq:
        cur = list(base) + added
        ev = prob.evaluate(cur)
        # Strata of the model's own context: every step is binned on the same frames (a fitted
        # effect moves the truth it scores against, e.g. a braking target's distance).
        ctx = ctx or context(prob, ev)
        err = ev["est"]["err"]
        res = ev.get("obs", prob.obs).uv - ev["pred"]["uv"]
        chi2_dof = ev["chi2"] / len(ev["r"])
        worse = bool(steps) and chi2_dof > steps[-1]["chi2_dof"] * (1 + WORSE_SHARE)
        steps.append(
            {
                "step": label,
                "effects": [x.describe() for x in cur],
                "pos_rms_m": float(np.sqrt((np.linalg.norm(err, axis=1) ** 2).mean())),
                "centroid_rms_px": float(np.sqrt((res**2).mean())),
                "chi2_dof": chi2_dof,
                "worse_than_previous": worse,
                "strata_pos_rms_m": _strata(ctx, err),
            }
        )
    return steps
