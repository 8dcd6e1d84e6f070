"""Fluorescence: re-radiation matrices, their O(N) application, and the UV grid.

A material maps an incident spectrum `E` (bin averages, power per nm) to an
outgoing one `M @ E`, with `M = diag(r) + F`: `r` is what the substrate reflects
and `F` is what the fluorophore re-emits. Row `i` of `F` is an emission bin,
column `j` an excitation bin.

**The Gaussian form.** An excitation (absorption) band
`a(λ) = absorption * exp(-(λ - excitation_center)² / (2 excitation_width²))`
absorbs a fraction `a_j` of the light in bin `j`; the rest meets the substrate,
so `r = Kd * (1 - a)`. Of the absorbed photons a fraction `yield` is re-emitted,
with the wavelength distribution of a unit-area Gaussian `g` (emission centre and
width). A photon emitted at `λ_i` carries `λ_j / λ_i` of the energy of one absorbed
at `λ_j`. So

    F_ij = (g_i / (Δ_i λ_i)) * S_ij * (yield * a_j * λ_j * Δ_j)

where `g_i` is the emission band's mass in bin `i`, `Δ` are bin widths, `λ` bin
centres, and `S` is the Stokes mask: 1 for `i > j` (emission bin longer than the
excitation bin), 0 for `i < j`, and 1/2 on the diagonal — when both wavelengths
fall in the same bin, half of the pairs (uniform within the bin) have the
emission at the longer wavelength. Photons that the Stokes rule forbids (the part
of the emission band below the excitation wavelength) and those of the band that
fall off the grid are not emitted: the effective yield falls where the bands
overlap, never rises.

For any parameter values (absorption and yield are clipped to [0, 1], widths to a
tiny positive floor) this makes `F` non-negative and lower-triangular, with

- emitted photons per excitation bin `<= yield * absorbed photons`, so emitted
  energy `<= yield * absorbed energy * λ_in / λ_out`;
- reflected + emitted `<= Kd (1 - a) + a <= 1` times the incident energy.

`F` is rank one times the triangular mask, so `F @ E` is a cumulative sum and
`C @ F` a reversed one: O(N), never an N x N product (`apply`, `fold_observer`).

**The dense form.** A measured excitation x emission matrix (`read_matrix_csv`)
is averaged over each pair of bins (`resample_matrix`); it holds only the
re-radiated part, and `diffuse` is the measured reflectance, taken as it is.

**The UV grid.** `choose_grid` extends a grid whose `start` is `"auto"` from 360
down to 300 nm (keeping the bin width) when the scene has a fluorescent material
and a source that emits below 360 nm. The CIE 1931 colour matching functions are
tabulated from 360 nm, so light below it is seen only through what it makes
fluoresce.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.config import schema
from spectralgrad.errors import ConfigError
from spectralgrad.spectra.spectrum import (
    WavelengthGrid,
    _erf_difference,
    bin_tabulated,
    evaluate_spectra,
    gaussian_bins,
    parse_spectrum,
)
from spectralgrad.spectra.tables import data_lines, read_text

__all__ = [
    "GAUSSIAN_KEYS",
    "Reradiation",
    "gaussian_reradiation",
    "dense_reradiation",
    "apply",
    "fold_observer",
    "dense_matrix",
    "reradiation_matrix",
    "stokes_mask",
    "read_matrix_csv",
    "resample_matrix",
    "photon_fractions",
    "UV_START",
    "VISIBLE_START",
    "choose_grid",
]

# The Gaussian form's parameters: the keys of [materials.NAME.fluorescence] in the schema.
GAUSSIAN_KEYS = tuple(k for k, f in schema.FLUORESCENCE.items() if "gaussian" in f.only_for)
VISIBLE_START = 360.0  # nm: where the CIE 1931 tables begin
UV_START = 300.0  # nm: how far an automatic grid reaches into the ultraviolet
_UV_FRACTION = 1e-3  # a source "emits in the UV" above this fraction of its visible power


class Reradiation(NamedTuple):
    """One fluorescent material's re-radiation on a grid (`M = diag(Kd * remain) + F`).

    - `remain`: (N,) the fraction of incident light the fluorophore leaves to the
      substrate (`1 - a` for the Gaussian form, ones for a measured matrix).
    - `excite`: (N,) `yield * a_j * λ_j * Δ_j` (Gaussian form), else `None`.
    - `emit`: (N,) `g_i / (Δ_i λ_i)` (Gaussian form), else `None`.
    - `matrix`: (N, N) the dense `F` (measured form), else `None`.
    """

    remain: jax.Array
    excite: jax.Array | None = None
    emit: jax.Array | None = None
    matrix: jax.Array | None = None


def _cumsum(x, reverse: bool = False):
    """Cumulative sum along the last axis: a parallel prefix scan.

    `jnp.cumsum` lowers to a windowed reduction, which XLA:CPU runs 2-4x slower
    than this scan at N = 512 and beyond; both differentiate the same way.
    """
    return jax.lax.associative_scan(jnp.add, x, reverse=reverse, axis=x.ndim - 1)


def _centres_widths(edges):
    return 0.5 * (edges[1:] + edges[:-1]), edges[1:] - edges[:-1]


def _gaussian_mass(center, width, edges):
    """The mass of a unit-area Gaussian in each bin (sums to at most 1)."""
    dtype = edges.dtype
    w = jnp.maximum(width, jnp.finfo(dtype).eps ** 2)
    scale = math.sqrt(2.0) * w
    return 0.5 * _erf_difference((edges[:-1] - center) / scale, (edges[1:] - center) / scale, dtype)


def gaussian_reradiation(params: Mapping[str, Any], edges) -> Reradiation:
    """The low-rank factors of a Gaussian fluorophore (pure, jit-safe).

    Out-of-range values cannot break the physics: `absorption` and `yield` are
    clipped to [0, 1] and widths to a tiny positive floor (as `gaussian_bins`).

    **Arguments:**

    - `params`: the six `GAUSSIAN_KEYS` (scalars; centres and widths in nm).
    - `edges`: bin edges in nm, shape `(N + 1,)`; cast to the params' dtype.

    **Returns:**

    A `Reradiation` with `remain`, `excite` and `emit`.
    """
    dtype = jnp.result_type(*(params[k] for k in GAUSSIAN_KEYS))
    edges = jnp.asarray(edges, dtype)
    lam, delta = _centres_widths(edges)
    peak = jnp.clip(params["absorption"], 0.0, 1.0)
    quantum_yield = jnp.clip(params["yield"], 0.0, 1.0)
    a = gaussian_bins(params["excitation_center"], params["excitation_width"], 1.0, edges)
    remain = 1.0 - peak * jnp.clip(a, 0.0, 1.0)
    # What is absorbed is exactly what the reflectance loses (1 - remain, rounded
    # once), so the photon budget holds to the last bit.
    absorbed = 1.0 - remain
    mass = _gaussian_mass(params["emission_center"], params["emission_width"], edges)
    return Reradiation(
        remain=remain,
        excite=quantum_yield * absorbed * lam * delta,
        emit=mass / (delta * lam),
    )


def dense_reradiation(matrix) -> Reradiation:
    """A measured re-radiation matrix `F` (N, N) as a `Reradiation`."""
    matrix = jnp.asarray(matrix)
    return Reradiation(remain=jnp.ones(matrix.shape[0], matrix.dtype), matrix=matrix)


def apply(rr: Reradiation, reflectance, spectrum):
    """The outgoing spectrum `M @ E` = reflected + re-emitted, in O(N) for the Gaussian form.

    **Arguments:**

    - `rr`: the material's `Reradiation`.
    - `reflectance`: (N,) the substrate's reflectance `Kd`.
    - `spectrum`: (..., N) incident spectra (bin averages).

    **Returns:**

    (..., N) outgoing spectra.
    """
    reflected = reflectance * rr.remain * spectrum
    if rr.matrix is not None:
        return reflected + spectrum @ rr.matrix.T
    x = rr.excite * spectrum
    # Σ_{j<i} x_j + x_i / 2 (the Stokes mask); never negative, since every
    # partial sum of non-negative terms that includes x_i is at least x_i.
    below = _cumsum(x) - 0.5 * x
    return reflected + rr.emit * below


def fold_observer(cmf, rr: Reradiation):
    """`C @ F`: the XYZ the fluorophore emits per unit incident power in each bin.

    O(N) for the Gaussian form (a reversed cumulative sum over emission bins).

    **Arguments:**

    - `cmf`: (3, N) the observer's matrix.
    - `rr`: the material's `Reradiation`.

    **Returns:**

    (3, N).
    """
    if rr.matrix is not None:
        return cmf @ rr.matrix
    g = cmf * rr.emit
    above = _cumsum(g, reverse=True) - 0.5 * g
    return above * rr.excite


def stokes_mask(n: int, dtype=jnp.float64):
    """(n, n) `S`: 1 below the diagonal (emission bin longer), 1/2 on it, 0 above."""
    return jnp.tril(jnp.ones((n, n), dtype), -1) + 0.5 * jnp.eye(n, dtype=dtype)


def dense_matrix(rr: Reradiation):
    """The (N, N) re-emission matrix `F` (for tests and benchmarks; O(N²))."""
    if rr.matrix is not None:
        return rr.matrix
    n = rr.emit.shape[0]
    return rr.emit[:, None] * stokes_mask(n, rr.emit.dtype) * rr.excite[None, :]


def reradiation_matrix(rr: Reradiation, reflectance):
    """The full (N, N) `M = diag(Kd * remain) + F` (for tests; O(N²))."""
    return jnp.diag(reflectance * rr.remain) + dense_matrix(rr)


def photon_fractions(matrix, edges) -> np.ndarray:
    """Per excitation bin, the photons `F` emits per incident photon (numpy).

    `sum_i F_ij Δ_i λ_i / (Δ_j λ_j)`; for the Gaussian form it is at most
    `yield * a_j`.
    """
    matrix = np.asarray(matrix, np.float64)
    edges = np.asarray(edges, np.float64)
    lam, delta = 0.5 * (edges[1:] + edges[:-1]), np.diff(edges)
    return (delta * lam) @ matrix / (delta * lam)


# ------------------------------------------------------------------- measured data


def read_matrix_csv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a measured excitation x emission matrix from a CSV file.

    The first row holds the emission wavelengths (its first cell is a label and
    is ignored); every other row is an excitation wavelength followed by one
    value per emission wavelength: `D(λ_in, λ_out)`, the spectral power emitted
    at `λ_out` (per nm) per unit power incident at `λ_in` (per nm), in 1/nm.
    Lines starting with `#` and blank lines are skipped. Wavelengths must
    strictly increase; values must be finite and non-negative.

    **Returns:**

    `(excitation (n,), emission (m,), values (n, m))`, float64.
    """
    where = str(path)
    text = read_text(path, where, "matrix file not found", "cannot read matrix file")
    rows = [(number, cells) for number, _, cells in data_lines(text)]
    if len(rows) < 3:
        raise ConfigError(where, "a matrix needs a header row and at least two rows", len(rows))

    def numbers(cells, number):
        try:
            values = np.array([float(c) for c in cells], np.float64)
        except ValueError:
            raise ConfigError(f"{where}:{number}", "expected numbers", ",".join(cells)) from None
        if not np.all(np.isfinite(values)):
            raise ConfigError(f"{where}:{number}", "numbers must be finite", ",".join(cells))
        return values

    header_line, header = rows[0]
    emission = numbers(header[1:], header_line)
    if emission.size < 2:
        raise ConfigError(f"{where}:{header_line}", "need at least two emission wavelengths")
    excitation, values = [], []
    for number, cells in rows[1:]:
        if len(cells) != emission.size + 1:
            raise ConfigError(
                f"{where}:{number}",
                f"expected {emission.size + 1} columns like the header",
                len(cells),
            )
        row = numbers(cells, number)
        if np.any(row[1:] < 0):
            raise ConfigError(f"{where}:{number}", "values must be non-negative", float(row.min()))
        excitation.append(row[0])
        values.append(row[1:])
    excitation = np.array(excitation)
    for name, wl in (("excitation", excitation), ("emission", emission)):
        if np.any(np.diff(wl) <= 0):
            raise ConfigError(where, f"{name} wavelengths must strictly increase", wl.tolist())
    return excitation, emission, np.array(values)


def resample_matrix(excitation, emission, values, grid: WavelengthGrid) -> np.ndarray:
    """A measured matrix as `F` on a grid: averaged over each pair of bins.

    The samples define a bilinear function, zero outside the tabulated range;
    samples with an emission wavelength below the excitation are set to zero
    first, and after averaging, bin pairs whose emission bin lies below the
    excitation bin are zero (Stokes). The diagonal bins keep their average.

    **Returns:**

    (N, N) float64 `F` (emission x excitation), with `F_ij = D̄_ji Δ_j`, so that
    `F @ E` is the emitted spectrum (bin averages) for incident bin averages `E`.
    """
    values = np.where(emission[None, :] >= excitation[:, None], values, 0.0)
    by_emission = np.stack([bin_tabulated(emission, row, grid) for row in values])
    averaged = np.stack(
        [bin_tabulated(excitation, col, grid) for col in by_emission.T], axis=1
    )  # (excitation bin, emission bin)
    matrix = averaged.T * grid.widths[None, :]
    return np.tril(matrix)


# ------------------------------------------------------------------ the UV grid


def _uv_fraction(value, where, base_dir, end) -> float:
    """UV (300-360 nm) power of a source spectrum as a fraction of its visible power."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return 0.0  # a constant has no extent of its own: equal energy on whatever grid
    if isinstance(value, Mapping) and value.get("type") == "constant":
        return 0.0
    probe = WavelengthGrid(UV_START, max(end, VISIBLE_START + 1.0), 200)
    spec, leaves = parse_spectrum(value, where, base_dir, probe)
    values = np.abs(np.asarray(evaluate_spectra((spec,), [leaves], probe.edges)[0], np.float64))
    uv = probe.centres < VISIBLE_START
    visible = values[~uv].sum()
    total = values[uv].sum()
    if visible <= 0:
        return math.inf if total > 0 else 0.0
    return float(total / visible)


def choose_grid(
    wavelengths: Mapping[str, Any],
    sources: list[tuple[str, Any, float]],
    fluorescent: list[str],
    base_dir,
) -> tuple[WavelengthGrid, str]:
    """The scene's wavelength grid, extended into the UV when that can matter.

    An explicit `start` always wins. With `start = "auto"`, `bins` covers
    360 nm to `end`; when some material fluoresces and some source with a
    non-zero intensity emits below 360 nm (more than 1/1000 of its visible
    power; a constant spectrum does not count), bins of the same width are added
    below 360 nm down to 300 nm or just past it (never below 200 nm).

    **Arguments:**

    - `wavelengths`: the validated `[wavelengths]` table.
    - `sources`: `(config path, spectrum as written, intensity)` of every light source.
    - `fluorescent`: the names of the fluorescent materials.
    - `base_dir`: where relative file paths are resolved.

    **Returns:**

    `(grid, note)`: the grid and one line saying how it was chosen.
    """
    start, end, bins = wavelengths["start"], wavelengths["end"], wavelengths["bins"]
    if start != "auto":
        return WavelengthGrid(start, end, bins), "start set in the config"
    if end <= VISIBLE_START:
        raise ConfigError("wavelengths.end", "must be above 360 with start = 'auto'", end)
    width = (end - VISIBLE_START) / bins
    if not fluorescent:
        return WavelengthGrid(VISIBLE_START, end, bins), "visible only: no fluorescent material"
    emitters = [
        where
        for where, value, intensity in sources
        if intensity > 0 and _uv_fraction(value, where, base_dir, end) > _UV_FRACTION
    ]
    extra = min(math.ceil((VISIBLE_START - UV_START) / width - 1e-9), int(160.0 // width))
    if not emitters:
        return WavelengthGrid(
            VISIBLE_START, end, bins
        ), "visible only: no source emits below 360 nm"
    if extra <= 0:
        return (
            WavelengthGrid(VISIBLE_START, end, bins),
            f"visible only: bins of {width:g} nm are too wide to extend into the UV",
        )
    low = VISIBLE_START - extra * width
    verb = "emits" if len(emitters) == 1 else "emit"
    note = f"extended to {low:g} nm: {', '.join(emitters)} {verb} below 360 nm"
    return WavelengthGrid(low, end, bins + extra), note
