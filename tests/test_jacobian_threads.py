"""The least squares' Jacobian columns in threads (diagnose._numeric.jacobian, issue 28): on a
real small render, the columns and a whole candidate fit are the same bytes with 1 and 2
threads; the columns are the forward differences written here; a Problem that changes its
measurements in place (diagnose.reference_free) is fitted one evaluation at a time."""

import numpy as np
import pytest

from _datasets import reference

pytestmark = pytest.mark.slow


def _problem():
    from diagnose.data import load
    from diagnose.problem import Problem

    return Problem(load(reference()))  # (a new one: no kept results shared between runs)


def test_columns_in_threads_are_the_forward_differences_bit_for_bit():
    from diagnose._numeric import jacobian
    from diagnose.fit import make_effect

    prob = _problem()

    def fun(x):  # (a clock offset, s, and the principal point's offsets, px)
        eff = [
            make_effect("clock_offset", {"offset_s": x[0]}),
            make_effect("principal_point", {"offset_u_px": x[1], "offset_v_px": x[2]}),
        ]
        return prob.evaluate(eff)["r"]

    x = np.array([0.004, 0.5, 0.0])
    step = np.array([1e-5, 1e-2, 1e-2])
    hi = np.array([np.inf, 0.505, np.inf])  # (the 2nd column's step taken backwards)
    f0 = fun(x)
    # written here: J[:, i] = (fun(x + h_i e_i) - f0) / h_i, h_i = -step where x + step > hi
    expected = np.empty((f0.size, 3))
    for i, h in enumerate([1e-5, -1e-2, 1e-2]):
        xi = x.copy()
        xi[i] += h
        expected[:, i] = (fun(xi) - f0) / h
    one = jacobian(fun, x, f0, step, hi, threads=1)
    two = jacobian(fun, x, f0, step, hi, threads=2)
    assert one.tobytes() == expected.tobytes() and two.tobytes() == expected.tobytes()
    assert (np.abs(expected).max(axis=0) > 0).all()  # (each parameter moves the residuals)


def test_a_fit_is_the_same_bytes_with_one_and_two_threads(monkeypatch):
    from diagnose.fit import fit_effect

    got = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("V2V_THREADS", threads)
        for name in ("principal_point", "led_pwm"):  # (led_pwm: searched, 4 columns)
            fr = fit_effect(_problem(), name)
            got[threads, name] = (fr.values, fr.errors, fr.chi2_0, fr.chi2_1, fr.corr)
    for name in ("principal_point", "led_pwm"):
        assert repr(got["1", name]) == repr(got["2", name])
    assert got["1", "principal_point"][3] < got["1", "principal_point"][2]  # (a fit that moved)


def test_thread_count_from_the_environment(monkeypatch):
    from diagnose._numeric import jacobian_threads
    from diagnose.problem import Problem
    from diagnose.reference_free import Problem as ReferenceFreeProblem

    monkeypatch.delenv("V2V_THREADS", raising=False)
    assert jacobian_threads() == 2
    monkeypatch.setenv("V2V_THREADS", "1")
    assert jacobian_threads() == 1
    for bad in ("0", "two", "-3"):
        monkeypatch.setenv("V2V_THREADS", bad)
        with pytest.raises(ValueError, match="V2V_THREADS"):
            jacobian_threads()
    monkeypatch.setenv("V2V_THREADS", "2")
    assert Problem.THREAD_SAFE and not ReferenceFreeProblem.THREAD_SAFE
    assert jacobian_threads(_problem()) == 2
    # (reference_free's evaluate applies the trajectories to obs in place: one at a time)
    assert jacobian_threads(ReferenceFreeProblem.__new__(ReferenceFreeProblem)) == 1


def test_the_flicker_search_reads_the_same_setting(monkeypatch):
    """One setting for the threads inside a worker (effects.threads): the search's stages run
    in the caller's thread with V2V_THREADS=1, beside it with 2."""
    import threading

    from effects.periodic_search import in_threads

    calls = [(threading.get_ident, ()), (threading.get_ident, ())]
    monkeypatch.setenv("V2V_THREADS", "1")
    assert in_threads(calls) == [threading.get_ident()] * 2
    monkeypatch.setenv("V2V_THREADS", "2")
    assert threading.get_ident() not in in_threads(calls)


def test_a_bad_thread_count_is_one_line_before_any_work(tmp_path):
    """`v2v diagnose` with $V2V_THREADS not a whole number: one line naming the variable, exit 2,
    before reading anything (the dataset does not exist), not a forked worker's traceback."""
    import os
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", "diagnose", "--dataset", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "V2V_THREADS": "two"},
    )
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().startswith(
        "v2v diagnose: error: V2V_THREADS = 'two': expected a whole number >= 1"
    ), p.stderr
