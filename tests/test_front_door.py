"""What a new user meets first: outputs checked before the work, interrupts and
pipes, the wrong kind of config, `--set` typos and the wording of messages."""

import gc
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from spectralgrad.cli import main as cli

from .subprocesses import REPO, spawn_cli
from .test_cli import SCENE


def main(capsys, *args):
    """Run the command in-process: (exit code, stdout, stderr)."""
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture()
def scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


def _no_load(*args, **kw):
    raise AssertionError("the scene was loaded before the output was checked")


# ----------------------------------------------------------------- outputs


def test_an_unwritable_output_is_found_before_the_scene_is_loaded(scene_file, capsys, monkeypatch):
    # /proc passes os.access(W_OK) for root but takes no new file.
    monkeypatch.setattr("spectralgrad.scene.load.load_scene", _no_load)
    code, _, err = main(capsys, "render", scene_file, "-o", "/proc/x.png")
    assert code == 2
    assert re.match(r"spectralgrad: error: /proc/x\.png: cannot write in /proc", one_line(err))
    code, _, err = main(capsys, "trace", scene_file, "-o", "/proc/x.json")
    assert code == 2 and "/proc/x.json: cannot write in /proc" in one_line(err)


def test_a_missing_output_folder_is_an_error_and_is_not_created(scene_file, tmp_path, capsys):
    for command, name in (("render", "x.png"), ("trace", "x.json")):
        out = tmp_path / "nonexistent" / "dir" / name
        code, _, err = main(capsys, command, scene_file, "-o", out)
        assert code == 2
        assert f"the output folder {out.parent} does not exist" in one_line(err)
        assert not (tmp_path / "nonexistent").exists()


def test_a_bad_config_leaves_no_folder_and_fit_removes_nothing(scene_file, tmp_path, capsys):
    fit_cfg = tmp_path / "fit.toml"
    fit_cfg.write_text(f'scene = "{scene_file.name}"\n[[targets]]\n[[free]]\npath = "nope"\n')
    new = tmp_path / "fit-out"
    code, _, err = main(capsys, "fit", fit_cfg, "-o", new)
    assert code == 2 and "nope" in one_line(err)
    assert not new.exists()  # created only once the fit config is valid
    # A bad --solver is found after loading, still before the folder is made.
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    code, _, err = main(capsys, "fit", fit_cfg, "-o", kept)
    assert code == 2 and (kept / "notes.txt").read_text() == "mine"
    code, _, err = main(capsys, "fit", fit_cfg, "-o", tmp_path / "no" / "such")
    assert code == 2 and "the parent folder" in one_line(err)
    assert not (tmp_path / "no").exists()


# ----------------------------------------------------------------- interrupts and pipes


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_interrupt_swallowed_by_a_gc_callback_still_stops_the_render(
    scene_file, tmp_path, capsys
):
    """A SIGINT handled while a garbage-collector callback runs (as JAX's
    `_xla_gc_callback` does) raises there, and Python drops the exception;
    the render must still end with 130 and write nothing."""
    fired = []

    def callback(phase, info):
        # Once the command's handler is installed (a collection while the
        # arguments are parsed comes before it).
        installed = signal.getsignal(signal.SIGINT) is not signal.default_int_handler
        if phase == "start" and not fired and installed:
            fired.append(True)
            signal.raise_signal(signal.SIGINT)  # the handler runs inside this callback

    out = tmp_path / "x.png"
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    gc.callbacks.append(callback)
    try:
        code, _, err = main(capsys, "render", scene_file, "-o", out, "--width", "4")
    finally:
        gc.callbacks.remove(callback)
        signal.signal(signal.SIGINT, old)
    assert fired
    assert code == 130, err
    assert not out.exists() and list(tmp_path.iterdir()) == [scene_file]
    assert "interrupted" in one_line(err)


@pytest.mark.slow
def test_sigint_at_any_moment_exits_130_and_writes_nothing(scene_file, tmp_path):
    """Ctrl-C during the imports, the loading, the compile and the render."""
    sent = 0
    for i, delay in enumerate((0.3, 1.5, 3.0, 5.0)):
        out = tmp_path / f"x{i}.png"
        proc = spawn_cli(
            "render",
            scene_file,
            "-o",
            out,
            "--width",
            "64",
            "--height",
            "48",
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            time.sleep(delay)
            alive = proc.poll() is None
            if alive:
                proc.send_signal(signal.SIGINT)
                sent += 1
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert "Exception ignored" not in err, (delay, proc.returncode, out.exists(), err)
        if not alive:  # finished before the signal: nothing was interrupted
            assert proc.returncode == 0 and out.exists(), err
            continue
        if proc.returncode == -signal.SIGINT:
            # Still importing the package: Python's own KeyboardInterrupt, which a
            # shell reports as 130. Or, on a loaded machine, still starting the
            # interpreter before Python installs its SIGINT handler: the
            # signal's default action ends the process, silently.
            assert err == "" or "KeyboardInterrupt" in err, err
        elif "init_import_site" in err:
            # Still starting the interpreter (its `site` module, before any of
            # the package's code): Python ends a KeyboardInterrupt there as a
            # fatal startup error, exit 1.
            assert proc.returncode == 1 and "KeyboardInterrupt" in err, err
        else:
            assert proc.returncode == 130, err
            assert one_line(err) == "spectralgrad: interrupted"
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert sent >= 3


def test_a_closed_pipe_ends_info_quietly(scene_file, tmp_path):
    """`spectralgrad info scene.toml | head -1`: the reader is gone before the write."""
    read, write = os.pipe()
    os.close(read)
    try:
        proc = spawn_cli("info", scene_file, cwd=tmp_path, stdout=write, stderr=subprocess.PIPE)
    finally:
        os.close(write)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 141, err
    assert err == ""


# ----------------------------------------------------------------- the wrong kind of config


def test_the_wrong_kind_of_config_says_which_command_takes_it(capsys, tmp_path):
    fit_cfg = REPO / "configs" / "fit_phong.toml"
    for command in ("info", "render", "trace"):
        extra = (
            ()
            if command == "info"
            else ("-o", tmp_path / ("x.json" if command == "trace" else "x.png"))
        )
        code, _, err = main(capsys, command, fit_cfg, *extra)
        line = one_line(err)
        assert code == 2
        assert "fit_phong.toml: is a fit config (it has scene, targets, free" in line
        assert "`spectralgrad fit`" in line
    code, _, err = main(capsys, "fit", REPO / "configs" / "room.toml", "-o", tmp_path / "out")
    line = one_line(err)
    assert code == 2 and "room.toml: is a scene config (it has [wavelengths]" in line
    assert "`spectralgrad render`" in line and "configs/fit_*.toml" in line
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit):
        cli.main(["fit", "--help"])
    assert "fit config (TOML" in capsys.readouterr().out


@pytest.mark.parametrize(
    "assignment",
    [
        "lights.lamp.position=[2,8,",
        'lights.lamp.spectrum="D6',
        "lights.lamp.intensity=1.2.3",
        "camera.fov={a=1",
        "lights.lamp.intensity=-",
    ],
)
def test_set_values_that_start_as_toml_must_parse(scene_file, capsys, assignment):
    code, _, err = main(capsys, "info", scene_file, "--set", assignment)
    key = assignment.split("=")[0]
    assert code == 2
    assert f"--set {key}: the value is not valid TOML" in one_line(err)


def test_set_bare_words_are_still_strings(scene_file, capsys):
    code, out, err = main(capsys, "info", scene_file, "--set", "lights.lamp.spectrum=A")
    assert code == 0, err


# ----------------------------------------------------------------- wording


def test_messages_print_values_as_written_not_float32_noise(scene_file, capsys):
    code, _, err = main(capsys, "info", scene_file, "--set", "materials.grey.diffuse=-0.1")
    assert code == 2
    assert one_line(err).endswith("a reflectance must lie in [0, 1] (got -0.1)")


def test_info_counts_sizes_and_glass(scene_file, capsys):
    code, out, err = main(capsys, "info", scene_file, "--width", "8", "--height", "6")
    assert code == 0, err
    assert "image: 8x6," in out and "1600 texels, 1 light\n" in out and "8x6, 1 ray/pixel" in out
    code, out, err = main(capsys, "info", REPO / "configs" / "prism.toml")
    assert code == 0, err
    assert "  prism: none (glass has no texture)\n" in out
    assert "1 beam, " in out
    # The glass's 8 triangles take the least a layout allows (2 x 2 texels).
    room = re.search(r"  room: (\d+) ", out).group(1)
    assert f"texels: {int(room) + 8 * 4}\n" in out


def test_version_and_exit_codes_are_documented(capsys):
    import spectralgrad

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"spectralgrad {spectralgrad.__version__}"
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    help_text = capsys.readouterr().out
    readme = (REPO / "README.md").read_text()
    for code in ("0", "1", "2", "3", "130", "141"):
        assert re.search(rf"^  {code} ", help_text, re.M), code
        assert re.search(rf"^\| `{code}` \|", readme, re.M), code
    assert "SPECTRALGRAD_XLA_CACHE" in readme and "~/.cache/spectralgrad/xla" in readme
    assert "--version" in readme


def test_describe_error_values_are_plain():
    from spectralgrad.errors import ConfigError

    f32 = np.float32(-0.1)
    assert str(ConfigError("k", "bad", f32)) == "k: bad (got -0.1)"
    assert str(ConfigError("k", "bad", np.array([0.1, 2.5], np.float32))) == (
        "k: bad (got [0.1, 2.5])"
    )


# ----------------------------------------------------------------- found by tests/test_fuzz.py


@pytest.mark.parametrize(
    "assignment, message",
    [
        (
            "camera.position=[3.4028235677973366e+38, 6.0, 0.1]",
            "camera.position: is beyond float32's range",
        ),
        ("objects.floor.scale=1e30", "objects.floor: its vertices reach 5e+29 world units"),
    ],
)
def test_values_float32_cannot_hold_are_refused(scene_file, capsys, assignment, message):
    code, _, err = main(
        capsys, "info", scene_file, "--set", "render.precision='float32'", "--set", assignment
    )
    assert code == 2 and message in one_line(err)


def test_bounds_print_as_written(scene_file, capsys):
    code, _, err = main(capsys, "info", scene_file, "--set", "render.chunk=99999999999")
    assert code == 2 and "render.chunk: must be <= 16777216 (got 99999999999)" in one_line(err)


def test_a_scene_too_big_for_the_machine_is_refused_with_its_estimate(
    scene_file, tmp_path, capsys, monkeypatch
):
    monkeypatch.setattr("spectralgrad.passes.compose.render", _no_load)  # refused before any work
    big = ["--width", "16384", "--height", "16384", "--set", "render.supersampling=16"]
    out = tmp_path / "x.npy"
    code, _, err = main(capsys, "render", scene_file, "-o", out, *big)
    assert code == 2 and not out.exists()
    assert re.search(
        r"render: the estimated peak memory of this scene, [\d.]+ GiB, is more than "
        r"this machine's [\d.]+ GiB",
        one_line(err),
    )
    code, text, err = main(capsys, "info", scene_file, *big)
    assert code == 0 and "GiB: render refuses it)" in text
    # A fit differentiates its renders: a scene whose render fits can be refused
    # as a fit, before any work and before its output folder is made.
    monkeypatch.setenv("SPECTRALGRAD_MAX_MEMORY", "1.5")
    code, text, _ = main(capsys, "info", scene_file)
    assert code == 0 and "render refuses it" not in text
    fit_cfg = tmp_path / "fit.toml"
    fit_cfg.write_text(
        f'scene = "{scene_file.name}"\n[[targets]]\n[[free]]\n'
        'path = "lights.lamp.intensity"\ninitial = 10.0\nbounds = [1.0, 100.0]\n'
    )
    from spectralgrad.fit.spec import FitSpec

    monkeypatch.setattr(FitSpec, "run", _no_load)
    code, _, err = main(capsys, "fit", fit_cfg, "-o", tmp_path / "fit-out")
    assert code == 2 and not (tmp_path / "fit-out").exists()
    assert re.search(
        r"render: the estimated peak memory of this fit, [\d.]+ GiB, is more than "
        r"this machine's 1.5 GiB",
        one_line(err),
    )
    # A texture layout too big to allocate is refused while loading, info included.
    monkeypatch.setenv("SPECTRALGRAD_MAX_MEMORY", "0.001")
    code, _, err = main(capsys, "info", scene_file, "--set", "render.texel_density=100")
    assert code == 2
    assert re.search(
        r"render.texel_density: the lightmap would need 524,288 texels, about 32 MiB to lay "
        r"out, more than half this machine's 1 MiB",
        one_line(err),
    )
