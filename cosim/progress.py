"""A one-line progress bar on stderr: simulated time, steps, current real-time factor, ETA.

Drawn only when the stream is a terminal (and not --quiet); redrawn at most `interval` s apart,
so it costs nothing measurable per step. `activity(text)` puts what is happening instead (the
components starting, a first NMPC compile, the plots being drawn). The real-time factor is
simulated seconds per wall-clock second over the last redraw interval (> 1: faster than real
time). With `lines=True` a stream that is not a terminal (a log, a pipe) gets each activity on a
line of its own and no bar: the plots' progress, one line per file.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    def __init__(self, start_s: float, stop_s: float, total_steps: int,
                 stream: TextIO | None = None, enabled: bool | None = None,
                 interval: float = 0.2, width: int = 24, lines: bool = False):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = enabled
        #: not drawn as a bar: each activity() a line of its own
        self.lines = bool(lines) and not enabled
        self.start_s, self.stop_s, self.total_steps = start_s, stop_s, total_steps
        self.interval, self.width = interval, width
        self._wall0 = time.perf_counter()
        self._last_wall = self._wall0
        self._last_sim = start_s
        self._rtf: float | None = None
        self._drawn = False
        self._latest: tuple[float, int] | None = None
        self._activity: str | None = None

    def reopened(self, lines: bool | None = None) -> "ProgressBar":
        """A new bar on the same stream with the same settings (after close()); `lines`: the
        line mode for a stream that is not a terminal (default: as this bar)."""
        return ProgressBar(self.start_s, self.stop_s, self.total_steps, self.stream, self.enabled,
                           self.interval, self.width, self.lines if lines is None else lines)

    def activity(self, text: str) -> None:
        """Say what is happening on the progress line (a first compile, plotting) until the next
        update(); drawn at once (in line mode: a line with the wall time since the start)."""
        if self.lines:
            self.stream.write(f"{text} (wall {time.perf_counter() - self._wall0:.1f} s)\n")
            self.stream.flush()
            return
        if not self.enabled:
            return
        self._activity = text
        self._last_wall = time.perf_counter()  # the real-time factor counts from the next step
        elapsed = self._last_wall - self._wall0
        self.stream.write(f"\r{text} (wall {elapsed:.1f} s)\x1b[K")
        self.stream.flush()
        self._drawn = True

    def update(self, sim_s: float, steps: int, force: bool = False) -> None:
        if not self.enabled:
            return
        self._latest = (sim_s, steps)
        now = time.perf_counter()
        if not force and self._activity is None and now - self._last_wall < self.interval:
            return
        if now > self._last_wall and sim_s > self._last_sim:
            self._rtf = (sim_s - self._last_sim) / (now - self._last_wall)
        self._last_wall, self._last_sim = now, sim_s
        self._activity = None
        self.stream.write("\r" + self.line(sim_s, steps, now - self._wall0) + "\x1b[K")
        self.stream.flush()
        self._drawn = True

    def line(self, sim_s: float, steps: int, elapsed: float) -> str:
        span = self.stop_s - self.start_s
        fraction = min(max((sim_s - self.start_s) / span, 0.0), 1.0) if span > 0 else 1.0
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        rtf = f"{self._rtf:.2f}x" if self._rtf is not None else "--"
        eta = ""
        if self._rtf and fraction < 1.0:
            eta = f"  ETA {(self.stop_s - sim_s) / self._rtf:.0f} s"
        return (f"[{bar}] {fraction * 100:5.1f}%  t = {sim_s:.3f}/{self.stop_s:.3f} s  "
                f"steps {steps}/{self.total_steps}  RTF {rtf}  wall {elapsed:.1f} s{eta}")

    def close(self) -> None:
        """Draw the final state and end the line."""
        latest = self._latest
        if self.enabled and latest is not None:
            sim_s, steps = latest
            elapsed = time.perf_counter() - self._wall0
            if elapsed > 0 and sim_s > self.start_s:
                self._rtf = (sim_s - self.start_s) / elapsed  # the whole run's average
            self.stream.write("\r" + self.line(sim_s, steps, elapsed) + "\x1b[K")
            self._drawn = True
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
