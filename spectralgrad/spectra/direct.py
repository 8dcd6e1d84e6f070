"""Direct light folded at 1 nm: the colour of each (material, light) pair, exact.

`materials.fold` folds every light and material spectrum with the observer once
per parameter change. On the render's bins that fold carries the bins' error:
a product of bin averages is not the bin average of the product, so colours
move with the bin count. With `render.direct_light = "exact"` (the default) the
Phong lights' diffuse and specular colours, the ambient colour and a
fluorescent material's re-emission under them are folded instead on a fine
grid of 1 nm cells centred on whole nanometres (`fine_grid`), with the observer
of `observer.fine_matrix` (the image's response at 1 nm, or per-bin
averages for spectral images):

- a constant is its value; a sum of Gaussians is averaged over each 1 nm cell
  with the error function (exact area, also for widths under 1 nm); a black
  body is averaged over each cell by 8-node Gauss-Legendre quadrature;
- tabulated data (named illuminants, ColorChecker patches, CSV files) is
  sampled at whole nanometres with colour-science's own interpolant (the one
  colour-science attaches to its data: linear for illuminants, Sprague for
  ColorChecker patches; for a CSV file Sprague if its samples are uniform, a
  cubic spline otherwise; linear for fewer than six samples) and, inside the
  observer's range (360-830 nm), extended beyond its ends with its end values
  as colour-science's `align` does; below 360 nm a table is zero beyond its
  data (no data means no emission there);
- the binned `values` of a tabulated spectrum (the params a fit may free) act
  as a per-bin offset on those samples: each fine sample inside the render's
  grid adds its bin's `values - values at load`. At the loaded values the
  offset is zero and the fold is the table's; a fitted table moves by bins;
- a Gaussian fluorophore is `fluorescence.gaussian_reradiation` on the 1 nm
  cells (Stokes mask, photon-energy ratio `λ_in / λ_out`); a measured matrix is
  resampled onto them (`fluorescence.resample_matrix`).

The fine grid spans 360-830 nm, the observer's range; when a material
fluoresces it starts at 201 nm, so a source emitting anywhere in the UV a grid
may hold excites it even where the matching functions are zero.

Only `Folded.ambient`, `.diffuse` and `.specular` change. `Folded.response`
stays on the render's bins: light traced per wavelength (beams through glass)
is deposited per bin and goes through it. `render.direct_light = "bins"` keeps
the fold on the render's bins (the images of earlier versions, bit for bit).
"""

from __future__ import annotations

import math
import pathlib
import warnings

import jax.numpy as jnp
import numpy as np

from spectralgrad.spectra import fluorescence
from spectralgrad.spectra.materials import Folded, Spectra, fold
from spectralgrad.spectra.spectrum import (
    DEFAULT_CHART,
    WavelengthGrid,
    colorchecker_reflectance,
    evaluate_spectrum,
    named_illuminant,
    read_spectrum_csv,
)
from spectralgrad.spectra.tables import colour

__all__ = [
    "DIRECT_LIGHT",
    "FINE_STEP",
    "fine_grid",
    "tabulated_data",
    "fine_samples",
    "fine_data",
    "evaluate_fine",
    "exact_fold",
]

DIRECT_LIGHT = ("exact", "bins")
FINE_STEP = 1.0  # nm
FINE_LOW = 360  # nm: the first fine sample (the matching functions start here)
FINE_LOW_UV = 201  # nm: the first fine sample of a scene with a fluorescent material
FINE_HIGH = 830  # nm: the last fine sample (the matching functions end here)


def fine_grid(fluorescent: bool) -> WavelengthGrid:
    """1 nm cells centred on whole nanometres, 360-830 nm (201-830 nm if `fluorescent`)."""
    low = FINE_LOW_UV if fluorescent else FINE_LOW
    return WavelengthGrid(low - 0.5, FINE_HIGH + 0.5, FINE_HIGH - low + 1)


def tabulated_data(value, base_dir) -> tuple[np.ndarray, np.ndarray, type | None]:
    """The samples behind a tabulated spectrum as written (already validated).

    Returns `(wavelengths, values, interpolator)`: the interpolator colour-science
    attaches to its own data (linear for illuminants, as CIE 015 recommends;
    Sprague for ColorChecker patches), `None` for a CSV file.
    """
    if isinstance(value, str) or value["type"] == "illuminant":
        name = value if isinstance(value, str) else value["name"]
        wl, values = named_illuminant(name)
        return wl, values, _colour_interpolator(colour.SDS_ILLUMINANTS, name)
    if value["type"] == "colorchecker":
        chart = value.get("chart", DEFAULT_CHART)
        wl, values = colorchecker_reflectance(value["name"], chart)
        patches = colour.SDS_COLOURCHECKERS[_key(colour.SDS_COLOURCHECKERS, chart)]
        return wl, values, _colour_interpolator(patches, value["name"])
    wl, values = read_spectrum_csv(pathlib.Path(base_dir) / value["file"])
    return wl, values, None


def _key(mapping, name: str) -> str:
    if name in mapping:
        return name
    return next(k for k in mapping if k.casefold() == name.casefold())


def _colour_interpolator(mapping, name: str) -> type:
    return mapping[_key(mapping, name)].interpolator


def fine_samples(wavelengths, values, at, interpolator: type | None = None) -> np.ndarray:
    """Tabulated samples at whole nanometres `at`, with colour-science's interpolant.

    Inside the data's range: colour-science's `SpectralDistribution.interpolate`
    with `interpolator`, or by default its own rule (Sprague for uniform samples,
    cubic spline otherwise; linear below six samples). Outside it: the end value
    within 360-830 nm (colour-science's `align`), zero below 360 nm.
    """
    wl = np.asarray(wavelengths, np.float64)
    v = np.asarray(values, np.float64)
    at = np.asarray(at, np.float64)
    lo, hi = math.ceil(wl[0] - 1e-9), math.floor(wl[-1] + 1e-9)
    if wl.size >= 6 and hi > lo:
        sd = colour.SpectralDistribution(v, wl)
        if interpolator is not None:
            sd.interpolator = interpolator
        with warnings.catch_warnings():
            # Non-uniform samples: colour-science notes that it interpolates them
            # with a cubic spline at their smallest interval, which is the rule
            # this function documents.
            warnings.filterwarnings("ignore", ".*spectral distribution is not uniform")
            sd = sd.interpolate(colour.SpectralShape(lo, hi, 1))
        inner = np.interp(at, sd.wavelengths, sd.values)
    else:
        inner = np.interp(at, wl, v)
    below = at < wl[0]
    above = at > wl[-1]
    out = np.where(below, np.where(at >= FINE_LOW, v[0], 0.0), inner)
    return np.where(above, np.where(at <= FINE_HIGH, v[-1], 0.0), out)


def fine_data(grid: WavelengthGrid, fine: WavelengthGrid, fold_matrix, tabulated, dtype) -> dict:
    """The constant arrays the exact fold needs (`data` entries, numpy).

    - `fine.edges`, `fine.cmf` (`fold_matrix`: (C, K), `observer.fine_matrix`);
    - `fine.bin` ((K,) the render bin of each fine sample, clamped) and
      `fine.inside` ((K,) 1 where the sample lies in the render's grid);
    - per tabulated spectrum `path`: `fine.{path}` ((K,) samples, unscaled) and
      `fine0.{path}` ((N,) its binned values at load).

    **Arguments:**

    - `tabulated`: `(path, tabulated_data(...), binned values)` per tabulated spectrum.
    """
    centres = fine.centres
    index = np.searchsorted(grid.edges, centres, side="right") - 1
    inside = (index >= 0) & (index < grid.bins)
    out = {
        "fine.edges": fine.edges.astype(dtype),
        "fine.cmf": np.asarray(fold_matrix).astype(dtype),
        "fine.bin": np.clip(index, 0, grid.bins - 1).astype(np.int32),
        "fine.inside": inside.astype(dtype),
    }
    for path, (wl, values, interpolator), binned in tabulated:
        out[f"fine.{path}"] = fine_samples(wl, values, centres, interpolator).astype(dtype)
        out[f"fine0.{path}"] = np.asarray(binned, np.float64).astype(dtype)
    return out


def _fine_spectrum(structure, data, params, path):
    node = params
    for key in path.split("."):
        node = node[key]
    spec = structure.spectrum_spec(path)
    if spec.kind != "tabulated":
        return evaluate_spectrum(spec, node, data["fine.edges"])
    dtype = jnp.result_type(*node.values())
    offset = jnp.asarray(node["values"], dtype) - data[f"fine0.{path}"].astype(dtype)
    out = data[f"fine.{path}"].astype(dtype) + offset[data["fine.bin"]] * data["fine.inside"]
    if "scale" in node:
        out = out * node["scale"]
    return out


def evaluate_fine(structure, data, params) -> Spectra:
    """Every light and material spectrum on the fine grid (pure, jit-safe)."""
    k = structure.fine_grid.bins
    amb = _fine_spectrum(structure, data, params, "ambient.spectrum")
    amb = amb * params["ambient"]["intensity"]
    dtype = amb.dtype
    lights = [
        _fine_spectrum(structure, data, params, f"lights.{name}.spectrum")
        * params["lights"][name]["intensity"]
        for name in structure.light_names
    ]
    lights = jnp.stack(lights) if lights else jnp.zeros((0, k), dtype)
    ka, kd, ks, shin = [], [], [], []
    for name, has_a, has_s in zip(
        structure.material_names, structure.material_has_ambient, structure.material_has_specular
    ):
        d = _fine_spectrum(structure, data, params, f"materials.{name}.diffuse")
        kd.append(d)
        ka.append(
            _fine_spectrum(structure, data, params, f"materials.{name}.ambient") if has_a else d
        )
        ks.append(
            _fine_spectrum(structure, data, params, f"materials.{name}.specular")
            if has_s
            else jnp.zeros((k,), dtype)
        )
        shin.append(params["materials"][name]["shininess"])
    reradiation = ()
    if structure.fluorescent_materials:
        edges = data["fine.edges"]
        reradiation = tuple(
            fluorescence.gaussian_reradiation(params["materials"][name]["fluorescence"], edges)
            if kind == "gaussian"
            else (
                fluorescence.dense_reradiation(data[f"fine.reradiation.{name}"])
                if kind == "dense"
                else None
            )
            for name, kind in zip(structure.material_names, structure.material_fluorescence)
        )
    return Spectra(
        amb, lights, jnp.stack(ka), jnp.stack(kd), jnp.stack(ks), jnp.stack(shin), reradiation
    )


def exact_fold(structure, data, params, binned: Folded) -> Folded:
    """`binned` with its ambient, diffuse and specular colours folded at 1 nm."""
    fine = fold(data["fine.cmf"], evaluate_fine(structure, data, params))
    return binned._replace(ambient=fine.ambient, diffuse=fine.diffuse, specular=fine.specular)
