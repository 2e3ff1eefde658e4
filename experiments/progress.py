"""A small progress bar on stderr: done / total, rate and ETA (no dependency)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "reproduce") as p: ... p.advance()``.

    Draws only when stderr is a terminal or ``force`` is set; otherwise logs
    nothing, so files and CI logs stay clean.
    """

    def __init__(self, total: int, label: str, *, stream=None, force: bool = False,
                 done: int = 0) -> None:
        self.total = max(int(total), 0)
        self.done = done
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = force or getattr(self.stream, "isatty", lambda: False)()
        self._t0 = time.monotonic()
        self._start_done = done
        self._last = 0.0

    def __enter__(self) -> Progress:
        self._draw(final=False)
        return self

    def __exit__(self, *exc) -> None:
        self._draw(final=True)

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last > 0.1 or self.done >= self.total:
            self._draw(final=False)

    def _draw(self, *, final: bool) -> None:
        if not self.enabled:
            return
        self._last = time.monotonic()
        elapsed = self._last - self._t0
        frac = self.done / self.total if self.total else 1.0
        width = 28
        bar = "#" * int(round(frac * width))
        fresh = self.done - self._start_done
        if fresh > 0 and self.done < self.total:
            eta = f"ETA {elapsed / fresh * (self.total - self.done):5.0f} s"
        else:
            eta = f"{elapsed:6.1f} s"
        self.stream.write(f"\r{self.label} [{bar:<{width}}] {self.done}/{self.total} {eta}")
        if final:
            self.stream.write("\n")
        self.stream.flush()
