"""Fitting one candidate effect on a Problem, and refitting chosen effects jointly.

Parameter errors from the Jacobian, (J^T J)^-1 scaled by chi^2/dof; significance of a fit's
chi^2 reduction: the chi^2 test (scaled by chi^2/dof when above 1) with the look-elsewhere
trials of a search counted (FitResult.rescored). Ranking, noise-only calibration and forward
selection: diagnose.select.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field

import numpy as np

from effects.loading import load_effect, load_library

from ._numeric import LSQ, chi2_sf, least_squares
from .problem import Problem

# A fitted parameter is "undetermined" when its standard error exceeds this share of its range
# (Param lo..hi): the data then leave it anywhere in a quarter of what is physically allowed.
UNDETERMINED_SHARE = 0.25
# Two fitted parameters are flagged "correlated" above this |r| (their errors then mostly
# trade one against the other: 1 - r^2 < 0.2 of the variance is their own).
CORRELATED_R = 0.9
# A parameter's least-squares step without an effect's fit_steps: its range over this (finite
# differences well inside the range, well above the residuals' roundoff).
STEPS_PER_RANGE = 1000.0
# Delta chi^2 of one (a 1-sigma change): below it a profiling round stops, and discrete choices
# that fit within it are "undetermined".
CHI2_ONE_SIGMA = 1.0


def make_effect(name, values):
    return load_effect({"name": name, "params": dict(values)})


def effect_at(template, names, x, fixed, ctx):
    """The template effect at Param values `fixed` updated by names = x, its profiled values
    held as the data see them (Effect.with_values)."""
    vals = dict(fixed)
    vals.update(dict(zip(names, x)))
    return template.with_values(vals, ctx)


# Rounds of (re-fit the profiled values, least squares again) after a start's least squares.
PROFILE_ROUNDS = 2


@dataclass
class FitResult:
    name: str
    names: tuple
    values: dict
    errors: dict
    corr: list
    chi2_0: float
    chi2_1: float
    n: int
    k: int
    flags: list = field(default_factory=list)
    p_F: float = 1.0
    p_cal: float = 1.0
    # Independent trials of a grid search (look-elsewhere): a fit that picks the best of many
    # frequencies finds structure in noise more often; BIC and p are penalised for it.
    trials: int = 1
    null_dchi2: list = field(default_factory=list)
    calibrated: bool = False  # p_cal from noise-only runs (else a lower bound: rank)
    held: dict = field(default_factory=dict)  # parameters given, not fitted
    # fit_candidate's joint fit with the effects chosen so far (those first, this one last):
    # what choosing it makes of them (select)
    joint: list = field(default_factory=list, repr=False)
    # values the effect fitted beyond its Params (Effect.profiled: e.g. a phase per track);
    # counted in k
    profiled: dict = field(default_factory=dict)

    @property
    def dchi2(self):
        return self.chi2_0 - self.chi2_1

    @property
    def dbic(self):
        # scale-free BIC: n ln(RSS/n) + k ln n
        return self.n * np.log(self.chi2_0 / self.n) - (
            self.n * np.log(max(self.chi2_1, 1e-12) / self.n)
            + self.k * np.log(self.n)
            + 2.0 * np.log(self.trials)
        )

    def rescored(self) -> "FitResult":
        """p_F for the current chi^2 values (the chi^2 test of dchi2, scaled by chi^2/dof when
        above 1, look-elsewhere trials counted)."""
        s2 = max(self.chi2_1 / max(self.n - self.k, 1), 1.0)
        self.p_F = min(1.0, self.trials * chi2_sf(max(self.dchi2, 0.0) / s2, max(self.k, 1)))
        return self

    def row(self) -> dict:
        return {
            "effect": self.name,
            "values": self.values,
            "errors": self.errors,
            "corr": self.corr,
            "chi2_before": self.chi2_0,
            "chi2_after": self.chi2_1,
            "delta_chi2": self.dchi2,
            "reduction": self.dchi2 / self.chi2_0 if self.chi2_0 else 0.0,
            "delta_bic": float(self.dbic),
            "p_F": self.p_F,
            "p_calibrated": self.p_cal,
            "null_delta_chi2": self.null_dchi2,
            "p_calibrated_is_lower_bound": not self.calibrated,
            "n": self.n,
            "k": self.k,
            "flags": self.flags,
            "search_trials": self.trials,
            "held": self.held,
            "profiled": self.profiled,
        }


def lsq_scale(effect, ctx, names, lo, hi) -> np.ndarray:
    """Typical size of each parameter for the least squares (its finite-difference steps): the
    effect's data-dependent fit_steps where it has them, else a thousandth of the range."""
    steps = effect.fit_steps(ctx, names)
    return np.array(
        [steps.get(n, (high - low) / STEPS_PER_RANGE) for n, low, high in zip(names, lo, hi)],
        dtype=float,
    )


def fit_effect(
    prob: Problem, name: str, base=(), start: dict | None = None, hold: dict | None = None
) -> FitResult:
    """Least-squares fit of one effect's parameters with `base` effects fixed; hold: parameter
    values given by the user, kept as they are (not fitted)."""
    cls = load_library()[name]
    proto = cls()
    hold = dict(hold or {})
    names = tuple(n for n in proto.fitted_names() if n not in hold)
    null = {**proto.null(), **hold}
    lo, hi = cls.param_column("lo", names), cls.param_column("hi", names)
    if not names:
        return _held_result(prob, name, base, hold)
    first = {**(start or (proto.values if proto.fit_from_default else null)), **hold}
    x0 = np.array([first[n] for n in names], dtype=float)
    x0 = np.clip(x0, lo, hi)
    fixed = {n: null[n] for n in null}
    r0 = prob.evaluate(list(base))
    chi2_0 = r0["chi2"]

    template = proto

    def fun(x):
        return prob.evaluate(list(base) + [effect_at(template, names, x, fixed, prob)])["r"]

    best = None
    # Where the fit starts: the effect may add starts or search a grid (fit_starts).
    search = start is None
    # The effect's hook sees all its fitted parameters (held ones at their given values); the
    # starts are then cut down to the free ones.
    all_names = proto.fitted_names()
    free = [all_names.index(n) for n in names]
    x0_all = np.array([first[n] for n in all_names], dtype=float)
    x0_all[free] = x0
    chosen = proto.fit_starts(prob, base, all_names, x0_all, search)
    starts = [np.clip(np.asarray(xs, dtype=float)[free], lo, hi) for xs in chosen.vectors]
    # (the search may have chosen the effect's values beyond its Params: the fit moves from
    # there, its template)
    proto = chosen.template if chosen.template is not None else proto
    template = proto
    # (the search may have chosen a form with fewer Params, e.g. a phase per track instead of
    # one: its starts are cut to those)
    kept = [i for i, n in enumerate(names) if n in proto.fitted_names()]
    if len(kept) < len(names):
        names, lo, hi, x0 = tuple(names[i] for i in kept), lo[kept], hi[kept], x0[kept]
        starts = [xs[kept] for xs in starts]
    span = hi - lo
    scale = lsq_scale(proto, prob, names, lo, hi)  # (steps may follow the chosen form)
    if proto.fit_choices:
        # A discrete fault (e.g. a reversed readout): score each allowed value, no slope to follow.
        grid = itertools.product(*(proto.fit_choices[n] for n in names))
        choice_chi2 = []
        for xs in (np.array(g, dtype=float) for g in grid):
            f = fun(xs)
            choice_chi2.append(float(f @ f))
            if best is None or 0.5 * f @ f < best.cost:
                best = LSQ(x=xs, fun=f, jac=np.zeros((f.size, len(names))), cost=0.5 * float(f @ f))
        starts = []

    # A searched fit that ends above chi2_0 is reported at the null, one above the best start's
    # is not kept: least_squares may stop a start that cannot get below them.
    def must_beat():
        return min(chi2_0, 2 * best.cost if best is not None else np.inf) if search else None

    best_template = proto
    for xs in starts:
        template = proto
        sol = least_squares(fun, xs, lo, hi, scale, must_beat=must_beat())
        for _ in range(PROFILE_ROUNDS):
            # the values held in this least squares re-fitted where it ended, then again
            moved = effect_at(template, names, sol.x, fixed, prob).profile(prob, base)
            if moved is None:
                break
            held_by, template = template, moved
            again = least_squares(fun, sol.x, lo, hi, scale, must_beat=must_beat())
            if again.cost >= sol.cost:
                template = held_by
                break
            gain, sol = 2 * (sol.cost - again.cost), again
            if gain < CHI2_ONE_SIGMA:
                break
        if best is None or sol.cost < best.cost:
            best, best_template = sol, template
    template = best_template
    if start is None and not proto.fit_choices and np.allclose(best.x, x0):
        # Stuck where the residual is flat (e.g. a blur enters as sigma^2: zero slope at the
        # null): try again from the effect's realistic default magnitude.
        default = np.clip(cls.param_column("default", names), lo, hi)
        if not np.allclose(default, x0):
            sol = least_squares(fun, default, lo, hi, scale, must_beat=must_beat())
            if sol.cost < best.cost:
                best = sol
    if start is None and 2 * best.cost > chi2_0:
        # Every start ended worse than leaving the effect out (a grid search need not contain
        # the null, e.g. PWM at f = 0): the effect explains nothing, report it at its null.
        xn = np.clip(np.array([null[n_] for n_ in names], dtype=float), lo, hi)
        best = LSQ(x=xn, fun=r0["r"], jac=np.zeros((r0["r"].size, len(names))), cost=0.5 * chi2_0)
    x = best.x
    chi2_1 = 2 * best.cost
    profiled = (
        effect_at(template, names, x, fixed, prob).profiled() if 2 * best.cost < chi2_0 else {}
    )
    n, k = len(best.fun), len(names) + n_values(profiled)
    J = best.jac
    flags = []
    err, corr = _covariance(J, chi2_1, len(names))
    if proto.fit_choices:
        err = np.zeros(len(names))  # chosen among values, not estimated: no standard error
        if np.ptp(choice_chi2) < CHI2_ONE_SIGMA:  # the choices fit alike: the data cannot tell
            flags += [f"undetermined: {nm}" for nm in names]
    for i, nm in enumerate(names):
        if proto.fit_choices:
            break
        if (
            not np.isfinite(err[i])
            or err[i] > UNDETERMINED_SHARE * span[i]
            or np.linalg.norm(J[:, i]) == 0
        ):
            flags.append(f"undetermined: {nm}")
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > CORRELATED_R:
                flags.append(f"correlated: {nm} ~ {names[j]} (r = {corr[i, j]:+.2f})")
    fr = FitResult(
        name=name,
        names=names,
        values={n_: float(v) for n_, v in zip(names, x)},
        held=hold,
        errors={n_: float(e) for n_, e in zip(names, err)},
        corr=np.round(corr, 3).tolist(),
        chi2_0=chi2_0,
        chi2_1=chi2_1,
        n=n,
        k=k,
        flags=flags,
        profiled=profiled,
    )
    if search:
        fr.trials = chosen.trials
    return fr.rescored()


def n_values(profiled: dict) -> int:
    return int(sum(np.size(v) for v in profiled.values()))


def _held_result(prob: Problem, name: str, base, hold: dict) -> FitResult:
    """Every fitted parameter given: nothing to fit, the effect scored at the given values."""
    chi2_0 = prob.evaluate(list(base))["chi2"]
    ev = prob.evaluate(list(base) + [make_effect(name, {**load_library()[name]().null(), **hold})])
    return FitResult(
        name=name,
        names=(),
        values={},
        errors={},
        corr=[],
        chi2_0=chi2_0,
        chi2_1=ev["chi2"],
        n=len(ev["r"]),
        k=0,
        held=dict(hold),
    )


def full_effect(fr: FitResult):
    cls = load_library()[fr.name]
    vals = cls().null()
    vals.update(fr.held)
    vals.update(fr.values)
    vals.update(fr.profiled)
    return make_effect(fr.name, vals)


def chi2_without(prob: Problem, base, fits: list, j: int) -> float:
    """chi^2 of base + the effects of `fits` (FitResults) at their values, fits[j] left out."""
    return prob.evaluate(list(base) + [full_effect(f) for i, f in enumerate(fits) if i != j])[
        "chi2"
    ]


def _covariance(J, chi2: float, k: int):
    """Parameter covariance (J^T J)^-1 scaled by chi^2/dof (at least 1), its standard errors and
    correlation matrix."""
    s2 = max(chi2 / max(J.shape[0] - k, 1), 1.0)
    try:
        cov = np.linalg.pinv(J.T @ J) * s2
        err = np.sqrt(np.maximum(np.diag(cov), 0))
        d = np.where(err > 0, err, 1.0)
        return err, cov / np.outer(d, d)
    except np.linalg.LinAlgError:
        return np.full(k, np.inf), np.eye(k)


def refit_jointly(prob: Problem, base, fits: list, progress=None, chi2_0=True) -> list:
    """One least-squares fit of the fitted parameters of all `fits` together, from where they
    are (given values and discrete choices stay). Correlated effects (a braking target and a
    late clock both move the lamps along the road) reach their joint optimum at once, which
    refitting them one at a time approaches only slowly. Returns new FitResults: values, errors
    and correlations from the joint fit, chi2_1 the joint chi^2, chi2_0 the chi^2 without that
    effect (the others at their joint values; chi2_0=False: not evaluated, left as they were);
    correlations across effects are flagged."""
    reg = load_library()
    slots, lo, hi, scale = [], [], [], []
    for fr in fits:
        cls = reg[fr.name]
        names = tuple(n for n in fr.names if n not in (cls.fit_choices or {}))
        slots.append(names)
        lo_e, hi_e = cls.param_column("lo", names), cls.param_column("hi", names)
        lo, hi = lo + list(lo_e), hi + list(hi_e)
        scale += list(lsq_scale(full_effect(fr), prob, names, lo_e, hi_e))
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    if not lo.size:
        return list(fits)
    x0 = np.clip([fr.values[n] for fr, names in zip(fits, slots) for n in names], lo, hi)
    templates = [full_effect(fr) for fr in fits]  # (their profiled values held: with_values)

    def effects_at(x):
        out, i = [], 0
        for fr, names, tpl in zip(fits, slots, templates):
            vals = {
                **reg[fr.name]().null(),
                **fr.held,
                **fr.values,
                **dict(zip(names, x[i : i + len(names)])),
            }
            i += len(names)
            out.append(tpl.with_values(vals, prob))
        return out

    sol = least_squares(
        lambda x: prob.evaluate(list(base) + effects_at(x))["r"], x0, lo, hi, np.array(scale)
    )
    _step(progress)
    chi2, n, k = 2 * sol.cost, len(sol.fun), len(x0)
    err, corr = _covariance(sol.jac, chi2, k)
    label = [f"{fr.name}.{nm}" for fr, names in zip(fits, slots) for nm in names]
    out, i = [], 0
    at_best = effects_at(sol.x)
    for j, (fr, names) in enumerate(zip(fits, slots)):
        sl = slice(i, i + len(names))
        i += len(names)
        flags = [f for f in fr.flags if not f.startswith(("undetermined", "correlated"))]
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


class _NoBar:
    def step(self, failed: bool = False) -> None:
        pass

    def finish(self) -> None:
        pass


def open_bar(progress, label: str, total: int):
    """A progress bar for one stage of `total` fits from the caller's factory
    progress(label, total) (a frames.progress.Progress), or one that draws nothing."""
    return progress(label, total) if progress is not None else _NoBar()
