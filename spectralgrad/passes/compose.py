"""Composing the passes: jit entry points and the cache of lit textures.

The pure composition is `render_image(structure, data, params)`: differentiable
end to end, what `jax.grad` and the fitter use. `render(scene)` adds the cache
the design asks for: the lightmap pass depends on every parameter except the
camera's, so a render whose non-camera parameters equal the last one's reuses
the lit textures and runs only the camera pass.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from spectralgrad.config.checks import check_params
from spectralgrad.geometry.world import build_world
from spectralgrad.passes.beams import beam_light, check_dark_bins
from spectralgrad.passes.camera import camera_pass, shadow_edges
from spectralgrad.passes.devices import on_devices
from spectralgrad.passes.lightmap import Lightmap, compute_lightmap
from spectralgrad.passes.tiles import DEFAULT_TILING, Tiling
from spectralgrad.spectra.direct import exact_fold
from spectralgrad.spectra.materials import evaluate_spectra, fold

__all__ = [
    "render",
    "render_image",
    "lightmap_pass",
    "camera_only",
    "prepare",
    "lightmap_jit",
    "camera_jit",
    "make_renderer",
    "light_scene",
    "render_camera",
    "shadow_edge_pixels",
]


def prepare(structure, data, params):
    """What both passes start from: the world (posed triangles and normals) and
    the materials folded with the observer (`materials.Folded`)."""
    world = build_world(structure, data, params)
    folded = fold(data["cmf"], evaluate_spectra(structure, data, params))
    if structure.direct_light == "exact":  # static
        folded = exact_fold(structure, data, params, folded)
    return world, folded


def _light(structure, data, params, world, folded) -> Lightmap:
    lightmap = compute_lightmap(structure, data, params, world, folded)
    if structure.optics.beam_pass:  # static: scenes without beams do no beam work
        beams = beam_light(structure, data, params, world, folded)
        lightmap = lightmap._replace(xyz=lightmap.xyz + beams)
    return lightmap._replace(planar=lightmap.table(data["xyz_to_rgb"]))


def lightmap_pass(structure, data, params) -> Lightmap:
    """The lit textures of a scene, with the light beams deposit (pure; on
    `structure.devices` devices, `devices.on_devices`)."""

    def run(data, params):
        world, folded = prepare(structure, data, params)
        return _light(structure, data, params, world, folded)

    return on_devices(run, structure.devices)(data, params)


def camera_only(structure, data, params, lightmap: Lightmap, tiling: Tiling = DEFAULT_TILING):
    """The camera pass over given lit textures (pure; `tiling`: its work sizes,
    `tiles.Tiling`, which decide the compiled program and never the image)."""

    def run(data, params, lightmap):
        world, folded = prepare(structure, data, params)
        return camera_pass(structure, data, params, world, lightmap, folded, tiling)

    return on_devices(run, structure.devices)(data, params, lightmap)


def render_image(structure, data, params):
    """The (H, W, 3) linear sRGB image of a scene (pure, differentiable)."""

    def run(data, params):
        world, folded = prepare(structure, data, params)
        lightmap = _light(structure, data, params, world, folded)
        return camera_pass(structure, data, params, world, lightmap, folded)

    return on_devices(run, structure.devices)(data, params)


# The passes compiled per structure: `lightmap_jit(structure, data, params)`,
# `camera_jit(structure, data, params, lightmap)` (no checks; what benchmarks
# time and lower).
lightmap_jit = jax.jit(lightmap_pass, static_argnums=0)
camera_jit = jax.jit(camera_only, static_argnums=0, static_argnames="tiling")
_render_jit = jax.jit(render_image, static_argnums=0)


def make_renderer(scene):
    """A jit-compiled `params -> image` function for a scene (for fitting and grads)."""
    return jax.jit(functools.partial(render_image, scene.structure, scene.data))


def _lighting_leaves(params) -> list[Any]:
    return jax.tree_util.tree_leaves({k: v for k, v in params.items() if k != "camera"})


def _same(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x is y:
            continue
        if x.shape != y.shape or not np.array_equal(np.asarray(x), np.asarray(y)):
            return False
    return True


def render(scene, params=None):
    """Render a scene to an (H, W, 3) linear sRGB array.

    Compiled once per scene structure; changing a parameter value never
    recompiles. When only camera parameters changed since the last render of
    this scene, the lit textures are reused. Under a JAX transformation
    (`jax.grad`, `jax.jit`, ...) the full differentiable pipeline runs.
    Concrete parameter values are checked with the config's rules
    (`checks.check_params`: finite, inside each key's bounds, reflectances in
    [0, 1]) and not to light a bin that a beam does not trace
    (`beams.check_dark_bins`); under a transformation they cannot be, and the
    caller vouches for them (as `fit` does).

    **Arguments:**

    - `scene`: a `Scene` from `load_scene`.
    - `params`: a parameter pytree like `scene.params` (default: `scene.params`).

    **Returns:**

    A JAX array of shape (height, width, 3).

    **Raises:**

    `ConfigError` naming the dotted path of a value the config would reject, or
    of a beam's spectrum that would light a bin it does not trace.
    """
    params = scene.params if params is None else params
    leaves = jax.tree_util.tree_leaves(params)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return render_image(scene.structure, scene.data, params)
    if params is not scene.params:  # load_scene checked its own values
        check_params(scene, params)
    lighting = _lighting_leaves(params)
    cache = scene._cache
    if "lightmap" in cache and _same(cache["lighting"], lighting):
        lightmap = cache["lightmap"]
    else:
        check_dark_bins(scene.structure, params)
        lightmap = lightmap_jit(scene.structure, scene.data, params)
        cache["lightmap"], cache["lighting"] = lightmap, lighting
    return camera_jit(scene.structure, scene.data, params, lightmap)


def render_uncached(scene, params=None):
    """Render with the single compiled function (no lightmap reuse)."""
    params = scene.params if params is None else params
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(params)):
        if params is not scene.params:
            check_params(scene, params)
        check_dark_bins(scene.structure, params)
    return _render_jit(scene.structure, scene.data, params)


def light_scene(scene, params=None) -> Lightmap:
    """Run the lightmap pass (and the beam pass, when the scene has beams).

    The first of the two passes a frame is made of: every parameter except the
    camera's decides the lit textures. Compiled once per scene structure;
    changing a value never recompiles. (Named so as not to hide the `lightmap`
    and `camera` modules of the package.)

    **Arguments:**

    - `scene`: a `Scene` from `load_scene`.
    - `params`: a parameter pytree like `scene.params` (default: `scene.params`).

    **Returns:**

    The lit textures (`Lightmap`), for `render_camera`.

    **Raises:**

    `ConfigError` when a beam's spectrum would light a bin it does not trace.
    """
    params = scene.params if params is None else params
    check_dark_bins(scene.structure, params)
    return lightmap_jit(scene.structure, scene.data, params)


def render_camera(scene, params=None, lit: Lightmap | None = None, tiling: Tiling | None = None):
    """Run the camera pass over lit textures: the image seen from `params["camera"]`.

    `render_camera(scene, params, light_scene(scene, params))` equals
    `render(scene, params)`. The image size is the scene structure's: another
    size is another structure (and one more compile).

    **Arguments:**

    - `scene`: a `Scene`.
    - `params`: a parameter pytree (default: `scene.params`).
    - `lit`: lit textures from `light_scene` (default: computed from `params`).
    - `tiling`: the camera pass's work sizes (`Tiling`; default: the loader's).
      Another tiling is another compile, never another image.

    **Returns:**

    A JAX array of shape (height, width, 3), linear sRGB.
    """
    params = scene.params if params is None else params
    if lit is None:
        lit = light_scene(scene, params)
    if tiling is None:
        return camera_jit(scene.structure, scene.data, params, lit)
    return camera_jit(scene.structure, scene.data, params, lit, tiling=tiling)


def shadow_edge_pixels(scene, params=None, lit: Lightmap | None = None) -> np.ndarray:
    """(H, W) bool: the pixels that trace their own shadow rays
    (`render.pixel_shadows`; `camera.shadow_edges`), for diagnostics. A
    `ValueError` if the scene has none (glass, no lights, or the rule off)."""
    st = scene.structure
    if not st.pixel_shadows:
        raise ValueError(
            "shadow_edge_pixels: the scene has no pixel shadows (render.pixel_shadows)"
        )
    params = scene.params if params is None else params
    lit = light_scene(scene, params) if lit is None else lit
    return np.asarray(_shadow_edges_jit(st, scene.data, params, lit))


def _shadow_edges(structure, data, params, lightmap):
    def run(data, params, lightmap):
        world, folded = prepare(structure, data, params)
        return shadow_edges(structure, data, params, world, lightmap, folded)

    return on_devices(run, structure.devices)(data, params, lightmap)


_shadow_edges_jit = jax.jit(_shadow_edges, static_argnums=0)
