"""Warnings about light a scene loses silently (`spectralgrad.scene.diagnostics`)."""

from __future__ import annotations

import warnings

import pytest

import spectralgrad as sg
from spectralgrad.cli.main import main
from spectralgrad.config.paths import set_by_path
from spectralgrad.scene import diagnostics
from spectralgrad.scene.load import load_config

from .helpers import floor_toml

SCENE = floor_toml(
    lamp='spectrum = { type = "gaussian", center = [900.0], width = [5.0], peak = [1.0] }',
    floor='type = "cube"\nposition = [0.0, -5.0, 0.0]',
)


def _prism(**over):
    cfg = load_config("configs/prism.toml")[0]
    cfg = set_by_path(cfg, "render.width", 160)
    cfg = set_by_path(cfg, "render.height", 120)
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return cfg


def test_a_light_with_no_power_in_the_grid_warns_at_load(tmp_path, capsys):
    path = tmp_path / "dark.toml"
    path.write_text(SCENE)
    with pytest.warns(diagnostics.DarkSourceWarning, match=r"lights.lamp: its spectrum is zero"):
        sg.load_scene(path)
    # The command line: one line on stderr from render, a list in info.
    with warnings.catch_warnings():
        warnings.simplefilter("default")  # as outside pytest (which makes warnings errors)
        assert main(["render", str(path), "-o", str(tmp_path / "a.npy"), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "spectralgrad: warning: lights.lamp: its spectrum is zero in all of the wavelength "
        "grid (360-780 nm)"
    ]
    assert main(["info", str(path)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "warnings:\n  lights.lamp: its spectrum is zero" in captured.out


def test_glass_budget_warning_names_the_budget_that_draws_the_view():
    # N-SF11 at the old default of 4: a sliver of the prism is black.
    cfg = _prism(**{"render.glass_bounces": 4})
    glass = cfg["materials"]["glass"]
    del glass["base_index"], glass["index_coefficient"]
    glass.update(index_model="sellmeier", glass="N-SF11")
    found = diagnostics.check_scene(sg.load_scene(cfg), warn=False)
    assert [c for c, _ in found] == [diagnostics.GlassBudgetWarning]
    assert "render.glass_bounces = 4:" in found[0][1]
    assert "render.glass_bounces = 5 draws them" in found[0][1]
    # The default is enough for it.
    cfg["render"].pop("glass_bounces")
    assert diagnostics.check_scene(sg.load_scene(cfg), warn=False) == []


def test_a_beam_that_reaches_no_lit_surface_says_where_its_power_went():
    cfg = _prism(**{"beams.sun.position": [20.0, 5.0, 5.0], "beams.sun.target": [30.0, 5.0, 5.0]})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = diagnostics.check_scene(sg.load_scene(cfg))
    assert [c for c, _ in found] == [diagnostics.BeamLostWarning]
    assert found[0][1].startswith("beams.sun: no power reaches a lit surface: 100 % left the scene")
    assert [w.category for w in caught] == [diagnostics.BeamLostWarning]
    assert diagnostics.check_scene(sg.load_scene(_prism()), warn=False) == []


@pytest.mark.parametrize("config", ["configs/room.toml", "configs/prism.toml"])
def test_loading_a_scene_compiles_a_few_programs(config):
    """Load-time values (the checks' spectra, the objects' placement, the
    params cast to the render's dtype) are computed by whole compiled programs
    or on the host, not operation by operation: eagerly, each `jnp` operation
    compiles a program of its own, 123 of them and 5 s on the room. Counted in
    a fresh process, whose in-memory caches are empty."""
    from experiments import bench_load

    row = bench_load.measure(config, info=False)
    assert row["compiles"] <= 12, row
