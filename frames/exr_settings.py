"""OpenEXR's process-wide settings the frame files need: its thread pool and its zlib level.

Both are globals of the OpenEXR library, not of a file. The thread pool (use_all_cores) is set
once. The zlib level of the deflate-based compressions (zip, zips, pxr24) is what a writer asks
for per file (zip_level): the Python binding has no header field for it, so it is set through
the library's own `Imf::setDefaultZipCompressionLevel` (ctypes, the C++ symbol the binding
exports) for the length of one write and put back after it. Writers asking for different levels
take turns (a render's default-level ZIP never sees an import's level 1: same bytes whatever ran
before in the process); writers asking for the same level run together.

Measured (docs/speed.md): a lossy 8-bit video frame as three half channels, 1200 x 800, ZIP at
the default level 4: ~40 ms CPU, 0.32 MB; PXR24 (lossless on half) at level 1: ~26 ms, 0.37 MB.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading

DEFAULT = None  # zip_level(None): the library's own default (level 4 in OpenEXR 3.x)
_THREADS_SET = False


def use_all_cores(OpenEXR) -> None:
    """OpenEXR (de)compresses on one thread unless told otherwise: 3-4x slower frames. A fork
    copies the pool's state but not its threads: a read in the child waits for them forever,
    and resizing the pool there segfaults (it joins threads the child does not have). So the
    parent stops its pool just before a fork (the child then reads on its own thread) and
    starts it again just after (diagnose's workers re-measure frames: diagnose.parallel)."""
    global _THREADS_SET
    if not _THREADS_SET:
        n = os.cpu_count() or 1
        OpenEXR.set_global_thread_count(n)
        os.register_at_fork(
            before=lambda: OpenEXR.set_global_thread_count(0),
            after_in_parent=lambda: OpenEXR.set_global_thread_count(n),
        )
        _THREADS_SET = True


def _mangled_setter(version: str) -> str:
    """The Itanium-ABI name of Imf_<major>_<minor>::setDefaultZipCompressionLevel(int)."""
    major, minor = version.split(".")[:2]
    ns = f"Imf_{major}_{minor}"
    return f"_ZN{len(ns)}{ns}29setDefaultZipCompressionLevelEi"


class _Library:
    """The binding's setter and its C getter, found once; setter None where this build of
    OpenEXR does not export them (then every write keeps the library's default level)."""

    def __init__(self, OpenEXR):
        self.setter = self.initial = None
        try:
            lib = ctypes.CDLL(OpenEXR.__file__)
            setter = lib[_mangled_setter(OpenEXR.OPENEXR_VERSION)]
            getter = lib["exr_get_default_zip_compression_level"]
        except (AttributeError, OSError, ValueError, TypeError):
            return
        setter.argtypes, setter.restype = [ctypes.c_int], None
        getter.argtypes = [ctypes.POINTER(ctypes.c_int)]
        level = ctypes.c_int(-1)
        getter(ctypes.byref(level))  # -1 where nobody set one: the library's default
        self.setter, self.initial = setter, level.value


_LIB: _Library | None = None
_GATE = threading.Condition()
_IN_USE = {"level": DEFAULT, "writers": 0}


def _fresh_gate_in_child() -> None:
    """A forked child has none of the parent's writer threads: a fresh gate, nobody writing
    (the next write sets the level it needs, whatever a parent's write had left)."""
    global _GATE
    _GATE = threading.Condition()
    _IN_USE.update(level=DEFAULT, writers=0)


os.register_at_fork(after_in_child=_fresh_gate_in_child)


def _library(OpenEXR) -> _Library:
    global _LIB
    with _GATE:
        if _LIB is None:
            _LIB = _Library(OpenEXR)
        return _LIB


def zip_level_settable(OpenEXR) -> bool:
    """Whether zip_level can change the level in this build (else it keeps the default)."""
    return _library(OpenEXR).setter is not None


@contextlib.contextmanager
def zip_level(OpenEXR, level: int | None):
    """Files written inside the block with a deflate-based compression use zlib level `level`
    (0-9; None: the library's default). Every write_frame goes through here, so that a writer
    never runs while another has the global set to a level it did not ask for."""
    if level is not None and not (isinstance(level, int) and 0 <= level <= 9):
        raise ValueError(f"zip level {level!r}: expected an integer 0-9 or None")
    lib = _library(OpenEXR)
    want = level if lib.setter is not None else DEFAULT
    with _GATE:
        _GATE.wait_for(lambda: _IN_USE["writers"] == 0 or _IN_USE["level"] == want)
        if _IN_USE["writers"] == 0 and lib.setter is not None:  # (also after a fork)
            lib.setter(lib.initial if want is None else want)
        _IN_USE["level"] = want
        _IN_USE["writers"] += 1
    try:
        yield
    finally:
        with _GATE:
            _IN_USE["writers"] -= 1
            if _IN_USE["writers"] == 0:
                if lib.setter is not None and want is not None:
                    lib.setter(lib.initial)
                _IN_USE["level"] = DEFAULT
                _GATE.notify_all()
