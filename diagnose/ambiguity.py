"""How far a confounded group of fitted parameters can trade (issue 27: "parameter within 20 %,
or an honest 'ambiguous between ...' that contains the truth"): each parameter's interval and
the two ends of the line along which the data cannot choose, from the joint covariance of
diagnose.identifiability.

Why: a clock offset and a readout error both delay a lamp's capture; with the lamps on a few
image rows the data fix one combination of the two tightly (x29 the sigma either has alone on
the walk-through's frames) and leave the split to a 2-sigma line 20 % long. Naming the pair
confounded is not enough for a calibration engineer: the verdict states the line's ends.
"""

from __future__ import annotations

import numpy as np

# A confounded group is resolved when each of its parameters' AMBIGUITY_SIGMAS interval (the
# profile likelihood's, delta chi^2 = 4: 95 %) lies within RESOLVED_SHARE of its value (issue
# 27's "within 20 %"); otherwise the data leave it "ambiguous between" the ends of the line
# they trade the group along (ambiguity).
AMBIGUITY_SIGMAS = 2.0
RESOLVED_SHARE = 0.2


def ambiguity(names: list, labels: list, values, cov: np.ndarray) -> dict:
    """How far a confounded group's parameters (`names`, among `labels`; values and joint
    covariance cov over labels) can trade: each one's AMBIGUITY_SIGMAS interval, and the two
    ends of the segment the data cannot choose along: the group at the extremes of its least
    resolved parameter i on the delta-chi^2 = AMBIGUITY_SIGMAS^2 ellipsoid, x +- k cov[:, i] /
    sigma_i (the others at their best given it: for r = +-1 the pair moves together). A
    parameter's interval wider than RESOLVED_SHARE of its value (or one spanning zero) leaves
    the group "ambiguous". Returns {"ambiguous", "sigmas", "intervals": {label: [lo, hi]},
    "ends": [{label: value}, {label: value}], "least_resolved", "text"}."""
    k = AMBIGUITY_SIGMAS
    idx = [labels.index(n) for n in names]
    x = np.asarray(values, dtype=float)[idx]
    sub = np.asarray(cov, dtype=float)[np.ix_(idx, idx)]
    sig = np.sqrt(np.maximum(np.diag(sub), 0.0))
    share = np.where(np.abs(x) > 0, k * sig / np.maximum(np.abs(x), 1e-300), np.inf)
    i = int(np.argmax(share))
    step = k * sub[:, i] / sig[i] if sig[i] > 0 else np.zeros_like(x)
    ends = [dict(zip(names, (x - step).tolist())), dict(zip(names, (x + step).tolist()))]
    intervals = {n: [float(v - k * s), float(v + k * s)] for n, v, s in zip(names, x, sig)}
    ambiguous = bool(np.any(share > RESOLVED_SHARE))

    def at(end):
        return ", ".join(f"{n} = {v:.4g}" for n, v in end.items())

    text = (
        (
            f"ambiguous between {at(ends[0])} and {at(ends[1])} (the data trade them along this "
            f"line; {k:g} sigma: "
            + "; ".join(f"{n} in [{lo:.4g}, {hi:.4g}]" for n, (lo, hi) in intervals.items())
            + f"; {names[i]} known to +-{100 * share[i]:.0f} % only)"
        )
        if ambiguous
        else f"resolved: each within +-{100 * RESOLVED_SHARE:.0f} % at {k:g} sigma"
    )
    return {
        "ambiguous": ambiguous,
        "sigmas": k,
        "intervals": intervals,
        "ends": ends,
        "least_resolved": names[i],
        "text": text,
    }


def ambiguous_groups(ident: dict) -> list[str]:
    """The verdict's "ambiguous between ..." lines: one per confounded group of the chosen
    model (identifiability's "confounded", each with its "ambiguity") that the data leave
    ambiguous."""
    return [
        g["text"]
        for g in ident.get("confounded", [])
        if (g.get("ambiguity") or {}).get("ambiguous") and "alternative" not in g
    ]
