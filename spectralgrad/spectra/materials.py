"""Materials and lights as spectra on the scene's wavelength grid.

Phong's terms are spectral: a material has an ambient reflectance `Ka(λ)`, a
diffuse one `Kd(λ)` and optionally a specular one `Ks(λ)` with an exponent `n`.
Each is folded with the observer (`C`, (3, N)) and with each light's spectrum
once per parameter change, so per-texel and per-pixel work never touches the
wavelength axis: a texel's colour is a (3,) sum over lights of a folded (3,)
colour times a scalar geometric factor.

A fluorescent material's diffuse response is its re-radiation matrix folded with
the observer, `C @ (diag(Kd * remain) + F)` (see `fluorescence`); it enters
through `Folded.response` (and the ambient term), so every kind of light that
reaches a texel — Phong lights, ambient light, splatted beams — fluoresces.
Specular reflection stays plain reflection.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from spectralgrad.spectra import fluorescence
from spectralgrad.spectra.spectrum import evaluate_spectrum

__all__ = ["Spectra", "evaluate_spectra", "Folded", "fold"]


class Spectra(NamedTuple):
    """Every spectrum of a scene on its grid.

    - `ambient_light`: (N,) ambient spectrum times its intensity.
    - `lights`: (L, N) each light's spectrum times its intensity.
    - `ka`, `kd`, `ks`: (M, N) reflectances per material (`ks` zero where a
      material has no specular term).
    - `shininess`: (M,).
    - `reradiation`: per material, a `fluorescence.Reradiation` or `None`
      (empty when no material fluoresces).
    """

    ambient_light: jax.Array
    lights: jax.Array
    ka: jax.Array
    kd: jax.Array
    ks: jax.Array
    shininess: jax.Array
    reradiation: tuple = ()


def _spectrum(structure, params, path, edges):
    node = params
    for key in path.split("."):
        node = node[key]
    return evaluate_spectrum(structure.spectrum_spec(path), node, edges)


def evaluate_spectra(structure, data, params) -> Spectra:
    """Evaluate every light and material spectrum (pure, jit-safe)."""
    edges = data["edges"]
    n = structure.grid.bins
    dtype = edges.dtype
    amb = _spectrum(structure, params, "ambient.spectrum", edges) * params["ambient"]["intensity"]
    lights = [
        _spectrum(structure, params, f"lights.{name}.spectrum", edges)
        * params["lights"][name]["intensity"]
        for name in structure.light_names
    ]
    lights = jnp.stack(lights) if lights else jnp.zeros((0, n), dtype)
    ka, kd, ks, shin = [], [], [], []
    for name, has_a, has_s in zip(
        structure.material_names, structure.material_has_ambient, structure.material_has_specular
    ):
        d = _spectrum(structure, params, f"materials.{name}.diffuse", edges)
        kd.append(d)
        ka.append(_spectrum(structure, params, f"materials.{name}.ambient", edges) if has_a else d)
        ks.append(
            _spectrum(structure, params, f"materials.{name}.specular", edges)
            if has_s
            else jnp.zeros((n,), dtype)
        )
        shin.append(params["materials"][name]["shininess"])
    reradiation = ()
    if structure.fluorescent_materials:
        reradiation = tuple(
            _reradiation(kind, data, params["materials"][name], name, edges)
            for name, kind in zip(structure.material_names, structure.material_fluorescence)
        )
    return Spectra(
        amb, lights, jnp.stack(ka), jnp.stack(kd), jnp.stack(ks), jnp.stack(shin), reradiation
    )


def _reradiation(kind, data, material_params, name, edges):
    if kind == "gaussian":
        return fluorescence.gaussian_reradiation(material_params["fluorescence"], edges)
    if kind == "dense":
        return fluorescence.dense_reradiation(data[f"reradiation.{name}"])
    return None


class Folded(NamedTuple):
    """Spectra folded with the observer: XYZ colours, no wavelength axis left.

    - `ambient`: (M, 3) `C @ (Ka * Ia)`.
    - `diffuse`: (M, L, 3) `C @ (Kd * I_l)`.
    - `specular`: (M, L, 3) `C @ (Ks * I_l)`.
    - `shininess`: (M,) Phong exponents.
    - `response`: (M, 3, N) each material's diffuse response folded with the
      observer, `C @ diag(Kd)` (`C @ M` for a fluorescent material): the XYZ a
      texel reflects and re-emits per unit of incident power in each bin. Light
      that does not come from a Phong light (a splatted beam) goes through it.
    """

    ambient: jax.Array
    diffuse: jax.Array
    specular: jax.Array
    shininess: jax.Array
    response: jax.Array


def fold(cmf, spectra: Spectra) -> Folded:
    """Fold materials and lights into the observer's (3, N) matrix."""
    response = cmf[None] * spectra.kd[:, None, :]
    ambient = jnp.einsum("cn,mn,n->mc", cmf, spectra.ka, spectra.ambient_light)
    for m, rr in enumerate(spectra.reradiation):
        if rr is not None:
            emitted = fluorescence.fold_observer(cmf, rr)  # (3, N): C @ F, O(N)
            response = response.at[m].set(cmf * (spectra.kd[m] * rr.remain) + emitted)
            ka = spectra.ka[m] * rr.remain
            ambient = ambient.at[m].set(
                cmf @ (ka * spectra.ambient_light) + emitted @ spectra.ambient_light
            )
    diffuse = jnp.einsum("mcn,ln->mlc", response, spectra.lights)
    specular = jnp.einsum("cn,mn,ln->mlc", cmf, spectra.ks, spectra.lights)
    return Folded(ambient, diffuse, specular, spectra.shininess, response)
