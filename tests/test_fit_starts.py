"""Batched fits (`spectralgrad fit --starts N`, `fit.starts`): every start is
written, the best and the spread are reported, one start is the fit as before,
and a batch spread over two devices gives each start its one-device result."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

from spectralgrad.cli import main as cli

from .subprocesses import REPO, interrupt_at_checkpoint, run_cli, spawn_cli

TINY = REPO / "tests" / "data" / "fit_tiny.toml"
CENTER, PAPER = "lights.lamp.spectrum.center", "materials.paper.diffuse.value"


def _config(tmp_path, free: str, solver: str = "max_steps = 60") -> str:
    path = tmp_path / "fit.toml"
    path.write_text(
        f'scene = "{REPO / "tests" / "data" / "tiny_scene.toml"}"\n'
        '[[targets]]\nname = "lamp"\n'
        f"{free}\n[solver]\n{solver}\n"
    )
    return str(path)


def test_three_starts_write_every_start_the_best_and_the_spread(tmp_path):
    out = tmp_path / "out"
    r = run_cli("fit", TINY, "-o", out, "--starts", "3", "--seed", "4")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "fit.png",
        "result.json",
        "start_0",
        "start_1",
        "start_2",
        "starts.json",
    ]
    for k in range(3):
        assert sorted(p.name for p in (out / f"start_{k}").iterdir()) == ["fit.png", "result.json"]
    starts = json.loads((out / "starts.json").read_text())
    assert starts["starts"] == 3 and starts["seed"] == 4 and starts["converged"] == 3
    assert starts["interrupted"] is False
    runs = starts["runs"]
    assert [run["start"] for run in runs] == [0, 1, 2]
    # Start 0 is the config's own start; the others are drawn within the bounds.
    assert runs[0]["initial"][CENTER] == [530.0] and runs[0]["initial"][PAPER] == 0.4
    for run in runs[1:]:
        assert 480.0 < run["initial"][CENTER][0] < 640.0 and 0.0 < run["initial"][PAPER] < 1.0
        assert run["initial"] != runs[0]["initial"]
    best = min(runs, key=lambda run: run["loss"])
    assert starts["best"] == best["start"]
    # DIR/result.json is the best start's.
    top = json.loads((out / "result.json").read_text())
    assert top == json.loads((out / f"start_{best['start']}" / "result.json").read_text())
    assert top["loss"] == best["loss"]
    spread = starts["spread"][PAPER]
    values = sorted(run["values"][PAPER] for run in runs)
    assert spread["min"] == values[0] and spread["max"] == values[-1]
    assert spread["median"] == values[1] and spread["count"] == 3
    assert abs(spread["max"] - 0.6) < 1e-6 and abs(starts["spread"][CENTER]["min"][0] - 560) < 1e-3
    assert f"best: start {best['start']}" in r.stdout and "over 3 converged starts" in r.stdout


def test_one_start_writes_what_the_fit_always_wrote(tmp_path, capsys):
    plain, one = tmp_path / "plain", tmp_path / "one"
    assert cli.main(["fit", str(TINY), "-o", str(plain), "--quiet"]) == 0
    assert cli.main(["fit", str(TINY), "-o", str(one), "--quiet", "--starts", "1"]) == 0
    assert sorted(p.name for p in one.iterdir()) == ["fit.png", "result.json"]
    assert sorted(p.name for p in plain.iterdir()) == ["fit.png", "result.json"]
    a = json.loads((plain / "result.json").read_text())
    b = json.loads((one / "result.json").read_text())
    for result in (a, b):
        result.pop("wall_time"), result.pop("first_step_time")
    assert a == b


def test_an_infinite_bound_with_several_starts_is_exit_2_naming_it(tmp_path, capsys):
    cfg = _config(
        tmp_path,
        '[[free]]\npath = "lights.lamp.intensity"\ninitial = 5.0\n'
        '[[free]]\npath = "materials.paper.diffuse.value"\ninitial = 0.5\n',
    )
    out = tmp_path / "out"
    code = cli.main(["fit", cfg, "-o", str(out), "--quiet", "--starts", "2"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    head = "spectralgrad: error: --starts: free parameter lights.lamp.intensity"
    assert lines[0].startswith(head), lines[0]
    assert "finite" in lines[0]
    assert not out.exists()  # nothing written
    for flag, value in (("--starts", "0"), ("--seed", "-1")):
        assert cli.main(["fit", cfg, "-o", str(out), "--quiet", flag, value]) == 2
        assert capsys.readouterr().err.startswith(f"spectralgrad: error: {flag}: ")
        assert not out.exists()


def test_ctrl_c_during_a_batch_writes_the_starts_so_far(tmp_path):
    # Tolerances of zero never terminate: the fits run until interrupted.
    cfg = _config(
        tmp_path,
        '[[free]]\npath = "lights.lamp.spectrum.center"\ninitial = 500.0\n'
        "bounds = [480.0, 640.0]\n",
        "rtol = 0.0\natol = 0.0\nmax_steps = 1000000000\npatience = 1000000000\n",
    )
    out = tmp_path / "out"
    proc = spawn_cli(
        "fit", cfg, "-o", out, "--starts", "4", cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    stderr = interrupt_at_checkpoint(proc, out / "start_0" / "result.json", "the batch")
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr
    starts = json.loads((out / "starts.json").read_text())
    assert starts["interrupted"] is True
    begun = [run for run in starts["runs"] if run["status"] != "not started"]
    assert begun and all(run["status"] == "interrupted" for run in begun)
    result = json.loads((out / "start_0" / "result.json").read_text())
    assert result["interrupted"] is True and result["steps"] >= 1
    assert json.loads((out / "result.json").read_text())["interrupted"] is True


_CHILD = """
import json, threading
import jax
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)
import numpy as np
from spectralgrad.fit import starts, steps
from spectralgrad.fit.config import load_fit_config
from spectralgrad.cli.xla_cache import enable_compilation_cache

enable_compilation_cache()  # the test run's own (tests/conftest.py)
spec = load_fit_config(TINY)
initials = starts.draw_starts(spec, 4, 1)
where = {}
step = steps.step_state

def recorded(*args):  # the device of every step's result, per worker thread
    out = step(*args)
    where.setdefault(threading.current_thread().name, set()).update(
        d.id for d in out[0].devices()
    )
    return out

steps.step_state = recorded
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, fun_name="", **kw: compiles.append(fun_name)
    if name == "/jax/core/compile/backend_compile_duration" else None
)
kw = {"overrides": lambda i: {"uncertainty": False}}
batch = starts.run_starts(spec, initials, jax.devices(), **kw)
first = len(compiles)
step_compiles = sum("step_state" in name for name in compiles)
again = starts.run_starts(spec, initials, jax.devices(), **kw)  # every program compiled
second = len(compiles) - first
steps.step_state = step
alone = load_fit_config(TINY, [("render.devices", 1)])
runs = []
for run, init in zip(batch.runs, initials):
    res = alone.with_initial(init).run(uncertainty=False)
    runs.append({
        "device": run.device, "steps": [run.result.steps, res.steps],
        "x": [np.asarray(run.result.x).tolist(), np.asarray(res.x).tolist()],
        "loss": [run.result.loss, res.loss], "converged": run.result.converged,
    })
print(json.dumps({
    "runs": runs, "devices": batch.devices, "second": second, "first": first,
    "step_compiles": step_compiles,
    "where": {k: sorted(v) for k, v in where.items()},
    "render_devices": starts.on_device(spec, jax.devices()[1]).scene.structure.devices,
    "full_devices": spec.scene.structure.devices,
}))
"""


def test_a_batch_on_two_devices_gives_each_start_its_one_device_result():
    code = f"TINY = {str(TINY)!r}\n" + textwrap.dedent(_CHILD)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, env=env, timeout=900
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["devices"] == ["cpu:0", "cpu:1"]
    # Each worker's steps ran on its own device, and both devices ran starts.
    assert out["where"] == {"fit-cpu:0": [0], "fit-cpu:1": [1]}
    assert {run["device"] for run in out["runs"]} == {"cpu:0", "cpu:1"}
    # Inside a batch a scene renders on its one device (loaded: on both).
    assert out["render_devices"] == 1 and out["full_devices"] == 2
    # Compiled once per device (the step: once on each), not per start: a
    # second batch of the same starts compiles nothing.
    assert out["step_compiles"] == 2, out["step_compiles"]
    assert out["first"] > 0 and out["second"] == 0
    for run in out["runs"]:
        assert run["converged"]
        assert run["steps"][0] == run["steps"][1]
        (batched, single) = run["x"]
        for a, b in zip(batched, single):
            assert abs(a - b) <= 1e-6 * max(abs(b), 1e-12), run
