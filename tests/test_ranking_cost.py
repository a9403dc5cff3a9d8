"""The ranking's cost per frame (issue 28): the least squares holds a parameter its step presses
against a bound (a fit along a bound converges instead of creeping for every iteration it has),
and diagnose runs its BLAS products in one thread. Expected values in closed form here."""

import ctypes

import numpy as np
import pytest

from diagnose import parallel
from diagnose._numeric import least_squares


SIGMA = 0.01


def _along_a_bound():
    """A linear fit of two strongly correlated parameters (a speedometer's bias and scale on two
    speeds) whose unconstrained optimum lies beyond x[1]'s upper bound."""
    v = np.repeat([10.0, 30.0], 50)
    rng = np.random.default_rng(3)
    y = 0.4 + 0.35 * v + SIGMA * rng.normal(size=v.size)
    A = np.stack([np.ones_like(v), v], 1)
    return A, y, np.array([-5.0, -0.2]), np.array([5.0, 0.2])


def test_a_fit_along_a_bound_reaches_the_constrained_optimum_in_few_evaluations():
    A, y, lo, hi = _along_a_bound()
    calls = []

    def fun(x):
        calls.append(1)
        return (A @ x - y) / SIGMA  # (whitened, as diagnose's residuals)

    sol = least_squares(fun, np.zeros(2), lo, hi, np.array([0.005, 0.0002]))
    # closed form: x[1] at its bound 0.2, x[0] the mean of y - 0.2 v (the 1-parameter optimum)
    v = A[:, 1]
    assert sol.x[1] == 0.2
    # (within 0.1 of its sigma, SIGMA / sqrt(100): the fit stops once a step gains < 1e-3)
    assert abs(sol.x[0] - np.mean(y - 0.2 * v)) < 0.1 * SIGMA / np.sqrt(v.size)
    assert len(calls) <= 15  # (clipping the free step crept on: 25 iterations, ~100 calls)


def test_a_fit_inside_its_bounds_is_the_unconstrained_least_squares():
    A, y, lo, hi = _along_a_bound()
    hi = np.array([5.0, 1.0])
    sol = least_squares(
        lambda x: (A @ x - y) / SIGMA, np.zeros(2), lo, hi, np.array([0.005, 0.0002])
    )
    exact = np.linalg.lstsq(A, y, rcond=None)[0]
    assert np.allclose(sol.x, exact, rtol=0, atol=0.1 * SIGMA / np.sqrt(y.size))


def test_one_blas_thread_sets_the_loaded_openblas():
    libs = parallel._loaded_blas_libraries()
    if not libs:  # (numpy built on another BLAS: nothing to set, said so)
        assert parallel.one_blas_thread() is False
        return
    assert parallel.one_blas_thread() is True
    lib = ctypes.CDLL(libs[0])
    getter = next(
        getattr(lib, n.replace("set", "get"))
        for n in parallel._BLAS_SETTERS
        if hasattr(lib, n.replace("set", "get"))
    )
    assert getter() == parallel.BLAS_THREADS


def _flickering_imager(n=40, seed=5):
    """A LampImager under a 200 Hz, 30 % PWM for n frames of two moving lamps (radii 1.5-6 px),
    rows read 20 us apart (frames without obs: the row timing given directly)."""
    from diagnose.frame_model import FrameModel
    from diagnose.lamp_image import LampImager
    from scenes.emission import lit_window

    rng = np.random.default_rng(seed)
    fm = FrameModel(None, *(np.zeros(n) for _ in range(8)))
    fm.t_claim_s = np.arange(n) * 0.03
    fm.exposure_s = np.full(n, 1e-3)
    fm.row_start = lambda v: 2e-5 * np.asarray(v)
    fm.lit_window = lambda t, e: lit_window(t, e, 200.0, 0.3, 0.1)
    r = rng.uniform(1.5, 6.0, (n, 2))
    motion = tuple(rng.normal(0, s, (n, 2)) for s in (300.0, 300.0, 20.0)) + (
        np.full((n, 2), 2e-5),
    )
    v = rng.uniform(30, 200, (n, 2))
    lo, hi = v - 1.5 * r - 1.0, v + 1.5 * r + 1.0
    return LampImager(None, fm, r, motion, v_lo=lo, v_hi=hi), lo, hi


def test_dv_at_direct_rows_are_the_general_lookup_bit_for_bit():
    import pytest

    imager, lo, hi = _flickering_imager()
    assert imager._flat is not None
    general = _flickering_imager()[0]
    general._flat = None  # (the general path: _rows' checks and lookup)
    for f in np.linspace(0.0, 1.0, 9):
        v = lo + f * (hi - lo)
        assert np.array_equal(imager.dv_at(v), general.dv_at(v))
    with pytest.raises(ValueError, match="outside the"):
        imager.dv_at(hi + 3.0)
    # a NaN lamp takes the general path: NaN there, the others as before
    v = (lo + hi) / 2
    v[3, 1] = np.nan
    out, ref = imager.dv_at(v), general.dv_at(v)
    assert np.isnan(out[3, 1]) and np.array_equal(np.isnan(ref), np.isnan(out))
    assert np.array_equal(out[~np.isnan(out)], ref[~np.isnan(ref)])


def _square(x, extra=0):
    return x * x + extra


def test_later_tasks_start_from_what_the_first_ones_return():
    """parallel.fork_map_then: each first result names the later tasks it needs (their extra
    arguments too); forked workers and one process give the same values, every later task
    asked for exactly once (written out here: squares, then x^2 + 10 x for the odd ones)."""
    tasks = [(_square, (x,)) for x in range(7)]
    later = [(_square, (x,)) for x in range(7)]

    def follow(i, r):
        assert r == i * i
        return [(i, (10 * i,))] if i % 2 else []

    for workers in (1, 2):
        first, then = parallel.fork_map_then(tasks, later, follow, workers)
        assert first == [x * x for x in range(7)]
        assert then == {i: i * i + 10 * i for i in (1, 3, 5)}


def test_a_failing_later_task_raises():
    tasks = [(_square, (2,)), (_square, (3,))]
    later = [(_square, ("not a number",))]
    with pytest.raises(TypeError):
        parallel.fork_map_then(tasks, later, lambda i, r: [(0, ())] if i == 1 else [], 2)
