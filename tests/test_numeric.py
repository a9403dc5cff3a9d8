"""diagnose._numeric.least_squares against closed forms: the linear least-squares solution, the
Rosenbrock valley's minimum, and what must_beat may and may not cut short."""

import numpy as np

from diagnose._numeric import least_squares


def _counted(fun):
    calls = []

    def f(x):
        calls.append(1)
        return fun(x)

    return f, calls


def test_a_linear_problem_ends_at_the_normal_equations_solution():
    rng = np.random.default_rng(3)
    A, b = rng.normal(size=(30, 3)), rng.normal(size=30)
    sol = least_squares(
        lambda x: A @ x - b, np.zeros(3), np.full(3, -10.0), np.full(3, 10.0), np.ones(3)
    )
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    np.testing.assert_allclose(sol.x, ref, atol=1e-4)
    # the Jacobian it returns is the problem's (for the covariance), even after a final small step
    np.testing.assert_allclose(sol.jac, A, atol=1e-6)


def _rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


LO, HI, SCALE, X0 = np.full(2, -5.0), np.full(2, 5.0), np.ones(2), np.array([-1.2, 1.0])


def test_the_rosenbrock_valley_is_followed_to_its_minimum():
    sol = least_squares(_rosenbrock, X0, LO, HI, SCALE, max_iter=200)
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=2e-2)


def test_must_beat_stops_a_start_that_cannot_reach_it_and_no_other():
    free, n_free = _counted(_rosenbrock)
    ref = least_squares(free, X0, LO, HI, SCALE)
    # A bar it can always beat changes nothing, step for step.
    easy, n_easy = _counted(_rosenbrock)
    same = least_squares(easy, X0, LO, HI, SCALE, must_beat=1e9)
    assert np.array_equal(same.x, ref.x) and len(n_easy) == len(n_free)
    # A bar below any chi^2 this problem has (chi^2 >= 0, as a caller's better start could be):
    # the crawl along the valley stops early, on the same path, not past where the free fit got.
    hard, n_hard = _counted(_rosenbrock)
    cut = least_squares(hard, X0, LO, HI, SCALE, must_beat=-50.0)
    assert len(n_hard) < len(n_free) / 2, (len(n_hard), len(n_free))
    assert cut.cost >= ref.cost and cut.cost < 0.5 * float(_rosenbrock(X0) @ _rosenbrock(X0))
