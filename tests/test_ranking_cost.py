"""The ranking's cost per frame (issue 28): the least squares holds a parameter its step presses
against a bound (a fit along a bound converges instead of creeping for every iteration it has),
and diagnose runs its BLAS products in one thread. Expected values in closed form here."""

import ctypes

import numpy as np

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
