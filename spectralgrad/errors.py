"""Errors that a user can act on.

Every problem with a scene description, a data file or an output path is raised
as a `ConfigError` that names where it is (a dotted key path in the config, or a
file) and the offending value. The command line prints `str(error)` as one line
and exits with code 2; nothing deeper than this ever reaches a user.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

import numpy as np

__all__ = ["ConfigError", "suggest"]


def _plain(value: object) -> object:
    """A NumPy value as the user would write it: float32 0.1 is 0.1, not 0.10000000149."""
    if isinstance(value, np.generic):
        if isinstance(value, np.floating) and value.dtype.itemsize < 8:
            return float(str(value))  # the shortest text that reads back as this float32
        return value.item()
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.reshape(-1)]
    return value


def _short(value: object, limit: int = 60) -> str:
    text = repr(_plain(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ConfigError(ValueError):
    """A problem in a scene description, a data file or an output path.

    **Arguments:**

    - `where`: the dotted key path (`lights.lamp.position`) or the file path.
    - `message`: what is wrong, in words a user can act on.
    - `value`: the offending value, shown in the message when given.
    """

    def __init__(self, where: str, message: str, value: object = ...):
        self.where = where
        self.message = message
        self.value = value
        text = f"{where}: {message}" if where else message
        if value is not ...:
            text += f" (got {_short(value)})"
        super().__init__(text)


def suggest(name: str, valid: Iterable[str]) -> str:
    """A ' (did you mean ...?)' hint naming the nearest valid key, or ''."""
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.5)
    return f"; did you mean '{close[0]}'?" if close else ""
