"""A pytest plugin that records each test's CPU time, which a loaded machine
changes far less than its wall-clock time (docs/performance.md, "The test suite").

    SPECTRALGRAD_TEST_TIMES=times.jsonl .venv/bin/python -m pytest -p tests.cpu_time ...

appends one JSON line per test: its id, wall-clock and CPU seconds (user and
system time of the process running it, all threads, setup and teardown
included; a subprocess's time is not counted), and the load average then.
With pytest-xdist each worker writes its own tests.
"""

from __future__ import annotations

import json
import os
import resource
import time

_started: dict[str, tuple[float, float]] = {}
_controller = False  # pytest-xdist's controller: it only relays the workers' reports


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def pytest_configure(config):
    global _controller
    workers = getattr(config.option, "numprocesses", None)
    _controller = bool(workers) and not os.environ.get("PYTEST_XDIST_WORKER")


def pytest_runtest_logstart(nodeid, location):
    if not _controller:
        _started[nodeid] = (time.perf_counter(), _cpu())


def pytest_runtest_logfinish(nodeid, location):
    path = os.environ.get("SPECTRALGRAD_TEST_TIMES")
    start = _started.pop(nodeid, None)
    if not path or start is None:
        return
    row = {
        "id": nodeid,
        "wall_s": time.perf_counter() - start[0],
        "cpu_s": _cpu() - start[1],
        "load": os.getloadavg()[0],
    }
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
