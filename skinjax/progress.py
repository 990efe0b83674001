"""Progress of long work: tqdm's bar on a terminal; without one (a log file, a batch job, a pipe)
one line per chunk on stderr: rows done of all, rollouts/s and the time left.

``bar(total, desc, initial)`` is a context manager with tqdm's ``update(n)`` and ``n``; the caller
says where a chunk ends with ``chunk_done()`` (a no-op on a terminal, where the bar shows it). A
chunk that runs longer than ``EVERY_S`` also gets a line every ``EVERY_S``, so a GPU chunk of
minutes is never silent.
"""
from __future__ import annotations

import sys
import time

EVERY_S = 60.0


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:d}:{s % 60:02d}"


class Lines:
    """tqdm's counting interface, printing a line per ``chunk_done`` (and every ``EVERY_S``)."""

    def __init__(self, total: int, desc: str, initial: int = 0, stream=None, unit: str = "rollouts"):
        self.total, self.desc, self.n, self.unit = int(total), desc, int(initial), unit
        self.stream = stream or sys.stderr
        self.t0 = self.last = time.monotonic()
        self.start = self.n  # rows done before this process: not part of its rate

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, k: int = 1) -> None:
        self.n += int(k)
        if time.monotonic() - self.last >= EVERY_S:
            self.line()

    def chunk_done(self) -> None:
        self.line()

    def line(self) -> None:
        now = time.monotonic()
        self.last = now
        ran, el = self.n - self.start, now - self.t0
        rate = ran / el if el > 0 else 0.0
        left = (self.total - self.n) / rate if rate > 0 else float("nan")
        pct = 100.0 * self.n / self.total if self.total else 100.0
        eta = _clock(left) if left == left else "?"
        print(f"{self.desc}: {self.n}/{self.total} {self.unit} ({pct:.0f} %), {rate:.1f}/s, {_clock(el)} elapsed, "
              f"{eta} left", file=self.stream, flush=True)

    def close(self) -> None:
        pass


def bar(total: int, desc: str, initial: int = 0, unit: str = "rollout"):
    """A tqdm bar on a terminal (stderr a tty), else ``Lines``."""
    if sys.stderr.isatty():
        from tqdm.auto import tqdm

        t = tqdm(total=total, initial=initial, desc=desc, unit=unit, smoothing=0.05)
        t.chunk_done = lambda: None
        return t
    return Lines(total, desc, initial, unit=unit + "s")
