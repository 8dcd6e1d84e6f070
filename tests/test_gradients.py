"""Gradients of image losses against float64 central differences.

Every class of fittable parameter (spectra, lights, object transforms, camera)
is checked with `jax.grad` and `jax.jvp`, through the lightmap pass alone, the
camera pass alone (over a fixed lightmap) and end to end, in a scene without
visible edges or shadows, where the image is smooth in every parameter. Adding
a parameter is one line in `CASES`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.passes import compose as renderer

from .helpers import central_difference, plane_scene

# (dotted path, the passes it reaches besides end to end).
LIGHTMAP, CAMERA = "lightmap", "camera"
CASES = [
    ("lights.lamp.spectrum.center", (LIGHTMAP, CAMERA)),
    ("lights.lamp.spectrum.width", (LIGHTMAP, CAMERA)),
    ("lights.lamp.spectrum.peak", (LIGHTMAP, CAMERA)),
    ("lights.lamp.position", (LIGHTMAP, CAMERA)),
    ("lights.lamp.intensity", (LIGHTMAP, CAMERA)),
    ("lights.sun.direction", (LIGHTMAP, CAMERA)),
    ("lights.sun.intensity", (LIGHTMAP, CAMERA)),
    ("materials.grey.diffuse.value", (LIGHTMAP,)),
    ("materials.grey.specular.value", (CAMERA,)),
    ("materials.grey.shininess", (CAMERA,)),
    ("ambient.intensity", (LIGHTMAP,)),
    ("objects.floor.position", (LIGHTMAP, CAMERA)),
    ("objects.floor.rotation", (LIGHTMAP, CAMERA)),
    ("objects.floor.scale", (LIGHTMAP, CAMERA)),
    ("camera.position", (CAMERA,)),
    ("camera.look_at", (CAMERA,)),
    ("camera.fov", (CAMERA,)),
]
PASSES = (LIGHTMAP, CAMERA, "end to end")


def _scene():
    """A floor larger than the view under a Gaussian point lamp and a directional
    sun, with a specular term: no silhouette edge, no shadow, nothing clipped."""
    cfg = plane_scene(
        **{
            "render.width": 16,
            "render.height": 16,
            "render.shadows": False,
            "wavelengths.bins": 10,
            "ambient.intensity": 0.2,
            "ambient.spectrum": 1.0,
        }
    )
    cfg["lights"]["lamp"]["spectrum"] = {
        "type": "gaussian",
        "center": [540.0],
        "width": [45.0],
        "peak": [0.9],
    }
    cfg["lights"]["sun"] = {
        "type": "directional",
        "direction": [0.3, -1.0, 0.2],
        "spectrum": "D65",
        "intensity": 0.4,
    }
    cfg["materials"]["grey"] = {"diffuse": 0.5, "specular": 0.3, "shininess": 8.0}
    cfg["objects"]["floor"].update(rotation=[4.0, 10.0, -3.0], position=[0.2, 0.1, -0.3])
    cfg["camera"]["look_at"] = [0.1, 0.0, 0.05]
    return sg.load_scene(cfg)


@functools.cache
def _setup():
    scene = _scene()
    s, d = scene.structure, scene.data
    fixed = sg.lightmap_pass(s, d, scene.params)
    rng = np.random.default_rng(0)
    w_img = jnp.asarray(rng.uniform(0.5, 1.5, (s.height, s.width, 3)))
    w_tex = jnp.asarray(rng.uniform(0.5, 1.5, fixed.xyz.shape))

    def lightmap_loss(p):
        return jnp.sum(w_tex * sg.lightmap_pass(s, d, p).xyz ** 2)

    def camera_loss(p):
        return jnp.sum(w_img * renderer.camera_only(s, d, p, fixed) ** 2)

    def image_loss(p):
        return jnp.sum(w_img * sg.render_image(s, d, p) ** 2)

    losses = {LIGHTMAP: lightmap_loss, CAMERA: camera_loss, "end to end": image_loss}
    # Two compiled functions per pass: the gradient, and the jvp (whose primal
    # output also serves the finite differences).
    compiled = {
        k: (jax.jit(jax.grad(f)), jax.jit(lambda p, t, f=f: jax.jvp(f, (p,), (t,))))
        for k, f in losses.items()
    }
    return scene, losses, compiled


@pytest.mark.parametrize("kind", PASSES)
@pytest.mark.parametrize("path, passes", CASES, ids=[c[0] for c in CASES])
def test_grad_and_jvp_match_float64_central_differences(path, passes, kind):
    scene, _, compiled = _setup()
    grad, jvp = compiled[kind]
    params = scene.params
    zero = jax.tree_util.tree_map(jnp.zeros_like, params)

    def loss(p):
        return jvp(p, zero)[0]

    x0 = np.asarray(sg.get_by_path(params, path), np.float64)
    step = 1e-5 * np.maximum(1.0, np.abs(x0))
    fd = central_difference(lambda x: loss(sg.replace(params, path, x)), x0, step)
    if kind != "end to end" and kind not in passes:
        # The pass does not see this parameter at all.
        np.testing.assert_array_equal(np.asarray(sg.get_by_path(grad(params), path)), 0.0)
        return
    assert np.any(np.abs(fd) > 0), "the loss does not depend on the parameter"
    g = np.asarray(sg.get_by_path(grad(params), path))
    scale = np.abs(fd).max()
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * scale)
    # A directional derivative along a random direction: jvp = grad . v = FD.
    v = np.random.default_rng(1).normal(size=np.shape(x0))
    tangent = sg.replace(zero, path, v)
    np.testing.assert_allclose(
        float(jvp(params, tangent)[1]), float(np.sum(fd * v)), rtol=1e-5, atol=1e-7 * scale
    )


@pytest.mark.slow
def test_jit_equals_eager_for_gradients():
    scene, losses, compiled = _setup()
    path = "lights.lamp.spectrum.center"
    eager = jax.grad(losses["end to end"])(scene.params)
    jitted = compiled["end to end"][0](scene.params)
    np.testing.assert_allclose(
        np.asarray(sg.get_by_path(jitted, path)),
        np.asarray(sg.get_by_path(eager, path)),
        rtol=1e-12,
    )
    zero = jax.tree_util.tree_map(jnp.zeros_like, scene.params)
    np.testing.assert_allclose(
        float(compiled["end to end"][1](scene.params, zero)[0]),
        float(losses["end to end"](scene.params)),
        rtol=1e-12,
    )
