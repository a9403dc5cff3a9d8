"""Fitting one candidate effect on a Problem (fit_effect) and what a fit reports (FitResult).

Parameter errors from the Jacobian, (J^T J)^-1 scaled by chi^2/dof; significance of a fit's
chi^2 reduction: the chi^2 test (scaled by chi^2/dof when above 1) with the look-elsewhere
trials of a search counted (FitResult.rescored). Refitting chosen effects jointly:
diagnose.joint_fit. Ranking, noise-only calibration and forward selection: diagnose.select.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from effects.loading import load_effect, load_library

from ._numeric import LSQ, chi2_sf, jacobian_threads, least_squares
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
# A fitted parameter is "at bound" within this share of its range (Param lo..hi) of a limit: the
# least squares, pressed against a bound, stops about one finite-difference step (range /
# STEPS_PER_RANGE) short of it; the data then want a value the range does not allow.
AT_BOUND_SHARE = 1.0 / STEPS_PER_RANGE
# Units of a phase whose range is one period: its limits are one point of a circle, not a bound.
PERIODS = {"rad": 2.0 * np.pi, "cycles": 1.0}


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


def reported_values(values: dict, profiled: dict, errors: dict) -> dict:
    """The fitted values with a standard error: the Params', the profiled ones an effect
    estimated with one ("target_errors_m.truck.separation_error_m"); `v2v report` too."""
    return {**values, **{k: v for k, v in flat_values(profiled or {}).items() if k in errors}}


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
    # a search's alias set (effects.fitting.Starts.aliases): frequencies that fit nearly alike
    aliases: list = field(default_factory=list)
    # a searched periodic fit's chi^2 reductions on the recording without it (leftover_null)
    structured_null_dchi2: list = field(default_factory=list)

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

    def reported_values(self) -> dict:
        """The fitted values that have a standard error (reported_values)."""
        return reported_values(self.values, self.profiled, self.errors)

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
            "structured_null_delta_chi2": self.structured_null_dchi2,
            "p_calibrated_is_lower_bound": not self.calibrated,
            "n": self.n,
            "k": self.k,
            "flags": self.flags,
            "search_trials": self.trials,
            "held": self.held,
            "profiled": self.profiled,
            "aliases": self.aliases,
            **self.derived(),
        }

    def derived(self) -> dict:
        """{"derived": ...} where the fitted effect says what its values mean (an effect's
        derived(): a tone curve's slope at mid-level, a mosaic's pattern), else {}."""
        e = full_effect(self)
        d = e.derived() if hasattr(e, "derived") else {}
        return {"derived": d} if d else {}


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
    threads = jacobian_threads(prob)  # (1 where prob's evaluations may not run at once)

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
        sol = least_squares(fun, xs, lo, hi, scale, must_beat=must_beat(), threads=threads)
        for _ in range(PROFILE_ROUNDS):
            # the values held in this least squares re-fitted where it ended, then again
            moved = effect_at(template, names, sol.x, fixed, prob).profile(prob, base)
            if moved is None:
                break
            held_by, template = template, moved
            again = least_squares(fun, sol.x, lo, hi, scale, must_beat=must_beat(), threads=threads)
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
            sol = least_squares(fun, default, lo, hi, scale, must_beat=must_beat(), threads=threads)
            if sol.cost < best.cost:
                best = sol
    if start is None and 2 * best.cost > chi2_0:
        # Every start ended worse than leaving the effect out (a grid search need not contain
        # the null, e.g. PWM at f = 0): the effect explains nothing, report it at its null.
        xn = np.clip(np.array([null[n_] for n_ in names], dtype=float), lo, hi)
        best = LSQ(x=xn, fun=r0["r"], jac=np.zeros((r0["r"].size, len(names))), cost=0.5 * chi2_0)
    x = best.x
    chi2_1 = 2 * best.cost
    final = effect_at(template, names, x, fixed, prob)
    profiled = final.profiled() if 2 * best.cost < chi2_0 else {}
    n, k = len(best.fun), len(names) + n_values(profiled)
    J = best.jac
    flags = []
    err, corr = covariance(J, chi2_1, len(names))
    if proto.fit_choices:
        err = np.zeros(len(names))  # chosen among values, not estimated: no standard error
        if np.ptp(choice_chi2) < CHI2_ONE_SIGMA:  # the choices fit alike: the data cannot tell
            flags += [f"undetermined: {nm}" for nm in names]
    for i, nm in enumerate(names):
        if proto.fit_choices:
            break
        if not np.isfinite(err[i]) or err[i] > UNDETERMINED_SHARE * span[i] or not J[:, i].any():
            flags.append(f"undetermined: {nm}")
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > CORRELATED_R:
                flags.append(f"correlated: {nm} ~ {names[j]} (r = {corr[i, j]:+.2f})")
    if not proto.fit_choices:  # (a discrete fault's choices are its limits: chosen, not pinned)
        flags += bound_flags(cls, dict(zip(names, x)), null)
    fr = FitResult(
        name=name,
        names=names,
        values={n_: float(v) for n_, v in zip(names, x)},
        held=hold,
        # (and the profiled values' where the effect's profile estimated them)
        errors={
            **{n_: float(e) for n_, e in zip(names, err)},
            **(final.profiled_errors() if profiled else {}),
        },
        corr=np.round(corr, 3).tolist(),
        chi2_0=chi2_0,
        chi2_1=chi2_1,
        n=n,
        k=k,
        flags=flags,
        profiled=profiled,
    )
    if search:
        fr.trials, fr.aliases = chosen.trials, list(chosen.aliases)
        fr.flags += alias_flags(fr.aliases)
    return fr.rescored()


def alias_flags(aliases) -> list[str]:
    """ "ambiguous: freq_hz 471.9 Hz (+2 x fps) fits alike (dchi2 1.2)" for each alias of a
    search (Starts.aliases) within the noise of the best."""
    return [
        f"ambiguous: freq_hz {a['freq_hz']:.5g} Hz ({a['kind']}) fits alike (dchi2 {a['dchi2']:.2g})"
        for a in aliases
        if a.get("ambiguous")
    ]


def bound_flags(cls, values: dict, null: dict) -> list[str]:
    """Flags for fitted values within AT_BOUND_SHARE of their range of a Param limit ("at
    bound: bias_mps = -5 (its lower limit)"); cls: the effect's class. Not flagged: a limit that is the parameter's
    null (a blur of sigma 0 is the effect absent, not pinned) and a phase's (PERIODS)."""
    flags = []
    for p in cls.params:
        if p.name not in values:
            continue
        v, span = float(values[p.name]), p.hi - p.lo
        if np.isclose(span, PERIODS.get(p.unit, np.nan)):
            continue
        for limit, side in ((p.lo, "lower"), (p.hi, "upper")):
            if abs(v - limit) <= AT_BOUND_SHARE * span and limit != null.get(p.name):
                flags.append(f"at bound: {p.name} = {v:.4g} (its {side} limit)")
    return flags


def flat_values(d: dict, prefix: str = "") -> dict:
    """A nested dict's numbers by dotted key ({"a": {"b": 1}} -> {"a.b": 1})."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat_values(v, f"{prefix}{k}."))
        elif np.ndim(v) == 0:
            out[f"{prefix}{k}"] = v
    return out


def n_values(profiled: dict) -> int:
    """The number of values in an effect's profiled dict (a dict's values counted inside)."""
    return int(sum(n_values(v) if isinstance(v, dict) else np.size(v) for v in profiled.values()))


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


def covariance(J, chi2: float, k: int):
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


class _NoBar:
    step = grow = finish = staticmethod(lambda *_: None)  # (a bar that draws nothing)


def open_bar(progress, label: str, total: int):
    """A progress bar for one stage of `total` fits from the caller's factory
    progress(label, total) (a frames.progress.Progress), or one that draws nothing."""
    return progress(label, total) if progress is not None else _NoBar()
