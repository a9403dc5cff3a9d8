"""Threads inside one diagnose worker process: one setting for every place that runs
independent numpy work side by side (the least squares' Jacobian columns, diagnose._numeric;
the flicker search's stages, effects.periodic_search).

Their time is in numpy's array steps, which release the interpreter lock, so a second thread
uses the core a worker process would leave idle (issue 28). Each piece computes its own
numbers: the results are the same bytes with any count (tests/test_jacobian_threads.py,
tests/test_flicker_search_cost.py). Environment variable V2V_THREADS (default 2; 1: one after
the other). Here, below diagnose, so that effects/ and diagnose/ read the same setting.
"""

from __future__ import annotations

import os

THREADS_ENV = "V2V_THREADS"
THREADS_DEFAULT = 2


def worker_threads() -> int:
    """The thread count from V2V_THREADS (default THREADS_DEFAULT). A value that is not a whole
    number >= 1 raises ValueError naming the variable."""
    raw = os.environ.get(THREADS_ENV, "").strip()
    if not raw:
        return THREADS_DEFAULT
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(
            f"{THREADS_ENV} = {raw!r}: expected a whole number >= 1 (threads inside one diagnose "
            "worker: the Jacobian's columns, the flicker search's stages; 1 = one after the other)"
        )
    return n
