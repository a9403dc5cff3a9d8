"""diagnose as a library: load a model, compare it with a dataset, rank and select the missing
effects, walk the ladder and write the report (``v2v diagnose`` is a thin shell around run).

run writes OUT/report.html, OUT/*.png, OUT/diagnosis.json (ranking, fitted values and errors,
per-frame residuals with context, the ladder). Its parts: the model and --add specs
(diagnose.model_spec), the ranking and selection (diagnose.select), the ladder
(diagnose.ladder), the verdict (diagnose.verdict), the printed text (diagnose.text) and the
report (diagnose.report).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from effects.base import traverse
from effects.loading import load_effect
from effects.threads import worker_threads
from frames.atomic import write_text_atomic
from frames.progress import Progress
from render.dataset_renderer import DatasetRenderer
from scenes.track import FrameRef, frame_schedule

from . import data, parallel
from .ambiguity import ambiguous_groups
from .cross_validate import cross_validate as cross_validation
from .frame_model import frame_model
from .identifiability import (
    identifiability,
    identifiability_text,
    ranking_identifiability,
    with_alternatives,
)
from .ladder import add_ladder, ladder
from .model_spec import load_model, parse_adds
from .noise import Noise
from .problem import Problem
from .report import crops, page
from .reference_free import (
    Problem as ReferenceFreeProblem,
    observability as effect_observability,
    unobservable_effects,
)
from .select import candidates as library_candidates, significant
from .subsample import DEFAULT_SHARE, select_informed
from .structure import context, structure
from .tables import write_diagnosis_tables
from .text import ladder_text, ranking_text, summary_text
from .verdict import verdict


NOISE_FLOORS = ("measured", "constant")


def make_problem(obs, noise, base):
    """The residual problem of these measurements under the model `base`: the trajectories
    fitted too (diagnose.reference_free) where the dataset has no reference."""
    return (ReferenceFreeProblem if obs.reference == "none" else Problem)(
        obs, noise, base_effects=base
    )


def worst_frames(obs, ev, images: int):
    """Each frame's worst lamp residual under the evaluation `ev` (px, shape (n,)) and the
    frames the report shows, worst first (at least two; `images` of them re-rendered)."""
    res = np.linalg.norm(obs.uv - ev["pred"]["uv"], axis=2).max(axis=1)
    return res, list(np.argsort(-res)[: max(images, 2)])


def run(
    dataset,
    model_spec,
    out=None,
    add=(),
    n_null: int = 4,
    images: int = 2,
    quiet=False,
    candidates=None,
    rank=None,
    noise_floors: str = "measured",
    cross_validate: bool = False,
    information_share: float | None = DEFAULT_SHARE,
    scheduler: str | None = None,
    rank_leftover: bool = False,
) -> dict:
    """Diagnose a dataset against a model (see the module docstring); candidates: the effect
    names ranked (default: every fittable library effect the model lacks); add: the --add
    ladder's EFFECT[:param=value,...] strings (checked before any work, AddError); rank: run
    the ranking (default: only when nothing is added); noise_floors: "measured" on the dataset
    (diagnose.noise.measured_noise) or "constant" (the floors calibrated at 360 x 240);
    cross_validate: fit the chosen (or added) effects on half of the tracks and predict the
    other half (diagnose.cross_validate; a periodic fit that does not reproduce is not
    attributed);
    information_share: the ranking runs on the frames keeping this share of every candidate
    parameter's Fisher information, the chosen effects confirmed on all (diagnose.subsample;
    None or 1: all frames); scheduler: a Dask scheduler's address the candidate fits and
    noise-only runs go to (diagnose.parallel.on_cluster); rank_leftover: the last round ranked
    even where the chosen effects reach the declared noise level (diagnose.select._forward).
    Progress on stderr unless quiet."""
    if noise_floors not in NOISE_FLOORS:
        raise ValueError(
            f"noise_floors = {noise_floors!r}: expected one of {', '.join(NOISE_FLOORS)}"
        )
    model = load_model(model_spec)  # bad input fails here, before any heavy import
    adds = parse_adds(add, [e.get("name") for e in model["effects"]])
    parallel.workers()  # a bad $V2V_DIAGNOSE_WORKERS fails here too (WorkersError)
    worker_threads()  # and a bad $V2V_THREADS (ValueError naming it), before any work
    rank = not adds if rank is None else rank
    # One progress line per stage of fits (diagnose.fit.open_bar), on stderr.
    bars = lambda label, total: Progress(f"diagnose: {label}", total, quiet=quiet, unit="fits")  # noqa: E731

    def stage(text):
        if not quiet:
            print(f"diagnose: {text}", file=sys.stderr, flush=True)

    base = [load_effect(dict(e)) for e in model["effects"]]
    stage(f"loading {dataset}")
    obs = data.load(dataset, without_reference=True)
    observability = hidden = None
    noise = Noise() if noise_floors == "constant" else None  # None: measured (Problem)
    prob = make_problem(obs, noise, base)
    if obs.reference == "none":
        # No reference: the trajectories are fitted with every effect; effects they absorb
        # are listed, not ranked (diagnose.reference_free).
        names = candidates or library_candidates([e.name for e in base])
        observability = effect_observability(prob, names, base)
        hidden = unobservable_effects(observability)
        candidates = [n for n in names if n not in hidden]
    stage(prob.noise.text())
    out = Path(out or Path("results") / "diagnose" / Path(dataset).name)
    out.mkdir(parents=True, exist_ok=True)
    ev0 = prob.evaluate(base)
    if rank:
        with parallel.on_cluster(scheduler):
            sel = select_informed(
                prob,
                base,
                information_share,
                n_null=n_null,
                names=candidates,
                progress=bars,
                rank_leftover=rank_leftover,
            )
        if sel["subsampling"]["applied"]:
            stage(sel["subsampling"]["what"])
    else:
        sel = {"ranking": [], "chosen": [], "final_effects": list(base), "skipped": True}
    if adds:
        rungs, added_fits = add_ladder(prob, base, adds, progress=bars)
    else:
        added, added_fits = sel["final_effects"][len(base) :], []
        rungs = sel.get("rungs") or [added[: i + 1] for i in range(len(added))]
    additions = rungs[-1] if rungs else []
    ev1 = prob.evaluate(sel["final_effects"] if rank else base + additions)
    v = verdict(prob, sel, ev0, ev1)
    # How sure, and could it be something else: the chosen (or added) model jointly with the
    # scene unknowns, and each ranking row's correlations and observability against it.
    model_fits = sel["chosen"] if rank else added_fits
    ident = identifiability(prob, base, model_fits)
    rank_ident = ranking_identifiability(prob, base, model_fits, sel["ranking"])
    ident = with_alternatives(ident, sel["ranking"], rank_ident, significant)
    v["ambiguous"] = ambiguous_groups(ident)  # (a confounded pair the data cannot split)
    cv = None
    if cross_validate:
        stage("cross-validating on two halves of the tracks")
        cv = cross_validation(prob, base, model_fits)
        if cv.get("counted") is not None and v["attributed"]:
            # a periodic fit must reproduce across the halves before it counts (issue 27)
            v["not_reproduced"] = [n for n in v["attributed"] if n not in cv["counted"]]
            v["attributed"] = [n for n in v["attributed"] if n in cv["counted"]]
    if hidden is not None:
        v["not_observable_without_reference"] = hidden
    stage("scoring the ladder and writing the report")
    steps = ladder(prob, base, additions, rungs)
    # (without a reference the trajectories are the model's: context() reads the last evaluated)
    ev0 = prob.evaluate(base)
    ctx = context(prob, ev0)
    e_norm = np.linalg.norm(ev0["est"]["err"], axis=1)
    res, worst = worst_frames(obs, ev0, images)
    summary = {
        "frames": obs.n,
        "frames_measured_now": obs.frames_measured,  # (the rest from the measurement cache)
        "dropped": obs.dropped,
        "centroid_rms_px": steps[0]["centroid_rms_px"],
        "centroid_worst_px": float(res.max()),
        "worst_frame": str(obs.frame_id[worst[0]]),
        "outliers_3sigma": int((np.abs(ev0["uv"]) > 3).sum()),
        "chi2_dof": ev0["chi2"] / len(ev0["r"]),
        "chi2_dof_by_block": {b: float((ev0[b] ** 2).mean()) for b in prob.noise.blocks},
        "pos_rms_m": steps[0]["pos_rms_m"],
        "pos_worst_m": float(e_norm.max()),
        "verdict": v,
        "notes": list(obs.notes),
        "reference": obs.reference,
        "noise_floors": prob.noise.describe(),
    }
    if rank:  # (diagnose.subsample: which frames the ranking ran on, what it cost in sigma)
        summary["subsampling"] = {
            k: v for k, v in sel["subsampling"].items() if k != "frame_ids_ranked"
        }
    rt, lt = ranking_text(sel, rank_ident), ladder_text(steps)
    it = identifiability_text(ident)
    pred_imgs = {}
    if images > 0 and not obs.renderable:
        summary["image_prediction"] = (
            "not rendered: the truth is a sampled reference "
            "(truth.csv), not a scene the renderer can replay"
            if obs.reference == "truth.csv"
            else "not rendered: no reference, the trajectories are fitted"
        )
    elif images > 0:
        try:
            pred_imgs = render_predictions(
                obs, base + additions, [obs.frame_id[i] for i in worst[:images]]
            )
        except Exception as e:  # the image-level view is optional (no renderer, real data)
            summary["image_prediction"] = f"not rendered: {type(e).__name__}: {e}"
    ev_final = prob.evaluate(base + additions)  # the model the rendered predictions show
    labels = (model["name"], " + ".join([model["name"]] + [e.name for e in additions]))
    # The static figures (matplotlib, seconds) draw in forked processes while this one writes
    # the tables and frame views; the HTML then embeds them.
    with parallel.Background(
        page.static_figures(out, prob, ev0, ev_final, ctx, worst, images, pred_imgs, labels[1])
    ) as plotting:
        per_frame = [
            {
                "frame_id": str(obs.frame_id[i]),
                **{k: float(c[i]) for k, c in ctx.items()},
                "residual_px": (obs.uv[i] - ev0["pred"]["uv"][i]).tolist(),
                "pos_err_m": ev0["est"]["err"][i].tolist(),
            }
            for i in range(obs.n)
        ]
        result = {
            "schema": "v2v-diagnosis/1",
            "dataset": str(dataset),
            "model": model["name"],
            "summary": summary,
            "ranking_done": bool(rank),
            "ranking": [{**f.row(), **ri} for f, ri in zip(sel["ranking"], rank_ident)],
            "chosen": [f.row() for f in sel["chosen"]],
            "ladder": steps,
            "selection_alternatives": sel.get("alternatives", []),
            "selection_rounds": sel.get("rounds", []),  # (select.selection_round)
            "selection_combinations": sel.get("combinations", []),  # (select.try_combinations)
            "subsampling": sel.get("subsampling", {"applied": False, "why": "no ranking"}),
            "added": [f.row() for f in added_fits],
            "identifiability": ident,  # (diagnose.identifiability)
            **({"cross_validation": cv} if cv is not None else {}),
            "structure": structure(prob, ev1)[:5],
            "frames": per_frame,
            "images": images,
        }
        if additions:  # the final model on the same frames (diagnose.tables: its rows too)
            result["frames_final"] = {
                "model": labels[1],
                "frames": [
                    {
                        "frame_id": str(obs.frame_id[i]),
                        "residual_px": (obs.uv[i] - ev_final["pred"]["uv"][i]).tolist(),
                        "pos_err_m": ev_final["est"]["err"][i].tolist(),
                    }
                    for i in range(obs.n)
                ],
            }
        if observability is not None:  # (page.write_html shows it as a table)
            result["observability"] = observability
        # Every parameter of the final model (effects.base.traverse): value, unit, range, fitted or held.
        result["parameters"] = traverse(sel["final_effects"] if rank else base + additions)
        write_text_atomic(
            out / "diagnosis.json", json.dumps(result, indent=1, default=float) + "\n"
        )
        write_diagnosis_tables(out, json.loads(json.dumps(result, default=float)))  # tidy Parquet
        views = crops.frame_views(prob, ev0, ev_final, pred_imgs, labels)
        page.write_html(
            out, result, rt, lt, [f for names in plotting.result() for f in names], views=views
        )
    if not quiet:
        cv_text = "\n" + cv["text"] if cv is not None else ""
        print(summary_text(result, prob.noise.text(), rt, lt, out, it + cv_text))
    return result


def render_predictions(obs, effects, frame_ids) -> dict:
    """Render the model's prediction of some frames with the real renderer: the dataset's
    nominal config plus the model's effects, seen at the instant and with the camera attitude
    the model believes (logs through the model), so that a timing or attitude error shows in
    the difference image. Returns frame_id -> detection-channel image."""
    fm = frame_model(obs, effects)
    sched = {f.frame_id: f for f in frame_schedule(obs.cfg)}
    ids = [str(x) for x in obs.frame_id]
    out = {}
    for fid in frame_ids:
        fid = str(fid)
        if fid not in sched:
            continue
        i = ids.index(fid)
        cam = dataclasses.replace(
            obs.cfg.camera,
            yaw_deg=float(fm.yaw_deg[i]),
            pitch_deg=float(fm.pitch_deg[i]),
            roll_deg=float(fm.roll_deg[i]),
        )
        cfg = dataclasses.replace(obs.cfg, camera=cam, effects=tuple(e.describe() for e in effects))
        r = DatasetRenderer(cfg, list(effects))
        f0 = sched[fid]
        _, rgb, _, _ = r.render_radiance(FrameRef(fid, f0.track, f0.index, float(fm.t_claim_s[i])))
        out[fid] = rgb[..., 0]
    return out
