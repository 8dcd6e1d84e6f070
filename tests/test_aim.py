"""`spectralgrad aim`: a beam aimed at a prism at minimum deviation.

The traced ray's deviation is checked against `2 asin(n sin(A/2)) - A` with the
glass makers' data-sheet index at the helium d line (not the renderer's
Sellmeier evaluation), and the ray must reach a wall of the room without total
internal reflection.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.cli.main import main
from spectralgrad.config.paths import set_by_path
from spectralgrad.io.beam_paths import trace_paths
from spectralgrad.scene.aim import aim_beam
from spectralgrad.scene.load import load_config

# SCHOTT data sheets: n_d at 587.56 nm.
N_D = {"N-BK7": 1.51680, "N-SF11": 1.78472}


def _overrides(glass: str, apex: float = 60.0) -> list:
    return [
        ("wavelengths.start", 582.56),  # one bin centred on the d line
        ("wavelengths.end", 592.56),
        ("wavelengths.bins", 1),
        ("render.width", 16),
        ("render.height", 12),
        ("materials.glass.index_model", "sellmeier"),
        ("materials.glass.glass", glass),
        ("materials.glass.index_coefficient", None),
        ("materials.glass.base_index", None),
        ("objects.prism.apex_angle", apex),
        ("objects.prism.rotation", [0.0, 20.0, 15.0]),  # not the config's own pose
        ("beams.sun.rays", 1),
        ("beams.sun.spread", 0.0),
        ("beams.sun.wavelength_samples", 1),
    ]


def _angle(a, b) -> float:
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(float(np.clip(a @ b, -1, 1))))


def _load(overrides):
    cfg = load_config("configs/prism.toml")[0]
    for key, value in overrides:
        if value is None:
            path = key.split(".")
            node = cfg
            for part in path[:-1]:
                node = node[part]
            node.pop(path[-1], None)
        else:
            cfg = set_by_path(cfg, key, value)
    return cfg


@pytest.mark.parametrize("glass", sorted(N_D))
def test_aimed_beam_crosses_at_the_analytic_minimum_deviation(glass):
    cfg = _load(_overrides(glass))
    scene = sg.load_scene(cfg)
    aim = aim_beam(scene, "sun", "prism", 587.56)
    cfg["beams"]["sun"]["position"] = [float(c) for c in aim.position]
    cfg["beams"]["sun"]["target"] = [float(c) for c in aim.target]
    paths = trace_paths(sg.load_scene(cfg))["paths"]
    assert len(paths) == 1
    events = paths[0]["events"]
    kinds = [e["kind"] for e in events]
    assert kinds == ["refract", "refract", "absorb"], kinds
    assert events[0]["surface"] == "prism.left_face"
    assert events[2]["surface"].startswith("room.")
    assert events[2]["power"] > 0  # the wall's lit side receives it
    half = math.radians(60.0) / 2
    expected = math.degrees(2 * math.asin(N_D[glass] * math.sin(half))) - 60.0
    deviation = _angle(events[0]["incoming"], events[1]["outgoing"])
    assert deviation == pytest.approx(expected, abs=5e-3)
    assert aim.deviation_deg == pytest.approx(expected, abs=5e-3)
    # Symmetric inside: the same angle of incidence at both faces.
    incidence = [_angle(events[0]["incoming"], -np.asarray(events[0]["normal"]))]
    incidence.append(_angle(events[1]["outgoing"], events[1]["normal"]))
    assert incidence[0] == pytest.approx(incidence[1], abs=5e-3)


def test_aim_refuses_a_prism_no_ray_crosses(capsys):
    cfg = _load(_overrides("N-SF11", apex=80.0))  # n sin 40 deg = 1.15
    with pytest.raises(sg.ConfigError, match="--object.*apex angle is below 68"):
        aim_beam(sg.load_scene(cfg), "sun", "prism", 587.56)


def test_aim_command_prints_toml_lines(capsys):
    assert main(["aim", "configs/prism.toml", "--beam", "sun", "--object", "prism"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("# [beams.sun]")
    assert out[1].startswith("position = [") and out[2].startswith("target = [")
    assert main(["aim", "configs/prism.toml", "--beam", "sun", "--object", "room"]) == 2
    assert "--object" in capsys.readouterr().err
