"""Ctrl-C on the command line: recorded first, so that it cannot be lost.

Python runs a signal handler between two bytecodes of whatever Python code is
running, and that may be a garbage-collector callback (JAX registers one,
`_xla_gc_callback`). A `KeyboardInterrupt` raised there is printed as
"Exception ignored" and dropped, and the command would go on and write its
output. So the command's handler records the interrupt before it raises, and
the command checks the record where it matters: `io.atomic_write` calls
`check()` just before it renames a finished file into place, and `info` checks
before it prints. The imports of JAX and the rest run inside `deferred()`, which
records an interrupt and raises it once they are done. Once a command has
reached its final write it calls `hold()`:
from then on an interrupt is only recorded, and that write either stops at
`check()` (exit 130, no output) or completes (exit 0). A `KeyboardInterrupt`
that Python reports as unraisable is not printed while the handler is installed.

The library never installs the handler; `check()` does nothing without it.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

__all__ = ["install", "check", "hold", "deferred", "requested", "acknowledge"]

_state = {"installed": False, "requested": False, "raise": True}


def _handler(signum, frame):
    _state["requested"] = True
    if _state["raise"]:
        raise KeyboardInterrupt


def _unraisable(hook):
    def quiet(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            return  # recorded by the handler; `check()` raises it where it is safe
        hook(unraisable)

    return quiet


def install():
    """Install the command line's SIGINT handler; returns a function that undoes it.

    Does nothing (and returns a no-op) off the main thread, or when SIGINT is
    ignored, as it is for a background job started by a shell without job control.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = signal.getsignal(signal.SIGINT)
    if old is signal.SIG_IGN:
        return lambda: None
    old_hook = sys.unraisablehook
    _state.update(installed=True, requested=False)
    _state["raise"] = True
    signal.signal(signal.SIGINT, _handler)
    sys.unraisablehook = _unraisable(old_hook)

    def restore():
        signal.signal(signal.SIGINT, old)
        sys.unraisablehook = old_hook
        _state.update(installed=False, requested=False)
        _state["raise"] = True

    return restore


def requested() -> bool:
    """Whether an interrupt arrived since `install()`."""
    return _state["requested"]


def check() -> None:
    """Raise `KeyboardInterrupt` if an interrupt arrived (even one that was swallowed)."""
    if _state["requested"]:
        raise KeyboardInterrupt


def hold() -> None:
    """From now on only record interrupts; the next `check()` decides."""
    if _state["installed"]:
        _state["raise"] = False


@contextlib.contextmanager
def deferred():
    """Inside, interrupts are only recorded; on leaving, one that arrived is
    raised (`check()`). For the imports of compiled extensions (jaxlib): a
    `KeyboardInterrupt` raised while one initialises left the interpreter to
    abort on its way out (exit -6 or -11, no message) instead of ending with
    130."""
    before = _state["raise"]
    if _state["installed"]:
        _state["raise"] = False
    try:
        yield
    finally:
        _state["raise"] = before
    check()


def acknowledge() -> bool:
    """Forget a recorded interrupt (a fit that stopped for it); True if there was one."""
    was = _state["requested"]
    _state["requested"] = False
    return was
