"""Maps between a fit's physical parameters and an unconstrained space.

Solvers step freely in an unconstrained vector `y`; every element of it maps to
a physical value `x` that lies inside that element's bounds, whatever `y` is, so
no step of any solver can produce an unphysical scene:

- both bounds `[lo, hi]`: `x = lo + (hi - lo) * sigmoid(y)`;
- a lower bound only: `x = lo + s * softplus(y)` (and `hi - s * softplus(y)` for an
  upper bound only), where `s` is the element's scale;
- no bound: `x = c + s * y`, centred on the initial value `c`.

Each map is chosen so that `y` is of order 1 over the range a fit explores
(solvers' tolerances and BFGS's first steps assume that). The maps are pure jax
and differentiable everywhere; the bounds, scales and kinds are arrays, so
changing them (another random start) never recompiles a solver step.

`Domain` holds the physical limits of one kind of parameter (widths positive,
reflectances in [0, 1]); `domain_of` finds it from a dotted parameter path:
the scene config's schema bounds every config key, a spectrum's parameters
have their kind's limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.config import schema

__all__ = [
    "Domain",
    "domain_of",
    "Transform",
    "make_transform",
    "to_physical",
    "to_unconstrained",
]

# Element kinds of a transform.
BOUNDED, LOWER, UPPER, FREE = 0, 1, 2, 3


@dataclass(frozen=True)
class Domain:
    """The physically allowed values of one kind of parameter.

    **Arguments:**

    - `low`, `high`: the limits (`None` for none); `"grid_start"`/`"grid_end"`
      stand for the scene's wavelength grid.
    - `open_low`, `open_high`: whether a limit itself is excluded (a width of 0).
    - `what`: a few words for messages ("a reflectance", "a width").
    """

    low: float | str | None = None
    high: float | str | None = None
    open_low: bool = False
    open_high: bool = False
    what: str = "this parameter"

    def resolve(self, grid) -> tuple[float, float]:
        """Numeric limits, with `-inf`/`inf` for none, on a wavelength grid."""

        def value(v, default):
            if v is None:
                return default
            if v == "grid_start":
                return float(grid.start)
            if v == "grid_end":
                return float(grid.end)
            return float(v)

        return value(self.low, -np.inf), value(self.high, np.inf)


_REFLECTANCE = Domain(0.0, 1.0, what="a reflectance")
_NON_NEGATIVE = Domain(0.0, None, what="non-negative")
_IN_GRID = Domain("grid_start", "grid_end", what="a wavelength inside the grid")

# The parameters of a spectrum (`spectrum.parse_spectrum`'s kinds), by key; a
# material's spectra are reflectances, everything else's emit. Every other
# parameter is a key of the scene config, whose `schema.Field` bounds it.
_SPECTRUM = {
    "center": _IN_GRID,
    "width": Domain(0.0, None, open_low=True, what="a width"),
    "temperature": Domain(0.0, None, open_low=True, what="a temperature"),
    "scale": _NON_NEGATIVE,
}
_EMITTED = {key: _NON_NEGATIVE for key in ("value", "values", "peak", "offset")}
_REFLECTED = {key: _REFLECTANCE for key in ("value", "values", "peak", "offset")}


def _schema_field(parts: list[str]) -> tuple[str, schema.Field | None, int]:
    """The scene config key at a parameter path, as the reference writes it
    (`materials.NAME.fluorescence.yield`), its field (`None` if none), and how
    many parts of the path it takes."""
    section = parts[0]
    if section in schema.SECTIONS and len(parts) >= 2:
        return f"{section}.{parts[1]}", schema.SECTIONS[section].get(parts[1]), 2
    if section not in schema.NAMED_SECTIONS or len(parts) < 3:
        return ".".join(parts), None, len(parts)
    field = schema.NAMED_SECTIONS[section].get(parts[2])
    key = f"{section}.NAME.{parts[2]}"
    if field is not None and field.kind == "subtable" and len(parts) >= 4:
        return f"{key}.{parts[3]}", schema.SUBTABLES[field.sub][1].get(parts[3]), 4
    return key, field, 3


def domain_of(path: str) -> Domain:
    """The physical domain of the parameter at a dotted path.

    A spectrum's parameter gets its kind's domain (`_SPECTRUM`; values of a
    material's spectra are reflectances). Any other parameter is a scene
    config key and gets the bounds its `schema.Field` gives it, a wavelength
    (a band's centre, in nm) limited to the scene's grid. No bounds means
    unbounded (positions, rotations, directions).
    """
    parts = path.split("[", 1)[0].split(".")
    key, field, used = _schema_field(parts)
    if field is None or len(parts) > used + (field.kind == "spectrum"):
        return Domain()
    if field.kind == "spectrum":
        spectrum_key = parts[used] if len(parts) > used else ""
        values = _REFLECTED if parts[0] == "materials" else _EMITTED
        return _SPECTRUM.get(spectrum_key) or values.get(spectrum_key) or Domain()
    if field.unit == "nm" and key.endswith("center"):
        return _IN_GRID
    return Domain(
        field.low,
        field.high,
        field.open_low,
        field.open_high,
        what=f"{key} (its range in the scene config)",
    )


class Transform(eqx.Module):
    """Element-wise map of a flat unconstrained vector to physical values.

    All fields are arrays of shape `(n,)`: `kind` (see the module docstring),
    `low`, `high` (finite where used, 0 elsewhere), `scale`, `centre`, and
    `tiny` (the margin kept inside an excluded bound, in units of `scale`).
    """

    kind: jax.Array
    low: jax.Array
    high: jax.Array
    scale: jax.Array
    centre: jax.Array
    tiny: jax.Array


def make_transform(low, high, initial, scale=None, open_low=None, open_high=None) -> Transform:
    """Choose each element's map from its bounds and its initial value.

    **Arguments:**

    - `low`, `high`: `(n,)` bounds, `-inf`/`inf` for none.
    - `initial`: `(n,)` initial physical values, strictly inside finite bounds.
    - `scale`: optional `(n,)` typical step sizes for half- and un-bounded elements
      (default: the distance from the bound, or `max(|initial|, 1)`).
    - `open_low`, `open_high`: `(n,)` whether the bound itself is excluded; a
      half-bounded map then stays a hair (`1e-12 * scale`) inside it.

    **Returns:**

    A `Transform` (float64 numpy-backed arrays).
    """
    low = np.asarray(low, np.float64)
    high = np.asarray(high, np.float64)
    x0 = np.asarray(initial, np.float64)
    n = x0.shape
    has_lo, has_hi = np.isfinite(low), np.isfinite(high)
    kind = np.where(
        has_lo & has_hi, BOUNDED, np.where(has_lo, LOWER, np.where(has_hi, UPPER, FREE))
    )
    if scale is None:
        dist = np.where(has_lo, x0 - np.where(has_lo, low, 0), np.where(has_hi, high - x0, 0))
        typical = np.maximum(np.abs(x0), 1.0)
        scale = np.where(kind == FREE, typical, np.where(dist > 0, dist, typical))
    scale = np.broadcast_to(np.asarray(scale, np.float64), n)
    open_low = np.zeros(n, bool) if open_low is None else np.asarray(open_low, bool)
    open_high = np.zeros(n, bool) if open_high is None else np.asarray(open_high, bool)
    tiny = np.where((kind == LOWER) & open_low | (kind == UPPER) & open_high, 1e-12, 0.0)
    return Transform(
        kind=jnp.asarray(kind, jnp.int32),
        low=jnp.asarray(np.where(has_lo, low, 0.0)),
        high=jnp.asarray(np.where(has_hi, high, 0.0)),
        scale=jnp.asarray(scale),
        centre=jnp.asarray(x0),
        tiny=jnp.asarray(tiny),
    )


def to_physical(t: Transform, y):
    """Physical values of an unconstrained vector (pure, differentiable)."""
    dtype = y.dtype
    lo, hi, s = t.low.astype(dtype), t.high.astype(dtype), t.scale.astype(dtype)
    sp = jax.nn.softplus(y) + t.tiny.astype(dtype)
    return jnp.select(
        [t.kind == BOUNDED, t.kind == LOWER, t.kind == UPPER],
        [lo + (hi - lo) * jax.nn.sigmoid(y), lo + s * sp, hi - s * sp],
        t.centre.astype(dtype) + s * y,
    )


def _softplus_inverse(v):
    # log(exp(v) - 1), stable for large v.
    return v + np.log(-np.expm1(-v))


def to_unconstrained(t: Transform, x) -> np.ndarray:
    """The unconstrained vector of physical values strictly inside the bounds (numpy)."""
    x = np.asarray(x, np.float64)
    kind = np.asarray(t.kind)
    lo, hi = np.asarray(t.low), np.asarray(t.high)
    s, c, tiny = np.asarray(t.scale), np.asarray(t.centre), np.asarray(t.tiny)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (x - lo) / np.where(kind == BOUNDED, hi - lo, 1.0)
        bounded = np.log(frac) - np.log1p(-frac)
        lower = _softplus_inverse(np.maximum((x - lo) / s - tiny, 1e-300))
        upper = _softplus_inverse(np.maximum((hi - x) / s - tiny, 1e-300))
        free = (x - c) / s
    return np.select([kind == BOUNDED, kind == LOWER, kind == UPPER], [bounded, lower, upper], free)
