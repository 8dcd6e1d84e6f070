"""The latest-request slot and one render worker per browser client.

viser runs its callbacks in a thread pool. They never call JAX: they only
write into the client's `LatestSlot` (newest values win, stamped with the time
they came). One `Worker` thread per client takes what the slot holds, renders
it and sends the frame; requests that came while it rendered were merged into
one, so it never works through a backlog of stale frames. While the camera
moves it renders the small size; once no request has come for `still_after`
seconds it renders the full size once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

__all__ = ["Request", "LatestSlot", "Worker", "STILL_AFTER"]

STILL_AFTER = 0.2  # seconds without a request before the full-size frame


class Request(NamedTuple):
    """What the slot held when the worker took it."""

    values: dict[str, Any]  # newest value per key ("camera", "params", ...)
    posted: float  # time.perf_counter() of the newest post
    merged: int  # posts merged into this request (the stale ones dropped)


class LatestSlot:
    """Holds the newest value per key; `take` empties it.

    **Arguments:**

    - `clock`: the time source (`time.perf_counter`).
    """

    def __init__(self, clock: Callable[[], float] = time.perf_counter):
        self._clock = clock
        self._cond = threading.Condition()
        self._values: dict[str, Any] = {}
        self._posted = 0.0
        self._count = 0
        self.dropped = 0  # posts replaced by a newer one before the worker took them
        self.closed = False

    def post(self, **values) -> None:
        """Write values (newer ones replace older ones of the same key); never blocks on JAX."""
        with self._cond:
            for key in values:
                if key in self._values:
                    self.dropped += 1
            self._values.update(values)
            self._posted = self._clock()
            self._count += 1
            self._cond.notify()

    def take(self, timeout: float | None = None) -> Request | None:
        """The newest values, or None after `timeout` seconds with nothing posted (or closed)."""
        with self._cond:
            if not self._values and not self.closed:
                self._cond.wait(timeout)
            if not self._values:
                return None
            out = Request(self._values, self._posted, self._count)
            self._values, self._count = {}, 0
            return out

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class Worker(threading.Thread):
    """Renders a client's newest request; a full-size frame once the requests stop.

    **Arguments:**

    - `slot`: the client's `LatestSlot`.
    - `frame`: `frame(values, still)` renders and sends one frame, where
      `values` is the merged state of every request so far; the worker's thread
      is the only one that calls it.
    - `still_after`: seconds without a request before the still frame.
    - `on_error`: called with an exception `frame` raised (the worker goes on).
    - `command`: `command(key, value)` runs, in the worker's thread, a posted
      value whose key starts with `do_` (e.g. `do_save`); it renders nothing itself.
    """

    def __init__(
        self,
        slot: LatestSlot,
        frame: Callable[[dict, bool], None],
        still_after: float = STILL_AFTER,
        on_error: Callable[[BaseException], None] | None = None,
        command: Callable[[str, Any], None] | None = None,
    ):
        super().__init__(daemon=True, name="spectralgrad-view-worker")
        self.slot = slot
        self.frame = frame
        self.still_after = still_after
        self.on_error = on_error
        self.command = command
        self.state: dict[str, Any] = {}
        self.frames = 0

    def run(self) -> None:
        pending_still = False
        while not self.slot.closed:
            req = self.slot.take(self.still_after if pending_still else 0.5)
            if self.slot.closed:
                return
            if req is None:
                if pending_still and "camera" in self.state:
                    self._call(True)
                    pending_still = False
                continue
            values = dict(req.values)
            commands = {k: values.pop(k) for k in list(values) if k.startswith("do_")}
            still = bool(values.pop("still", False))
            self.state.update(values)
            if values and "camera" in self.state:
                self._call(still)
                pending_still = not still
            for key, value in commands.items():
                self._call(None, lambda k=key, v=value: self.command(k, v))

    def _call(self, still: bool | None, fn: Callable[[], None] | None = None) -> None:
        try:
            if fn is not None:
                fn()
                return
            self.frame(self.state, still)
            self.frames += 1
        except Exception as e:  # shown in the panel; the worker keeps serving
            if self.on_error is not None:
                self.on_error(e)

    def stop(self) -> None:
        self.slot.close()
