"""The command line end to end: outputs, --set, info, and clean failures."""

import os

import numpy as np
import pytest

from .helpers import floor_toml
from .subprocesses import REPO, cli_env, run_cli

SCENE = floor_toml()


@pytest.fixture()
def scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


def test_render_png_exr_npy_and_set(scene_file, tmp_path):
    from PIL import Image

    r = run_cli("render", scene_file, "-o", tmp_path / "a.png", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with Image.open(tmp_path / "a.png") as png:
        assert png.size == (24, 16) and png.mode == "RGB"
    (tmp_path / "out").mkdir()  # an output's folder must exist; it is never created
    r = run_cli(
        "render",
        scene_file,
        "-o",
        tmp_path / "out" / "a.npy",
        "--width",
        "8",
        "--height",
        "6",
        "--set",
        "lights.lamp.intensity=40.0",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    bright = np.load(tmp_path / "out" / "a.npy")
    assert bright.shape == (6, 8, 3) and bright.dtype == np.float32
    r = run_cli(
        "render",
        scene_file,
        "-o",
        tmp_path / "b.npy",
        "--width",
        "8",
        "--height",
        "6",
        cwd=tmp_path,
    )
    dim = np.load(tmp_path / "b.npy")
    np.testing.assert_allclose(bright, 2 * dim, rtol=1e-5)
    r = run_cli("render", scene_file, "-o", tmp_path / "a.exr", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    import OpenEXR

    with OpenEXR.File(str(tmp_path / "a.exr")) as f:
        rgb = f.channels()["RGB"].pixels
    assert rgb.shape == (16, 24, 3)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_info_lists_structure_and_skipped_passes(scene_file, tmp_path):
    r = run_cli("info", scene_file, "--set", "render.shadows=false", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for text in [
        "triangles: 2 in 1 object (floor)\n",
        "texels: 1600\n",
        # A 10 x 10 quad, two-sided: 2 sides x 2 triangles x 20 x 20.
        "  floor: 1600 (2 per unit, at most 512 per edge)",
        "wavelength bins: 12",
        "skip  shadow rays",
        "skip  beam pass",
        "skip  fluorescence",
        "estimated peak memory",
    ]:
        assert text in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "camera.fov=200"], "camera.fov: must be < 180 (got 200"),
        (["--set", "lights.lamp.postion=[1,2,3]"], "did you mean 'position'"),
        (["--set", "objects.floor.scale=-1"], "objects.floor.scale: must be > 0"),
        (["--set", "nonsense"], "--set: expected KEY=VALUE"),
    ],
)
def test_bad_input_exits_2_with_one_line(scene_file, tmp_path, args, message):
    out = tmp_path / "x.png"
    r = run_cli("render", scene_file, "-o", out, *args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_unwritable_output_and_unknown_format(scene_file, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = run_cli("render", scene_file, "-o", blocker / "x.png", cwd=tmp_path)
    assert r.returncode == 2 and "x.png" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("render", scene_file, "-o", tmp_path / "x.jpg", cwd=tmp_path)
    assert r.returncode == 2 and "unknown output format" in r.stderr
    r = run_cli("render", tmp_path / "missing.toml", "-o", tmp_path / "x.png", cwd=tmp_path)
    assert r.returncode == 2 and "missing.toml: no such config file" in r.stderr


def test_shipped_configs_load():
    import jax

    import spectralgrad as sg

    paths = sorted((REPO / "configs").glob("*.toml"))
    assert len(paths) >= 10
    for path in paths:
        if path.name.startswith("fit_"):  # a fit config names its scene
            spec = sg.load_fit_config(path)
            assert spec.free and spec.targets, path.name
        else:
            scene = sg.load_scene(path)
            assert scene.structure.triangle_count > 0, path.name
            leaves = jax.tree.leaves(scene.params)
            assert leaves and all(np.all(np.isfinite(np.asarray(x))) for x in leaves), path.name


def test_the_compilation_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    from spectralgrad.cli import xla_cache as cache

    monkeypatch.setenv("SPECTRALGRAD_XLA_CACHE", "off")
    assert cache.cache_dir() is None and cache.enable_compilation_cache() is None
    monkeypatch.setenv("SPECTRALGRAD_XLA_CACHE", str(tmp_path / "xla"))
    assert cache.cache_dir() == tmp_path / "xla"
    monkeypatch.delenv("SPECTRALGRAD_XLA_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    assert cache.cache_dir() == tmp_path / "c" / "spectralgrad" / "xla"


def test_a_second_run_loads_every_program_from_the_cache(tmp_path):
    """The command line keeps every program it compiles, not only those that
    took over a second (JAX's default): a second `info` compiles none."""
    env = dict(cli_env(), SPECTRALGRAD_XLA_CACHE=str(tmp_path / "xla"), JAX_LOG_COMPILES="1")
    runs = []
    for _ in range(2):
        done = run_cli("info", "tests/data/tiny_scene.toml", env=env)
        assert done.returncode == 0, done.stderr[-2000:]
        runs.append(done.stderr)
    compiled = [r.count("Finished XLA compilation") for r in runs]
    hits = [r.count("Persistent compilation cache hit") for r in runs]
    assert compiled[0] > 3 and hits[0] == 0, (compiled, hits)
    assert hits[1] == compiled[1] == compiled[0], (compiled, hits)


def test_outputs_get_the_mode_a_plain_open_would_give(tmp_path):
    # Written atomically through mkstemp (0600), renamed with the umask's mode.
    from spectralgrad.io import images as sgio

    old = os.umask(0o022)
    try:
        sgio.write_image(tmp_path / "a.npy", np.zeros((2, 2, 3)))
    finally:
        os.umask(old)
    assert (tmp_path / "a.npy").stat().st_mode & 0o777 == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["a.npy"]  # no temporary left behind


def test_info_says_how_the_camera_samples_pixels(tmp_path):
    """`info` names adaptive supersampling and specular only in some tiles where
    the room uses them, and the full grid where adaptive supersampling is switched off or
    the image is below the sparse loop's size."""
    room = str(REPO / "configs" / "room.toml")
    r = run_cli("info", room, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "640x480, 1 ray/pixel, 4 at geometric edges (adaptive supersampling)" in r.stdout
    assert "specular: per pixel, only in the tiles of rays that see blue, yellow, white" in r.stdout
    r = run_cli("info", room, "--set", "render.adaptive_supersampling=false", cwd=tmp_path)
    assert "640x480, 4 rays/pixel" in r.stdout
    r = run_cli("info", room, "--set", "render.width=64", "--set", "render.height=48", cwd=tmp_path)
    assert "64x48, 4 rays/pixel" in r.stdout
