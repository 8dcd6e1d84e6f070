"""Dotted paths into configs and parameter pytrees (`lights.lamp.position`).

`get_by_path` and `replace` address a scene's parameters as Mitsuba addresses
its differentiable ones, by flat dotted keys; `set_by_path` and
`parse_assignment` are what `--set KEY=VALUE` does to a raw config.
"""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError, suggest

__all__ = ["get_by_path", "replace", "set_by_path", "parse_assignment"]


def get_by_path(tree: dict, path: str):
    """The value at a dotted path in a nested dict; `ConfigError` if absent."""
    node = tree
    parts = path.split(".")
    for i, key in enumerate(parts):
        if not isinstance(node, dict) or key not in node:
            here = ".".join(parts[:i])
            valid = list(node) if isinstance(node, dict) else []
            where = ".".join(parts[: i + 1])
            msg = "no such parameter" + suggest(key, valid)
            if here and not valid:
                msg = f"'{here}' has no sub-keys"
            raise ConfigError(where, msg)
        node = node[key]
    return node


def replace(params: dict, path: str, value) -> dict:
    """A copy of `params` with the leaf at the dotted `path` replaced.

    Nothing is mutated: the dicts along the path are copied, the other leaves
    are shared. The new value takes the old leaf's dtype and must have its shape
    (a scalar is broadcast).

    **Arguments:**

    - `params`: a scene's parameter pytree.
    - `path`: e.g. `"lights.lamp.position"`.
    - `value`: an array-like.

    **Returns:**

    The new pytree.
    """
    old = get_by_path(params, path)
    if isinstance(old, dict):
        raise ConfigError(path, f"is a group of parameters ({', '.join(old)}), not one")
    if isinstance(value, jax.core.Tracer):
        new = jnp.broadcast_to(value.astype(old.dtype), old.shape)
    else:
        # Cast and broadcast in numpy, then one transfer: `jnp.asarray` and
        # `jnp.broadcast_to` compile a program on their first call in a
        # process, which a viewer's first camera move would wait for.
        host = np.asarray(value, dtype=old.dtype)
        if host.shape != old.shape:
            if host.ndim != 0:
                raise ConfigError(path, f"expected shape {old.shape}", np.asarray(value).tolist())
            host = np.broadcast_to(host, old.shape)
        new = jax.device_put(host)
    parts = path.split(".")

    def rebuild(node, i):
        out = dict(node)
        out[parts[i]] = new if i == len(parts) - 1 else rebuild(node[parts[i]], i + 1)
        return out

    return rebuild(params, 0)


def set_by_path(config: dict, path: str, value) -> dict:
    """A deep copy of a raw config with the key at a dotted path set (for `--set`)."""
    out = copy.deepcopy(config)
    node = out
    parts = path.split(".")
    for i, key in enumerate(parts[:-1]):
        nxt = node.get(key)
        if nxt is None:
            nxt = node[key] = {}
        elif not isinstance(nxt, dict):
            if key == "spectrum" or parts[i - 1 : i] == ["spectrum"]:
                nxt = node[key] = {}
            else:
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a table", nxt)
        node = nxt
    node[parts[-1]] = value
    return out


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse `KEY=VALUE` with the value read as TOML (a bare word is a string).

    A value that starts as TOML does (a bracket, a brace, a quote, a digit or a
    sign) must parse as TOML: `[2,8,` is an error, not the string "[2,8,".
    """
    if "=" not in text:
        raise ConfigError("--set", "expected KEY=VALUE", text)
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError("--set", "expected a dotted key before '='", text)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as e:
        value = raw.strip()
        if not value:
            raise ConfigError(key, "has no value", text) from None
        if value[0] in "[{\"'+-0123456789":
            reason = str(e).split(" (at ")[0]
            raise ConfigError(
                f"--set {key}", f"the value is not valid TOML ({reason})", value
            ) from None
    return key, value
