"""A batched fit across two processes on 127.0.0.1 (`fit --starts N
--coordinator`): the same starts as one process draws, dealt out, and process 0
alone writes what a one-process batch writes."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest

from spectralgrad.cli import main as cli
from spectralgrad.fit.result import FitResult
from spectralgrad.fit.starts import Batch, StartRun, deal, pack_batch, unpack_batch
from tests.subprocesses import REPO, cli_command, free_port, process_env, spawn_cli

TINY = REPO / "tests" / "data" / "fit_tiny.toml"
TIMES = ("wall_time", "first_step_time")


def _two_processes(
    outputs, cwds, *args, config=TINY, during=None, timeout=300
) -> list[tuple[int, str]]:
    """`fit CONFIG ARGS` as processes 0 and 1 (output `outputs[i]`, working
    folder `cwds[i]`), `during(processes)` called once both have started;
    each one's exit code and standard error. Both are gone when this returns,
    also when it fails."""
    address = f"127.0.0.1:{free_port()}"
    procs = []
    try:
        for i in (0, 1):
            flags = ("--coordinator", address, "--num-processes", "2", "--process-id", str(i))
            procs.append(
                spawn_cli(
                    "fit",
                    config,
                    "-o",
                    outputs[i],
                    "--quiet",
                    *args,
                    *flags,
                    cwd=cwds[i],
                    env=process_env(1),
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                )
            )
        if during is not None:
            during(procs)
        ends = [p.communicate(timeout=timeout)[1] for p in procs]
        return [(p.returncode, err) for p, err in zip(procs, ends)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()


def _close(a, b, where) -> None:
    """`a` equals `b` with floats to 1e-6 relative."""
    if isinstance(a, dict):
        assert sorted(a) == sorted(b), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for n, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{n}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert abs(a - b) <= 1e-6 * max(abs(a), abs(b)) or abs(a - b) < 1e-30, (where, a, b)
    else:
        assert a == b, (where, a, b)


def _result(path) -> dict:
    out = json.loads(path.read_text())
    for key in TIMES:
        out.pop(key)
    return out


def test_two_processes_write_the_one_process_batch(tmp_path):
    two, one, idle = tmp_path / "two", tmp_path / "one", tmp_path / "idle"
    idle.mkdir()
    # The one-process batch runs meanwhile (the machine's cores are shared).
    alone = subprocess.Popen(
        cli_command("fit", TINY, "-o", one, "--quiet", "--starts", "3", "--seed", "4"),
        cwd=REPO,
        env=process_env(1),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Process 1 runs in an empty folder with an output path of its own:
        # it must leave both as they were.
        ends = _two_processes([two, "out"], [REPO, idle], "--starts", "3", "--seed", "4")
        err = alone.communicate(timeout=300)[1]
    finally:
        if alone.poll() is None:
            alone.kill()
            alone.communicate()
    for code, e in ends:
        assert code == 0, e[-2000:]
    assert alone.returncode == 0, err[-2000:]
    assert not any(idle.iterdir())
    names = ["fit.png", "result.json", "start_0", "start_1", "start_2", "starts.json"]
    assert sorted(p.name for p in two.iterdir()) == names
    a, b = (json.loads((d / "starts.json").read_text()) for d in (two, one))
    assert a["processes"] == 2 and b["processes"] == 1
    assert [run["process"] for run in a["runs"]] == [0, 1, 0]  # start k on process k % 2
    assert a["devices"] == ["cpu:0", a["runs"][1]["device"]] and a["runs"][1]["device"] != "cpu:0"
    for d in (a, b):
        for key in ("processes", "devices", "wall_time"):
            d.pop(key)
        for run in d["runs"]:
            for key in ("process", "device", "wall_time"):
                run.pop(key)
    _close(a, b, "starts.json")
    for k in ("", "start_0", "start_1", "start_2"):
        _close(_result(two / k / "result.json"), _result(one / k / "result.json"), k)
        # The report figure of process 1's start too: its images were gathered.
        assert (two / k / "fit.png").read_bytes() == (one / k / "fit.png").read_bytes(), k


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "0"),
         "--starts: expected N > 1 with --coordinator"),
        (("--starts", "3", "--num-processes", "2"), "--num-processes: needs --coordinator"),
        (("--starts", "3", "--coordinator", "127.0.0.1:1", "--num-processes", "2",
          "--process-id", "2"), "--process-id: expected 0 .. 1 (got 2)"),
    ],
)  # fmt: skip
def test_bad_process_flags_are_one_line_before_joining(tmp_path, args, message, capsys):
    # In this process: the flags are checked before it would join the others.
    assert cli.main(["fit", str(TINY), "-o", str(tmp_path / "out"), *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert not any(tmp_path.iterdir())


def test_bad_output_on_process_0_stops_both_before_any_work(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("a file")
    ends = _two_processes([taken, tmp_path / "other"], [REPO, REPO], "--starts", "2")
    (code0, err0), (code1, err1) = ends
    assert code0 == 2 and err0.strip().endswith("is a file; the fit writes a directory"), err0
    assert code1 == 2 and "--coordinator: another process stopped" in err1, err1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


# About 27 s of two processes compiling and fitting: `make test-all` runs it.
@pytest.mark.expensive
def test_ctrl_c_in_process_1_stops_both_and_process_0_writes(tmp_path):
    # Tolerances of zero never terminate: the fits run until interrupted.
    config = tmp_path / "forever.toml"
    config.write_text(
        f'scene = "{REPO / "tests" / "data" / "tiny_scene.toml"}"\n'
        '[[targets]]\nname = "lamp"\n'
        '[[free]]\npath = "lights.lamp.spectrum.center"\ninitial = 500.0\n'
        "bounds = [480.0, 640.0]\n"
        "[solver]\nrtol = 0.0\natol = 0.0\nmax_steps = 1000000000\npatience = 1000000000\n"
    )
    out, idle = tmp_path / "out", tmp_path / "idle"
    idle.mkdir()
    checkpoint = out / "start_0" / "result.json"

    def interrupt_process_1(procs):
        # Process 0's start is running (its checkpoint), and so, started with
        # it, is process 1's.
        deadline = time.monotonic() + 120
        while not (checkpoint.exists() and "running" in checkpoint.read_text()):
            assert time.monotonic() < deadline, "process 0 never checkpointed"
            assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
            time.sleep(0.2)
        time.sleep(1.0)
        procs[1].send_signal(signal.SIGINT)

    ends = _two_processes(
        [out, "out"], [REPO, idle], "--starts", "3", config=config, during=interrupt_process_1
    )
    (code0, err0), (code1, err1) = ends
    assert code1 == 130 and "interrupted; process 0 writes" in err1, err1
    assert code0 == 130 and f"interrupted; wrote the starts so far to {out}" in err0, err0
    assert not any(idle.iterdir())
    starts = json.loads((out / "starts.json").read_text())
    assert starts["interrupted"] is True
    status = {run["start"]: run["status"] for run in starts["runs"]}
    # Start 0 ran on process 0, start 1 on process 1; start 2 never began.
    assert status == {0: "interrupted", 1: "interrupted", 2: "not started"}, status
    assert json.loads((out / "start_1" / "result.json").read_text())["interrupted"] is True
    assert sorted(p.name for p in out.iterdir()) == [
        "fit.png", "result.json", "start_0", "start_1", "starts.json"
    ]  # fmt: skip


def test_a_batch_packs_into_bytes_and_back_exactly():
    assert deal(5, 2, 0) == [0, 2, 4] and deal(5, 2, 1) == [1, 3] and deal(1, 3, 2) == []
    fields = {name: None for name in FitResult.__dataclass_fields__}
    fields.update(
        parameters=["a"], initial={"a": 0.1}, values={"a": [0.3, 1e-300]},
        truth={"a": 0.3}, error={}, tolerance={}, within_tolerance=False, bounds={},
        converged=False, result="r", message="m", interrupted=True, steps=2,
        loss=float("nan"), loss_history=[np.float32(1.5), float("inf")], stage_history=[0, 0],
        stages=[{"residual": "pixel"}], solver="s", wall_time=0.5, first_step_time=0.25,
        targets=["t", "u"], x=np.array([0.1, 0.2]),
        images={
            "t": {"target": np.ones((2, 3, 3), np.float32), "fitted": np.zeros((2, 3, 3))},
            "u": {"initial": np.arange(4.0).reshape(2, 2)},
        },
    )  # fmt: skip
    result = FitResult(**fields)
    runs = [StartRun(3, {"a": 0.2}, "cpu:2048", result, 1), StartRun(5, {}, None, None, 1)]
    back = unpack_batch(pack_batch(Batch(runs, True, 1.5, ["cpu:2048"])))
    assert back.interrupted is True and back.wall_time == 1.5 and back.devices == ["cpu:2048"]
    (one, two) = back.runs
    assert (two.index, two.result, two.process, two.initial) == (5, None, 1, {})
    assert (one.index, one.device, one.process, one.initial) == (3, "cpu:2048", 1, {"a": 0.2})
    assert json.dumps(one.result.to_json()) == json.dumps(result.to_json())
    assert np.array_equal(one.result.x, result.x)
    assert [(k, list(v)) for k, v in one.result.images.items()] == [
        ("t", ["target", "fitted"]), ("u", ["initial"])
    ]  # fmt: skip
    for name, im in result.images.items():
        for kind, a in im.items():
            b = one.result.images[name][kind]
            assert b.dtype == a.dtype and np.array_equal(a, b)
