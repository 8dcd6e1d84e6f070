"""Passes split across devices (`render.devices`) give the one-device image and
gradient: in a child process whose CPU shows up as two devices (the count is
fixed when JAX starts, so not in this process)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from tests.subprocesses import REPO, default_xla_level

pytestmark = pytest.mark.slow

_PRELUDE = """
import json, sys
import jax
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import spectralgrad as sg
from experiments.render_all import scene_configs
from spectralgrad.cli.xla_cache import enable_compilation_cache

enable_compilation_cache()  # the test run's own (tests/conftest.py)

def pair(config, sets):
    one = sg.load_scene(config, sets + [("render.devices", 1)])
    two = sg.load_scene(config, sets + [("render.devices", 2)])
    assert two.structure.devices == 2 and one.structure.devices == 1
    return one, two

def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-30))
"""


def _child(body: str, default_level: bool = False) -> dict:
    """Run `body` after `_PRELUDE` in a child process; **returns** the JSON of
    its last line. `default_level`: XLA's default optimisation of its CPU
    code, not the suite's level 0 (`tests/conftest.py`)."""
    code = _PRELUDE + textwrap.dedent(body)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if default_level:
        env = default_xla_level(env)
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, env=env, timeout=900
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


SHIPPED_SETS = [("render.width", 96), ("render.height", 72)]


def test_every_shipped_config_renders_the_one_device_image(tmp_path):
    """At the suite's level 0, each shipped config's two-device image equals
    its one-device image to float rounding. And compiled as a user's programs
    are (XLA's default optimisation level, in a second child), the one-device
    images equal the level 0 ones to float rounding too. Three compiles per
    config, the least that both comparisons need: the compilation cache keys
    a program by the process's device count as well, so a one-device process
    would not load what the two-device child compiled."""
    images = {level: tmp_path / f"{level}.npz" for level in ("level0", "default")}
    body = """
        errors, images = {{}}, {{}}
        for path in scene_configs():
            one, two = pair(str(path), {sets!r})
            images[path.name] = np.asarray(sg.render(one))
            if {both}:
                errors[path.name] = rel(images[path.name], sg.render(two))
        np.savez({out!r}, **images)
        print(json.dumps(errors))
        """
    out = _child(body.format(sets=SHIPPED_SETS, both=True, out=str(images["level0"])))
    _child(
        body.format(sets=SHIPPED_SETS, both=False, out=str(images["default"])),
        default_level=True,
    )
    # The room large enough for the camera's sparse loops is
    # `test_rays_are_split_and_uneven_shares_are_padded`'s; float64 images
    # are `test_gradients_equal_the_one_device_gradients`'s.
    assert len(out) >= 10
    # float32: a split pass compiles to other loop shapes, whose vectorised
    # arithmetic rounds a few ulps otherwise (fluorescence.toml's differ by
    # more than 1e-6 of its brightest pixel).
    for name, error in out.items():
        assert error <= 2e-6, (name, error)
    level0, default = (np.load(images[k]) for k in ("level0", "default"))
    assert sorted(level0.files) == sorted(default.files) == sorted(out)
    for name in out:
        image = level0[name].astype(np.float64)
        want = default[name].astype(np.float64)
        error = np.max(np.abs(image - want)) / np.max(np.abs(want))
        # float32 sums of thousands of splats, compiled to other instructions
        # (fused multiply-adds, vector widths): prism_luxcore.toml's differ by
        # 4e-4 of its brightest pixel; a miscompile would differ by far more.
        assert 0 < np.max(np.abs(want)) and error <= 1e-3, (name, error)


def test_gradients_equal_the_one_device_gradients():
    """The float64 image and its gradient with respect to a material and a
    light parameter, of the room and the prism."""
    out = _child(
        """
        errors = {}
        sets = [("render.width", 48), ("render.height", 36), ("render.precision", "float64")]
        cases = {
            "room": ("configs/room.toml", ("materials", "floor", "diffuse"),
                     ("lights", "lamp", "intensity")),
            "prism": ("configs/prism.toml", ("materials", "glass", "index_coefficient"),
                      ("beams", "sun", "power")),
        }
        for name, (config, material, light) in cases.items():
            one, two = pair(config, sets)
            grads, images = [], []
            for scene in (one, two):
                render = sg.make_renderer(scene)
                # The image and the gradient of mean(image ** 2) from one
                # linearisation: the float64 image is compared too.
                image, pullback = jax.vjp(render, scene.params)
                images.append(image)
                grads.append(pullback(2 * image / image.size)[0])
            errors[name + " image"] = rel(*images)
            for path in (material, light):
                a, b = grads[0], grads[1]
                for key in path:
                    a, b = a[key], b[key]
                a, b = (jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(t)])
                        for t in (a, b))
                assert float(np.max(np.abs(np.asarray(a)))) > 0, (name, path)
                errors[name + " " + ".".join(path)] = rel(a, b)
        print(json.dumps(errors))
        """
    )
    assert len(out) == 6
    for name, error in out.items():
        assert error <= (1e-12 if name.endswith("image") else 1e-10), (name, error)


def test_rays_are_split_and_uneven_shares_are_padded():
    """An image whose chunks (21 of 4,096 rays in two blocks) do not divide
    evenly between two devices; the compiled passes gather their shares, and
    the image lives on both devices."""
    out = _child(
        """
        from spectralgrad.passes import compose
        sets = [("render.width", 330), ("render.height", 250), ("render.chunk", 4096)]
        one, two = pair("configs/room.toml", sets)
        assert two.structure.sparse_camera  # adaptive supersampling, pixel shadows
        a, b = sg.render(one), sg.render(two)
        lit = sg.light_scene(two)
        s, d, p = two.structure, two.data, two.params
        hlo = {
            "camera": compose.camera_jit.lower(s, d, p, lit).compile().as_text(),
            "lightmap": compose.lightmap_jit.lower(s, d, p).compile().as_text(),
        }
        from experiments.bench_render import pixel_counts
        counts = [
            pixel_counts(x.structure, x.data, x.params, sg.light_scene(x)) for x in (one, two)
        ]
        print(json.dumps({
            "error": rel(a, b),
            "devices": len(b.sharding.device_set),
            "gathers": {k: v.count("all-gather") for k, v in hlo.items()},
            "counts": counts,
        }))
        """
    )
    assert out["error"] <= 1e-6
    assert out["devices"] == 2
    # `bench_render --breakdown` counts the same pixels on two devices
    one, two = out["counts"]
    assert one == two and one["shadow_edge_pixels"] > 0, out["counts"]
    assert all(count > 0 for count in out["gathers"].values()), out["gathers"]


def test_a_two_stage_fit_on_two_devices_compiles_its_step_once():
    """A step's inputs keep one layout from step to step and from stage to
    stage: fed the solver state as XLA laid out each call's outputs, a
    two-stage fit on two devices compiled its step three times (one device:
    once)."""
    out = _child(
        """
        from spectralgrad.fit import steps
        free = [sg.Free("materials.paper.diffuse.value", initial=0.4, bounds=(0.0, 1.0))]
        stages = [sg.Stage("cumsum", axis="y", max_steps=3), sg.Stage("pixel", max_steps=3)]
        out = {}
        for devices in (2, 1):
            scene = sg.load_scene("tests/data/tiny_scene.toml", [("render.devices", devices)])
            before = steps.step_state._cached._cache_size()
            res = sg.fit(scene, None, free, stages=stages)
            out[devices] = {
                "compiles": steps.step_state._cached._cache_size() - before,
                "stage_steps": [s["steps"] for s in res.stages],
                "value": float(np.ravel(res.values["materials.paper.diffuse.value"])[0]),
            }
        print(json.dumps(out))
        """
    )
    two, one = out["2"], out["1"]
    assert min(two["stage_steps"]) >= 2, two  # each stage stepped on its own state
    assert two["compiles"] == 1 and one["compiles"] == 1, out
    assert two["value"] == pytest.approx(one["value"], rel=1e-9), out


def test_one_start_renders_on_one_cpu_device_unless_told_all():
    """`fit --devices` for a fit from one start: on a CPU, auto and 1 put
    every scene on the first device; all keeps `render.devices`."""
    out = _child(
        """
        from spectralgrad.fit.config import load_fit_config
        from spectralgrad.fit.starts import one_start_spec
        spec = load_fit_config("tests/data/fit_tiny.toml")
        out = {"loaded": spec.scene.structure.devices}
        for choice in ("auto", "1", "all"):
            one = one_start_spec(spec, choice)
            scenes = [s for s in [one.scene] + [t.scene for t in one.targets] if s is not None]
            out[choice] = sorted({s.structure.devices for s in scenes})
            leaves = jax.tree_util.tree_leaves([s.params for s in scenes])
            out[choice + " on"] = sorted({str(d) for x in leaves for d in x.devices()})
        print(json.dumps(out))
        """
    )
    assert out["loaded"] == 2
    assert out["auto"] == out["1"] == [1] and out["auto on"] == ["cpu:0"], out
    assert out["all"] == [2], out


def test_render_devices_is_checked():
    from spectralgrad.errors import ConfigError
    from spectralgrad.scene.load import load_scene

    with pytest.raises(ConfigError, match=r"render\.devices: .*available"):
        load_scene("configs/room.toml", [("render.devices", 4096)])
    with pytest.raises(
        ConfigError, match=r'render\.devices: expected a positive integer or "auto"'
    ):
        load_scene("configs/room.toml", [("render.devices", "all")])
    with pytest.raises(ConfigError, match=r"render\.devices: must be >= 1"):
        load_scene("configs/room.toml", [("render.devices", 0)])


def test_cpu_device_count_from_the_environment(monkeypatch):
    from spectralgrad.cli import devices
    from spectralgrad.errors import ConfigError

    monkeypatch.setenv(devices.VARIABLE, "3")
    assert devices.cpu_devices() == 3
    monkeypatch.setenv(devices.VARIABLE, "0")
    with pytest.raises(ConfigError, match="SPECTRALGRAD_CPU_DEVICES: expected a positive integer"):
        devices.cpu_devices()
    monkeypatch.delenv(devices.VARIABLE)
    monkeypatch.setattr(devices, "cpu_quota", lambda: None)
    assert devices.cpu_devices() == len(os.sched_getaffinity(0))
    monkeypatch.setattr(devices, "cpu_quota", lambda: 1)
    assert devices.cpu_devices() == 1
    monkeypatch.setattr(devices, "cpu_quota", lambda: 10**6)
    assert devices.cpu_devices() == len(os.sched_getaffinity(0))


@pytest.mark.parametrize(
    "files, cpus",
    [
        ({"cpu.max": "max 100000\n"}, None),
        ({"cpu.max": "200000 100000\n"}, 2),
        ({"cpu.max": "150000 100000\n"}, 2),  # 1.5 CPUs: both cores run, part-time
        ({"cpu.max": "50000 100000\n"}, 1),
        ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
        ({"cpu/cpu.cfs_quota_us": "400000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 4),
        ({}, None),
    ],
)
def test_cpu_quota_from_cgroup_files(tmp_path, files, cpus):
    """A container's CPU quota caps the device count: cgroup v2 and v1 files."""
    from spectralgrad.cli import devices

    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert devices.cpu_quota(str(tmp_path)) == cpus


def test_info_says_how_many_devices():
    from tests.subprocesses import run_cli

    env_count = {"SPECTRALGRAD_CPU_DEVICES": "2"}
    done = subprocess.run(
        [sys.executable, "-m", "spectralgrad.cli.main", "info", "configs/room.toml"],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu", **env_count),
    )
    assert done.returncode == 0, done.stderr
    assert "devices: 2 (render.devices = auto)" in done.stdout
    done = run_cli("info", "configs/room.toml", "--set", "render.devices=1")
    assert "devices: 1 (render.devices = 1)" in done.stdout


def test_the_viewer_renders_on_two_devices():
    """The viewer's frames (`view` runs on every device the command line shows)
    are what `render` gives, after a slider change too."""
    out = _child(
        """
        from spectralgrad.viewer.server import Tab, Viewer, initial_camera
        sets = [("render.width", 64), ("render.height", 48), ("beams.sun.rays", 32)]
        scene = sg.load_scene("configs/prism.toml", sets)
        viewer = Viewer(scene)
        viewer.warm_up()
        tab = Tab(viewer)
        tab.worker.state["camera"] = initial_camera(scene, 16 / 9)
        tab.set_value("materials.glass.index_coefficient", None, 0.8)
        tab.worker.state.update(tab.slot.take(0).values)
        tab.frame(tab.worker.state, True)
        ref = np.asarray(sg.render(scene, tab.last.params))
        c = tab.last.crop
        crop = ref[c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width]
        print(json.dumps({"devices": scene.structure.devices, "error": rel(crop, tab.last.linear)}))
        """
    )
    assert out == {"devices": 2, "error": 0.0}
