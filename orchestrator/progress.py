"""Progress on stderr: one line rewritten in place, silent when stderr is not a terminal."""

from __future__ import annotations

import math
import sys
import time


class ProgressLine:
    """One line on stderr, rewritten in place: ``[#####     ] text``; silent when stderr is
    not a terminal (or ``enabled=False``)."""

    def __init__(self, enabled: bool | None = None):
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t_start = time.perf_counter()

    def show(self, fraction: float, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r[{'#' * int(30 * fraction):<30}] {text} ")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


class Progress(ProgressLine):
    """A run's progress: simulated time, real-time factor, ETA (at most twice a second)."""

    def __init__(self, total_steps: int, h: float, enabled: bool | None = None):
        super().__init__(enabled)
        self.total, self.h = total_steps, h
        self.next = self.t_start + 0.5

    def update(self, m: int) -> None:
        now = time.perf_counter()
        if not self.enabled or now < self.next:
            return
        self.next = now + 0.5
        elapsed = now - self.t_start
        rtf = m * self.h / elapsed if elapsed > 0 else 0.0
        eta = (self.total - m) * self.h / rtf if rtf > 0 else math.inf
        self.show(m / self.total, f"t = {m * self.h:8.2f} / {self.total * self.h:.2f} s  "
                                  f"RTF {rtf:6.2f}x  ETA {eta:6.0f} s")
