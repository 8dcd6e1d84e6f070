"""Two-sided surfaces: each side lit by the light on its side, and shown.

The reference is Lambert's law evaluated in numpy at every texel centre,
`cos / d²` from the light to the texel on the side the texel faces: a texel
reflects `k cos / d²` with one constant `k` (the folded colour of the light
and the material), the same on both sides, and nothing from a light behind it.
"""

from __future__ import annotations

import functools
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.config.paths import set_by_path
from spectralgrad.geometry.mesh import is_closed, primitive
from spectralgrad.scene import diagnostics

from .helpers import plane_scene

ABOVE, BELOW = [1.0, 3.0, -0.5], [-0.7, -2.5, 0.8]


def _config(**over):
    cfg = plane_scene(
        **{
            "render.width": 16,
            "render.height": 16,
            "render.texel_density": 1.0,
            "wavelengths.bins": 8,
        }
    )
    cfg["objects"]["floor"]["position"] = [0.3, 0.0, -0.2]  # texel centres off the light's axis
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return cfg


@functools.cache
def _lit(light: tuple, two_sided):
    over = {"lights.lamp.position": list(light)}
    if two_sided is not None:
        over["objects.floor.two_sided"] = two_sided
    scene = sg.load_scene(_config(**over))
    lm = sg.lightmap_pass(scene.structure, scene.data, scene.params)
    return scene, np.asarray(lm.xyz)


def _lambert(scene, light):
    """Per texel, numpy's cos / d² towards `light` on the side the texel faces
    (0 where the light is behind it), and whether the texel is a back texel."""
    d = scene.data
    tri = np.asarray(d["local_tris"], np.float64) * 20.0 + np.array([0.3, 0.0, -0.2])
    idx = np.asarray(d["texel_tri"])
    st = np.asarray(d["texel_st"], np.float64)
    t = tri[idx]
    p = t[:, 0] + st[:, :1] * (t[:, 1] - t[:, 0]) + st[:, 1:] * (t[:, 2] - t[:, 0])
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    back = np.asarray(d["texel_back"]) if "texel_back" in d else np.zeros(len(idx), bool)
    n[back] *= -1
    v = np.asarray(light) - p
    dist = np.linalg.norm(v, axis=1)
    return np.maximum(np.sum(n * v, axis=1) / dist, 0) / dist**2, back


def test_quad_is_two_sided_by_default_and_closed_solids_are_not():
    scene, _ = _lit(tuple(ABOVE), None)
    assert scene.structure.object_two_sided == (True,)
    assert scene.structure.texel_count == 2 * int(
        np.sum(np.asarray(scene.data["res_s"]) * np.asarray(scene.data["res_t"]))
    )
    cube = sg.load_scene(_config(**{"objects.floor.type": "cube"}))
    assert cube.structure.object_two_sided == (False,)
    assert is_closed(primitive("cube", {}, "x"))
    assert not is_closed(primitive("quad", {}, "x"))


@pytest.mark.parametrize("light", [ABOVE, BELOW], ids=["above", "below"])
def test_each_side_is_lit_by_lamberts_law_from_its_own_side(light):
    scene, xyz = _lit(tuple(light), True)
    factor, back = _lambert(scene, light)
    lit = factor > 0
    assert lit.sum() == (~back).sum()  # exactly one side sees the light
    assert np.all(back[lit] == (light[1] < 0))
    np.testing.assert_array_equal(xyz[~lit], 0.0)  # no ambient: the far side is black
    k = xyz[lit] / factor[lit, None]  # one constant per channel
    np.testing.assert_allclose(k, np.broadcast_to(k[0], k.shape), rtol=1e-10)
    # The same constant from either side.
    other, xyz_other = _lit(tuple(ABOVE if light is BELOW else BELOW), True)
    f2, _ = _lambert(other, ABOVE if light is BELOW else BELOW)
    np.testing.assert_allclose(
        xyz_other[f2 > 0] / f2[f2 > 0, None], k[: (f2 > 0).sum()], rtol=1e-10
    )


def test_back_side_seen_from_below_is_the_mirror_image_of_the_front():
    # Light and camera mirrored through the quad's plane (y -> -y): the image
    # from below is the one from above flipped left-right.
    above = sg.load_scene(_config(**{"lights.lamp.position": ABOVE}))
    mirror = [ABOVE[0], -ABOVE[1], ABOVE[2]]
    below = sg.load_scene(
        _config(**{"lights.lamp.position": mirror, "camera.position": [0.0, -8.0, 0.0]})
    )
    img_above = np.asarray(sg.render(above))
    img_below = np.asarray(sg.render(below))
    assert img_above.max() > 0
    np.testing.assert_allclose(img_below, img_above[:, ::-1], rtol=1e-9, atol=1e-12)
    # One-sided, the same view is black and `check_scene` says why.
    one = sg.load_scene(
        _config(
            **{
                "lights.lamp.position": mirror,
                "camera.position": [0.0, -8.0, 0.0],
                "objects.floor.two_sided": False,
            }
        )
    )
    np.testing.assert_array_equal(np.asarray(sg.render(one)), 0.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = diagnostics.check_scene(one)
    assert [c for c, _ in found] == [diagnostics.BackFaceWarning]
    assert "objects.floor" in found[0][1] and "100 %" in found[0][1]
    assert [w.category for w in caught] == [diagnostics.BackFaceWarning]
    assert diagnostics.check_scene(below, warn=False) == []
    assert jnp.all(jnp.isfinite(jnp.asarray(img_below)))
