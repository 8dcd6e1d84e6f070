"""The schema's rules applied to parameter values given through the Python API.

`load_scene` validates a config before it builds the parameters; a user who
then passes other values to `sg.render` (through `sg.replace`, or a pytree of
their own) gets the same checks from `check_params`, with the same one-line
`ConfigError` naming the dotted path:

- every number is finite, and inside its key's bounds from `schema.py` (light
  intensity and beam power >= 0, field of view in (0, 180), scale > 0, ...),
  element by element for vectors;
- a spectrum's parameters are finite, with positive Gaussian widths and black
  body temperatures (the spectrum fields of `schema.py`);
- reflectances (diffuse, ambient, specular) lie in [0, 1] over the grid, a
  measured fluorescence matrix returns at most the photons that arrive, and a
  glass's index is finite and positive over the grid (the load-time checks).

Not checked here: relations between values that `load_scene` checks on the
config (`camera.look_at` differs from `camera.position`, `camera.up` is not
parallel to the view, a directional light's direction is not zero). Under a
JAX transformation (`jax.jit`, `jax.grad`, `make_renderer`) values are
tracers and nothing is checked: the caller vouches for them, as `fit` does by
keeping free parameters inside their bounds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.config import schema

__all__ = ["check_params"]


def _field(parts: list[str]) -> tuple[schema.Field | None, list[str]]:
    """The schema field of a parameter's dotted path, and the parts below it."""
    head = parts[0]
    if head in schema.SECTIONS and len(parts) > 1:
        return schema.SECTIONS[head].get(parts[1]), parts[2:]
    if head in schema.NAMED_SECTIONS and len(parts) > 2:
        return schema.NAMED_SECTIONS[head].get(parts[2]), parts[3:]
    return None, parts[1:]


def _plain(x) -> float:
    return float(str(x))  # as written: a float32 0.1 reads 0.1


def _check_leaf(path: str, value: np.ndarray) -> None:
    field, rest = _field(path.split("."))
    flat = value.reshape(-1)
    where = [path] if value.ndim == 0 else [f"{path}[{i}]" for i in range(flat.size)]
    if field is not None and field.kind == "subtable" and rest:
        field = schema.SUBTABLES[field.sub][1].get(rest[0])
    if field is not None and field.kind == "spectrum":
        key = rest[0] if rest else ""
        field = schema.spectrum_field(key)  # the rules of parse_spectrum
        if schema.all_pass(flat, field):
            return
        for i, x in enumerate(flat):  # finds the first bad value and raises
            schema.check_number(_plain(x), f"{where[i].rsplit('.', 1)[0]}.{key}", field)
        return
    if field is None or field.kind not in ("float", "vec3", "scale", "int", "auto_float"):
        field = schema.Field("float")  # no bounds of its own: finite
    if schema.all_pass(flat, field):
        return
    for i, x in enumerate(flat):  # finds the first bad value and raises
        schema.check_number(_plain(x), where[i], field)


def _leaves(tree, prefix=""):
    for key, value in tree.items():
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            yield from _leaves(value, path)
        else:
            yield path, value


@functools.partial(jax.jit, static_argnums=0)
def _reflectance_range(structure, params, edges):
    """The least and greatest reflectance of any material over the grid (compiled
    once per structure: evaluating the spectra op by op took ~15 ms on the room)."""
    from spectralgrad.config.paths import get_by_path
    from spectralgrad.spectra.spectrum import evaluate_spectrum

    values = [
        evaluate_spectrum(spec, get_by_path(params, path), edges)
        for path, spec in structure.spectra
        if path.startswith("materials.") and path.rsplit(".", 1)[1] in _REFLECTANCES
    ]
    if not values:
        return jnp.zeros(()), jnp.zeros(())
    values = jnp.concatenate([jnp.ravel(v) for v in values])
    return values.min(), values.max()


_REFLECTANCES = ("diffuse", "ambient", "specular")


def check_params(scene, params) -> None:
    """Check concrete parameter values with the schema's rules (see the module docstring).

    **Arguments:**

    - `scene`: the `Scene` the values are for.
    - `params`: a parameter pytree like `scene.params`, of concrete arrays.

    **Raises:**

    `ConfigError` naming the first offending dotted path and its value.
    """
    from spectralgrad.optics import dielectric
    from spectralgrad.scene.checks import check_measured_fluorescence, check_reflectances

    for path, leaf in _leaves(params):
        _check_leaf(path, np.asarray(leaf))
    with_values = scene.with_params(params)
    lo, hi = _reflectance_range(scene.structure, params, scene.data["edges"])
    if float(lo) < 0 or float(hi) > 1:  # the load-time check decides, and says where
        check_reflectances(with_values)
    check_measured_fluorescence(with_values)
    s = scene.structure
    for name, model in zip(s.material_names, s.optics.index_models):
        if model is not None:
            mat = params["materials"][name]
            entry = {
                k: np.asarray(v, np.float64) for k, v in mat.items() if not isinstance(v, dict)
            }
            dielectric.check_index(model, entry, f"materials.{name}", s.grid.edges)
