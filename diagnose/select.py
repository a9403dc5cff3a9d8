"""Ranking candidate effects, calibrating their significance, forward selection.

Significance of a candidate: chi^2 test (scaled by chi^2/dof when above 1) of its chi^2
reduction, calibrated by refitting it on noise-only simulations (the model's own prediction
plus Gaussian noise of the declared sigma); an information criterion (BIC) guards against
over-fitting. Fitting one effect: diagnose.fit; along the chosen ones: diagnose.joint_fit.
"""

from __future__ import annotations

import copy

import numpy as np

from effects.base import Effect
from effects.loading import load_library

from . import combinations, parallel, predict as P
from .cross_validate import reproduced_first, reproduces_on_halves
from .fit import FitResult, full_effect, open_bar
from .joint_fit import fit_candidate, refit_jointly, rescored_joint
from .leftover_null import LEFTOVER_FLAG, leftover_fit, needs_leftover_null, scaled_dchi2
from .pixel_formats import choice_formats, prefetch
from .problem import Problem
from .significance import (  # noqa: F401 (the ranking's tests, imported from here by callers)
    CONSISTENT_CHI2_DOF,
    MIN_DBIC,
    MIN_REDUCTION_SHARE,
    NOT_REPRODUCED,
    PRACTICAL_SHARE,
    SIGNIFICANT_P,
    attributable,
    calibrate,
    p_text,
    path_bic,
    practically_significant,
    significant,
    worth_adding,
)


def simulate_null(prob: Problem, base, rng) -> Problem:
    """A noise-only simulation: the base model's own prediction plus declared Gaussian noise."""
    ev = prob.evaluate(list(base))
    o = copy.copy(prob.obs)
    pr = ev["pred"]
    o.uv = pr["uv"] + rng.normal(size=pr["uv"].shape) * prob.sig_uv
    o.m2 = (pr["size"] + rng.normal(size=pr["size"].shape) * prob.noise.size_floor_px) ** 2
    o.flux = pr["flux"] * np.exp(rng.normal(size=pr["flux"].shape) * prob.noise.flux_floor)
    o.ptc_sd = np.where(
        np.isfinite(o.ptc_sd),
        pr["pixel_sd"] + rng.normal(size=o.ptc_sd.shape) * prob.pixel_sd_sigma(o, pr["pixel_sd"]),
        np.nan,
    )
    q = prob.with_obs(o)
    # Model-consistent logs: the estimator's error on the noise-free prediction is not noise.
    q.pos_offset = P.estimate(prob.obs, ev["fm"], pr["uv"], pr["motion"])["err"]
    return q


def candidates(model_names) -> list[str]:
    reg = load_library()
    return [n for n, c in sorted(reg.items()) if n not in model_names and c.fittable]


def rank(
    prob: Problem,
    base,
    n_null: int = 4,
    seed: int = 0,
    names=None,
    progress=None,
    label: str = "ranking",
    workers: int | None = None,
    along=(),
) -> list[FitResult]:
    """Fit every candidate effect on top of `base` and the chosen effects `along` (FitResults,
    refitted jointly with each candidate: fit_candidate); calibrate with noise-only runs (the
    fits of each stage at once in `workers` processes, default diagnose.parallel.workers()).
    progress: a factory progress(label, total) of progress bars (open_bar).

    Only candidates significant before calibration get the noise-only runs: calibration can
    only raise p (its factor is >= 1), so for the others p before it is a lower bound that is
    already not significant (FitResult.calibrated False; the tables print it as ">=").
    A searched periodic candidate is also calibrated on the recording without its own fit
    (diagnose.leftover_null: one more search, the larger factor counts)."""
    model = list(base) + [full_effect(f) for f in along]
    names = names or candidates([e.name for e in model])
    n_workers = parallel.workers() if workers is None else workers
    bar = open_bar(progress, f"{label} {len(names)} effects, then their calibration", len(names))
    # The searching candidates first (led_pwm's is most of a ranking), results in `names`' order.
    order = sorted(range(len(names)), key=lambda i: not _searches(names[i]))
    prefetch(prob, choice_formats(prob.obs, model, names), n_workers)  # (diagnose/pixel_formats.py)
    prob.evaluate(model)  # (kept by Problem.evaluate: every fit's start, here once for all workers)
    # Each candidate's noise-only runs (and a searched periodic one's leftover null) start as
    # soon as its own fit is in and significant (parallel.fork_map_then): calibration can only
    # raise p (its factor is >= 1), so the others need none
    rng = np.random.default_rng(seed)
    sims = [simulate_null(prob, model, rng) for _ in range(n_null)]
    along = tuple(along)
    tasks = [(fit_candidate, (prob, names[i], base, along)) for i in order]
    later = [(fit_candidate, (q, names[i], base, along)) for q in sims for i in order]
    leftover_at = len(later)  # (candidate k's leftover null: later[leftover_at + k], fr added)
    later += [(leftover_fit, (prob, base, along))] * len(order)

    def follow(k, fr):
        calibrate(fr, [])
        if not (n_null > 0 and significant(fr)):
            return []
        runs = [(s * len(order) + k, ()) for s in range(n_null)]
        runs += [(leftover_at + k, (fr,))] if needs_leftover_null(fr) else []
        bar.grow(len(runs))
        return runs

    fits, calibrations = parallel.fork_map_then(tasks, later, follow, n_workers, bar.step)
    bar.finish()
    for k, fr in enumerate(fits):
        if not (n_null > 0 and significant(fr)):
            continue
        white = [float(calibrations[s * len(order) + k].dchi2) for s in range(n_null)]
        left = calibrations.get(leftover_at + k)
        calibrate(fr, white, [scaled_dchi2(left)] if left is not None else [])
        if fr.structured_null_dchi2 and fr.structured_null_dchi2[0] > max(white + [fr.k]):
            fr.flags.append(LEFTOVER_FLAG.format(fr.structured_null_dchi2[0]))
    res = [fr for _, fr in sorted(zip(order, fits), key=lambda pair: pair[0])]
    res.sort(key=lambda f: -f.dbic)
    flag_confounded(res)
    return res


def _searches(name: str) -> bool:
    """Whether the effect's fit searches (its own fit_starts, or a searchable Param): the slow
    candidates, started first."""
    cls = load_library().get(name)
    return cls is not None and (
        cls.fit_starts is not Effect.fit_starts or any(p.searchable for p in cls.params)
    )


# Another effect that removes at least this share of the best one's chi^2 reduction explains
# the data about as well: the data cannot tell them apart (e.g. a clock offset and a readout
# error both shift every lamp's capture time when the lamps sit on the same rows).
CONFOUND_FRACTION = 0.95


def flag_confounded(ranked: list) -> None:
    """Flag near-ties with a significant top-ranked effect on both sides, instead of hiding
    them (below significance there is nothing to attribute, so nothing to confound)."""
    if not ranked or ranked[0].dchi2 <= 0 or not significant(ranked[0]):
        return
    best = ranked[0]
    for fr in ranked[1:]:
        share = fr.dchi2 / best.dchi2
        if share >= CONFOUND_FRACTION:
            fr.flags.append(f"confounded with {best.name} ({share:.1%} of its chi^2 reduction)")
            best.flags.append(f"confounded with {fr.name} ({share:.1%} as much)")


# Forward selection cannot undo its first step: first choices whose dBIC is within this share
# of the best one's (at most MAX_FIRST_CHOICES) are each followed to the end, and the path with
# the best final BIC is kept. (Flicker beside a longer exposure: fitted first and alone, the
# flicker takes a 1 %-duty form that mimics the exposure's time shift; after the exposure it
# is found at its true frequency.)
FIRST_CHOICE_SHARE = 0.9
MAX_FIRST_CHOICES = 3


def select(
    prob: Problem,
    base,
    max_effects: int = 3,
    n_null: int = 4,
    names=None,
    progress=None,
    rank_leftover: bool = False,
) -> dict:
    """Forward selection: add the best significant effect, refit the chosen ones jointly,
    re-rank the rest jointly with them, until none is significant; from each near-tied first
    choice (FIRST_CHOICE_SHARE), keeping the path whose final model has the lowest BIC
    ("alternatives": the other paths' effects, BIC and rounds; "rounds": the kept path's, each
    what was ranked with which effects in, and what was chosen: selection_round); then the
    confounded first-ranked effects fitted jointly with the chosen ones (try_combinations,
    "combinations": what was tried); where they do not explain the data, each kept only if it
    is there on both halves of the recording (honest_leftover, "leftover_halves").
    names: the candidates (default: every fittable library effect not in base); progress: as
    for rank; rank_leftover: as for _forward (the last round's table where the model is already
    at the declared noise level)."""
    first = rank(prob, base, n_null=n_null, names=names, progress=progress)
    starts = (
        [
            f
            for f in first[:MAX_FIRST_CHOICES]
            if worth_adding(f) and f.dbic >= FIRST_CHOICE_SHARE * first[0].dbic
        ]
        or first[:1]
        or [None]
    )
    paths = [
        _forward(prob, base, first, start, max_effects, n_null, progress, rank_leftover)
        for start in starts
    ]
    scored = [(path_bic(prob, base, chosen), chosen, rounds) for chosen, rounds in paths]
    bic, kept, rounds = min(scored, key=lambda sc: sc[0])
    chosen, combinations = try_combinations(
        prob, base, first, kept, bic, max_effects, n_null, progress
    )
    chosen, leftover_halves = honest_leftover(prob, base, chosen)
    # The ladder's steps: the kept path's effects one by one, then a kept combination (or what
    # honest_leftover keeps) at its joint values (its first effects alone as the path had them:
    # not the joint's share); nothing kept: the model alone
    rungs = [[full_effect(f) for f in kept[: i + 1]] for i in range(len(kept))]
    if chosen is not kept:
        rungs = rungs + [[full_effect(f) for f in chosen]] if chosen else []
    final = list(base) + [full_effect(f) for f in chosen]
    others = [
        {"effects": [f.name for f in c], "bic": b, "rounds": r}
        for b, c, r in scored
        if c is not kept
    ]
    return {
        "ranking": first,
        "chosen": chosen,
        "final_effects": final,
        "alternatives": others,
        "rounds": rounds,
        "combinations": combinations,
        "rungs": rungs,
        "leftover_halves": leftover_halves,
    }


def honest_leftover(prob: Problem, base, chosen: list) -> tuple[list, list]:
    """An unexplained residual stays honest (issue 27, item 7): where the chosen effects do not
    explain the data (significance.attributable, the verdict's test), each one not periodic (a
    periodic one passed the halves in the selection: reproduced_first) is fitted on both halves
    of the recording beside the others (cross_validate.reproduces_on_halves) and kept only
    where it is significant in each and the same there; the rest are refitted jointly without
    the ones left out. Returns (the effects kept, one check per chosen effect: "effect",
    "reproduced", "tested", per-half significance and values, the halves' differences in sigma;
    [] where the data are explained)."""
    if not chosen:
        return chosen, []
    ev1 = prob.evaluate(list(base) + [full_effect(f) for f in chosen])
    if attributable(prob.evaluate(list(base))["chi2"], ev1["chi2"], len(ev1["r"])):
        return chosen, []
    checks = []
    for j, fr in enumerate(chosen):
        along = [f for i, f in enumerate(chosen) if i != j]
        check = (
            {"reproduced": True, "tested": False, "why": "periodic: tested in the selection"}
            if fr.aliases
            else reproduces_on_halves(prob, base, along, fr)
        )
        checks.append({"effect": fr.name, **check})
    kept = [fr for fr, c in zip(chosen, checks) if c["reproduced"]]
    if len(kept) == len(chosen):
        return chosen, checks  # (the same list: select's ladder adds no rung for it)
    return (refit_jointly(prob, base, kept) if kept else kept), checks


# Candidates a selection round reports (selection_round): the leaders, what it chose among.
ROUND_TOP = 3


def selection_round(
    chosen: list, table: list, pick, stop: str | None = None, ranked: bool = True
) -> dict:
    """One round of forward selection as diagnosis.json lists it: the effects in the model
    (chosen so far), the ranking's top ROUND_TOP candidates (their chi^2 reduction, dBIC,
    calibrated p, whether worth adding) and the one chosen (None: stop, why); ranked False: the
    rest was not ranked in this round (the model already at the declared noise level)."""
    return {
        "model_effects": [f.name for f in chosen],
        "ranked": ranked,
        "candidates": [
            {
                "effect": f.name,
                "delta_chi2": float(f.dchi2),
                "delta_bic": float(f.dbic),
                "p_calibrated": float(f.p_cal),
                "p_calibrated_is_lower_bound": not f.calibrated,
                "worth_adding": bool(worth_adding(f)),
            }
            for f in table[:ROUND_TOP]
        ],
        "chosen": pick.name if pick is not None else None,
        "stop": stop,
    }


def _chi2_dof(prob: Problem, base, chosen: list) -> float:
    """chi^2 per residual of base + the chosen effects (FitResults) at their values: what every
    candidate of a ranking along them starts from (fit_candidate's chi2_0 over its n)."""
    ev = prob.evaluate(list(base) + [full_effect(f) for f in chosen])
    return float(ev["chi2"]) / max(len(ev["r"]), 1)


def _forward(
    prob: Problem,
    base,
    first: list,
    start,
    max_effects: int,
    n_null: int,
    progress,
    rank_leftover: bool = False,
) -> tuple[list, list]:
    """The effects forward selection chooses when its first step is `start` (a FitResult of
    the first ranking `first`, or None: nothing worth adding), and its rounds
    (selection_round). rank_leftover: the rest is ranked once more where the chosen effects
    already bring the model to the declared noise level (a table only: nothing is chosen
    there)."""
    chosen, table = (
        [],
        ([start] if start is not None else []) + [f for f in first if f is not start],
    )
    rounds = []
    for _ in range(max_effects):
        table = reproduced_first(prob, base, chosen, table)
        if not table or not worth_adding(table[0]):
            stop = "no candidate left" if not table else "none worth adding"
            rounds.append(selection_round(chosen, table, None, stop))
            break
        best = table[0]
        rounds.append(selection_round(chosen, table, best))
        # The chosen effects at the joint fit with this one that scored it (fit_candidate's),
        # each effect's chi2_0 there (the others at their joint values).
        if chosen:  # (best itself, not its joint[-1]: it carries the ranking's calibration)
            chosen = rescored_joint(prob, base, best.joint[:-1] + [best])
        else:
            chosen = [best]
        rest = [f.name for f in table[1:]]
        chi2_dof = _chi2_dof(prob, base, chosen)
        if chi2_dof < CONSISTENT_CHI2_DOF:
            # What is left is at the declared noise level: nothing more to explain, and the rest
            # is not ranked again. The stop reads the model's own chi^2, never a re-ranking's
            # results, so ranking them chose nothing (issue 28: those re-rankings were half of
            # a 960-frame diagnosis' CPU). `v2v diagnose --rank-leftover` ranks them anyway.
            stop = f"at the declared noise level (chi2/dof {chi2_dof:.3g})"
            if not rank_leftover or not rest:
                rounds.append(selection_round(chosen, [], None, stop, ranked=False))
                break
        # (each re-ranking calibrates on half the noise-only runs, at least one: it repeats for
        # every step, and only orders the rest)
        table = (
            rank(
                prob,
                base,
                n_null=max(1, n_null // 2),
                names=rest,
                progress=progress,
                label=f"re-ranking after {best.name}:",
                along=chosen,
            )
            if rest
            else []
        )
        if chi2_dof < CONSISTENT_CHI2_DOF:  # (ranked on request: --rank-leftover)
            rounds.append(selection_round(chosen, table, None, stop))
            break
    else:
        if table:  # (the last re-ranking, not followed: max_effects reached)
            rounds.append(selection_round(chosen, table, None, f"{max_effects} effects chosen"))
    return chosen, rounds


def try_combinations(
    prob: Problem, base, first: list, chosen: list, bic: float, max_effects: int, n_null, progress
) -> tuple[list, list]:
    """diagnose.combinations.try_combinations with this module's rank: the confounded and the
    aliased combinations tried after forward selection."""
    return combinations.try_combinations(
        prob, base, first, chosen, bic, max_effects, n_null, progress, rank
    )
