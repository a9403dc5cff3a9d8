"""One progress line for long commands: frames done, rate and time left, on stderr.

On a terminal the line is redrawn in place (carriage return); when stderr is redirected to a
file or a pipe (a log, CI) it is written as plain lines, at most one per tenth of the work plus
the last, so that a log holds no carriage-return clutter.
"""

from __future__ import annotations

import sys
import time

BAR_WIDTH = 30


def is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams (pytest's capture)
        return False


class Progress:
    """``label [#####     ] done/total, rate frames/s, T s left`` for ``total`` steps.

    quiet: draw nothing. stream: where to draw (default sys.stderr, looked up at each call).
    """

    def __init__(
        self, label: str, total: int, *, quiet: bool = False, stream=None, unit: str = "frames"
    ):
        self.label, self.total, self.quiet, self.unit = label, int(total), quiet, unit
        self._stream = stream
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self._drawn = False
        self._last_tenth = -1

    @property
    def stream(self):
        return self._stream or sys.stderr

    def rate_and_left(self) -> tuple[float, float]:
        """Steps per second so far and the seconds left at that rate."""
        el = time.perf_counter() - self.t0
        rate = self.done / el if el > 0 else 0.0
        return rate, ((self.total - self.done) / rate if rate > 0 else 0.0)

    def line(self) -> str:
        rate, left = self.rate_and_left()
        bar = "#" * int(BAR_WIDTH * self.done / max(self.total, 1))
        fail = f", {self.failed} failed" if self.failed else ""
        return (
            f"{self.label} [{bar:<{BAR_WIDTH}s}] {self.done}/{self.total}{fail} "
            f"{rate:.2f} {self.unit}/s, {left:5.0f} s left"
        )

    def step(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += bool(failed)
        if self.quiet:
            return
        s = self.stream
        if is_terminal(s):
            s.write("\r" + self.line() + " ")
            self._drawn = True
        else:
            tenth = (10 * self.done) // max(self.total, 1)
            if tenth == self._last_tenth and self.done < self.total:
                return
            self._last_tenth = tenth
            s.write(self.line() + "\n")
        s.flush()

    def grow(self, steps: int) -> None:
        """More steps than the bar began with (work that the first steps asked for)."""
        self.total += int(steps)

    def finish(self) -> None:
        """End an in-place line so that later messages start on their own line."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
