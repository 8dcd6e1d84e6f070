"""Measured data as users give it: comma-separated text files, and colour-science.

The CSV readers of spectra (`spectrum.read_spectrum_csv`), camera sensitivities
(`observer.read_response_csv`) and fluorescence matrices
(`fluorescence.read_matrix_csv`) read a file and walk its lines here; each
checks its own columns. colour-science is imported here, once, quietly.
"""

from __future__ import annotations

import pathlib
import warnings
from collections.abc import Iterator

from spectralgrad.errors import ConfigError

with warnings.catch_warnings():
    # colour-science warns at import time about optional dependencies (matplotlib)
    # that spectralgrad does not use.
    warnings.filterwarnings("ignore", module=r"colour(\.|$)")
    import colour

__all__ = ["colour", "read_text", "data_lines"]


def read_text(path, where: str, missing: str, unreadable: str, value: object = ...) -> str:
    """A text file's contents (a byte-order mark dropped).

    **Arguments:**

    - `path`: the file.
    - `where`: what a `ConfigError` names (the file, or the config key that names it).
    - `missing`: the message when the file does not exist.
    - `unreadable`: the message when it cannot be read, before `: ` and the reason.
    - `value`: the value shown with `missing`, if any.
    """
    try:
        return pathlib.Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(where, missing, value) from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(where, f"{unreadable}: {error}") from None


def data_lines(text: str) -> Iterator[tuple[int, str, list[str]]]:
    """`(line number, stripped line, cells)` of each line that is neither blank nor
    a `#` comment; cells are split at commas and stripped."""
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield number, line, [cell.strip() for cell in line.split(",")]
