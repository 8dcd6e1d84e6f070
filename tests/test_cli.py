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


def test_the_compilation_cache_bound_follows_the_environment(monkeypatch):
    from spectralgrad.cli import xla_cache as cache
    from spectralgrad.errors import ConfigError

    monkeypatch.delenv("SPECTRALGRAD_XLA_CACHE_MAX", raising=False)
    assert cache.max_bytes() == 2 * 1024**3
    for value, want in [("500M", 500 * 1024**2), ("1.5g", 3 * 1024**3 // 2), ("4096", 4096),
                        ("64KiB", 65536), ("unlimited", -1)]:  # fmt: skip
        monkeypatch.setenv("SPECTRALGRAD_XLA_CACHE_MAX", value)
        assert cache.max_bytes() == want, value
    for bad in ("4x", "-1G", "0", "nan", "G"):
        monkeypatch.setenv("SPECTRALGRAD_XLA_CACHE_MAX", bad)
        with pytest.raises(ConfigError, match="SPECTRALGRAD_XLA_CACHE_MAX"):
            cache.max_bytes()


def test_trim_deletes_the_programs_used_longest_ago(tmp_path):
    """`xla_cache.trim` against the order written out here: the least
    recently used of access and modification time goes first, down to the
    bound; other files are never touched."""
    from spectralgrad.cli import xla_cache as cache

    day = 86_400 * 10**9
    # name: (size, access time, modification time), in days
    files = {"a": (300, 1, 1), "b": (300, 5, 2), "c": (300, 2, 6), "d": (300, 3, 3)}
    for name, (size, atime, mtime) in files.items():
        path = tmp_path / f"jit_{name}-cache"
        path.write_bytes(b"x" * size)
        os.utime(path, ns=(atime * day, mtime * day))
    (tmp_path / "notes.txt").write_bytes(b"y" * 5000)
    os.utime(tmp_path / "notes.txt", ns=(0, 0))
    assert cache.trim(tmp_path, 1200) == 0
    assert cache.trim(tmp_path, 700) == 600  # a (day 1), then d (day 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jit_b-cache", "jit_c-cache", "notes.txt"]
    assert cache.trim(tmp_path, 0) == 600
    assert cache.trim(tmp_path / "missing", 0) == 0


def test_the_command_line_trims_the_compilation_cache_to_its_bound(tmp_path):
    """At start, the command line deletes the programs used longest ago past
    `SPECTRALGRAD_XLA_CACHE_MAX` (an old 100 KB program under a 150K bound,
    not the tiny scene's own, which it then loads); a bad bound is one line
    and exit 2, with no folder made."""
    folder = tmp_path / "xla"
    env = dict(cli_env(), SPECTRALGRAD_XLA_CACHE=str(folder), SPECTRALGRAD_XLA_CACHE_MAX="150K")
    done = run_cli("info", "tests/data/tiny_scene.toml", env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    own = sorted(p.name for p in folder.glob("*-cache"))
    assert own and sum((folder / n).stat().st_size for n in own) < 100 * 1024
    old = folder / "jit_old-0123-cache"
    old.write_bytes(b"x" * 100 * 1024)
    os.utime(old, ns=(10**9, 10**9))
    done = run_cli("info", "tests/data/tiny_scene.toml", env=dict(env, JAX_LOG_COMPILES="1"))
    assert done.returncode == 0, done.stderr[-2000:]
    assert not old.exists() and sorted(p.name for p in folder.glob("*-cache")) == own
    hits, compiled = (done.stderr.count(m) for m in ("cache hit", "Finished XLA compilation"))
    assert hits == compiled > 3, (hits, compiled)  # every program loaded
    env = dict(
        cli_env(), SPECTRALGRAD_XLA_CACHE=str(tmp_path / "bad"), SPECTRALGRAD_XLA_CACHE_MAX="4x"
    )
    done = run_cli("info", "tests/data/tiny_scene.toml", env=env)
    assert done.returncode == 2 and done.stdout == "", done
    assert done.stderr.strip().splitlines() == [
        "spectralgrad: error: SPECTRALGRAD_XLA_CACHE_MAX: expected a size such as 2G, 500M or "
        "1000000000, or unlimited (got '4x')"
    ]
    assert not (tmp_path / "bad").exists()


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
