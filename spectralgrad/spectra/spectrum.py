"""Spectra: the wavelength grid, spectral data, and how scenes describe spectra.

Every spectrum in a scene is represented by its *average over each wavelength bin*
of a `WavelengthGrid`. Tabulated data (named illuminants, ColorChecker patches, CSV
files) is binned once, with numpy, when a scene is loaded; analytic spectra
(constants, sums of Gaussians, black bodies) are binned with jax inside the
renderer, so that they are differentiable in their parameters.

Wavelengths are always in nanometres.
"""

from __future__ import annotations

import functools
import math
import numbers
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erf, erfc

from spectralgrad.config import schema
from spectralgrad.errors import ConfigError, suggest
from spectralgrad.spectra.tables import colour, data_lines, read_text

__all__ = [
    "WavelengthGrid",
    "SpectrumSpec",
    "bin_tabulated",
    "gaussian_bins",
    "blackbody_bins",
    "named_illuminant",
    "illuminant_names",
    "colorchecker_reflectance",
    "colorchecker_names",
    "read_spectrum_csv",
    "parse_spectrum",
    "evaluate_spectrum",
    "evaluate_spectra",
]

DEFAULT_CHART = "ColorChecker N Ohta"
REFERENCE_WAVELENGTH = 560.0  # nm; illuminants and black bodies are 1 here
# Second radiation constant h c / k (exact in the 2019 SI), in nm K.
_C2 = 6.62607015e-34 * 299792458.0 / 1.380649e-23 * 1e9
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class WavelengthGrid:
    """Uniform wavelength bins over which all spectra are averaged.

    The grid is hashable, because it is part of a scene's static structure.

    **Arguments:**

    - `start`: lower edge of the first bin, in nm (at least 200).
    - `end`: upper edge of the last bin, in nm (at most 2000, above `start`).
    - `bins`: number of bins (a positive integer).
    """

    start: float = 360.0
    end: float = 780.0
    bins: int = 42

    def __post_init__(self):
        for name in ("start", "end"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value):
                raise ConfigError("wavelengths", f"{name} must be a finite number", value)
            object.__setattr__(self, name, float(value))
        if not isinstance(self.bins, numbers.Integral) or isinstance(self.bins, bool):
            raise ConfigError("wavelengths", "bins must be an integer", self.bins)
        object.__setattr__(self, "bins", int(self.bins))
        if self.bins < 1:
            raise ConfigError("wavelengths", "bins must be at least 1", self.bins)
        if self.end <= self.start:
            raise ConfigError(
                "wavelengths", "end must be greater than start", (self.start, self.end)
            )
        low, high = schema.WAVELENGTH_RANGE
        if self.start < low or self.end > high:
            raise ConfigError(
                "wavelengths",
                f"the grid must lie within {low:g}-{high:g} nm",
                (self.start, self.end),
            )

    @property
    def edges(self) -> np.ndarray:
        """Bin edges, shape `(bins + 1,)`, in nm."""
        return np.linspace(self.start, self.end, self.bins + 1)

    @property
    def centres(self) -> np.ndarray:
        """Bin centres, shape `(bins,)`, in nm."""
        edges = self.edges
        return 0.5 * (edges[1:] + edges[:-1])

    @property
    def widths(self) -> np.ndarray:
        """Bin widths, shape `(bins,)`, in nm."""
        return np.diff(self.edges)


# --------------------------------------------------------------------------- binning


def bin_tabulated(wavelengths, values, grid: WavelengthGrid | np.ndarray) -> np.ndarray:
    """Average tabulated samples over each bin, exactly.

    The samples define a piecewise-linear function that is zero outside the
    tabulated range `[wavelengths[0], wavelengths[-1]]` (no extrapolation). Its
    integral between each pair of bin edges is computed analytically and divided
    by the bin width, so a bin that lies half outside the data averages in zeros.

    **Arguments:**

    - `wavelengths`: strictly increasing sample wavelengths, shape `(n,)`, n >= 2.
    - `values`: sample values, shape `(n,)`.
    - `grid`: a `WavelengthGrid`, or an increasing array of bin edges.

    **Returns:**

    The bin averages, a float64 array of shape `(bins,)`.
    """
    x = np.asarray(wavelengths, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape or x.size < 2:
        raise ValueError("wavelengths and values must be 1-D of equal length >= 2")
    if not np.all(np.diff(x) > 0):
        raise ValueError("wavelengths must be strictly increasing")
    edges = grid.edges if isinstance(grid, WavelengthGrid) else np.asarray(grid, np.float64)
    dx = np.diff(x)
    slope = np.diff(y) / dx
    knots = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dx)])
    q = np.clip(edges, x[0], x[-1])
    i = np.clip(np.searchsorted(x, q, side="right") - 1, 0, x.size - 2)
    t = q - x[i]
    primitive = knots[i] + t * (y[i] + 0.5 * slope[i] * t)
    return np.diff(primitive) / np.diff(edges)


def _erf_difference(a, b, dtype):
    """`erf(b) - erf(a)` for `a <= b`, accurate in the tails and for `b - a` small."""
    # In a tail, take the difference of erfc on that side to avoid cancellation.
    direct = jnp.where(
        a > 0, erfc(a) - erfc(b), jnp.where(b < 0, erfc(-b) - erfc(-a), erf(b) - erf(a))
    )
    # For a short interval (relative to the Gaussian), integrate exp(-t^2) by its
    # midpoint Taylor series: h f(m) (1 + h^2 (4 m^2 - 2) / 24) + O(h^5 m^4).
    h = b - a
    m = 0.5 * (a + b)
    small = h * jnp.maximum(1.0, jnp.abs(m)) < float(jnp.finfo(dtype).eps) ** 0.2
    h, m = jnp.where(small, h, 0.0), jnp.where(small, m, 0.0)  # keep unused lanes finite
    series = (
        (2.0 / math.sqrt(math.pi))
        * h
        * jnp.exp(-m * m)
        * (1.0 + h * h * (4.0 * m * m - 2.0) / 24.0)
    )
    return jnp.where(small, series, direct)


def gaussian_bins(center, width, peak, edges) -> jnp.ndarray:
    """Bin averages of a sum of Gaussians `peak * exp(-(λ - center)² / (2 width²))`.

    Each Gaussian is integrated over each bin analytically with the error
    function. The difference of error functions is taken on the side of the
    Gaussian where it does not cancel, and by a series when the bin is narrow
    compared with the Gaussian, so far tails and very wide Gaussians stay
    accurate. As `width` tends to zero the result tends to the delta limit (the
    area `peak * width * sqrt(2 pi)` in the bin holding `center`). Widths below
    the square of the dtype's machine epsilon (zero and negative ones included)
    are clamped to it, so values and gradients are always finite.

    **Arguments:**

    - `center`: centres in nm, shape `(K,)` or scalar.
    - `width`: standard deviations in nm, shape `(K,)` or scalar.
    - `peak`: peak values, shape `(K,)` or scalar.
    - `edges`: bin edges in nm, shape `(bins + 1,)`.

    **Returns:**

    The bin averages of the sum, shape `(bins,)`, in the dtype of the parameters.
    """
    dtype = jnp.result_type(center, width, peak)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    c = jnp.atleast_1d(jnp.asarray(center, dtype))[:, None]
    w = jnp.atleast_1d(jnp.asarray(width, dtype))[:, None]
    p = jnp.atleast_1d(jnp.asarray(peak, dtype))[:, None]
    edges = jnp.asarray(edges, dtype)
    lo, hi = edges[:-1], edges[1:]
    w = jnp.maximum(w, jnp.finfo(dtype).eps ** 2)
    scale = math.sqrt(2.0) * w
    diff = _erf_difference((lo - c) / scale, (hi - c) / scale, dtype)
    area = p * w * math.sqrt(math.pi / 2.0) * diff
    return jnp.sum(area, axis=0) / (hi - lo)


def blackbody_bins(temperature, edges) -> jnp.ndarray:
    """Bin averages of Planck's law, normalised to 1 at 560 nm.

    The spectral radiance of a black body is averaged over each bin by 8-node
    Gauss-Legendre quadrature and divided by its value at exactly 560 nm. The
    ratio is computed in log space and saturates at the square root of the
    largest float (about 1e19 in float32, reached only below about 170 K on a
    visible grid); temperatures are clamped to at least 1 K. So values and
    gradients are always finite.

    **Arguments:**

    - `temperature`: the temperature in kelvin, a scalar.
    - `edges`: bin edges in nm, shape `(bins + 1,)`.

    **Returns:**

    The normalised bin averages, shape `(bins,)`, in the dtype of `temperature`.
    """
    dtype = jnp.result_type(temperature)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    t = jnp.maximum(jnp.asarray(temperature, dtype), 1.0)
    edges = jnp.asarray(edges, dtype)
    mid = 0.5 * (edges[1:] + edges[:-1])
    half = 0.5 * (edges[1:] - edges[:-1])
    lam = mid[:, None] + half[:, None] * jnp.asarray(_GL_NODES, dtype)
    x_ref = _C2 / (REFERENCE_WAVELENGTH * t)
    x = _C2 / (lam * t)
    # B(λ)/B(560) = (560/λ)^5 exp(x_ref - x) (1 - exp(-x_ref)) / (1 - exp(-x))
    log_ratio = (
        5.0 * jnp.log(REFERENCE_WAVELENGTH / lam)
        + (_C2 / t) * (1.0 / REFERENCE_WAVELENGTH - 1.0 / lam)
        + jnp.log(-jnp.expm1(-x_ref))
        - jnp.log(-jnp.expm1(-x))
    )
    log_ratio = jnp.minimum(log_ratio, 0.5 * math.log(float(jnp.finfo(dtype).max)))
    return 0.5 * jnp.sum(jnp.asarray(_GL_WEIGHTS, dtype) * jnp.exp(log_ratio), axis=1)


# ------------------------------------------------------------------------ spectral data


def illuminant_names() -> list[str]:
    """The names of colour-science's illuminant spectra (`D65`, `A`, `FL2`, ...)."""
    return list(colour.SDS_ILLUMINANTS)


def _lookup(name: object, valid: list[str], where: str, what: str) -> str:
    if not isinstance(name, str):
        raise ConfigError(where, f"{what} name must be a string", name)
    if name in valid:
        return name
    folded = [v for v in valid if v.casefold() == name.casefold()]
    if len(folded) == 1:
        return folded[0]
    raise ConfigError(where, f"unknown {what} '{name}'{suggest(name, valid)}")


def named_illuminant(name: str, *, where: str = "illuminant") -> tuple[np.ndarray, np.ndarray]:
    """A CIE (or other) illuminant spectrum from colour-science, 1 at 560 nm.

    Names are matched exactly, or else case-insensitively.

    **Arguments:**

    - `name`: a key of `colour.SDS_ILLUMINANTS`, e.g. `"D65"`, `"A"`, `"LED-B1"`.
    - `where`: the config key to name in an error.

    **Returns:**

    `(wavelengths, values)`, float64 arrays, scaled so the linear interpolant is 1
    at 560 nm.
    """
    sd = colour.SDS_ILLUMINANTS[_lookup(name, illuminant_names(), where, "illuminant")]
    wavelengths = np.array(sd.wavelengths, dtype=np.float64)
    values = np.array(sd.values, dtype=np.float64)
    return wavelengths, values / np.interp(REFERENCE_WAVELENGTH, wavelengths, values)


def colorchecker_names(chart: str = DEFAULT_CHART) -> list[str]:
    """The patch names of a ColorChecker chart in `colour.SDS_COLOURCHECKERS`."""
    chart = _lookup(chart, list(colour.SDS_COLOURCHECKERS), "chart", "chart")
    return list(colour.SDS_COLOURCHECKERS[chart])


def colorchecker_reflectance(
    name: str, chart: str = DEFAULT_CHART, *, where: str = "colorchecker"
) -> tuple[np.ndarray, np.ndarray]:
    """The reflectance of a ColorChecker patch, as tabulated by colour-science.

    **Arguments:**

    - `name`: the patch name, e.g. `"dark skin"`, `"neutral 5 (.70 D)"`.
    - `chart`: a key of `colour.SDS_COLOURCHECKERS`.
    - `where`: the config key to name in an error (`.name` or `.chart` is added).

    **Returns:**

    `(wavelengths, values)`, float64 arrays of the unscaled reflectance.
    """
    chart = _lookup(chart, list(colour.SDS_COLOURCHECKERS), f"{where}.chart", "chart")
    patches = colour.SDS_COLOURCHECKERS[chart]
    sd = patches[_lookup(name, list(patches), f"{where}.name", "patch")]
    return np.array(sd.wavelengths, dtype=np.float64), np.array(sd.values, dtype=np.float64)


def read_spectrum_csv(path: str | pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a spectrum from a two-column CSV file.

    Each row is `wavelength_nm,value`. The first row may be a header; blank lines
    and lines starting with `#` are skipped. Wavelengths must strictly increase
    and every number must be finite.

    **Arguments:**

    - `path`: the file.

    **Returns:**

    `(wavelengths, values)`, float64 arrays.
    """
    where = str(path)
    text = read_text(path, where, "spectrum file not found", "cannot read spectrum file")
    rows: list[tuple[float, float]] = []
    first = True
    for number, line, fields in data_lines(text):
        try:
            if len(fields) != 2:
                raise ValueError
            row = (float(fields[0]), float(fields[1]))
        except ValueError:
            if first and not any(_parses_as_float(field) for field in fields):
                first = False  # a header line
                continue
            raise ConfigError(
                f"{where}:{number}", "expected two comma-separated numbers", line
            ) from None
        first = False
        if not all(math.isfinite(v) for v in row):
            raise ConfigError(f"{where}:{number}", "numbers must be finite", line)
        rows.append(row)
    if len(rows) < 2:
        raise ConfigError(where, "a spectrum needs at least two rows", len(rows))
    data = np.array(rows, dtype=np.float64)
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0)) + 1
        raise ConfigError(
            where, "wavelengths must strictly increase", (data[bad - 1, 0], data[bad, 0])
        )
    return data[:, 0], data[:, 1]


def _parses_as_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------ config-level specs


@dataclass(frozen=True)
class SpectrumSpec:
    """The static part of a spectrum in a scene: what kind it is and a label.

    The numbers live in a separate params dict, so a scene can be optimised
    without recompiling. The label never holds parameter values.

    **Arguments:**

    - `kind`: `"constant"`, `"gaussian"`, `"blackbody"` or `"tabulated"`.
    - `label`: a name for messages, e.g. `"D65"`, `"colorchecker:dark skin"`.
    """

    kind: str
    label: str


def _number(table: Mapping, key: str, where: str) -> np.ndarray:
    """A spectrum table's number, checked by its schema field (`schema.spectrum_field`)."""
    value = schema.check_number(table[key], f"{where}.{key}", schema.spectrum_field(key))
    return np.asarray(float(value), dtype=np.float64)


def _numbers(table: Mapping, key: str, where: str) -> np.ndarray:
    value = table[key]
    items = value if isinstance(value, list | tuple) else [value]
    if not items or not all(_is_number(v) and math.isfinite(v) for v in items):
        raise ConfigError(
            f"{where}.{key}", "expected a finite number or a non-empty list of them", value
        )
    return np.asarray(items, dtype=np.float64)


Parsed = tuple[SpectrumSpec, dict[str, np.ndarray]]


def _parse_constant(value: Mapping, where: str, base_dir, grid) -> Parsed:
    return SpectrumSpec("constant", "constant"), {"value": _number(value, "value", where)}


def _parse_gaussian(value: Mapping, where: str, base_dir, grid) -> Parsed:
    arrays = {key: _numbers(value, key, where) for key in ("center", "width", "peak")}
    count = max(a.size for a in arrays.values())
    for key, array in arrays.items():
        if array.size not in (1, count):
            raise ConfigError(
                f"{where}.{key}", f"expected {count} values like the longest list", array.size
            )
        arrays[key] = np.broadcast_to(array, (count,)).copy()
    if np.any(arrays["width"] <= 0):
        raise ConfigError(f"{where}.width", "widths must be positive", value["width"])
    if "offset" in value:
        arrays["offset"] = _number(value, "offset", where)
    return SpectrumSpec("gaussian", f"gaussian({count})"), arrays


def _parse_blackbody(value: Mapping, where: str, base_dir, grid) -> Parsed:
    return SpectrumSpec("blackbody", "blackbody"), {
        "temperature": _number(value, "temperature", where)
    }


def _tabulated(label: str, wl, values, grid: WavelengthGrid) -> Parsed:
    return SpectrumSpec("tabulated", label), {"values": bin_tabulated(wl, values, grid)}


def _parse_illuminant(value: Mapping, where: str, base_dir, grid) -> Parsed:
    name = _lookup(value["name"], illuminant_names(), f"{where}.name", "illuminant")
    return _tabulated(name, *named_illuminant(name, where=f"{where}.name"), grid)


def _parse_colorchecker(value: Mapping, where: str, base_dir, grid) -> Parsed:
    chart = value.get("chart", DEFAULT_CHART)
    wl, values = colorchecker_reflectance(value["name"], chart, where=where)
    return _tabulated(f"colorchecker:{value['name']}", wl, values, grid)


def _parse_csv(value: Mapping, where: str, base_dir, grid) -> Parsed:
    file = value["file"]
    if not isinstance(file, str) or not file:
        raise ConfigError(f"{where}.file", "expected a file path", file)
    wl, values = read_spectrum_csv(pathlib.Path(base_dir) / file)
    return _tabulated(f"csv:{file}", wl, values, grid)


# A parser per spectrum kind of the schema (`schema.SPECTRUM_KINDS`): the table's
# keys are checked before it runs; `scale` is added after.
_PARSERS = {
    "constant": _parse_constant,
    "gaussian": _parse_gaussian,
    "blackbody": _parse_blackbody,
    "illuminant": _parse_illuminant,
    "colorchecker": _parse_colorchecker,
    "csv": _parse_csv,
}
assert tuple(_PARSERS) == tuple(schema.SPECTRUM_KINDS)


def parse_spectrum(
    value: Any, where: str, base_dir: pathlib.Path, grid: WavelengthGrid
) -> tuple[SpectrumSpec, dict[str, np.ndarray]]:
    """Turn a spectrum as written in a scene file into a spec and its params.

    Accepted forms: a number (a constant); a string (a named illuminant); or a
    table with a `type` of `constant` (`value`), `gaussian` (`center`, `width`,
    `peak` as numbers or equal-length lists, optional `offset`), `blackbody`
    (`temperature` in K), `illuminant` (`name`), `colorchecker` (`name`,
    optional `chart`) or `csv` (`file`, relative to `base_dir`). Any table may
    have a `scale` that multiplies the spectrum. Optional keys appear in the
    params only when they are given. Tabulated data is binned onto `grid` here.

    **Arguments:**

    - `value`: the parsed TOML value.
    - `where`: its dotted key path, for errors.
    - `base_dir`: the directory that relative file paths are resolved against.
    - `grid`: the wavelength grid.

    **Returns:**

    `(spec, params)`, where params maps names to float64 numpy arrays.

    **Raises:**

    `ConfigError` naming the offending key for any malformed value.
    """
    if _is_number(value):
        value = schema.check_number(value, where, schema.spectrum_field(""))
        return SpectrumSpec("constant", "constant"), {"value": np.asarray(float(value))}
    if isinstance(value, str):
        name = _lookup(value, illuminant_names(), where, "illuminant")
        return _tabulated(name, *named_illuminant(name, where=where), grid)
    kind = _kind(value, where)
    spec, params = _PARSERS[kind](value, where, base_dir, grid)
    if "scale" in value:
        params["scale"] = _number(value, "scale", where)
    return spec, params


def _kind(value: Any, where: str) -> str:
    """A spectrum table's `type`, its keys checked against the schema's for that kind."""
    kinds = schema.SPECTRUM_KINDS
    if not isinstance(value, Mapping):
        raise ConfigError(
            where, "expected a number, an illuminant name or a table with a 'type'", value
        )
    if "type" not in value:
        raise ConfigError(where, f"missing 'type' (one of {', '.join(kinds)})")
    kind = value["type"]
    if not isinstance(kind, str) or kind not in kinds:
        hint = suggest(kind, kinds) if isinstance(kind, str) else ""
        raise ConfigError(
            f"{where}.type", f"unknown spectrum type (one of {', '.join(kinds)}){hint}", kind
        )
    keys = schema.spectrum_keys(kind)
    for key in value:
        if key not in keys:
            raise ConfigError(
                f"{where}.{key}", f"unknown key for a {kind} spectrum{suggest(str(key), keys)}"
            )
    for key, field in kinds[kind].items():
        if field.required and key not in value:
            raise ConfigError(f"{where}.{key}", f"missing for a {kind} spectrum")
    return kind


def evaluate_spectrum(spec: SpectrumSpec, params: Mapping[str, Any], edges) -> jnp.ndarray:
    """The bin averages of a parsed spectrum; pure and jit-safe.

    **Arguments:**

    - `spec`: the static spec from `parse_spectrum`.
    - `params`: its params (numpy arrays or jax arrays/tracers, float32 or float64).
    - `edges`: bin edges in nm, shape `(bins + 1,)`; cast to the params' dtype.

    **Returns:**

    An array of shape `(bins,)` in the dtype of the params.
    """
    dtype = jnp.result_type(*params.values())
    edges = jnp.asarray(edges, dtype)
    bins = edges.shape[0] - 1
    if spec.kind == "constant":
        out = jnp.broadcast_to(jnp.asarray(params["value"], dtype), (bins,))
    elif spec.kind == "gaussian":
        out = gaussian_bins(params["center"], params["width"], params["peak"], edges)
        if "offset" in params:
            out = out + params["offset"]
    elif spec.kind == "blackbody":
        out = blackbody_bins(params["temperature"], edges)
    elif spec.kind == "tabulated":
        out = jnp.asarray(params["values"], dtype)
    else:
        raise ValueError(f"unknown spectrum kind {spec.kind!r}")
    if "scale" in params:
        out = out * params["scale"]
    return out.astype(dtype)


@functools.partial(jax.jit, static_argnums=0)
def evaluate_spectra(specs: tuple[SpectrumSpec, ...], params: list, edges) -> list[jnp.ndarray]:
    """`evaluate_spectrum` of several spectra as one compiled program, for
    concrete values (load-time checks and probes): run eagerly, each operation
    of a spectrum compiles a program of its own, tens of milliseconds each.

    **Arguments:**

    - `specs`: a tuple of static specs (the program is compiled once per tuple).
    - `params`: a list of their params, one dict per spec.
    - `edges`: bin edges in nm, shape `(bins + 1,)`.

    **Returns:**

    A list of `(bins,)` arrays, one per spec.
    """
    return [evaluate_spectrum(spec, p, edges) for spec, p in zip(specs, params)]
