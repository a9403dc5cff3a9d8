"""Residuals of a model against measurements, fitting and scoring candidate effects.

Residual vector (each block divided by its declared noise, so chi^2 ~ dof for a right model):
  uv    centroid u, v of both lamps, px;   sigma^2 = floor_px^2 + noise^2 * var (estimate.detect)
  pos   estimator position error, m;       sigma = the uv sigma propagated through the solver
  size  sqrt(second moment) per axis, px;  sigma = size_floor_px
  flux  log(measured / predicted flux), the common scale profiled out;  sigma = flux_floor
  pixel_sd  photon transfer: one pixel's sd in the lamps' flat interiors and the background,
        radiance;                          sigma = sd / sqrt(2 pairs) (+) floor (+) 10 % of sd
Floors measured on the dataset itself (diagnose.noise.measured_noise: frame-to-frame scatter no
effect can make, times a model margin, within the constants calibrated on clean 360x240 renders
(64 spp, Noise(): centroid RMS 0.013-0.018 px, size 0.01 px, flux 1 %), docs/diagnose.md). Significance of a candidate: chi^2 test (scaled by chi^2/dof when above 1) of its
chi^2 reduction, calibrated by refitting it on noise-only simulations (the model's own
prediction plus Gaussian noise of the declared sigma); an information criterion (BIC) guards
against over-fitting; parameter errors from the Jacobian, (J^T J)^-1 scaled by chi^2/dof.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from effects.loading import load_effect, load_library

from . import parallel, predict as P
from ._numeric import LSQ, chi2_sf, least_squares
from .data import Observations
from .noise import CONSTANT, Noise, measured_noise  # noqa: F401  (fit.Noise: one place, diagnose.noise)


def make_effect(name, values):
    return load_effect({"name": name, "params": dict(values)})


class Problem:
    """Observations + noise model; residuals of any list of effects. noise: the floors, by
    default measured on obs about the base model (diagnose.noise.measured_noise); Noise() for
    the constants calibrated at 360 x 240."""

    def __init__(self, obs: Observations, noise: Noise | None = None, base_effects=()):
        self.obs = obs
        self.noise = noise if noise is not None else measured_noise(obs, base_effects)
        nz = np.nan_to_num(obs.noise)[:, None, None]
        self.sig_uv = np.sqrt(self.noise.floor_px**2 + nz**2 * obs.var_uv)
        self.base = list(base_effects)
        self.sig_pos = self._pos_sigma()
        self.pos_offset = 0.0   # noise-only simulations subtract the model's own error here

    def _pos_sigma(self):
        fm = P.frame_model(self.obs, self.base)
        e0 = P.estimate(self.obs, fm)["mid"]
        var = np.zeros_like(e0)
        for l in range(2):
            for a in range(2):
                uv = self.obs.uv.copy()
                uv[:, l, a] += self.sig_uv[:, l, a]
                var += (P.estimate(self.obs, fm, uv)["mid"] - e0) ** 2
        return np.sqrt(var + (1e-4) ** 2)

    def evaluate(self, effects) -> dict:
        obs = self.obs
        fm = P.frame_model(obs, effects)
        pr = P.predict(obs, fm)
        est = P.estimate(obs, fm, motion=pr["motion"])
        out = {"pred": pr, "est": est, "fm": fm,
               "uv": (obs.uv - pr["uv"]) / self.sig_uv,
               "pos": (est["err"] - self.pos_offset) / self.sig_pos,
               "size": (np.sqrt(obs.m2) - pr["size"]) / self.noise.size_floor_px,
               "flux": self._flux_residual(obs.flux, pr["flux"]) / self.noise.flux_floor}
        out["pixel_sd"] = self._pixel_sd_residual(obs, pr["pixel_sd"])
        out["r"] = np.concatenate([out[b].ravel() for b in self.noise.blocks])
        with np.errstate(over="ignore"):       # (an absurd trial's chi^2 is inf: rejected)
            out["chi2"] = float(out["r"] @ out["r"])
        return out

    @staticmethod
    def _flux_residual(measured, predicted):
        """log(measured / predicted flux) with the dataset's common log scale profiled out: no
        model knows a lamp's brightness in a camera's units (radiance x exposure x gain, DN for a
        real camera) to a percent, only how it changes from lamp to lamp and frame to frame."""
        lf = np.log(np.maximum(measured, 1e-30) / predicted)
        return lf - lf.mean()

    def _pixel_sd_sigma(self, obs, sd_pred):
        """sigma of a measured pixel sd: from n pairs (sd / sqrt(2 n)), the floor and the
        relative uncertainty of what the spread measures."""
        floor = self.noise.pixel_sd_floor * obs.radiance
        sd = np.maximum(np.nan_to_num(obs.ptc_sd), sd_pred)
        return np.sqrt(floor**2 + sd_pred**2 / (2.0 * np.maximum(obs.ptc_n, 1))
                       + (self.noise.pixel_sd_rel * sd) ** 2)

    def _pixel_sd_residual(self, obs, sd_pred):
        """Photon transfer: measured minus predicted pixel sd; 0 where too few pairs."""
        ok = np.isfinite(obs.ptc_sd)
        r = (np.where(ok, obs.ptc_sd, 0.0) - sd_pred) / self._pixel_sd_sigma(obs, sd_pred)
        return np.where(ok, r, 0.0)

    def with_obs(self, obs):
        q = copy.copy(self)
        q.obs = obs
        return q


def _effect_vector(template, names, x, fixed, obs):
    """The template effect at Param values `fixed` updated by names = x, its profiled values
    held as the data see them (Effect.with_values)."""
    vals = dict(fixed)
    vals.update(dict(zip(names, x)))
    return template.with_values(vals, obs)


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
    calibrated: bool = False        # p_cal from noise-only runs (else a lower bound: rank)
    held: dict = field(default_factory=dict)   # parameters given, not fitted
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
        return self.n * np.log(self.chi2_0 / self.n) - (self.n * np.log(max(self.chi2_1, 1e-12) / self.n)
                                                          + self.k * np.log(self.n)
                                                          + 2.0 * np.log(self.trials))

    def rescored(self) -> "FitResult":
        """p_F for the current chi^2 values (the chi^2 test of dchi2, scaled by chi^2/dof when
        above 1, look-elsewhere trials counted)."""
        s2 = max(self.chi2_1 / max(self.n - self.k, 1), 1.0)
        self.p_F = min(1.0, self.trials * chi2_sf(max(self.dchi2, 0.0) / s2, max(self.k, 1)))
        return self

    def row(self) -> dict:
        return {"effect": self.name, "values": self.values, "errors": self.errors,
                "corr": self.corr, "chi2_before": self.chi2_0, "chi2_after": self.chi2_1,
                "delta_chi2": self.dchi2, "reduction": self.dchi2 / self.chi2_0 if self.chi2_0 else 0.0,
                "delta_bic": float(self.dbic), "p_F": self.p_F, "p_calibrated": self.p_cal,
                "null_delta_chi2": self.null_dchi2, "p_calibrated_is_lower_bound": not self.calibrated,
                "n": self.n, "k": self.k, "flags": self.flags,
                "search_trials": self.trials, "held": self.held, "profiled": self.profiled}


def lsq_scale(effect, obs, names, lo, hi) -> np.ndarray:
    """Typical size of each parameter for the least squares (its finite-difference steps): the
    effect's data-dependent fit_steps where it has them, else a thousandth of the range."""
    steps = effect.fit_steps(obs, names)
    return np.array([steps.get(n, (h - l) / 1000.0) for n, l, h in zip(names, lo, hi)], dtype=float)


def fit_effect(prob: Problem, name: str, base=(), start: dict | None = None,
               hold: dict | None = None) -> FitResult:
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
        return prob.evaluate(list(base) + [_effect_vector(template, names, x, fixed, prob.obs)])["r"]

    best = None
    # Where the fit starts: the effect may add starts or search a grid (fit_starts).
    search = start is None
    # The effect's hook sees all its fitted parameters (held ones at their given values); the
    # starts are then cut down to the free ones.
    all_names = proto.fitted_names()
    free = [all_names.index(n) for n in names]
    x0_all = np.array([first[n] for n in all_names], dtype=float)
    x0_all[free] = x0
    starts = [np.clip(np.asarray(xs, dtype=float)[free], lo, hi)
              for xs in proto.fit_starts(prob, base, all_names, x0_all, search)]
    # (the search may have chosen a form with fewer Params, e.g. a phase per track instead of
    # one: its starts are cut to those)
    kept = [i for i, n in enumerate(names) if n in proto.fitted_names()]
    if len(kept) < len(names):
        names, lo, hi, x0 = tuple(names[i] for i in kept), lo[kept], hi[kept], x0[kept]
        starts = [xs[kept] for xs in starts]
    span = hi - lo
    scale = lsq_scale(proto, prob.obs, names, lo, hi)     # (steps may follow the chosen form)
    if proto.fit_choices:
        # A discrete fault (e.g. a reversed readout): score each allowed value, no slope to follow.
        import itertools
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
            moved = _effect_vector(template, names, sol.x, fixed, prob.obs).profile(prob, base)
            if moved is None:
                break
            held_by, template = template, moved
            again = least_squares(fun, sol.x, lo, hi, scale, must_beat=must_beat())
            if again.cost >= sol.cost:
                template = held_by
                break
            gain, sol = 2 * (sol.cost - again.cost), again
            if gain < 1.0:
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
    profiled = _effect_vector(template, names, x, fixed, prob.obs).profiled() if 2 * best.cost < chi2_0 else {}
    n, k = len(best.fun), len(names) + _n_values(profiled)
    J = best.jac
    flags = []
    err, corr = _covariance(J, chi2_1, len(names))
    if proto.fit_choices:
        err = np.zeros(len(names))      # chosen among values, not estimated: no standard error
        if np.ptp(choice_chi2) < 1.0:   # the choices fit alike: the data cannot tell
            flags += [f"undetermined: {nm}" for nm in names]
    for i, nm in enumerate(names):
        if proto.fit_choices:
            break
        if not np.isfinite(err[i]) or err[i] > 0.25 * span[i] or np.linalg.norm(J[:, i]) == 0:
            flags.append(f"undetermined: {nm}")
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > 0.9:
                flags.append(f"correlated: {nm} ~ {names[j]} (r = {corr[i, j]:+.2f})")
    fr = FitResult(name=name, names=names, values={n_: float(v) for n_, v in zip(names, x)}, held=hold,
                   errors={n_: float(e) for n_, e in zip(names, err)},
                   corr=np.round(corr, 3).tolist(), chi2_0=chi2_0, chi2_1=chi2_1, n=n, k=k, flags=flags,
                   profiled=profiled)
    if search:
        fr.trials = proto.search_trials
    return fr.rescored()


def _n_values(profiled: dict) -> int:
    return int(sum(np.size(v) for v in profiled.values()))


def _held_result(prob: Problem, name: str, base, hold: dict) -> FitResult:
    """Every fitted parameter given: nothing to fit, the effect scored at the given values."""
    chi2_0 = prob.evaluate(list(base))["chi2"]
    ev = prob.evaluate(list(base) + [make_effect(name, {**load_library()[name]().null(), **hold})])
    return FitResult(name=name, names=(), values={}, errors={}, corr=[], chi2_0=chi2_0,
                     chi2_1=ev["chi2"], n=len(ev["r"]), k=0, held=dict(hold))


def full_effect(fr: FitResult):
    cls = load_library()[fr.name]
    vals = cls().null()
    vals.update(fr.held)
    vals.update(fr.values)
    vals.update(fr.profiled)
    return make_effect(fr.name, vals)


def chi2_without(prob: Problem, base, fits: list, j: int) -> float:
    """chi^2 of base + the effects of `fits` (FitResults) at their values, fits[j] left out."""
    return prob.evaluate(list(base) + [full_effect(f) for i, f in enumerate(fits) if i != j])["chi2"]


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
        scale += list(lsq_scale(full_effect(fr), prob.obs, names, lo_e, hi_e))
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    if not lo.size:
        return list(fits)
    x0 = np.clip([fr.values[n] for fr, names in zip(fits, slots) for n in names], lo, hi)
    templates = [full_effect(fr) for fr in fits]     # (their profiled values held: with_values)

    def effects_at(x):
        out, i = [], 0
        for fr, names, tpl in zip(fits, slots, templates):
            vals = {**reg[fr.name]().null(), **fr.held, **fr.values, **dict(zip(names, x[i:i + len(names)]))}
            i += len(names)
            out.append(tpl.with_values(vals, prob.obs))
        return out

    sol = least_squares(lambda x: prob.evaluate(list(base) + effects_at(x))["r"], x0, lo, hi,
                        np.array(scale))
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
            if not np.isfinite(err[a]) or err[a] > 0.25 * (hi[a] - lo[a]) or not np.any(sol.jac[:, a]):
                flags.append(f"undetermined: {label[a].split('.', 1)[1]}")
            flags += [f"correlated: {label[a]} ~ {label[b]} (r = {corr[a, b]:+.2f})"
                      for b in range(k) if b != a and abs(corr[a, b]) > 0.9 and (b >= sl.stop or b > a)]
        values = {**fr.values, **{nm: float(v) for nm, v in zip(names, sol.x[sl])}}
        errors = {**fr.errors, **{nm: float(e) for nm, e in zip(names, err[sl])}}
        out.append(dataclasses.replace(fr, values=values, errors=errors,
                                       corr=np.round(corr[sl, sl], 3).tolist(),
                                       chi2_1=chi2, n=n, flags=flags, profiled=at_best[j].profiled()))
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


def simulate_null(prob: Problem, base, rng) -> Problem:
    """A noise-only simulation: the base model's own prediction plus declared Gaussian noise."""
    ev = prob.evaluate(list(base))
    o = copy.copy(prob.obs)
    pr = ev["pred"]
    o.uv = pr["uv"] + rng.normal(size=pr["uv"].shape) * prob.sig_uv
    o.m2 = (pr["size"] + rng.normal(size=pr["size"].shape) * prob.noise.size_floor_px) ** 2
    o.flux = pr["flux"] * np.exp(rng.normal(size=pr["flux"].shape) * prob.noise.flux_floor)
    o.ptc_sd = np.where(np.isfinite(o.ptc_sd), pr["pixel_sd"] + rng.normal(size=o.ptc_sd.shape)
                        * prob._pixel_sd_sigma(o, pr["pixel_sd"]), np.nan)
    q = prob.with_obs(o)
    # Model-consistent logs: the estimator's error on the noise-free prediction is not noise.
    q.pos_offset = P.estimate(prob.obs, ev["fm"], pr["uv"], pr["motion"])["err"]
    return q


def candidates(model_names) -> list[str]:
    reg = load_library()
    return [n for n, c in sorted(reg.items()) if n not in model_names and c.fittable]


def rank(prob: Problem, base, n_null: int = 4, seed: int = 0, names=None, progress=None,
         label: str = "ranking", workers: int | None = None, along=()) -> list[FitResult]:
    """Fit every candidate effect on top of `base` and the chosen effects `along` (FitResults,
    refitted jointly with each candidate: fit_candidate); calibrate with noise-only runs (the
    fits of each stage at once in `workers` processes, default diagnose.parallel.workers()).
    progress: a factory progress(label, total) of progress bars (open_bar).

    Only candidates significant before calibration get the noise-only runs: calibration can
    only raise p (its factor is >= 1), so for the others p before it is a lower bound that is
    already not significant (FitResult.calibrated False; the tables print it as ">=")."""
    model = list(base) + [full_effect(f) for f in along]
    names = names or candidates([e.name for e in model])
    n_workers = parallel.workers() if workers is None else workers
    bar = open_bar(progress, f"{label} {len(names)} effects", len(names))
    res = parallel.fork_map(fit_candidate, [(prob, nm, base, tuple(along)) for nm in names],
                            n_workers, bar.step)
    bar.finish()
    for fr in res:
        calibrate(fr, [])
    need = [fr for fr in res if significant(fr)] if n_null > 0 else []
    if need:
        rng = np.random.default_rng(seed)
        sims = [simulate_null(prob, model, rng) for _ in range(n_null)]
        bar = open_bar(progress, f"{label} noise-only calibration of {len(need)}", len(need) * n_null)
        nulls = parallel.fork_map(fit_candidate, [(q, fr.name, base, tuple(along))
                                                  for q in sims for fr in need], n_workers, bar.step)
        bar.finish()
        for i, fr in enumerate(need):
            calibrate(fr, [float(nulls[s * len(need) + i].dchi2) for s in range(n_null)])
    res.sort(key=lambda f: -f.dbic)
    flag_confounded(res)
    return res


def p_text(p: float, calibrated: bool) -> str:
    """A ranking's p for the tables: ">= p" where it is a lower bound (no noise-only runs)."""
    return f"{p:.3g}" if calibrated else f">= {p:.3g}"


def calibrate(fr: FitResult, null_dchi2: list) -> None:
    """fr.p_cal from its chi^2 reduction against what pure-noise refits of the same effect
    reduce chi^2 by (null_dchi2; none: factor 1, and p_cal is a lower bound)."""
    fr.null_dchi2, fr.calibrated = list(null_dchi2), bool(null_dchi2)
    # Calibration factor: how much a pure-noise refit reduces chi^2 compared with chi^2_k.
    c = max(1.0, float(np.mean(null_dchi2)) / fr.k) if null_dchi2 else 1.0
    s2 = max(fr.chi2_1 / max(fr.n - fr.k, 1), 1.0)
    fr.p_cal = min(1.0, fr.trials * chi2_sf(max(fr.dchi2, 0.0) / (c * s2), fr.k))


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


SIGNIFICANT_P = 1e-6
# Below this chi^2/dof the model matches the data within the declared noise (the verdict's
# "consistent" level); forward selection stops there instead of fitting noise.
CONSISTENT_CHI2_DOF = 2.0
MIN_DBIC = 10.0


def significant(fr: FitResult) -> bool:
    return fr.p_cal < SIGNIFICANT_P and fr.dbic > MIN_DBIC and fr.dchi2 > 0.05 * fr.chi2_0


# On data the model already fits within the declared noise, an effect must also matter: at least
# one fitted parameter at this share of its realistic default magnitude (a lens k1 of -0.0006
# against -0.05 is statistics, not a lens).
PRACTICAL_SHARE = 0.1


def practically_significant(fr: FitResult) -> bool:
    defaults = {p.name: p.default for p in load_library()[fr.name].params}
    return any(abs(v) >= PRACTICAL_SHARE * abs(defaults[k])
               for k, v in fr.values.items() if defaults.get(k, 0.0) != 0.0)


def worth_adding(fr: FitResult) -> bool:
    """Significant, and where the model was already consistent with the noise, large enough."""
    consistent = fr.chi2_0 / max(fr.n, 1) < CONSISTENT_CHI2_DOF
    return significant(fr) and (not consistent or practically_significant(fr))


# Forward selection cannot undo its first step: first choices whose dBIC is within this share
# of the best one's (at most MAX_FIRST_CHOICES) are each followed to the end, and the path with
# the best final BIC is kept. (Flicker beside a longer exposure: fitted first and alone, the
# flicker takes a 1 %-duty form that mimics the exposure's time shift; after the exposure it
# is found at its true frequency.)
FIRST_CHOICE_SHARE = 0.9
MAX_FIRST_CHOICES = 3


def select(prob: Problem, base, max_effects: int = 3, n_null: int = 4, names=None,
           progress=None) -> dict:
    """Forward selection: add the best significant effect, refit the chosen ones jointly,
    re-rank the rest jointly with them, until none is significant; from each near-tied first
    choice (FIRST_CHOICE_SHARE), keeping the path whose final model has the lowest BIC
    ("alternatives": the other paths' effects and BIC).
    names: the candidates (default: every fittable library effect not in base); progress: as
    for rank."""
    first = rank(prob, base, n_null=n_null, names=names, progress=progress)
    starts = [f for f in first[:MAX_FIRST_CHOICES]
              if worth_adding(f) and f.dbic >= FIRST_CHOICE_SHARE * first[0].dbic] or first[:1] or [None]
    paths = [_forward(prob, base, first, start, max_effects, n_null, progress) for start in starts]
    scored = [(path_bic(prob, base, chosen), chosen) for chosen in paths]
    bic, chosen = min(scored, key=lambda sc: sc[0])
    final = list(base) + [full_effect(f) for f in chosen]
    others = [{"effects": [f.name for f in c], "bic": b} for b, c in scored if c is not chosen]
    return {"ranking": first, "chosen": chosen, "final_effects": final, "alternatives": others}


def path_bic(prob: Problem, base, chosen) -> float:
    """BIC of base + chosen (scale-free, as FitResult.dbic): n ln(chi2 / n) + k ln n, k the
    fitted values, plus each searched effect's look-elsewhere 2 ln(trials)."""
    ev = prob.evaluate(list(base) + [full_effect(f) for f in chosen])
    n = len(ev["r"])
    k = sum(len(f.names) + _n_values(f.profiled) for f in chosen)
    return float(n * np.log(max(ev["chi2"], 1e-12) / n) + k * np.log(n)
                 + sum(2.0 * np.log(f.trials) for f in chosen))


def _forward(prob: Problem, base, first: list, start, max_effects: int, n_null: int, progress) -> list:
    """The effects forward selection chooses when its first step is `start` (a FitResult of
    the first ranking `first`, or None: nothing worth adding)."""
    chosen, table = [], ([start] if start is not None else []) + [f for f in first if f is not start]
    for _ in range(max_effects):
        if not table or not worth_adding(table[0]):
            break
        best = table[0]
        # The chosen effects at the joint fit with this one that scored it (fit_candidate's),
        # each effect's chi2_0 there (the others at their joint values).
        if chosen:      # (best itself, not its joint[-1]: it carries the ranking's calibration)
            joint = best.joint[:-1] + [best]
            chosen = [dataclasses.replace(fr, chi2_0=chi2_without(prob, base, joint, j), joint=[]).rescored()
                      for j, fr in enumerate(joint)]
        else:
            chosen = [best]
        rest = [f.name for f in table[1:]]
        table = rank(prob, base, n_null=max(1, n_null // 2), names=rest, progress=progress,
                     label=f"re-ranking after {best.name}:", along=chosen) if rest else []
        if table and table[0].chi2_0 / max(table[0].n, 1) < CONSISTENT_CHI2_DOF:
            break   # what is left is at the declared noise level: nothing more to explain
    return chosen


# Conditions and residual structure live in diagnose.structure (what no library effect explains).
from .structure import CONTEXT, context, structure  # noqa: E402,F401
