"""One render across two processes on 127.0.0.1 (`--coordinator`): the image
equals the one-process render on as many devices, and process 0 alone writes."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from tests.subprocesses import REPO, cli_command, free_port, process_env, run_cli

pytestmark = pytest.mark.slow

SIZE = ("--width", "160", "--height", "120")


def test_two_processes_render_the_one_process_image(tmp_path):
    out = tmp_path / "two.npy"
    address = f"127.0.0.1:{free_port()}"
    procs = [
        subprocess.Popen(
            cli_command(
                "render",
                "configs/room.toml",
                *SIZE,
                "-o",
                out,
                "--coordinator",
                address,
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ),
            cwd=REPO,
            env=process_env(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in (1, 0)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    assert sorted(tmp_path.iterdir()) == [out]  # process 1 wrote nothing
    for devices, name in ((2, "one_process_two_devices.npy"), (1, "one_device.npy")):
        done = subprocess.run(
            cli_command("render", "configs/room.toml", *SIZE, "-o", tmp_path / name),
            cwd=REPO,
            env=process_env(devices),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-2000:]
    two = np.load(out)
    # The same program on the same two devices' worth of rays: identical.
    assert np.array_equal(two, np.load(tmp_path / "one_process_two_devices.npy"))
    one = np.load(tmp_path / "one_device.npy")
    assert np.max(np.abs(two - one)) <= 2e-6 * np.max(np.abs(one))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--num-processes", "2"), "--num-processes: needs --coordinator HOST:PORT"),
        (("--coordinator", "nohost"), "--coordinator: expected HOST:PORT or auto (got 'nohost')"),
        (("--coordinator", "127.0.0.1:1", "--process-id", "0"), "--num-processes: needed with"),
        (
            ("--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"),
            "--process-id: expected 0 .. 1 (got 2)",
        ),
    ],
)
def test_bad_process_flags_are_one_line(tmp_path, args, message):
    done = run_cli("render", "configs/room.toml", "-o", tmp_path / "x.png", *args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert not any(tmp_path.iterdir())
