"""The verdict on a model: does it fail, which chosen effects explain what was wrong, and is an
excess left after them (against the data's own frame-to-frame noise level).
"""

from __future__ import annotations

import math

from .select import CONSISTENT_CHI2_DOF
from .structure import EXCESS_RATIO, noise_level, structure


# A failing model's chosen effects are attributed when they explain more than this share of its
# excess chi^2 (chi^2 - dof): most of what was wrong, not a part of it.
MOSTLY_EXPLAINED = 0.8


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
    # An effect chosen by the selection passed the significance tests (select.worth_adding); on data
    # the model already fits within the declared noise overall (a subtle effect, e.g. a flux falloff
    # against a 3 % flux floor) that is enough, otherwise it must explain most of the excess.
    if (
        sel["chosen"]
        and ev1["chi2"] / dof < CONSISTENT_CHI2_DOF
        and (explained > MOSTLY_EXPLAINED or not fails)
    ):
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
        }
    return out


def follows_text(unexplained: dict) -> str:
    """What the residual left follows, as the verdict lines print it ("follows C (R, r = +0.83)"),
    and where the model it is left by holds effects fitted but not attributed, that it is the
    residual after them (verdict's "after_unattributed")."""
    s = (unexplained.get("follows") or [{}])[0]
    text = f"follows {s.get('condition')} ({s.get('residual')}, r = {s.get('r', 0):+.2f})"
    after = unexplained.get("after_unattributed") or []
    return text + (f", after fitting {', '.join(after)} (not attributed)" if after else "")
