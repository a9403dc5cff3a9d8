"""The report's identifiability parts (diagnose.identifiability, from diagnosis.json): the chosen
model's parameters with their joint sigma, inflation, largest correlation and where they are
observable from, its confounded groups named, and each ranking row's correlations and
observability cells."""

from __future__ import annotations

import html

from ..identifiability import CONFOUNDED_R, LISTED_R, observable_text

IDENTIFIABILITY_COLUMNS = (
    "parameter",
    "value",
    "sigma (joint)",
    "sigma were the rest known",
    "inflation",
    "largest |r| with",
    "r",
    "observable from",
)


def ranking_cells(row: dict) -> dict:
    """A ranking row's (diagnosis.json) cells for the "correlations" and "observable from"
    columns: "k1 ~ lens_distortion.p2 +0.91; ..." and each parameter's tracks."""
    corr = "; ".join(
        f"{p} ~ {other} {r:+.2f}"
        for p, others in (row.get("correlations") or {}).items()
        for other, r in others.items()
    )
    seen = "; ".join(
        f"{p}: {observable_text(rows)}" for p, rows in (row.get("observability") or {}).items()
    )
    return {f"correlations (|r| > {LISTED_R:g})": corr or "none", "observable from": seen}


def identifiability_section(result: dict, table) -> str:
    """The "How sure, and could it be something else" section; table: page._table. Empty when
    diagnosis.json has no "identifiability" (written before it existed)."""
    ident = result.get("identifiability")
    if not ident or not ident.get("parameters"):
        return ""
    scene = ident.get("scene_unknowns") or []
    rows = [
        {
            "parameter": p["parameter"],
            "value": f"{p['value']:.4g}",
            "sigma (joint)": f"{p['sigma']:.2g}",
            "sigma were the rest known": f"{p['sigma_if_rest_known']:.2g}",
            "inflation": f"{p['inflation']:.3g}",
            "largest |r| with": p["max_r_with"] or "",
            "r": f"{p['max_r']:+.2f}",
            "observable from": observable_text(p["observable_from"]),
        }
        for p in ident["parameters"]
    ]
    groups = ident.get("confounded") or []
    named = (
        "<ul id=confounded>"
        + "".join(f"<li>{html.escape(g['text'])}</li>" for g in groups)
        + "</ul>"
        if groups
        else f"<p id=confounded>No confounded group (|r| &gt; {CONFOUNDED_R:g}).</p>"
    )
    where = (
        f"jointly with {len(scene)} scene unknowns (the target's trajectory per track and the "
        "camera height, fitted without a reference)"
        if scene
        else "the scene known from the reference"
    )
    return (
        "<h2>How sure, and could it be something else</h2><p>The chosen model's parameters, "
        f"their covariance {html.escape(where)}; inflation: the joint sigma over the sigma were "
        "the rest known; observable from: the tracks holding half of what only that parameter "
        "explains.</p>" + table(rows, list(IDENTIFIABILITY_COLUMNS), "identifiability") + named
    )


def cross_validation_section(result: dict) -> str:
    """diagnosis.json's "cross_validation" (diagnose.cross_validate) as printed; empty without."""
    cv = result.get("cross_validation")
    if not cv:
        return ""
    text = cv.get("text") or f"cross-validation skipped: {cv.get('skipped', '')}"
    return f"<h2>Cross-validation</h2><pre id=cross-validation>{html.escape(text)}</pre>"
