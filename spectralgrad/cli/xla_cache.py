"""A persistent cache of compiled XLA programs for the command line.

Compiling a fit's step takes tens of seconds on a small CPU and is the same
program every time the same scene structure is fitted: JAX can keep compiled
executables on disk and load them in the next process. The command line turns
this on (`cache_dir`: `$SPECTRALGRAD_XLA_CACHE`, else
`$XDG_CACHE_HOME/spectralgrad/xla`, else `~/.cache/spectralgrad/xla`);
`SPECTRALGRAD_XLA_CACHE=off` turns it off. The library itself never touches the
disk: a Python user calls `enable_compilation_cache()` if they want it.
"""

from __future__ import annotations

import os
import pathlib

import jax


def cache_dir() -> pathlib.Path | None:
    """Where compiled programs are kept, or `None` when the cache is off."""
    value = os.environ.get("SPECTRALGRAD_XLA_CACHE", "")
    if value.lower() in ("off", "0", "no", "false"):
        return None
    if value:
        return pathlib.Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "spectralgrad" / "xla"


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Keep every compiled program in `directory` (default `cache_dir()`);
    returns the directory, or `None` if it is off or cannot be created (the
    cache is an optimisation, never a failure)."""
    path = pathlib.Path(directory) if directory is not None else cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every program, not JAX's default of those that took over a second to
    # build: `info` and `render` compile a dozen programs of 0.01-0.9 s each
    # (the scene checks' camera probe, the meshes' transforms), and loading
    # them made a second `spectralgrad info configs/prism.toml` take 3.9-4.2 s
    # instead of 5.0-5.3 s (docs/performance.md).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path
