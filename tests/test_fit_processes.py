"""A batched fit across two processes on 127.0.0.1 (`fit --starts N
--coordinator`): the same starts as one process draws, dealt out, and process 0
alone writes what a one-process batch writes."""

from __future__ import annotations

import json
import os
import socket
import subprocess

import pytest

from spectralgrad.cli import main as cli
from tests.subprocesses import REPO, cli_command

TINY = REPO / "tests" / "data" / "fit_tiny.toml"
TIMES = ("wall_time", "first_step_time")


def _env() -> dict:
    return dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        SPECTRALGRAD_XLA_CACHE="off",
        SPECTRALGRAD_CPU_DEVICES="1",
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(outputs, cwds, *args, timeout=300) -> list[tuple[int, str]]:
    """`fit TINY ARGS` as processes 0 and 1 (output `outputs[i]`, working
    folder `cwds[i]`); each one's exit code and standard error. Both are gone
    when this returns, also when it fails."""
    address = f"127.0.0.1:{_free_port()}"
    procs = []
    try:
        for i in (1, 0):
            flags = ("--coordinator", address, "--num-processes", "2", "--process-id", str(i))
            procs.append(
                subprocess.Popen(
                    cli_command("fit", TINY, "-o", outputs[i], "--quiet", *args, *flags),
                    cwd=cwds[i],
                    env=_env(),
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                )
            )
        ends = [p.communicate(timeout=timeout)[1] for p in procs]
        return [(p.returncode, err) for p, err in zip(procs, ends)][::-1]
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
        env=_env(),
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
