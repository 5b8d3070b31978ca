"""The sweeps' progress line: done / total, rate, ETA, retries (every engine, no dependencies).

On a terminal the line is redrawn in place; otherwise (a log file, CI) one line is written per
finished task, so the log shows the same numbers.
"""

from __future__ import annotations

import math
import time
from typing import Any


class SweepProgress:
    """Progress of ``total`` tasks of which ``done`` were finished before (reused).

    The rate and the ETA count only the tasks run now (reused ones cost nothing)."""

    def __init__(self, total: int, done: int, label: str, stream: Any, width: int = 24) -> None:
        self.total, self.done, self.label, self.stream, self.width = (
            total,
            done,
            label,
            stream,
            width,
        )
        self.start_done = done
        self.t0 = time.perf_counter()
        self.retries = 0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        if done:
            self._draw(f"(reused {done} finished {label})")

    def update(self, note: str = "", retries: int = 0) -> None:
        self.done += 1
        self.retries = retries
        self._draw(note)

    def text(self, note: str = "") -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.perf_counter() - self.t0
        new = self.done - self.start_done
        rate = new / el if el > 0 and new > 0 else math.nan
        eta = (self.total - self.done) / rate if rate == rate and rate > 0 else math.nan
        rate_s = f"{rate:.2f}/s" if math.isfinite(rate) else "?/s"
        eta_s = f"{eta:.0f} s" if math.isfinite(eta) else "?"
        retry_s = f"  {self.retries} retries" if self.retries else ""
        return (
            f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {self.label}  "
            f"{rate_s}  ETA {eta_s}  {el:.1f} s{retry_s}  {note}".rstrip()
        )

    def _draw(self, note: str) -> None:
        line = self.text(note)
        if self.tty:
            self.stream.write("\r" + line[:150].ljust(150))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
