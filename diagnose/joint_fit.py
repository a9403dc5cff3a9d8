"""Refitting several fitted effects jointly: one least-squares fit of all their fitted
parameters (refit_jointly), a candidate fitted along the effects chosen so far (fit_candidate),
and the chi^2 of a set with one left out (chi2_without). Fitting one effect: diagnose.fit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from effects.loading import load_library

from ._numeric import jacobian_threads, least_squares
from .fit import (
    CORRELATED_R,
    UNDETERMINED_SHARE,
    FitResult,
    bound_flags,
    covariance,
    fit_effect,
    full_effect,
    lsq_scale,
)
from .problem import Problem


def chi2_without(prob: Problem, base, fits: list, j: int) -> float:
    """chi^2 of base + the effects of `fits` (FitResults) at their values, fits[j] left out."""
    return prob.evaluate(list(base) + [full_effect(f) for i, f in enumerate(fits) if i != j])[
        "chi2"
    ]


def rescored_joint(prob: Problem, base, joint: list) -> list:
    """The FitResults of one joint fit, each rescored with its chi2_0 that of the set without it
    (the others at their joint values)."""
    return [
        dataclasses.replace(f, chi2_0=chi2_without(prob, base, joint, j), joint=[]).rescored()
        for j, f in enumerate(joint)
    ]


class JointParams:
    """The fitted parameters of several FitResults stacked into one vector: slots (each fit's
    names, discrete choices left out), lo, hi, scale (least-squares steps), x0 (their values),
    labels ("effect.param") and at(x): the effects at x (given values and profiled values held,
    Effect.with_values). Shared by refit_jointly and diagnose.identifiability."""

    def __init__(self, prob: Problem, fits: list):
        reg = load_library()
        self.prob, self.fits = prob, list(fits)
        self.slots, lo, hi, scale = [], [], [], []
        for fr in self.fits:
            cls = reg[fr.name]
            names = tuple(n for n in fr.names if n not in (cls.fit_choices or {}))
            self.slots.append(names)
            lo_e, hi_e = cls.param_column("lo", names), cls.param_column("hi", names)
            lo, hi = lo + list(lo_e), hi + list(hi_e)
            scale += list(lsq_scale(full_effect(fr), prob, names, lo_e, hi_e))
        self.lo, self.hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
        self.scale = np.array(scale, dtype=float)
        self.x0 = np.clip(
            [fr.values[n] for fr, names in zip(self.fits, self.slots) for n in names],
            self.lo,
            self.hi,
        )
        self.labels = [f"{fr.name}.{n}" for fr, names in zip(self.fits, self.slots) for n in names]
        self.templates = [full_effect(fr) for fr in self.fits]  # (profiled values held)

    def at(self, x) -> list:
        reg, out, i = load_library(), [], 0
        for fr, names, tpl in zip(self.fits, self.slots, self.templates):
            vals = {
                **reg[fr.name]().null(),
                **fr.held,
                **fr.values,
                **dict(zip(names, x[i : i + len(names)])),
            }
            i += len(names)
            out.append(tpl.with_values(vals, self.prob))
        return out


def refit_jointly(prob: Problem, base, fits: list, progress=None, chi2_0=True) -> list:
    """One least-squares fit of the fitted parameters of all `fits` together, from where they
    are (given values and discrete choices stay). Correlated effects (a braking target and a
    late clock both move the lamps along the road) reach their joint optimum at once, which
    refitting them one at a time approaches only slowly. Returns new FitResults: values, errors
    and correlations from the joint fit, chi2_1 the joint chi^2, chi2_0 the chi^2 without that
    effect (the others at their joint values; chi2_0=False: not evaluated, left as they were);
    correlations across effects are flagged."""
    reg = load_library()
    stack = JointParams(prob, fits)
    slots, lo, hi, scale, effects_at = stack.slots, stack.lo, stack.hi, stack.scale, stack.at
    if not lo.size:
        return list(fits)
    x0 = stack.x0
    sol = least_squares(
        lambda x: prob.evaluate(list(base) + effects_at(x))["r"],
        x0,
        lo,
        hi,
        scale,
        threads=jacobian_threads(prob),  # (its columns at once, as diagnose.fit's)
    )
    _step(progress)
    chi2, n, k = 2 * sol.cost, len(sol.fun), len(x0)
    err, corr = covariance(sol.jac, chi2, k)
    label = stack.labels
    out, i = [], 0
    at_best = effects_at(sol.x)
    for j, (fr, names) in enumerate(zip(fits, slots)):
        sl = slice(i, i + len(names))
        i += len(names)
        flags = [
            f for f in fr.flags if not f.startswith(("undetermined", "correlated", "at bound"))
        ]
        for a in range(sl.start, sl.stop):
            if (
                not np.isfinite(err[a])
                or err[a] > UNDETERMINED_SHARE * (hi[a] - lo[a])
                or not np.any(sol.jac[:, a])
            ):
                flags.append(f"undetermined: {label[a].split('.', 1)[1]}")
            flags += [
                f"correlated: {label[a]} ~ {label[b]} (r = {corr[a, b]:+.2f})"
                for b in range(k)
                if b != a and abs(corr[a, b]) > CORRELATED_R and (b >= sl.stop or b > a)
            ]
        flags += bound_flags(
            reg[fr.name], dict(zip(names, sol.x[sl])), {**reg[fr.name]().null(), **fr.held}
        )
        values = {**fr.values, **{nm: float(v) for nm, v in zip(names, sol.x[sl])}}
        errors = {**fr.errors, **{nm: float(e) for nm, e in zip(names, err[sl])}}
        out.append(
            dataclasses.replace(
                fr,
                values=values,
                errors=errors,
                corr=np.round(corr[sl, sl], 3).tolist(),
                chi2_1=chi2,
                n=n,
                flags=flags,
                profiled=at_best[j].profiled(),
            )
        )
    for j, fr in enumerate(out):
        if chi2_0:
            fr.chi2_0 = chi2_without(prob, base, out, j)
        fr.rescored()
    return out


def fit_candidate(prob: Problem, name: str, base, along=()) -> FitResult:
    """`name` fitted on base + the chosen effects `along` (FitResults) at their values, then
    refitted jointly with them: the chi^2 it removes when the chosen effects may move too
    (a conditional fit alone undersells an effect correlated with one already chosen).
    chi2_0: the model so far, base + along."""
    fr = fit_effect(prob, name, list(base) + [full_effect(f) for f in along])
    if not along:
        return fr
    # (chi2_0 stays the conditional fit's: the model so far)
    joint = refit_jointly(prob, base, list(along) + [fr], chi2_0=False)
    return dataclasses.replace(joint[-1], joint=joint)


def _step(bar) -> None:
    if bar is not None:
        bar.step()
