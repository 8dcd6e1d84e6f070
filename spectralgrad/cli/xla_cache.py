"""A persistent cache of compiled XLA programs for the command line.

Compiling a fit's step takes tens of seconds on a small CPU and is the same
program every time the same scene structure is fitted: JAX can keep compiled
executables on disk and load them in the next process. The command line turns
this on (`cache_dir`: `$SPECTRALGRAD_XLA_CACHE`, else
`$XDG_CACHE_HOME/spectralgrad/xla`, else `~/.cache/spectralgrad/xla`);
`SPECTRALGRAD_XLA_CACHE=off` turns it off. The library itself never touches the
disk: a Python user calls `enable_compilation_cache()` if they want it.

The folder is bounded: where its programs take more than
`SPECTRALGRAD_XLA_CACHE_MAX` (default 2G; a number of bytes with an optional
K, M or G, or `unlimited`), `enable_compilation_cache` deletes those used
longest ago (`trim`), once per process. Each scene structure (image size,
bins, objects, devices) compiles programs of its own, so without a bound the
folder only grows. `trim` lists the folder once (`os.scandir`, no file
opened). JAX's own bound (`jax_compilation_cache_max_size`) is not used: it
lists the folder and reads a file per entry at every write.
"""

from __future__ import annotations

import math
import os
import pathlib

import jax

MAX_VARIABLE = "SPECTRALGRAD_XLA_CACHE_MAX"
DEFAULT_MAX_BYTES = 2 * 1024**3
_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3}


def max_bytes() -> int:
    """The cache's bound in bytes, from `$SPECTRALGRAD_XLA_CACHE_MAX`; -1 for
    none. A value that is not a size is a `ConfigError` naming the variable."""
    from spectralgrad.errors import ConfigError

    value = os.environ.get(MAX_VARIABLE, "").strip()
    if not value:
        return DEFAULT_MAX_BYTES
    if value.lower() == "unlimited":
        return -1
    text = value.upper().removesuffix("B").removesuffix("I")
    unit = text[-1:] if text[-1:] in _UNITS else ""
    try:
        size = float(text[: len(text) - len(unit)])
    except ValueError:
        size = -1.0
    if not (math.isfinite(size) and size >= 1):
        raise ConfigError(
            MAX_VARIABLE, "expected a size such as 2G, 500M or 1000000000, or unlimited", value
        )
    return int(size * _UNITS[unit])


def cache_dir() -> pathlib.Path | None:
    """Where compiled programs are kept, or `None` when the cache is off."""
    value = os.environ.get("SPECTRALGRAD_XLA_CACHE", "")
    if value.lower() in ("off", "0", "no", "false"):
        return None
    if value:
        return pathlib.Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "spectralgrad" / "xla"


def _programs(path: pathlib.Path):
    """`(last used, size, path)` of each program in `path`, from one listing
    (`os.scandir`: no file is opened); none where it cannot be listed."""
    try:
        with os.scandir(path) as listing:
            entries = [e for e in listing if e.name.endswith("-cache")]
    except OSError:
        return
    for entry in entries:
        try:
            st = entry.stat()
        except OSError:  # deleted meanwhile by another process
            continue
        yield max(st.st_atime_ns, st.st_mtime_ns), st.st_size, pathlib.Path(entry.path)


def trim(path: pathlib.Path, limit: int) -> int:
    """Delete the programs (`*-cache` files) of `path` used longest ago until
    the rest take at most `limit` bytes; **returns** the bytes deleted.

    "Used" is the file's access time or, where later, its modification time:
    JAX reads a program on each hit, and Linux's default `relatime` records
    the first read after a write and then one a day, so the order is right to
    the day. A file that vanishes or cannot be deleted (another process) is
    skipped."""
    entries = sorted(_programs(path), key=lambda e: e[0])
    total = sum(size for _, size, _ in entries)
    freed = 0
    for _, size, entry in entries:
        if total - freed <= limit:
            break
        try:
            entry.unlink()
        except OSError:
            continue
        freed += size
    return freed


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Keep every compiled program in `directory` (default `cache_dir()`),
    trimmed first to `max_bytes()`; returns the directory, or `None` if it is
    off or cannot be created (the cache is an optimisation, never a failure).
    A `SPECTRALGRAD_XLA_CACHE_MAX` that is not a size raises `ConfigError`:
    a setting the user wrote is never ignored."""
    path = pathlib.Path(directory) if directory is not None else cache_dir()
    if path is None:
        return None
    limit = max_bytes()  # a bad value is an error before anything is made
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if limit != -1:
        trim(path, limit)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every program, not JAX's default of those that took over a second to
    # build: `info` and `render` compile a dozen programs of 0.01-0.9 s each
    # (the scene checks' camera probe, the meshes' transforms), and loading
    # them made a second `spectralgrad info configs/prism.toml` take 3.9-4.2 s
    # instead of 5.0-5.3 s (docs/performance.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path
