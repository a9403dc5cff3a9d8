"""Small numerical tools (no scipy in the project's dependencies): bounded Levenberg-Marquardt
with a forward-difference Jacobian, and the chi-square survival function."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from effects.threads import worker_threads


@dataclass
class LSQ:
    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray
    cost: float  # 0.5 * sum(fun^2), as scipy


def jacobian_threads(ctx=None) -> int:
    """Threads for the forward-difference Jacobian's columns (effects.threads.worker_threads:
    $V2V_THREADS, default 2); 1 for a ctx (a Problem) whose evaluations may not run at once (its
    THREAD_SAFE not true). Each column is its own evaluation at its own point: the same bytes as
    one after the other (tests/test_jacobian_threads.py)."""
    n = worker_threads()
    return n if ctx is None or getattr(ctx, "THREAD_SAFE", False) else 1


def jacobian(fun, x, f0, step, hi=None, threads: int = 1):
    """(f0.size, x.size) forward differences of fun at x (f0 = fun(x)); a step that would pass
    hi is taken backwards. threads > 1: the columns' evaluations in that many threads, the
    columns in order (what one raises is raised here)."""
    J = np.empty((f0.size, x.size))
    points, steps = [], []
    for i in range(x.size):
        xi = x.copy()
        h = step[i] if hi is None or x[i] + step[i] <= hi[i] else -step[i]
        xi[i] += h
        points.append(xi)
        steps.append(h)
    if threads > 1 and x.size > 1:
        with ThreadPoolExecutor(min(threads, x.size)) as pool:
            values = list(pool.map(fun, points))
    else:
        values = map(fun, points)
    for i, (fi, h) in enumerate(zip(values, steps)):
        J[:, i] = (fi - f0) / h
    return J


def least_squares(
    fun,
    x0,
    lo,
    hi,
    scale,
    max_iter: int = 25,
    chi2_tol: float = 1e-3,
    must_beat: float | None = None,
    jac=None,
    damped_step=None,
    threads: int = 1,
) -> LSQ:
    """Minimise 0.5 |fun(x)|^2 for lo <= x <= hi; `scale` is a typical parameter size (steps).
    fun returns whitened residuals (each divided by its sigma), so |fun|^2 is a chi^2: a step
    that lowers it by less than chi2_tol ends the fit (a parameter then moves by ~0.03 sigma at
    most, and a wandering fit on noise stops instead of creeping on for tens of evaluations).
    must_beat: a chi^2 the caller discards any result above (e.g. leaving the effect out): a
    fit still above it by more than twice what its last step gained times the steps left
    stops there (a search start far from any minimum below it crawls for tens of steps).
    A structured Jacobian (diagnose.nuisance_jacobian): jac(x, f, step, hi) returns it, and
    damped_step(J, f, lam, prepared) the step dx minimising |f + J dx|^2 + lam sum_j w_j dx_j^2,
    w_j = |J e_j|^2 (1 for a zero column); damped_step(J, f, None) what the trials at one J
    share (passed back as prepared). Default: the dense forward difference (its columns in
    `threads` threads, jacobian), normal equations."""
    x = np.clip(np.asarray(x0, float), lo, hi)
    f = fun(x)
    step = np.maximum(np.abs(scale) * 1e-3, 1e-12)
    lam = 1e-3
    dense = jac is None
    if dense:
        jac = lambda x, f, step, hi: jacobian(fun, x, f, step, hi, threads)  # noqa: E731
        damped_step = _dense_damped_step
    J = jac(x, f, step, hi)
    for it in range(max_iter):
        prepared = damped_step(J, f, None)
        improved = tried = False
        for _ in range(8):
            try:
                dx = damped_step(J, f, lam, prepared)
                if dense:
                    dx = _held_at_bounds(dx, x, lo, hi, lam, prepared)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            if not np.isfinite(dx).all():
                # a residual the model cannot give near x (e.g. a lamp a trial puts behind
                # the camera is NaN): no step to take from this Jacobian
                lam *= 10
                continue
            xn = np.clip(x + dx, lo, hi)
            tol = max(chi2_tol, 1e-9 * (f @ f))
            inside = bool(np.all((x + dx >= lo) & (x + dx <= hi)))
            if dense and tried and inside and _predicted_gain(dx, prepared) < tol:
                # a step from this Jacobian failed and the linear model gives this smaller one
                # (not clipped) less than chi2_tol: after it the fit would stop (small, below),
                # and a larger lam only shrinks it (issue 28: a fit at its optimum tried all 8
                # of its ever smaller steps, each an evaluation)
                break
            tried = True
            fn = fun(xn)
            if fn @ fn < f @ f:
                gain = f @ f - fn @ fn
                small = gain < tol
                x, f = xn, fn
                lam = max(lam / 5, 1e-9)
                improved = True
                break
            lam *= 10
        if not improved:
            break
        if small or (must_beat is not None and f @ f - must_beat > 2 * gain * (max_iter - it - 1)):
            # (after a step that gained < chi2_tol the parameters moved by ~0.03 sigma at most:
            # the Jacobian from before it serves the covariance, and saves one per fit)
            break
        J = jac(x, f, step, hi)
    return LSQ(x=x, fun=f, jac=J, cost=0.5 * float(f @ f))


def _dense_damped_step(J, f, lam, prepared=None):
    """damped_step on a dense J (least_squares): lam None prepares (J^T f, J^T J, its
    diagonal with zeros as 1) for the trials at one Jacobian."""
    if lam is None:
        A = J.T @ J
        d = np.diag(A).copy()
        d[d == 0] = 1.0
        return J.T @ f, A, d
    g, A, d = prepared
    return -np.linalg.solve(A + lam * np.diag(d), g)


def _predicted_gain(dx, prepared) -> float:
    """The chi^2 a step dx removes on the dense Jacobian's linear model, |f|^2 - |f + J dx|^2
    (prepared: _dense_damped_step's J^T f, J^T J)."""
    g, A, _ = prepared
    return float(-(2.0 * g @ dx + dx @ A @ dx))


def _held_at_bounds(dx, x, lo, hi, lam, prepared):
    """The dense damped step with the parameters at a bound that the descent direction (-J^T f)
    pushes outward held there (dx = 0 for them, the others solved without them): clipped
    afterwards, the full step would keep only the part of the others' moves that went with
    theirs, and a fit along a bound (a speedometer's scale at +0.2, its bias free) crept on for
    every iteration it had (issue 28: 100 evaluations at 960 frames). Unchanged where no
    parameter is at a bound it is pushed against."""
    g, A, d = prepared
    out = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
    if not out.any():
        return dx
    free = np.flatnonzero(~out)
    held = np.zeros_like(dx)
    if free.size:
        held[free] = -np.linalg.solve(A[np.ix_(free, free)] + lam * np.diag(d[free]), g[free])
    return held


def _gammainc_upper_reg(a: float, x: float) -> float:
    """Q(a, x) = Gamma(a, x) / Gamma(a)."""
    if x <= 0:
        return 1.0
    if x < a + 1:  # series for P
        term = s = 1.0 / a
        n = a
        for _ in range(1000):
            n += 1
            term *= x / n
            s += term
            if abs(term) < abs(s) * 1e-15:
                break
        return max(0.0, 1.0 - s * math.exp(-x + a * math.log(x) - math.lgamma(a)))
    # continued fraction for Q (Lentz)
    b = x + 1 - a
    c = 1e300
    d = 1 / b
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2
        d = an * d + b
        d = 1e-300 if abs(d) < 1e-300 else d
        c = b + an / c
        c = 1e-300 if abs(c) < 1e-300 else c
        d = 1 / d
        de = d * c
        h *= de
        if abs(de - 1) < 1e-15:
            break
    return math.exp(-x + a * math.log(x) - math.lgamma(a)) * h


def chi2_sf(x: float, k: int) -> float:
    return _gammainc_upper_reg(k / 2.0, x / 2.0)
