"""What diagnose prints: the ranking, the ladder and every effect's parameters as text tables,
and the summary ``v2v diagnose`` ends with (summary_text, from the result diagnose.pipeline.run
returns).
"""

from __future__ import annotations

from effects.base import traverse
from effects.loading import load_effect, load_library

from .identifiability import CONFOUNDED_R
from .nuisance import NOT_OBSERVABLE
from .reference_free import observability_text
from .select import p_text, significant
from .verdict import follows_text


def ladder_text(steps) -> str:
    keys = list(steps[0]["strata_pos_rms_m"])
    lines = [
        f"{'step':28s} {'pos RMS cm':>10s} {'centroid px':>11s} {'chi2/dof':>9s}  "
        + "  ".join(f"{k}" for k in keys)
    ]
    for s in steps:
        lines.append(
            f"{s['step']:28s} {100 * s['pos_rms_m']:10.2f} {s['centroid_rms_px']:11.3f} "
            f"{s['chi2_dof']:9.2f}  "
            + "  ".join(f"{100 * s['strata_pos_rms_m'][k]:.2f}" for k in keys)
            + ("   <- WORSE: chi2/dof rose at this step" if s["worse_than_previous"] else "")
        )
    lines.append("(strata: position RMS in cm per ego speed / distance / lateral offset)")
    return "\n".join(lines)


def parameters_text(model: dict) -> str:
    """Every effect's parameters, one line each (effects.base.traverse): the model's effects at
    its values, then every other library effect at its defaults; `v2v diagnose --params`."""
    mine = [load_effect(dict(e)) for e in model["effects"]]
    have = {e.name for e in mine}
    rest = [cls() for name, cls in sorted(load_library().items()) if name not in have]
    lines = [
        f"{'effect':20s} {'parameter':22s} {'value':>12s} {'unit':8s} {'range':>24s}  role    from"
    ]
    for rows, origin in (
        (traverse(mine), f"model {model['name']}"),
        (traverse(rest), "library default"),
    ):
        for r in rows:
            span = f"[{r['lo']:g}, {r['hi']:g}]"
            lines.append(
                f"{r['effect']:20s} {r['parameter']:22s} {r['value']:12.6g} {r['unit']:8s} "
                f"{span:>24s}  {r['role']:6s}  {origin}"
            )
    return "\n".join(lines)


RANKING_SKIPPED = "ranking skipped (--add without --rank)"


def ranking_text(sel, rank_ident=None) -> str:
    """The ranking table; rank_ident (diagnose.identifiability.ranking_identifiability, one per
    row): each row's |r| > 0.9 with other effects' or the scene's parameters among its flags,
    and the track its first parameter is mostly observable from."""
    if sel.get("skipped"):
        return RANKING_SKIPPED
    lines = [
        f"{'rank':4s} {'effect':20s} {'reduction':>9s} {'dBIC':>9s} {'p (calibrated)':>14s}"
        "  fitted values +- 1 sigma   flags"
    ]
    for i, f in enumerate(sel["ranking"], 1):
        shown = f.reported_values()
        vals = ", ".join(f"{k}={v:.4g}+-{f.errors[k]:.2g}" for k, v in shown.items())
        mark = " *" if significant(f) else "  "
        flags = list(f.flags) + (cross_flags(f.name, rank_ident[i - 1]) if rank_ident else [])
        lines.append(
            f"{i:<4d} {f.name:20s} {f.dchi2 / f.chi2_0:9.1%} {f.dbic:9.1f} "
            f"{p_text(f.p_cal, f.calibrated):>14s}{mark} {vals}   {'; '.join(flags)}"
        )
    lines.append(
        "* = significant (p < 1e-6 after calibration on noise-only runs, dBIC > 10, > 5 % of chi^2); "
        ">= p: not significant before calibration, which can only raise p (no noise-only runs)"
    )
    return "\n".join(lines)


def cross_flags(name: str, ri: dict) -> list[str]:
    """A ranking row's correlations above CONFOUNDED_R with another effect's or the scene's
    parameters ("r = -0.97 with clock_offset.offset_s"; its own are diagnose.fit's "correlated"
    flags) and where its first parameter is seen most ("seen in track 3 (41 %)")."""
    out = [
        f"{p}: r = {r:+.2f} with {other}"
        for p, row in ri.get("correlations", {}).items()
        for other, r in row.items()
        if abs(r) > CONFOUNDED_R and not other.startswith(name + ".")
    ]
    seen = next(iter(ri.get("observability", {}).values()), [])
    if seen:
        out.append(f"seen in track {seen[0]['track']} ({100 * seen[0]['share']:.0f} %)")
    return out


def rounds_text(rounds: list) -> str:
    """The forward selection's rounds (diagnosis.json's "selection_rounds",
    select.selection_round), one line each: the effects in, the leading candidates (dBIC, p; * =
    worth adding) and what was chosen. Empty where there was one round (the ranking says it)."""
    if len(rounds) < 2:
        return ""
    lines = ["selection rounds (each ranks the rest with the effects chosen so far fitted in):"]
    for i, r in enumerate(rounds, 1):
        top = "; ".join(
            f"{c['effect']} dBIC {c['delta_bic']:.1f} p "
            f"{p_text(c['p_calibrated'], not c['p_calibrated_is_lower_bound'])}"
            + (" *" if c["worth_adding"] else "")
            for c in r["candidates"]
        )
        inside = ", ".join(r["model_effects"]) or "the model alone"
        choice = f"chose {r['chosen']}" if r["chosen"] else f"stop: {r['stop']}"
        top = top or ("the rest not ranked" if not r.get("ranked", True) else "no candidates")
        lines.append(f"  round {i} (with {inside}): {top} -> {choice}")
    return "\n".join(lines)


def summary_text(
    result: dict, noise_text: str, ranking: str, ladder: str, out, identifiability: str = ""
) -> str:
    """What ``v2v diagnose`` prints at the end: the dataset, the noise floors, the errors, the
    ranking, the verdict, the ladder and where the report went. result: diagnose.pipeline.run's
    (diagnosis.json's content); noise_text: the Problem's Noise.text(); ranking, ladder: the
    ranking_text and ladder_text tables; out: the report folder; identifiability: the chosen
    model's (diagnose.identifiability.identifiability_text), after the rounds."""
    summary = result["summary"]
    v, steps = summary["verdict"], result["ladder"]
    lines = [
        f"dataset {result['dataset']}: {summary['frames']} frames "
        f"({len(summary['dropped'])} dropped); model {result['model']}"
    ]
    lines += [f"note: {note}" for note in summary["notes"]]
    lines.append(noise_text)
    lines.append(
        f"centroid RMS {summary['centroid_rms_px']:.3f} px, worst {summary['centroid_worst_px']:.3f} px "
        f"({summary['worst_frame']}), chi2/dof {summary['chi2_dof']:.2f}, position RMS "
        f"{100 * summary['pos_rms_m']:.2f} cm"
    )
    lines.append(ranking)
    rounds = rounds_text(result.get("selection_rounds", []))
    lines += [rounds] if rounds else []
    lines += [
        f"tried jointly: {' + '.join(c['effects'])}: BIC {c['bic']:.1f} (was {c['bic_before']:.1f}), "
        f"p {c['p_calibrated']:.3g}"
        + (" -> kept" if c["kept"] else " -> not kept")
        + (f" ({c['note']})" if c.get("note") else "")
        for c in result.get("selection_combinations", [])
    ]
    lines += [identifiability] if identifiability else []
    if "observability" in result:
        hidden = v["not_observable_without_reference"]
        lines.append(observability_text(result["observability"]))
        lines.append(f"{NOT_OBSERVABLE} (listed, not ranked): " + (", ".join(hidden) or "none"))
    if v["ranking_skipped"]:
        lines.append("no verdict without a ranking: the ladder below shows the effects given")
    elif v["attributed"]:
        lines.append("missing effect(s): " + ", ".join(v["attributed"]))
    lines += [f"confounded, {text}" for text in v.get("ambiguous") or []]
    if v.get("timestamp_convention"):
        lines.append("clock offset in the camera's terms: " + v["timestamp_convention"]["message"])
    if v.get("not_reproduced"):
        lines.append(
            "not attributed: "
            + ", ".join(v["not_reproduced"])
            + " (not confirmed by the cross-validation below: a periodic fit that does not "
            "reproduce, or a fit that predicts the other half worse than the model)"
        )
    if v["unexplained"]:
        head = (
            "NO library effect explains the residual"
            if not v["attributed"]
            else "what is left is not noise"
        )
        lines.append(
            f"{head} ({v['unexplained']['message']}; chi2/dof {v['chi2_dof_before']:.2f} before); "
            f"it {follows_text(v['unexplained'])}"
        )
    elif not v["ranking_skipped"] and not v["attributed"]:
        lines.append("nothing flagged: the model is consistent with the measurements")
    lines.append(ladder)
    if any(st["worse_than_previous"] for st in steps):
        lines.append(
            "WARNING: a ladder step made chi2/dof worse: "
            + ", ".join(st["step"] for st in steps if st["worse_than_previous"])
        )
    lines.append(f"report: {out / 'report.html'}  json: {out / 'diagnosis.json'}")
    return "\n".join(lines)
