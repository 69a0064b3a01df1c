"""A progress line on stderr, for loops that take seconds to minutes.

On a terminal it redraws one line in place (``\\r``). Into a log file or a
pipe every redraw would land on that one line, one ever longer line, so
there it writes whole lines instead: the first count, the last, and one in
every ``1/lines`` of the total between them.
"""

from __future__ import annotations

import math
import sys
import time


class Progress:
    """Progress of ``total`` counts on stderr (nothing if not ``enabled``).

    ``show(it, text)`` reports count ``it`` (1 to ``total``) as ``text``;
    ``close()`` ends the line, and writes a run's last count if it stopped
    between two logged lines. ``elapsed`` [s]: since the bar was made.
    """

    def __init__(self, total: int, enabled: bool = True, lines: int = 20):
        self.total, self.enabled = total, enabled
        self.every = max(1, math.ceil(total / max(lines, 1)))
        self.t0 = time.perf_counter()
        self.redraw = None  # whether stderr is a terminal, found at the first write
        self.pending = None  # the latest count not written yet (a log file's)

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def show(self, it: int, text: str) -> None:
        if not self.enabled:
            return
        stream = sys.stderr
        if self.redraw is None:
            self.redraw = bool(getattr(stream, "isatty", lambda: False)())
        if self.redraw:
            stream.write("\r" + text)
        elif it <= 1 or it >= self.total or it % self.every == 0:
            stream.write(text.rstrip() + "\n")
            self.pending = None
        else:
            self.pending = text
            return
        stream.flush()

    def close(self) -> None:
        if not self.enabled or self.redraw is None:
            return
        if self.redraw:
            sys.stderr.write("\n")
        elif self.pending is not None:
            sys.stderr.write(self.pending.rstrip() + "\n")
        self.pending = None
        sys.stderr.flush()
