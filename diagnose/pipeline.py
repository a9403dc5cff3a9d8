"""diagnose as a library: load a model, compare it with a dataset, rank and select the missing
effects, walk the ladder and write the report (``v2v diagnose`` is a thin shell around run).

A model is a JSON file {"name", "effects": [{"name", "params", "file"?}]} in models/ (by name) or
at a path. run writes OUT/report.html, OUT/*.png, OUT/diagnosis.json (ranking, fitted values and
errors, per-frame residuals with context, the ladder).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import sys
from pathlib import Path

import numpy as np

from effects.base import traverse
from effects.loading import load_effect, load_library
from frames.atomic import write_text_atomic
from frames.progress import Progress
from render.dataset_renderer import DatasetRenderer
from scenes.track import FrameRef, frame_schedule

from . import data, parallel
from .fit import fit_effect, full_effect, open_bar, refit_jointly
from .frame_model import frame_model
from .noise import Noise
from .nuisance import NOT_OBSERVABLE
from .problem import Problem
from .report import crops, page
from .reference_free import (
    Problem as ReferenceFreeProblem,
    observability as effect_observability,
    observability_text,
    unobservable_effects,
)
from .select import (
    CONSISTENT_CHI2_DOF,
    candidates as library_candidates,
    p_text,
    select,
    significant,
)
from .structure import EXCESS_RATIO, context, noise_level, structure
from .tables import write_diagnosis_tables

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


class ModelError(ValueError):
    """A model file is missing or malformed."""


def load_model(spec: str) -> dict:
    p = Path(spec)
    if not p.is_file():
        p = MODELS_DIR / f"{spec}.json"
    if not p.is_file():
        names = sorted(f.stem for f in MODELS_DIR.glob("*.json"))
        raise ModelError(f"model {spec!r}: no such file and not one of models/: {', '.join(names)}")
    try:
        m = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelError(f"{p}: not a readable JSON model ({e})") from None
    if not isinstance(m, dict) or not isinstance(m.get("effects", []), list):
        raise ModelError(f'{p}: expected {{"name": ..., "effects": [{{"name", "params"}}, ...]}}')
    return {"name": m.get("name", p.stem), "effects": m.get("effects", []), "path": str(p)}


class AddError(ValueError):
    """An --add value names no effect or parameter, or a value out of range."""


def parse_adds(specs, model_names=()) -> list[tuple[str, dict]]:
    """Check every ``EFFECT[:param=value,...]`` against the effect library before any work:
    returns [(effect name, {given parameter: value})]; raises AddError naming what is wrong."""
    reg = load_library()
    out, seen = [], set()
    for spec in specs:
        name, _, rest = spec.partition(":")
        name = name.strip()
        if name not in reg:
            close = difflib.get_close_matches(name, reg, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise AddError(
                f"--add {spec!r}: unknown effect {name!r}; {hint}"
                f"expected one of: {', '.join(sorted(reg))}"
            )
        if name in seen or name in model_names:
            where = "the model has it" if name in model_names else "given twice"
            raise AddError(f"--add {spec!r}: effect {name!r} is already in the ladder ({where})")
        seen.add(name)
        params = {p.name: p for p in reg[name].params}
        given = {}
        for kv in filter(None, (x.strip() for x in rest.split(","))):
            k, eq, v = (t.strip() for t in kv.partition("="))
            if k not in params:
                close = difflib.get_close_matches(k, params, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise AddError(
                    f"--add {spec!r}: effect {name!r} has no parameter {k!r}; {hint}"
                    f"expected some of: {', '.join(params)}"
                )
            p = params[k]
            unit = f" {p.unit}" if p.unit not in ("", "1") else ""
            try:
                x = float(v) if eq else math.nan
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise AddError(f"--add {spec!r}: {name}.{k} = {v!r}: expected {k}=NUMBER{unit}")
            if not p.lo <= x <= p.hi:
                raise AddError(
                    f"--add {spec!r}: {name}.{k} = {x:g}{unit} is out of range: "
                    f"expected {p.lo:g} <= {k} <= {p.hi:g}"
                )
            given[k] = x
        free = [n for n in reg[name]().fitted_names() if n not in given]
        if free and not reg[name].fittable:
            raise AddError(
                f"--add {spec!r}: diagnose cannot fit effect {name!r}; give every "
                f"parameter ({', '.join(f'{n}=...' for n in free)})"
            )
        out.append((name, given))
    return out


def add_ladder(prob, base, adds, progress=None):
    """The --add ladder: at each step the added effect is fitted on the model so far (base and
    the previous additions at their current values), then every addition is refitted jointly
    (diagnose.fit.refit_jointly: one least-squares fit of them all, as the automatic selection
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
        res = prob.obs.uv - ev["pred"]["uv"]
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


def ranking_text(sel) -> str:
    if sel.get("skipped"):
        return RANKING_SKIPPED
    lines = [
        f"{'rank':4s} {'effect':20s} {'reduction':>9s} {'dBIC':>9s} {'p (calibrated)':>14s}"
        "  fitted values +- 1 sigma   flags"
    ]
    for i, f in enumerate(sel["ranking"], 1):
        vals = ", ".join(f"{k}={v:.4g}+-{f.errors[k]:.2g}" for k, v in f.values.items())
        mark = " *" if significant(f) else "  "
        lines.append(
            f"{i:<4d} {f.name:20s} {f.dchi2 / f.chi2_0:9.1%} {f.dbic:9.1f} "
            f"{p_text(f.p_cal, f.calibrated):>14s}{mark} {vals}   {'; '.join(f.flags)}"
        )
    lines.append(
        "* = significant (p < 1e-6 after calibration on noise-only runs, dBIC > 10, > 5 % of chi^2); "
        ">= p: not significant before calibration, which can only raise p (no noise-only runs)"
    )
    return "\n".join(lines)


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
        }
    return out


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
) -> dict:
    """Diagnose a dataset against a model (see the module docstring); candidates: the effect
    names ranked (default: every fittable library effect the model lacks); add: the --add
    ladder's EFFECT[:param=value,...] strings (checked before any work, AddError); rank: run
    the ranking (default: only when nothing is added); noise_floors: "measured" on the dataset
    (diagnose.noise.measured_noise) or "constant" (the floors calibrated at 360 x 240).
    Progress on stderr unless quiet."""
    if noise_floors not in NOISE_FLOORS:
        raise ValueError(
            f"noise_floors = {noise_floors!r}: expected one of {', '.join(NOISE_FLOORS)}"
        )
    model = load_model(model_spec)  # bad input fails here, before any heavy import
    adds = parse_adds(add, [e.get("name") for e in model["effects"]])
    parallel.workers()  # a bad $V2V_DIAGNOSE_WORKERS fails here too (WorkersError)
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
        sel = select(prob, base, n_null=n_null, names=candidates, progress=bars)
    else:
        sel = {"ranking": [], "chosen": [], "final_effects": list(base), "skipped": True}
    if adds:
        rungs, added_fits = add_ladder(prob, base, adds, progress=bars)
    else:
        added, added_fits = sel["final_effects"][len(base) :], []
        rungs = [added[: i + 1] for i in range(len(added))]
    additions = rungs[-1] if rungs else []
    ev1 = prob.evaluate(sel["final_effects"] if rank else base + additions)
    v = verdict(prob, sel, ev0, ev1)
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
    rt, lt = ranking_text(sel), ladder_text(steps)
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
    cropped = worst[: max(images, 1)]
    with parallel.Background(
        page.static_figures(
            out,
            prob,
            ev0,
            ev_final,
            ctx,
            cropped,
            pred_imgs,
            labels[1],
            crops.crop_frames(prob, ev_final, cropped),
        )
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
            "ranking": [f.row() for f in sel["ranking"]],
            "chosen": [f.row() for f in sel["chosen"]],
            "ladder": steps,
            "selection_alternatives": sel.get("alternatives", []),
            "added": [f.row() for f in added_fits],
            "structure": structure(prob, ev1)[:5],
            "frames": per_frame,
            "images": images,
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
        print(
            f"dataset {dataset}: {obs.n} frames ({len(obs.dropped)} dropped); model {model['name']}"
        )
        for note in obs.notes:
            print(f"note: {note}")
        print(prob.noise.text())
        print(
            f"centroid RMS {summary['centroid_rms_px']:.3f} px, worst {summary['centroid_worst_px']:.3f} px "
            f"({summary['worst_frame']}), chi2/dof {summary['chi2_dof']:.2f}, position RMS "
            f"{100 * summary['pos_rms_m']:.2f} cm"
        )
        print(rt)
        if observability is not None:
            print(observability_text(observability))
            print(f"{NOT_OBSERVABLE} (listed, not ranked): " + (", ".join(hidden) or "none"))
        if v["ranking_skipped"]:
            print("no verdict without a ranking: the ladder below shows the effects given")
        elif v["attributed"]:
            print("missing effect(s): " + ", ".join(v["attributed"]))
        if v["unexplained"]:
            s = v["unexplained"]["follows"][0] if v["unexplained"]["follows"] else {}
            head = (
                "NO library effect explains the residual"
                if not v["attributed"]
                else "what is left is not noise"
            )
            print(
                f"{head} ({v['unexplained']['message']}; chi2/dof {v['chi2_dof_before']:.2f} before); "
                f"it follows {s.get('condition')} ({s.get('residual')}, r = {s.get('r', 0):+.2f})"
            )
        elif not v["ranking_skipped"] and not v["attributed"]:
            print("nothing flagged: the model is consistent with the measurements")
        print(lt)
        if any(st["worse_than_previous"] for st in steps):
            print(
                "WARNING: a ladder step made chi2/dof worse: "
                + ", ".join(st["step"] for st in steps if st["worse_than_previous"])
            )
        print(f"report: {out / 'report.html'}  json: {out / 'diagnosis.json'}")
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
