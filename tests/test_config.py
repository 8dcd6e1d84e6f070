"""Bad input: every problem names its key path (or file) and value."""

import math

import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.config.paths import parse_assignment
from spectralgrad.scene.describe import describe

from .helpers import plane_scene


def _error(cfg) -> str:
    with pytest.raises(sg.ConfigError) as info:
        sg.load_scene(cfg)
    return str(info.value)


@pytest.mark.parametrize(
    "key, value, pattern",
    [
        (
            "objects.floor.positon",
            [0, 0, 0],
            r"^objects\.floor\.positon: unknown key; did you mean 'position'\?",
        ),
        ("camera.fov", "wide", r"^camera\.fov: expected a number \(got 'wide'\)"),
        ("camera.fov", 180.0, r"^camera\.fov: must be < 180 \(got 180\.0\)"),
        ("camera.fov", 0.0, r"^camera\.fov: must be > 0 \(got 0\.0\)"),
        ("lights.lamp.intensity", math.nan, r"^lights\.lamp\.intensity: must be finite"),
        ("lights.lamp.intensity", -1.0, r"^lights\.lamp\.intensity: must be >= 0"),
        ("objects.floor.scale", -2.0, r"^objects\.floor\.scale: must be > 0 \(got -2\.0\)"),
        ("objects.floor.scale", [1.0, 0.0, 1.0], r"^objects\.floor\.scale\[1\]: must be > 0"),
        ("objects.floor.position", [0, 1], r"^objects\.floor\.position: expected a list of 3"),
        ("render.width", 0, r"^render\.width: must be >= 1"),
        ("render.width", 12.5, r"^render\.width: expected an integer"),
        ("render.shadows", "yes", r"^render\.shadows: expected true or false"),
        ("render.precision", "float16", r"^render\.precision: expected one of float32, float64"),
        ("lights.lamp.type", "spot", r"^lights\.lamp\.type: expected one of point, directional"),
        ("objects.floor.type", "sphere", r"^objects\.floor\.type: expected one of"),
        (
            "objects.floor.material",
            "gray",
            r"^objects\.floor\.material: no such material; "
            r"did you mean 'grey'\? \(got 'gray'\)",
        ),
        ("materials.grey.diffuse", 1.5, r"^materials\.grey\.diffuse: a reflectance must lie in"),
        ("materials.grey.shinyness", 3.0, r"did you mean 'shininess'"),
        ("camera.look_at", [0.0, 8.0, 0.0], r"^camera\.look_at: must differ from camera\.position"),
        ("camera.up", [0.0, 1.0, 0.0], r"^camera\.up: must not be parallel"),
        ("wavelength.bins", 3, r"^wavelength: unknown section; did you mean 'wavelengths'\?"),
        ("objects.floor.apex_angle", 30.0, r"^objects\.floor\.apex_angle: does not apply"),
        ("objects.floor.texel_density", 0.0, r"^objects\.floor\.texel_density: must be > 0"),
        ("objects.floor.texel_density", -3.0, r"^objects\.floor\.texel_density: must be > 0"),
        ("objects.floor.texel_density", math.inf, r"^objects\.floor\.texel_density: must be fin"),
        ("objects.floor.texel_density", "fine", r"^objects\.floor\.texel_density: expected a n"),
        (
            "objects.floor.max_texture_resolution",
            1,
            r"^objects\.floor\.max_texture_resolution: must be >= 2 \(got 1\)",
        ),
        (
            "objects.floor.max_texture_resolution",
            64.5,
            r"^objects\.floor\.max_texture_resolution: expected an integer",
        ),
    ],
)
def test_bad_values_name_their_key(key, value, pattern):
    import re

    message = _error(plane_scene(**{key: value}))
    assert re.search(pattern, message), message


def test_an_objects_texel_density_changes_only_its_own_texels():
    def two_objects(**over):
        box = {"type": "cube", "position": [0.0, 1.0, 0.0], "material": "grey"}
        return plane_scene(**{"objects.box": box} | over)

    base = sg.load_scene(two_objects()).object_texel_counts()
    # The 20 x 20 floor at the render's 4 per unit: two triangles of 80 x 80
    # texels, on both sides of the (two-sided) quad.
    assert base["floor"] == 2 * 2 * 80 * 80
    finer = sg.load_scene(two_objects(**{"objects.box.texel_density": 10.0}))
    counts = finer.object_texel_counts()
    assert counts["floor"] == base["floor"]
    assert counts["box"] == 12 * 10 * 10  # unit cube: 12 triangles with edges 1 and 1
    assert finer.structure.texel_count == sum(counts.values())
    capped = sg.load_scene(two_objects(**{"objects.floor.max_texture_resolution": 16}))
    counts = capped.object_texel_counts()
    assert counts == {"floor": 2 * 2 * 16 * 16, "box": base["box"]}
    assert capped.structure.texel_count == 2 * 2 * 16 * 16 + base["box"]
    # An override at the render's own values changes nothing.
    same = sg.load_scene(
        two_objects(**{"objects.box.texel_density": 4.0, "objects.box.max_texture_resolution": 512})
    )
    assert same.object_texel_counts() == base
    text = describe(finer)
    assert "triangles: 14 in 2 objects (floor, box)\n" in text
    assert f"texels: {finer.structure.texel_count}\n" in text
    assert "  box: 1200 (10 per unit, at most 512 per edge)" in text
    assert f"  floor: {base['floor']} (4 per unit, at most 512 per edge)" in text


def test_empty_wavelength_range():
    message = _error(plane_scene(**{"wavelengths.start": 500.0, "wavelengths.end": 500.0}))
    assert message.startswith("wavelengths.end: must be above wavelengths.start (500)")


def test_lights_must_be_tables():
    assert _error(plane_scene(lights=3)).startswith("lights: expected tables")


def test_missing_and_corrupt_mesh_files(tmp_path):
    cfg = plane_scene()
    cfg["objects"]["thing"] = {
        "type": "mesh",
        "file": str(tmp_path / "nope.obj"),
        "material": "grey",
    }
    assert "nope.obj" in _error(cfg) and "objects.thing.file" in _error(cfg)
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"\x00\x01garbage" * 10)
    cfg["objects"]["thing"]["file"] = str(bad)
    assert "bad.stl" in _error(cfg)


def test_mesh_paths_are_relative_to_the_config(tmp_path):
    import trimesh

    (tmp_path / "meshes").mkdir()
    trimesh.creation.box().export(tmp_path / "meshes" / "box.ply")
    toml = """
[camera]
position = [3.0, 2.0, 4.0]
[materials.m]
diffuse = 0.5
[objects.box]
type = "mesh"
file = "meshes/box.ply"
material = "m"
"""
    (tmp_path / "scene.toml").write_text(toml)
    scene = sg.load_scene(tmp_path / "scene.toml")
    assert scene.structure.triangle_count == 12


def test_missing_and_invalid_config_files(tmp_path):
    with pytest.raises(sg.ConfigError, match="no such config file"):
        sg.load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera\nfov = 3")
    with pytest.raises(sg.ConfigError, match=r"bad\.toml: invalid TOML"):
        sg.load_scene(bad)


def test_overrides_apply_before_validation():
    scene = sg.load_scene(
        plane_scene(), [("lights.lamp.position", [2.0, 8.0, 3.0]), ("render.width", 20)]
    )
    np.testing.assert_array_equal(np.asarray(scene.params["lights"]["lamp"]["position"]), [2, 8, 3])
    assert scene.structure.width == 20
    with pytest.raises(sg.ConfigError, match="did you mean 'position'"):
        sg.load_scene(plane_scene(), [("lights.lamp.positio", [2.0, 8.0, 3.0])])


@pytest.mark.parametrize(
    "text, key, value",
    [
        ("lights.lamp.position=[2,8,3]", "lights.lamp.position", [2, 8, 3]),
        ("camera.fov=45.5", "camera.fov", 45.5),
        ("render.shadows=false", "render.shadows", False),
        ("lights.lamp.spectrum=D65", "lights.lamp.spectrum", "D65"),
        ('lights.lamp.spectrum="A"', "lights.lamp.spectrum", "A"),
        (
            "lights.lamp.spectrum={type='blackbody', temperature=3000}",
            "lights.lamp.spectrum",
            {"type": "blackbody", "temperature": 3000},
        ),
    ],
)
def test_set_values_parse_as_toml(text, key, value):
    assert parse_assignment(text) == (key, value)


@pytest.mark.parametrize("text", ["fov", "=3", "a..b=1", "camera.fov="])
def test_bad_assignments(text):
    with pytest.raises(sg.ConfigError):
        parse_assignment(text)


def test_config_reference_is_current():
    import pathlib

    from spectralgrad.config import schema

    doc = pathlib.Path(__file__).resolve().parents[1] / "docs" / "config.md"
    assert schema.reference_block(doc) == schema.reference().strip(), "run `make reference`"
