"""Signals while uvms-cosim works: a run stops at the end of its step, and a file being
written is always finished first (SIGINT, SIGTERM, SIGHUP)."""

from __future__ import annotations

import contextlib
import os
import signal


class Interrupts:
    """SIGINT/SIGTERM/SIGHUP, noted instead of acted on: ``reason`` names the first one (a
    run's master stops after the current step when it is set). While ``writing`` names
    what is being written, each signal also says so on stderr: no file is cut short, the
    writing finishes. Outside the main thread (no handlers can be set) nothing is
    installed."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, writing: str | None = None):
        self.reason = None
        self.writing = writing
        self._old = {}

    def __enter__(self):
        for sig in self.SIGNALS:
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:      # not the main thread: no handlers
                pass
        return self

    def _handle(self, signum, frame):
        self.reason = self.reason or signal.Signals(signum).name
        if self.writing is not None:
            try:
                os.write(2, f"uvms-cosim: {signal.Signals(signum).name} received while "
                            f"{self.writing} is written; finishing it first\n".encode())
            except OSError:
                pass

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def signals_held(what: str):
    """While the block writes ``what``, SIGINT/SIGTERM/SIGHUP are noted, not acted on (so
    no file is cut short); the first one is raised as KeyboardInterrupt when the block
    ends."""
    with Interrupts(writing=what) as held:
        yield
    if held.reason:
        raise KeyboardInterrupt
