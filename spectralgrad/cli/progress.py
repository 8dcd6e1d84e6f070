"""Progress on a terminal: one line per step with its time; silent otherwise."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Report named steps on stderr when it is a terminal and not `quiet`."""

    def __init__(self, quiet: bool = False, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()

    def step(self, name: str):
        return _Step(self, name)


class _Step:
    def __init__(self, progress: Progress, name: str):
        self.progress, self.name = progress, name

    def __enter__(self):
        self.start = time.perf_counter()
        if self.progress.enabled:
            self.progress.stream.write(f"{self.name} ...")
            self.progress.stream.flush()
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.progress.enabled:
            dt = time.perf_counter() - self.start
            end = f" {dt:.2f} s\n" if exc_type is None else " failed\n"
            self.progress.stream.write(end)
            self.progress.stream.flush()
        return False
