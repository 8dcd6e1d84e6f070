"""Fitting: transforms keep every step inside its bounds, fits recover synthetic
truths, steps never recompile, and bad input, non-convergence and interrupts
are reported as the command line promises."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import spectralgrad as sg
from spectralgrad.cli import main as cli
from spectralgrad.config import schema
from spectralgrad.fit import bijections as transforms
from spectralgrad.fit import residuals, steps, uncertainty
from spectralgrad.fit.layout import resolve_free, set_free
from spectralgrad.fit.report import draw_report, report_figure
from spectralgrad.fit.targets import read_target_image
from spectralgrad.io import images as sgio
from spectralgrad.spectra import observer

from .subprocesses import REPO, interrupt_at_checkpoint, run_cli, spawn_cli

DATA = REPO / "tests" / "data"
TINY = DATA / "fit_tiny.toml"
CENTER, PAPER = "lights.lamp.spectrum.center", "materials.paper.diffuse.value"


def _scene():
    return sg.load_scene(DATA / "tiny_scene.toml")


PAPER_FREE = sg.Free(PAPER, initial=0.4, bounds=(0.0, 1.0))


def _free(center=530.0, paper=0.4):
    return [
        sg.Free(CENTER, initial=center, bounds=(480.0, 640.0), tolerance=0.01),
        sg.Free(PAPER, initial=paper, bounds=(0.0, 1.0), tolerance=1e-4),
    ]


# --------------------------------------------------------------------------- transforms


def test_transforms_round_trip_and_never_leave_their_bounds():
    low = np.array([400.0, 0.0, -np.inf, -np.inf, 0.0])
    high = np.array([700.0, np.inf, 5.0, np.inf, 1.0])
    x0 = np.array([550.0, 3.0, 2.0, -0.5, 0.25])
    t = transforms.make_transform(low, high, x0, open_low=[False, True, False, False, False])
    y0 = transforms.to_unconstrained(t, x0)
    np.testing.assert_allclose(np.asarray(transforms.to_physical(t, jnp.asarray(y0))), x0)
    # Order-1 unconstrained values at the start.
    assert np.all(np.abs(y0) < 2)
    for y in (np.full(5, 1e4), np.full(5, -1e4), np.linspace(-40, 40, 5)):
        x = np.asarray(transforms.to_physical(t, jnp.asarray(y)))
        assert np.all(x >= low) and np.all(x <= high)
        assert x[1] > 0  # an excluded bound stays excluded
    jac = jax.jacfwd(lambda y: transforms.to_physical(t, y))(jnp.asarray(y0))
    assert np.all(np.isfinite(np.asarray(jac))) and np.all(np.diag(np.asarray(jac)) != 0)


def test_domains_follow_parameter_paths():
    assert transforms.domain_of("materials.paper.diffuse.value").resolve(None) == (0.0, 1.0)
    grid = sg.WavelengthGrid(400.0, 700.0, 8)
    assert transforms.domain_of("lights.lamp.spectrum.center").resolve(grid) == (400.0, 700.0)
    assert transforms.domain_of("lights.lamp.spectrum.width").open_low
    assert transforms.domain_of("materials.paper.fluorescence.yield").resolve(None) == (0.0, 1.0)
    assert transforms.domain_of("lights.lamp.position[1]").resolve(None) == (-np.inf, np.inf)
    assert transforms.domain_of("ambient.spectrum.value").resolve(None) == (0.0, np.inf)
    # Config keys are bounded by the scene config's schema, band centres by the grid.
    centre = "materials.paper.fluorescence.emission_center"
    assert transforms.domain_of(centre).resolve(grid) == (400.0, 700.0)
    fov = schema.CAMERA["fov"]
    domain = transforms.domain_of("camera.fov")
    assert domain.resolve(None) == (fov.low, fov.high) and domain.open_low and domain.open_high
    assert transforms.domain_of("beams.sun.power").resolve(None) == (0.0, np.inf)


def test_residual_stages_are_the_documented_linear_maps():
    img = jnp.asarray(np.random.default_rng(0).normal(size=(2, 5, 7, 3)))
    np.testing.assert_array_equal(residuals.apply_stage(sg.Stage(), img), img)
    cx = residuals.apply_stage(sg.Stage("cumsum", axis="x"), img).reshape(2, 5, 7, 3)
    np.testing.assert_allclose(cx[:, :, -1], img.sum(axis=2) / 7)
    both = residuals.apply_stage(sg.Stage("cumsum", axis="both"), img)
    assert both.shape == (2, 2 * 5 * 7 * 3)
    xy = residuals.apply_stage(sg.Stage("cumsum", axis="xy"), img).reshape(2, 5, 7, 3)
    np.testing.assert_allclose(xy[:, -1, -1], img.sum(axis=(1, 2)) / 35)
    np.testing.assert_allclose(xy[:, 1, 2], img[:, :2, :3].sum(axis=(1, 2)) / 35)
    blurred = residuals.apply_stage(sg.Stage("blur", sigma=1.5), jnp.ones((1, 5, 7, 3)))
    np.testing.assert_allclose(blurred, 1.0)  # rows of the blur sum to one


# --------------------------------------------------------------------------- fits


def test_fit_recovers_the_truth_and_does_not_recompile():
    scene = _scene()
    res = sg.fit(scene, None, _free())
    assert res.converged and res.result == "successful" and res.within_tolerance
    np.testing.assert_allclose(res.values[CENTER], [560.0], atol=1e-8)
    np.testing.assert_allclose(res.values[PAPER], 0.6, atol=1e-10)
    assert res.truth[PAPER] == pytest.approx(0.6)
    assert res.initial[PAPER] == pytest.approx(0.4)
    assert res.steps > 2 and len(res.loss_history) == res.steps
    assert res.loss_history[-1] < 1e-20 < res.loss_history[0]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(res.loss_history, res.loss_history[1:]))
    assert set(res.images["synthetic"]) == {"target", "initial", "fitted"}
    # Noiseless: the Gauss-Newton standard errors vanish.
    assert res.uncertainty[PAPER] < 1e-10
    size = steps.step_state._cached._cache_size()
    # Another start of the same problem reuses the compiled step.
    again = sg.fit(scene, None, _free(center=620.0, paper=0.9))
    assert again.converged and again.within_tolerance and again.steps > 2
    assert steps.step_state._cached._cache_size() == size
    json.dumps(again.to_json(), allow_nan=False)


def test_noise_is_seeded_and_the_uncertainty_covers_the_error():
    scene = _scene()
    noise = sg.Noise(relative=0.01, seed=3)
    a = sg.fit(scene, None, _free(), noise=noise)
    b = sg.fit(scene, None, _free(), noise=noise)
    assert a.values == b.values
    assert a.converged
    for name in (CENTER, PAPER):
        err = abs(float(np.ravel(a.error[name])[0]))
        sigma = float(np.ravel(a.uncertainty[name])[0])
        assert 0 < sigma and err < 5 * sigma
    # 1 % noise: the centre is still within 1 nm.
    assert abs(a.error[CENTER][0]) < 1.0


def test_the_uncertainty_read_from_the_solver_state_equals_a_fresh_jacobian(monkeypatch):
    scene = _scene()
    noise = sg.Noise(relative=0.01, seed=3)
    calls = []
    real = uncertainty.state_jacobian

    def spy(*a):
        calls.append(1)
        return real(*a)

    monkeypatch.setattr(uncertainty, "state_jacobian", spy)
    held = sg.fit(scene, None, _free(), noise=noise)
    assert calls
    # An all-zero held Jacobian (a state that accepted no step) falls back to
    # differentiating the renderer at the fitted point.
    monkeypatch.setattr(
        uncertainty, "state_jacobian", lambda *a: tuple(jnp.zeros_like(v) for v in real(*a))
    )
    fresh = sg.fit(scene, None, _free(), noise=noise)
    assert held.values == fresh.values
    for name in (CENTER, PAPER):
        np.testing.assert_allclose(held.uncertainty[name], fresh.uncertainty[name], rtol=1e-3)
        assert np.all(np.asarray(fresh.uncertainty[name]) > 0)


def test_a_step_reuses_the_state_structure_that_init_state_traced(monkeypatch):
    """The solver state's static part (the linearised renderer inside the
    Jacobian operator) is traced once, by `init_state`: the step's trace and
    the uncertainty's read it instead of tracing optimistix's `init` again."""
    # A size no other test fits, so that every program here is traced anew.
    scene = sg.load_scene(DATA / "tiny_scene.toml", [("render.width", 13), ("render.height", 11)])
    calls = []
    real = steps._template
    monkeypatch.setattr(steps, "_template", lambda *a: calls.append(1) or real(*a))
    res = sg.fit(scene, None, _free(), max_steps=3)
    assert res.steps >= 2
    assert len(calls) == 1, len(calls)


@pytest.mark.slow
def test_image_targets_and_a_second_scene_variant():
    scene = _scene()
    dim = sg.load_scene(DATA / "tiny_scene.toml", [("lights.lamp.intensity", 4.0)])
    truth = sg.replace(scene.params, PAPER, 0.55)
    image = np.asarray(sg.render(scene, truth))
    targets = [
        sg.Target(image=image, name="photo"),
        sg.Target(scene=dim, name="dim", weight=2.0),
    ]
    free = [sg.Free(PAPER, initial=0.3, truth=0.55)]
    res = sg.fit(scene, targets, free)
    assert res.converged
    assert res.values[PAPER] == pytest.approx(0.55, abs=1e-9)
    assert res.targets == ["photo", "dim"]


def test_not_converging_reports_why_and_keeps_the_best_point():
    res = sg.fit(_scene(), None, _free(), max_steps=3)
    assert not res.converged
    assert res.result == "nonlinear_max_steps_reached"
    assert "maximum number of steps" in res.message
    assert res.steps == 3
    assert res.loss == min(res.loss_history) < res.loss_history[0]
    assert 480.0 < res.values[CENTER][0] < 640.0


def test_a_fit_at_its_loss_floor_stops_as_converged_though_the_cauchy_test_never_passes():
    # Zero tolerances: optimistix's own test can never pass. The stall test ends
    # the stage once `patience` steps in a row fail to lower the loss by `ftol`.
    res = sg.fit(_scene(), None, _free(), rtol=0.0, atol=0.0, max_steps=200, patience=4)
    assert res.converged and res.result == "successful"
    assert "fell by less than" in res.message
    assert res.steps < 200
    assert res.within_tolerance
    # The last `patience` losses did not beat the best before them by 1e-4.
    best_before = min(res.loss_history[:-4])
    assert min(res.loss_history[-4:]) >= best_before * (1 - 1e-4)
    with pytest.raises(sg.ConfigError, match="patience"):
        sg.fit(_scene(), None, _free(), patience=0)


def test_an_interrupt_returns_what_the_fit_has():
    seen = []

    def stop(info):
        seen.append(info)
        if info["step"] == 2:
            raise KeyboardInterrupt

    res = sg.fit(_scene(), None, _free(), callback=stop)
    assert res.interrupted and not res.converged and res.result == "interrupted"
    assert res.steps == 2 and len(seen) == 2
    assert res.values[PAPER] == seen[-1]["values"][PAPER]


def test_staged_fit_cumsum_then_pixel():
    """A cumulative-sum stage first, then plain pixels from where it ended."""
    stages = [sg.Stage("cumsum", axis="x"), sg.Stage("pixel")]
    res = sg.fit(_scene(), None, _free(center=630.0, paper=0.2), stages=stages)
    assert [s["residual"] for s in res.stages] == ["cumsum x", "pixel"]
    assert res.converged and all(s["steps"] > 0 for s in res.stages)
    assert res.stage_history[0] == 0 and res.stage_history[-1] == 1
    assert res.values[CENTER][0] == pytest.approx(560.0, abs=1e-6)
    assert res.values[PAPER] == pytest.approx(0.6, abs=1e-8)
    # The report: four panels per target, and one loss axis per stage (the
    # stages' losses are different quantities), each on a log scale.
    fig = report_figure(res)
    panels, losses = fig.axes[:4], fig.axes[4:]
    assert [ax.get_title() for ax in panels[:1]] == ["synthetic: target"]
    assert [ax.get_title() for ax in losses] == ["stage 1: cumsum x", "stage 2: pixel"]
    assert all(ax.get_yscale() == "log" for ax in losses)
    image = draw_report(res)
    assert image.dtype == np.uint8 and image.shape[2] == 3 and image.shape[1] > 4 * 16


def test_element_paths_set_one_element():
    scene = _scene()
    layout = resolve_free(
        [sg.Free("lights.lamp.position[1]", initial=2.0, bounds=(0.5, 6.0)), PAPER_FREE],
        [scene],
    )
    assert layout.truth.tolist() == [3.0, 0.6]  # the scene's values
    params = set_free(scene.params, layout.slots, jnp.asarray([2.5, 0.3]))
    np.testing.assert_array_equal(
        np.asarray(sg.get_by_path(params, "lights.lamp.position")), [1.0, 2.5, -0.5]
    )
    assert float(sg.get_by_path(params, PAPER)) == 0.3


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["gauss_newton", "dogleg", "bfgs"])
def test_every_solver_recovers_a_nearby_truth(solver):
    res = sg.fit(_scene(), None, _free(center=550.0, paper=0.55), solver=solver)
    assert res.converged, res.message
    assert abs(res.values[CENTER][0] - 560.0) < 0.01
    assert abs(res.values[PAPER] - 0.6) < 1e-4


@pytest.mark.slow
def test_float32_scene_with_x64_enabled_fits():
    """optimistix 0.1.0 rejects float32 starts under x64: the fit solves in float64."""
    scene = sg.load_scene(DATA / "tiny_scene.toml", [("render.precision", "float32")])
    res = sg.fit(scene, None, _free())
    assert res.converged
    assert abs(res.values[CENTER][0] - 560.0) < 0.01


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "free, match",
    [
        (
            [sg.Free("lights.lamp.postion")],
            "lights.lamp.postion: no such parameter; did you mean 'position'",
        ),
        ([sg.Free(PAPER, bounds=(0.8, 0.2))], "bounds are empty"),
        (
            [sg.Free(PAPER, initial=1.5, bounds=(0.0, 1.0))],
            "initial value is outside its bounds",
        ),
        ([sg.Free(PAPER, initial=0.0, bounds=(0.0, 1.0))], "strictly inside"),
        ([sg.Free(PAPER, bounds=(-1.0, 1.0))], r"leave the physical range \[0, 1\]"),
        ([sg.Free("lights.lamp")], "is a group of parameters"),
        ([sg.Free("lights.lamp.position[5]")], "index out of range"),
    ],
)
def test_bad_free_parameters_raise_config_errors(free, match):
    with pytest.raises(sg.ConfigError, match=match):
        sg.fit(_scene(), None, free)


def test_bad_targets_raise_config_errors():
    scene = _scene()
    with pytest.raises(sg.ConfigError, match="is 8x8 but its scene renders 16x16"):
        sg.fit(scene, [sg.Target(image=np.zeros((8, 8, 3)))], [PAPER])
    nan = np.zeros((16, 16, 3))
    nan[3, 4, 1] = np.nan
    with pytest.raises(sg.ConfigError, match="1 NaN or infinite values"):
        sg.fit(scene, [sg.Target(image=nan)], [PAPER])


# --------------------------------------------------------------------------- files and CLI


def _fit_config(tmp_path, extra="", targets='[[targets]]\nname = "lamp"\n', free=None):
    free = free or (
        '[[free]]\npath = "materials.paper.diffuse.value"\ninitial = 0.4\nbounds = [0.0, 1.0]\n'
    )
    text = f'scene = "{DATA / "tiny_scene.toml"}"\n{targets}\n{free}\n{extra}\n'
    path = tmp_path / "fit.toml"
    path.write_text(text)
    return path


def test_the_scene_loader_knows_the_fit_configs_keys():
    """A fit config given to `render` is recognised by keys that only a fit config has."""
    from spectralgrad.fit.config import FIT
    from spectralgrad.scene.load import FIT_CONFIG_KEYS

    assert set(FIT_CONFIG_KEYS) == set(FIT) - {"set"}  # a scene override table is no sign


def test_target_images_are_read_from_npy_png_and_exr(tmp_path):
    rgb = np.random.default_rng(0).uniform(0.0, 1.0, (4, 5, 3))
    np.save(tmp_path / "t.npy", rgb)
    np.testing.assert_array_equal(read_target_image(tmp_path / "t.npy", "x"), rgb)
    Image.fromarray(observer.to_uint8(rgb), "RGB").save(tmp_path / "t.png")
    png = read_target_image(tmp_path / "t.png", "x")
    np.testing.assert_allclose(png, rgb, atol=0.01)  # decoded from 8-bit sRGB
    sgio.write_image(tmp_path / "t.exr", rgb)
    exr = read_target_image(tmp_path / "t.exr", "x")
    np.testing.assert_allclose(exr, rgb, rtol=1e-6)
    with pytest.raises(sg.ConfigError, match="no such image file"):
        read_target_image(tmp_path / "missing.npy", "targets[0].image")


@pytest.mark.parametrize(
    "kind, match",
    [
        ("size", r"targets\[0\].image: small.npy is 4x4 but the scene renders 16x16"),
        ("nan", r"targets\[0\].image: nan.npy has 1 NaN or infinite values"),
        ("unknown", "no such parameter; did you mean 'diffuse'"),
        ("empty", "bounds are empty"),
        ("outside", "initial value is outside its bounds"),
        ("key", r"solver.max_step: unknown key; did you mean 'max_steps'"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, kind, match):
    np.save(tmp_path / "small.npy", np.zeros((4, 4, 3)))
    nan = np.zeros((16, 16, 3))
    nan[0, 0, 0] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    targets, free, extra = '[[targets]]\nname = "a"\n', None, ""
    if kind == "size":
        targets = '[[targets]]\nimage = "small.npy"\n'
    elif kind == "nan":
        targets = '[[targets]]\nimage = "nan.npy"\n'
    elif kind == "unknown":
        free = '[[free]]\npath = "materials.paper.difuse.value"\ninitial = 0.5\n'
    elif kind == "empty":
        free = (
            '[[free]]\npath = "materials.paper.diffuse.value"\ninitial = 0.5\nbounds = [0.9, 0.1]\n'
        )
    elif kind == "outside":
        free = (
            '[[free]]\npath = "materials.paper.diffuse.value"\ninitial = 2.0\nbounds = [0.0, 1.0]\n'
        )
    else:
        extra = "[solver]\nmax_step = 3\n"
    cfg = _fit_config(tmp_path, extra, targets, free)
    code = cli.main(["fit", str(cfg), "-o", str(tmp_path / "out"), "--quiet"])
    stderr = capsys.readouterr().err
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spectralgrad: error: ")
    assert re.search(match, lines[0]), lines[0]


@pytest.mark.slow
def test_cli_fit_writes_result_and_figure(tmp_path):
    out = tmp_path / "out"
    r = run_cli("fit", TINY, "-o", out)
    assert r.returncode == 0, r.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] is True and result["result"] == "successful"
    assert abs(result["values"][CENTER][0] - 560.0) < 0.01
    assert result["truth"][PAPER] == pytest.approx(0.6)
    for key in ("initial", "uncertainty", "loss_history", "steps", "wall_time", "message"):
        assert key in result
    with Image.open(out / "fit.png") as im:
        assert im.width > 4 * 16 and im.height > 16
    assert "converged" in r.stdout
    # A step limit too small: exit 3, converged false with the reason, best values kept.
    r = run_cli("fit", TINY, "-o", out, "--max-steps", "2")
    assert r.returncode == 3
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] is False and result["result"] == "nonlinear_max_steps_reached"
    assert "did not converge" in r.stderr


@pytest.mark.slow
def test_cli_ctrl_c_writes_the_fit_so_far(tmp_path):
    # Tolerances of zero never terminate: the fit runs until interrupted.
    cfg = _fit_config(
        tmp_path,
        # A step takes about a millisecond on this tiny scene: the limits must
        # outlast the wait for the first checkpoint even on a loaded machine.
        extra="[solver]\nrtol = 0.0\natol = 0.0\nmax_steps = 1000000000\npatience = 1000000000\n",
        free=(
            '[[free]]\npath = "lights.lamp.spectrum.center"\ninitial = 500.0\n'
            "bounds = [480.0, 640.0]\n"
        ),
    )
    out = tmp_path / "out"
    # SIGINT at its default in the child, as a terminal gives it (spawn_cli).
    proc = spawn_cli(
        "fit", cfg, "-o", out, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    stderr = interrupt_at_checkpoint(proc, out / "result.json")
    assert proc.returncode == 130, stderr
    result = json.loads((out / "result.json").read_text())
    assert result["interrupted"] is True and result["converged"] is False
    assert result["steps"] >= 1
    assert "interrupted" in stderr


@pytest.mark.slow
def test_recovery_experiment_smoke():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run(
        [sys.executable, "-m", "experiments.fit_recovery", str(TINY), "-n", "2", "--quiet"],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "stages pixel: 2/2 succeeded (100 %)" in r.stdout
    assert "lights.lamp.spectrum.center: |error| median" in r.stdout
    assert "time per fit: first" in r.stdout
