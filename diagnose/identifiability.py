"""How sure, and could it be something else: the chosen model's parameters jointly with the scene
unknowns (identifiability), the groups the data cannot separate and what would separate them,
which frames make each parameter observable, and every ranking row's correlations with the
model (ranking_identifiability).

The joint covariance: the whitened residuals' Jacobian J (n x k, forward differences at the
fitted values) over every fitted parameter of the chosen effects, their profiled values with a
standard error (diagnose.profiled_params: lamp_geometry's per-target pairs) and, without a
reference, the target's trajectory and the camera height (diagnose.nuisance: the scene unknowns,
which reference_free.Problem otherwise profiles out); cov = (J^T J)^-1 scaled by chi^2/dof (at
least 1), as diagnose.fit.covariance. With a reference the scene is known: no scene
unknowns (the flux's common scale is profiled in closed form, which leaves the marginal errors).

Confounded: |r| > CONFOUNDED_R. What would separate a pair: per frame, how much of one
parameter's residual signature the other reproduces (beta_f = J_fi . J_fj / |J_fj|^2); where
beta_f changes along a condition (diagnose.structure.context), frames further along it trade
the two differently. Observable from: each frame's share of a parameter's information once
every other parameter may move (its column of J with the others' projected out), summed per
track.
"""

from __future__ import annotations

import numpy as np

from effects.fitting import residual_frames

from .fit import CORRELATED_R, covariance
from .profiled_params import ReportedParams
from .ambiguity import ambiguity
from .structure import context

# Parameters with |r| above this are a confounded group: the data trade one for the other
# (1 - r^2 < 0.2 of the variance is their own), as diagnose.fit's "correlated" flag.
CONFOUNDED_R = CORRELATED_R
# Correlations a ranking row lists (its own parameters and the model's): above this |r|.
LISTED_R = 0.5
# Tracks named in "observable from": the fewest that hold this share of the information.
OBSERVABLE_SHARE = 0.5
# Conditions that may separate a confounded pair, as a calibration engineer would extend a
# recording (diagnose.structure.context's keys).
SEPARATING = {
    "ego_speed_mps": ("tracks at other ego speeds", "m/s"),
    "v_rel_mps": ("tracks at other relative speeds", "m/s"),
    "distance_m": ("targets at other distances", "m"),
    "lateral_m": ("targets in other lanes (lateral offsets)", "m"),
    "row_px": ("lamps on other image rows (camera pitch, nearer targets)", "px"),
    "col_px": ("lamps in other image columns", "px"),
    "track_time_s": ("longer tracks", "s"),
}
# |corr(beta_f, condition)| below this along every condition: nothing in these frames
# separates the pair.
SEPARATION_MIN_CORR = 0.3


def _scene(prob, effects):
    """(labels, values at the scene fitted for `effects`, finite-difference steps) of the
    scene unknowns without a reference; with one: none ([], None, None)."""
    if not hasattr(prob, "nu"):
        return [], None, None
    eta = np.asarray(prob.evaluate(effects)["nuisance"], dtype=float)
    labels = [f"scene.{n}" for n in prob.nu.names]
    return labels, eta, prob.nu.scale() * 1e-3


def _jacobian(prob, base, stack: ReportedParams, extra=None):
    """(labels, J, r, ev) at the stack's values (extra: one more ReportedParams, e.g. a ranking
    candidate, at its values) with the scene unknowns where there are any."""
    stacks = [stack] + ([extra] if extra is not None else [])
    x = np.concatenate([s.x0 for s in stacks])
    steps = np.concatenate([np.maximum(np.abs(s.scale) * 1e-3, 1e-12) for s in stacks])
    hi = np.concatenate([s.hi for s in stacks])
    sizes = [len(s.x0) for s in stacks]

    def effects_at(xv):
        out, i = [], 0
        for s, k in zip(stacks, sizes):
            out += s.at(xv[i : i + k])
            i += k
        return out

    labels = [lab for s in stacks for lab in s.labels]
    scene_labels, eta, eta_step = _scene(prob, list(base) + effects_at(x))
    if eta is None:
        fun = lambda xv: prob.evaluate(list(base) + effects_at(xv[: len(x)]))["r"]  # noqa: E731
        z, zstep, zhi = x, steps, hi
    else:

        def fun(z):
            return prob.raw(list(base) + effects_at(z[: len(x)]), z[len(x) :])["r"]

        z = np.concatenate([x, eta])
        zstep, zhi = (
            np.concatenate([steps, eta_step]),
            np.concatenate([hi, np.full(eta.size, np.inf)]),
        )
    ev = (
        prob.evaluate(list(base) + effects_at(x))
        if eta is None
        else prob.raw(list(base) + effects_at(x), eta)
    )
    r0 = ev["r"]
    J = np.empty((r0.size, z.size))
    # The effects' columns one evaluation each; the scene unknowns' (1 + 3 per track) in 5,
    # in per-track blocks (diagnose.nuisance_jacobian): 3K evaluations were quadratic in tracks.
    for i in range(x.size):
        zi = z.copy()
        h = zstep[i] if z[i] + zstep[i] <= zhi[i] else -zstep[i]
        zi[i] += h
        J[:, i] = (fun(zi) - r0) / h
    if eta is not None:
        J[:, x.size :] = prob.nuisance_jacobian(list(base) + effects_at(x), eta, eta_step).dense()
    J = np.nan_to_num(J, nan=0.0, posinf=0.0, neginf=0.0)
    return labels + scene_labels, J, r0, ev


def _marginal_columns(J: np.ndarray) -> np.ndarray:
    """Each column with every other column projected out: what only that parameter explains."""
    out = np.zeros_like(J)
    for i in range(J.shape[1]):
        others = np.delete(J, i, axis=1)
        col = J[:, i]
        if others.shape[1]:
            col = col - others @ (np.linalg.pinv(others, rcond=1e-10) @ col)
        out[:, i] = col
    return out


def _track_shares(col: np.ndarray, frames: np.ndarray, obs, ctx: dict) -> list[dict]:
    """A parameter's information (col^2) per track, largest first: the fewest tracks holding
    OBSERVABLE_SHARE of it, each with its share and conditions."""
    info = np.bincount(frames, weights=col**2, minlength=obs.n)
    total = info.sum()
    if not total > 0:
        return []
    tracks = np.asarray(obs.track, dtype=int)
    per = np.bincount(tracks, weights=info) / total
    out, acc = [], 0.0
    for k in np.argsort(-per):
        if acc >= OBSERVABLE_SHARE or per[k] <= 0:
            break
        sel = tracks == k
        d = ctx["distance_m"][sel]
        out.append(
            {
                "track": int(k),
                "share": float(per[k]),
                "ego_speed_mps": float(np.mean(ctx["ego_speed_mps"][sel])),
                "distance_m": [float(d.min()), float(d.max())],
                "lateral_m": float(np.mean(ctx["lateral_m"][sel])),
            }
        )
        acc += per[k]
    return out


def observable_text(shares: list[dict]) -> str:
    """ "track 3 (ego 30 m/s, 7-9 m, lateral 1 m) 61 %; ..." or "nowhere" (no information)."""
    if not shares:
        return "nowhere (no information)"
    return "; ".join(
        f"track {s['track']} (ego {s['ego_speed_mps']:.3g} m/s, {s['distance_m'][0]:.3g}-"
        f"{s['distance_m'][1]:.3g} m, lateral {s['lateral_m']:.3g} m) {100 * s['share']:.0f} %"
        for s in shares
    )


def separation(J: np.ndarray, i: int, j: int, frames: np.ndarray, ctx: dict) -> dict:
    """What would separate parameters i and j (module docstring): the condition along which
    beta_f, the share of i's per-frame signature j reproduces, changes most, weighted by where
    j is seen; its range in these frames."""
    n = int(frames.max()) + 1 if frames.size else 0
    jj = np.bincount(frames, weights=J[:, j] ** 2, minlength=n)
    ij = np.bincount(frames, weights=J[:, i] * J[:, j], minlength=n)
    ok = jj > 1e-12 * max(jj.max(), 1e-300)
    best = None
    if ok.sum() >= 3:
        beta, w = ij[ok] / jj[ok], jj[ok]
        for key, (text, unit) in SEPARATING.items():
            c = np.asarray(ctx[key], dtype=float)[ok]
            if np.ptp(c) <= 0 or np.ptp(beta) <= 0:
                continue
            cm, bm = np.average(c, weights=w), np.average(beta, weights=w)
            cov = np.average((c - cm) * (beta - bm), weights=w)
            sd = np.sqrt(
                np.average((c - cm) ** 2, weights=w) * np.average((beta - bm) ** 2, weights=w)
            )
            rho = float(cov / sd) if sd > 0 else 0.0
            if best is None or abs(rho) > abs(best["corr"]):
                best = {
                    "condition": key,
                    "corr": rho,
                    "text": text,
                    "unit": unit,
                    "range": [float(c.min()), float(c.max())],
                }
    if best is None or abs(best["corr"]) < SEPARATION_MIN_CORR:
        return {"condition": None, "text": "no condition in these frames separates them"}
    lo, hi = best["range"]
    best["text"] = f"{best['text']} would separate them (here {lo:.3g} to {hi:.3g} {best['unit']})"
    return best


def confounded_groups(labels, corr, J, frames, ctx) -> list[dict]:
    """Parameters linked by |r| > CONFOUNDED_R, grouped (connected), each group with its pairs
    (r, what would separate them) and one line of text ("a and b: r = -0.97; tracks at other
    ego speeds would separate them (here 10 to 30 m/s)")."""
    k = len(labels)
    parent = list(range(k))

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    pairs = [(a, b) for a in range(k) for b in range(a + 1, k) if abs(corr[a, b]) > CONFOUNDED_R]
    for a, b in pairs:
        parent[root(a)] = root(b)
    groups = {}
    for a, b in pairs:
        groups.setdefault(root(a), []).append((a, b))
    out = []
    for members in groups.values():
        names = sorted({labels[x] for ab in members for x in ab}, key=labels.index)
        rows, texts = [], []
        for a, b in members:
            sep = separation(J, a, b, frames, ctx)
            if labels[a].startswith("scene.") or labels[b].startswith("scene."):
                sep = {**sep, "text": sep["text"] + "; a reference (truth) would fix the scene"}
            rows.append(
                {"a": labels[a], "b": labels[b], "r": float(corr[a, b]), "separated_by": sep}
            )
            texts.append(f"{labels[a]} and {labels[b]}: r = {corr[a, b]:+.2f}; {sep['text']}")
        out.append({"parameters": names, "pairs": rows, "text": "; ".join(texts)})
    return out


def identifiability(prob, base, fits: list) -> dict:
    """The chosen model `fits` (FitResults, e.g. diagnose.select.select's "chosen") jointly with
    the scene unknowns (module docstring): "labels", "values", "sigma" (joint), "sigma_alone"
    (were the others known; their ratio is the confounding's cost), "correlation" (k x k),
    "confounded" (confounded_groups), "parameters" (one row each: label, value, sigma,
    inflation, the largest |r| partner, observable_from) and "scene_unknowns" (their labels)."""
    stack = ReportedParams(prob, fits)
    labels, J, r, ev = _jacobian(prob, base, stack)
    if not labels:
        return {"labels": [], "parameters": [], "confounded": [], "scene_unknowns": []}
    chi2 = float(r @ r)
    err, corr = covariance(J, chi2, J.shape[1])
    corr = np.nan_to_num(corr)
    s2 = max(chi2 / max(J.shape[0] - J.shape[1], 1), 1.0)
    norm = np.linalg.norm(J, axis=0)
    alone = np.where(norm > 0, np.sqrt(s2) / np.where(norm > 0, norm, 1.0), np.inf)
    frames = residual_frames(ev, prob.noise.blocks)
    ctx = context(prob, ev)
    marginal = _marginal_columns(J)
    values = list(stack.x0) + (list(ev["nuisance"]) if "nuisance" in ev else [])
    rows = []
    for i, lab in enumerate(labels):
        if lab.startswith("scene."):
            continue
        partner = [b for b in range(len(labels)) if b != i]
        b = max(partner, key=lambda b_: abs(corr[i, b_])) if partner else None
        rows.append(
            {
                "parameter": lab,
                "value": float(values[i]),
                "sigma": float(err[i]),
                "sigma_if_rest_known": float(alone[i]),
                "inflation": float(err[i] / alone[i]) if alone[i] > 0 else float("inf"),
                "max_r_with": labels[b] if b is not None else None,
                "max_r": float(corr[i, b]) if b is not None else 0.0,
                "observable_from": _track_shares(marginal[:, i], frames, prob.obs, ctx),
            }
        )
    groups = confounded_groups(labels, corr, J, frames, ctx)
    cov = corr * np.outer(err, err)
    for g in groups:
        g["ambiguity"] = ambiguity(g["parameters"], labels, values, cov)
        g["text"] += f"; {g['ambiguity']['text']}"
    return {
        "labels": labels,
        "values": [float(v) for v in values],
        "sigma": [float(e) for e in err],
        "sigma_if_rest_known": [float(a) for a in alone],
        "correlation": np.round(corr, 3).tolist(),
        "confounded": groups,
        "parameters": rows,
        "scene_unknowns": [lab for lab in labels if lab.startswith("scene.")],
        # a searched frequency's alias set (FitResult.aliases: f + k fps, the search's other
        # minima, each with its chi^2 above the best and whether it fits alike)
        "aliases": {f"{f.name}.freq_hz": list(f.aliases) for f in fits if f.aliases},
    }


def ranking_identifiability(prob, base, fits: list, ranking: list) -> list[dict]:
    """For each ranking row (FitResults): its parameters' correlations (|r| > LISTED_R) with each
    other, the chosen model `fits` and the scene unknowns, each at the final model with the
    candidate added at its ranking values, and where each is observable from (as identifiability);
    a chosen effect's from the joint model itself. One dict per row: {"correlations": {param:
    {other: r}}, "observability": {param: observable_from rows}}."""
    model = ReportedParams(prob, fits)
    chosen = {f.name for f in fits}
    out = []
    for fr in ranking:
        if not fr.names:
            out.append({"correlations": {}, "observability": {}})
            continue
        extra = None if fr.name in chosen else ReportedParams(prob, [fr])
        labels, J, _, ev = _jacobian(prob, base, model, extra)
        chi2 = float(ev["r"] @ ev["r"])
        corr = np.nan_to_num(covariance(J, chi2, J.shape[1])[1])
        frames = residual_frames(ev, prob.noise.blocks)
        ctx = context(prob, ev)
        marginal = _marginal_columns(J)
        corrs, obs_from, pairs = {}, {}, []
        for i, lab in enumerate(labels):
            if not lab.startswith(fr.name + "."):
                continue
            p = lab.split(".", 1)[1]
            corrs[p] = {
                labels[b]: float(corr[i, b])
                for b in range(len(labels))
                if b != i and abs(corr[i, b]) > LISTED_R
            }
            obs_from[p] = _track_shares(marginal[:, i], frames, prob.obs, ctx)
            if fr.name in chosen:
                continue
            for b in range(len(labels)):
                if abs(corr[i, b]) > CONFOUNDED_R and not labels[b].startswith(fr.name + "."):
                    sep = separation(J, i, b, frames, ctx)
                    pairs.append(
                        {"a": labels[b], "b": lab, "r": float(corr[i, b]), "separated_by": sep}
                    )
        out.append({"correlations": corrs, "observability": obs_from, "confounded_with": pairs})
    return out


def with_alternatives(ident: dict, ranking: list, rank_ident: list, counts) -> dict:
    """ident's confounded groups plus each ranking row that `counts` (e.g. select.significant)
    and is confounded with the chosen model's parameters (ranking_identifiability's
    "confounded_with"): an alternative the data cannot tell from what was chosen, named as
    "a and b: r = ...; what would separate them" with "alternative": its effect."""
    groups = list(ident.get("confounded", []))
    for fr, ri in zip(ranking, rank_ident):
        pairs = ri.get("confounded_with") or []
        if not pairs or not counts(fr):
            continue
        text = "; ".join(
            f"{q['a']} and {q['b']} (ranked alone as an alternative): r = {q['r']:+.2f}; "
            f"{q['separated_by']['text']}"
            for q in pairs
        )
        names = list(dict.fromkeys(x for q in pairs for x in (q["a"], q["b"])))
        groups.append({"parameters": names, "pairs": pairs, "text": text, "alternative": fr.name})
    return {**ident, "confounded": groups}


def identifiability_text(ident: dict) -> str:
    """The chosen model's parameters (joint sigma, x inflation over the sigma were the others
    known, the largest |r|, observable from) and its confounded groups, as diagnose prints them."""
    if not ident.get("parameters"):
        return "identifiability: no fitted parameter in the chosen model"
    scene = ident["scene_unknowns"]
    lines = [
        "identifiability (joint covariance of the chosen model"
        + (
            f" with {len(scene)} scene unknowns: the target's trajectory and the camera height)"
            if scene
            else "; the scene is known from the reference)"
        )
    ]
    for p in ident["parameters"]:
        partner = (
            f"; max |r| {abs(p['max_r']):.2f} with {p['max_r_with']}" if p["max_r_with"] else ""
        )
        lines.append(
            f"  {p['parameter']} = {p['value']:.4g} +- {p['sigma']:.2g} "
            f"(x{p['inflation']:.3g} the sigma were the rest known){partner}; "
            f"observable from {observable_text(p['observable_from'])}"
        )
    for lab, aliases in (ident.get("aliases") or {}).items():
        amb = [a for a in aliases if a["ambiguous"]]
        lines.append(
            f"  aliases of {lab} (chi2 above the best): "
            + ", ".join(f"{a['freq_hz']:.5g} Hz ({a['kind']}) +{a['dchi2']:.3g}" for a in aliases)
            + (
                "; ambiguous between the best and " + ", ".join(f"{a['freq_hz']:.5g}" for a in amb)
                if amb
                else "; none within the noise"
            )
        )
    groups = ident["confounded"]
    lines.append(
        f"confounded (|r| > {CONFOUNDED_R:g}): "
        + (" | ".join(g["text"] for g in groups) if groups else "none")
    )
    return "\n".join(lines)
