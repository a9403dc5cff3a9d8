"""Worker processes for diagnose: forked, so each inherits the problem, its noise-only
simulations and the effect registry (user effects too) and only results travel back (pickled).
Every task is deterministic, so any number of workers gives the same bytes. Where fork is not
available (not Linux), everything runs in this process.

A task may read EXR files (a model's pixel format re-measures the frames, diagnose.data.
remeasure): frames.exr stops OpenEXR's thread pool just before a fork and restarts it after,
so a forked child reads on its own thread.

On a Dask cluster (on_cluster(address), `v2v diagnose --scheduler`, the engine the render path
uses) fork_map's tasks go to its workers instead: each distinct argument object (the problem,
its noise-only simulations) is sent once (scattered) and shared by the tasks that use it; the
results come back in order, the same bytes as a local run.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import platform
import queue

# The C allocator's thresholds while diagnose runs (glibc mallopt): arrays below MMAP_BELOW_BYTES
# come from the heap, and freed heap memory is kept up to TRIM_ABOVE_BYTES. By default glibc maps
# each array over 128 KiB-32 MiB afresh and unmaps it when freed, so the next evaluation's
# temporaries (a few hundred KiB to MiB each at 960 frames) fault their pages in again: measured
# 2026-12-25, _sublines at 960 frames 20 ms with fresh pages, 1.9 ms in reused ones (issue 28).
# Only where memory goes, not what is computed: the same bytes.
MMAP_BELOW_BYTES = 64 << 20
TRIM_ABOVE_BYTES = 256 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory() -> bool:
    """Set the allocator's thresholds (MMAP_BELOW_BYTES, TRIM_ABOVE_BYTES) for this process and
    the workers it forks; True where set (glibc), False elsewhere (nothing changed)."""
    if platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_BELOW_BYTES)
        ok &= libc.mallopt(_M_TRIM_THRESHOLD, TRIM_ABOVE_BYTES)
    except (OSError, AttributeError):
        return False
    return bool(ok)


# The BLAS library's threads while diagnose runs (one_blas_thread): diagnose already spreads its
# work over processes (workers()) and the Jacobian's columns over threads; OpenBLAS's own threads
# on top (one per core by default) split products as small as one chi^2 (r @ r, ~28 000 numbers
# at 960 frames) and spin for each other: measured 2026-12-25 at 960 frames on the shared 2-core
# machine, r @ r 14 ms with its threads against 0.01 ms with one, one evaluation 92 -> 33 ms
# (issue 28). One thread also makes a sum's order, hence its last bits, the same on any machine.
BLAS_THREADS = 1
# The thread-count setters of the OpenBLAS builds numpy ships or links (numpy's own wheel:
# scipy_openblas64_), tried in order.
_BLAS_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)


def _loaded_blas_libraries() -> list[str]:
    """Paths of the OpenBLAS libraries loaded in this process (Linux: /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:
        return []
    return sorted(p for p in paths if p.startswith("/"))


def one_blas_thread() -> bool:
    """Set the loaded OpenBLAS to BLAS_THREADS threads for this process and the workers it forks
    (they inherit it); True where a library was set, False where none was found (nothing
    changed: e.g. another BLAS, or not Linux)."""
    import numpy  # noqa: F401 (loads the BLAS library numpy links)

    done = False
    for path in _loaded_blas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(ctypes.c_int(BLAS_THREADS))
                done = True
                break
    return done


# What the forked workers run: set just before the fork, read by index in the child.
_TASKS: list = []


class WorkersError(ValueError):
    """$V2V_DIAGNOSE_WORKERS is not a whole number >= 1."""


def workers() -> int:
    """Worker processes: $V2V_DIAGNOSE_WORKERS, else one per core (WorkersError if bad)."""
    env = os.environ.get("V2V_DIAGNOSE_WORKERS", "").strip()
    if not env:
        return os.cpu_count() or 1
    if not env.isdigit() or int(env) < 1:
        raise WorkersError(f"V2V_DIAGNOSE_WORKERS={env!r}: expected a whole number >= 1")
    return int(env)


def _can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()


def _run(i: int):
    fn, args = _TASKS[i]
    return fn(*args)


# The Dask scheduler fork_map sends its tasks to (on_cluster), None: local processes.
_SCHEDULER: str | None = None


@contextlib.contextmanager
def on_cluster(scheduler: str | None):
    """fork_map's tasks on the Dask cluster at `scheduler` (an address, e.g.
    tcp://host:8786) while the block runs; None: local processes as before."""
    global _SCHEDULER
    before, _SCHEDULER = _SCHEDULER, scheduler
    try:
        yield
    finally:
        _SCHEDULER = before


# Arguments sent by value in each task, not scattered once: small and immutable.
_PLAIN = (str, int, float, bool, type(None))


def dask_map(fn, tasks: list, scheduler: str, on_done) -> list:
    """[fn(*args) for fn, args in tasks] on the Dask cluster at `scheduler`, in order; every
    distinct non-plain argument (by identity) scattered to the workers once."""
    from dask.distributed import Client

    with Client(scheduler, set_as_default=False) as client:
        shared = {}
        for _, args in tasks:
            for a in args:
                if not isinstance(a, _PLAIN) and id(a) not in shared:
                    shared[id(a)] = a
        keys = list(shared)
        futures_of = dict(zip(keys, client.scatter([shared[k] for k in keys], hash=False)))
        futures = [
            client.submit(
                fn,
                *[a if isinstance(a, _PLAIN) else futures_of[id(a)] for a in args],
                pure=False,
            )
            for fn, args in tasks
        ]
        out = []
        for f in futures:  # (in order: a progress step per result as they arrive in order)
            out.append(f.result())
            on_done()
        return out


def fork_map(fn, arg_tuples, n_workers: int, on_done=None) -> list:
    """[fn(*args) for args in arg_tuples], in order, in up to n_workers forked processes (on
    the Dask cluster of on_cluster where one is set); on_done() after each result (a progress
    bar's step)."""
    global _TASKS
    done = on_done or (lambda: None)
    tasks = [(fn, tuple(a)) for a in arg_tuples]
    if _SCHEDULER is not None and tasks:
        return dask_map(fn, tasks, _SCHEDULER, done)
    if n_workers <= 1 or len(tasks) < 2 or not _can_fork():
        out = []
        for f, a in tasks:
            out.append(f(*a))
            done()
        return out
    _TASKS = tasks
    try:
        with multiprocessing.get_context("fork").Pool(min(n_workers, len(tasks))) as pool:
            out = []
            for r in pool.imap(_run, range(len(tasks))):
                out.append(r)
                done()
            return out
    finally:
        _TASKS = []


def fork_map_then(tasks, later, follow, n_workers: int, on_done=None) -> tuple[list, dict]:
    """([fn(*args) for fn, args in tasks], {j: result}) where each first result, as it arrives,
    names the later tasks it needs: follow(i, result) -> [(j, extra)], later[j] = (fn, args)
    run as fn(*args, *extra) (extra: small picklable values, e.g. a FitResult). The later tasks
    go to the same forked processes as soon as what they follow is in, so a worker that has
    finished its share of the first tasks takes them up instead of idling beside a long one
    (issue 28: the flicker candidate's fit, 15 s at 960 frames, beside 14 others' 4 s and
    their noise-only runs). follow runs in this process, in the order the results arrive;
    every value is the one fork_map would give (each task's own numbers). On one worker or a
    Dask cluster: the first tasks, then the later ones in the first tasks' order."""
    global _TASKS
    done = on_done or (lambda: None)
    tasks, later = [(f, tuple(a)) for f, a in tasks], [(f, tuple(a)) for f, a in later]
    if _SCHEDULER is not None or n_workers <= 1 or len(tasks) < 2 or not _can_fork():
        first = _in_turn(tasks, done)
        asked = [jx for i, r in enumerate(first) for jx in follow(i, r)]
        got = _in_turn([(later[j][0], later[j][1] + tuple(extra)) for j, extra in asked], done)
        return first, {j: r for (j, _), r in zip(asked, got)}
    _TASKS = tasks + later
    arrived: queue.Queue = queue.Queue()
    try:
        with multiprocessing.get_context("fork").Pool(min(n_workers, len(_TASKS))) as pool:

            def submit(key, index, extra=()):
                pool.apply_async(
                    _run_with,
                    (index, tuple(extra)),
                    callback=lambda r: arrived.put((key, r, None)),
                    error_callback=lambda e: arrived.put((key, None, e)),
                )

            for i in range(len(tasks)):
                submit(("first", i), i)
            first, then, waiting = [None] * len(tasks), {}, len(tasks)
            while waiting:
                (kind, i), r, err = arrived.get()
                waiting -= 1
                if err is not None:
                    raise err
                done()
                if kind == "later":
                    then[i] = r
                    continue
                first[i] = r
                for j, extra in follow(i, r):
                    submit(("later", j), len(tasks) + j, extra)
                    waiting += 1
            return first, then
    finally:
        _TASKS = []


def _in_turn(tasks: list, done) -> list:
    """[fn(*args) for fn, args in tasks]: on the Dask cluster of on_cluster where one is set,
    else one after the other here."""
    if _SCHEDULER is not None and tasks:
        return dask_map(None, tasks, _SCHEDULER, done)
    out = []
    for f, a in tasks:
        out.append(f(*a))
        done()
    return out


def _run_with(i: int, extra: tuple):
    fn, args = _TASKS[i]
    return fn(*args, *extra)


class Background:
    """Independent tasks [(fn, args)] in forked processes (up to workers(), one per task) while
    this one goes on; result() waits for them and returns their results in order (raising what
    one raised); as a context manager, leaving early stops them. Runs them at once, here, where
    fork is not available or workers() is 1."""

    def __init__(self, tasks):
        global _TASKS
        tasks = [(fn, tuple(args)) for fn, args in tasks]
        self._pool = None
        if not tasks or workers() <= 1 or not _can_fork():
            self._value = [fn(*args) for fn, args in tasks]
            return
        _TASKS = tasks
        try:
            self._pool = multiprocessing.get_context("fork").Pool(min(workers(), len(tasks)))
            self._pending = [self._pool.apply_async(_run, (i,)) for i in range(len(tasks))]
        finally:
            _TASKS = []

    def result(self) -> list:
        if self._pool is not None:
            try:
                self._value = [p.get() for p in self._pending]
            finally:
                self._pool.close()
                self._pool.join()
                self._pool = None
        return self._value

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._pool is not None:  # left before result(): nothing waits for it
            self._pool.terminate()
            self._pool.join()
            self._pool = None
