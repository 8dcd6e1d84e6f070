"""Where a fit's free parameters live: in the scene's params and in the flat vector.

`resolve_free` checks every `Free` against the scenes of the targets (the path
exists and names one parameter, the bounds lie inside its physical domain, the
start strictly inside the bounds) and lays the values out end to end in one
vector, with the transform (`bijections`) that maps the solver's unconstrained
space onto the bounds. `set_free` writes such a vector back into params.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from spectralgrad.config.paths import get_by_path, replace
from spectralgrad.errors import ConfigError
from spectralgrad.fit import bijections
from spectralgrad.fit.spec import Free
from spectralgrad.scene.structure import Scene

__all__ = ["Slot", "Layout", "resolve_free", "set_free", "lit_beams", "fmt"]


@dataclasses.dataclass(frozen=True)
class Slot:
    """Where one free parameter lives: in the params and in the flat vector."""

    name: str  # as the user wrote it
    path: str  # without the index
    index: tuple[int, ...] | None
    shape: tuple[int, ...]  # of the free value
    offset: int

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=int))


def fmt(a) -> Any:
    """An array as JSON: a float or nested lists of floats, `None` for non-finite."""
    a = np.asarray(a, np.float64)
    if a.ndim == 0:
        v = float(a)
        return v if math.isfinite(v) else None
    return [fmt(x) for x in a]


@dataclasses.dataclass
class Layout:
    """The free parameters laid out in one flat vector (all arrays `(n,)`)."""

    slots: tuple[Slot, ...]
    low: np.ndarray
    high: np.ndarray
    initial: np.ndarray
    truth: np.ndarray
    tolerance: np.ndarray
    transform: bijections.Transform

    @property
    def size(self) -> int:
        return len(self.initial)

    def split(self, x) -> dict[str, Any]:
        """A flat vector as values keyed by the free parameters' names."""
        x = np.asarray(x, np.float64)
        return {s.name: fmt(x[s.offset : s.offset + s.size].reshape(s.shape)) for s in self.slots}


# --------------------------------------------------------------------------- one parameter


def _parse_path(text: str, where: str) -> tuple[str, tuple[int, ...] | None]:
    if not isinstance(text, str) or not text:
        raise ConfigError(where, "expected a dotted parameter path", text)
    if "[" not in text:
        return text, None
    base, rest = text.split("[", 1)
    if not rest.endswith("]"):
        raise ConfigError(where, "expected PATH[i] or PATH[i, j]", text)
    try:
        index = tuple(int(p) for p in rest[:-1].split(","))
    except ValueError:
        raise ConfigError(where, "an element index must be integers", text) from None
    return base, index


def _leaf(params, slot_path: str, name: str):
    try:
        leaf = get_by_path(params, slot_path)
    except ConfigError as e:
        raise ConfigError(f"free parameter {e.where}", e.message) from None
    if isinstance(leaf, dict):
        raise ConfigError(
            f"free parameter {name}", f"is a group of parameters ({', '.join(leaf)}), not one"
        )
    return leaf


def _element(leaf, index, name):
    if index is None:
        return np.asarray(leaf)
    try:
        return np.asarray(leaf)[index]
    except IndexError:
        raise ConfigError(
            f"free parameter {name}", f"index out of range for shape {tuple(leaf.shape)}"
        ) from None


def _as_array(value, shape, where, what) -> np.ndarray:
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            where, f"expected a number or a list of numbers for {what}", value
        ) from None
    if a.shape != shape:
        try:
            a = np.broadcast_to(a, shape).copy()
        except ValueError:
            raise ConfigError(where, f"{what} needs shape {shape}", value) from None
    return a


def _scene_values(f: Free, where: str, scenes: Sequence[Scene]):
    """The path, element index and each scene's value of one free parameter."""
    path, index = _parse_path(f.path, f"{where}.path")
    values = [_element(_leaf(s.params, path, f.path), index, f.path) for s in scenes]
    shape = values[0].shape
    for v in values[1:]:
        if v.shape != shape:
            raise ConfigError(
                f"free parameter {f.path}",
                f"has shape {v.shape} in one target's scene and {shape} in another",
            )
    return path, index, values


def _bounds(f: Free, shape, domain: bijections.Domain, dlo: float, dhi: float, where: str):
    """The parameter's `(low, high)`: its own, inside its domain, or the domain's."""
    if f.bounds is None:
        return np.full(shape, dlo), np.full(shape, dhi)
    b = f.bounds
    if not isinstance(b, list | tuple) or len(b) != 2:
        raise ConfigError(where, "bounds: expected [low, high]", b)
    lo = _as_array(b[0], shape, where, "the low bound")
    hi = _as_array(b[1], shape, where, "the high bound")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ConfigError(where, "bounds must not be NaN", fmt(b))
    if np.any(lo >= hi):
        raise ConfigError(where, "bounds are empty (low must be below high)", [fmt(lo), fmt(hi)])
    bad_lo = (lo < dlo) | (domain.open_low & (lo <= dlo))
    bad_hi = (hi > dhi) | (domain.open_high & (hi >= dhi))
    if np.any(bad_lo) or np.any(bad_hi):
        opening = "(" if domain.open_low else "["
        closing = ")" if domain.open_high else "]"
        lim = f"{opening}{dlo:g}, {dhi:g}{closing}"
        raise ConfigError(
            where,
            f"bounds leave the physical range {lim} of {domain.what}",
            [fmt(lo), fmt(hi)],
        )
    return lo, hi


def _initial(f: Free, value, shape, lo, hi, where: str) -> np.ndarray:
    """The start: finite and strictly inside finite bounds."""
    init = value if f.initial is None else _as_array(f.initial, shape, where, "the initial value")
    if not np.all(np.isfinite(init)):
        raise ConfigError(where, "initial value must be finite", fmt(init))
    if np.any(init < lo) or np.any(init > hi):
        raise ConfigError(
            where, f"initial value is outside its bounds [{fmt(lo)}, {fmt(hi)}]", fmt(init)
        )
    closed_lo = np.isfinite(lo) & (init <= lo)
    closed_hi = np.isfinite(hi) & (init >= hi)
    if np.any(closed_lo | closed_hi):
        raise ConfigError(
            where,
            f"initial value must lie strictly inside its bounds [{fmt(lo)}, {fmt(hi)}] "
            "(a bound is reached only in the limit)",
            fmt(init),
        )
    return np.asarray(init, np.float64)


def _resolve_one(f: Free, i: int, scenes: Sequence[Scene], offset: int) -> dict[str, Any]:
    """One free parameter checked: its slot and its flat bounds, start, truth, etc."""
    path, index, values = _scene_values(f, f"free[{i}]", scenes)
    shape = values[0].shape
    where = f"free parameter {f.path}"
    domain = bijections.domain_of(path)
    dlo, dhi = domain.resolve(scenes[0].structure.grid)
    lo, hi = _bounds(f, shape, domain, dlo, dhi, where)
    init = _initial(f, values[0], shape, lo, hi, where)
    truth = values[0] if f.truth is None else _as_array(f.truth, shape, where, "the true value")
    if f.tolerance is None:
        mag = np.where(
            np.abs(truth) > 0, np.abs(truth), np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        )
        tol = 1e-3 * mag
    else:
        tol = _as_array(f.tolerance, shape, where, "the tolerance")
    scale = None if f.scale is None else _as_array(f.scale, shape, where, "the scale")
    if scale is not None and not np.all((scale > 0) & np.isfinite(scale)):
        raise ConfigError(where, "scale must be positive", fmt(scale))
    slot = Slot(f.path, path, index, tuple(shape), offset)
    return {
        "slot": slot,
        "low": lo.ravel(),
        "high": hi.ravel(),
        "initial": init.ravel(),
        "truth": np.asarray(truth, np.float64).ravel(),
        "tolerance": tol.ravel(),
        "scale": None if scale is None else scale.ravel(),
        "open_low": np.full(slot.size, domain.open_low & (lo.ravel() <= dlo)),
        "open_high": np.full(slot.size, domain.open_high & (hi.ravel() >= dhi)),
    }


# --------------------------------------------------------------------------- the vector


def resolve_free(free: Sequence[Free], scenes: Sequence[Scene]) -> Layout:
    """Check the free parameters against every target's scene; choose transforms."""
    if not free:
        raise ConfigError("free", "a fit needs at least one free parameter")
    parts: list[dict[str, Any]] = []
    seen: set[str] = set()
    offset = 0
    for i, f in enumerate(free):
        if f.path in seen:
            _parse_path(f.path, f"free[{i}].path")
            raise ConfigError(f"free[{i}].path", "is listed twice", f.path)
        seen.add(f.path)
        part = _resolve_one(f, i, scenes, offset)
        offset += part["slot"].size
        parts.append(part)
    slots = tuple(p["slot"] for p in parts)

    def joined(key):
        return np.concatenate([p[key] for p in parts])

    low, high, initial = joined("low"), joined("high"), joined("initial")
    scale = None
    if any(p["scale"] is not None for p in parts):
        default = np.asarray(bijections.make_transform(low, high, initial).scale)
        scale = np.concatenate(
            [
                default[p["slot"].offset : p["slot"].offset + p["slot"].size]
                if p["scale"] is None
                else p["scale"]
                for p in parts
            ]
        )
    t = bijections.make_transform(
        low, high, initial, scale, joined("open_low"), joined("open_high")
    )
    return Layout(slots, low, high, initial, joined("truth"), joined("tolerance"), t)


def lit_beams(slots: tuple[Slot, ...]) -> tuple[str, ...]:
    """Beams whose free spectrum parameters may light a bin that was dark at load time.

    A dark bin (`beams.dark_bins`) has tabulated data `<= 0`, so a free `scale`
    (non-negative in a fit) keeps it dark; any other free key of a beam's
    spectrum (its `values`) may not, and that beam is traced in every bin.
    """
    out = []
    for slot in slots:
        parts = slot.path.split(".")
        if len(parts) == 4 and parts[0] == "beams" and parts[2] == "spectrum":
            if parts[3] != "scale" and parts[1] not in out:
                out.append(parts[1])
    return tuple(out)


def set_free(params, slots: tuple[Slot, ...], x):
    """Params with the free parameters' values taken from the flat vector `x`."""
    for s in slots:
        value = x[s.offset : s.offset + s.size].reshape(s.shape)
        if s.index is not None:
            leaf = get_by_path(params, s.path)
            value = leaf.at[s.index].set(value.astype(leaf.dtype))
        params = replace(params, s.path, value)
    return params
