"""PyAV after fork: a forked child must not reuse the parent's pixel-format converter.

PyAV keeps one swscale converter per thread (av.video.frame's thread-local VideoReformatter,
used by VideoFrame.to_ndarray / reformat), and FFmpeg's swscale runs it on slice threads of
its own. A forked child inherits the converter but none of its threads, so its first
conversion waits forever for them: diagnose's forked workers hung measuring a declared
H.264 codec's noise (effects.library.compression) once the parent had written or read a
video (tests/test_frame_io.py). So every child starts without it; the inherited one is kept
alive, never freed (freeing it would join the threads that are not there).

Importing this module registers the hook (os.register_at_fork); it imports nothing heavy and
does nothing in a process that never loaded PyAV.
"""

from __future__ import annotations

import os
import sys

_INHERITED = []  # the parents' converters, kept so that no child frees one


def _forget_reformatter_in_child() -> None:
    frame = sys.modules.get("av.video.frame")
    local = getattr(frame, "_thread_local", None)
    if local is not None and getattr(local, "reformatter", None) is not None:
        _INHERITED.append(local.reformatter)
        local.reformatter = None


os.register_at_fork(after_in_child=_forget_reformatter_in_child)
