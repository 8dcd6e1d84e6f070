"""One render across several processes or hosts (`jax.distributed`).

`spectralgrad render ... --coordinator HOST:PORT --num-processes N --process-id I`
joins N processes into one set of JAX devices before JAX starts
(`jax.distributed.initialize`; CPU collectives over gloo). Each process shows
its CPU as its own devices (`cli.devices`: one per core, or
`SPECTRALGRAD_CPU_DEVICES`), `render.devices = "auto"` is then every process's
devices, and each process renders its share of the rays (`passes.devices`);
the shares are gathered on every process and process 0 writes the file.
`--coordinator auto` lets `jax.distributed.initialize` read a cluster's own
variables (SLURM's `SLURM_*`, Open MPI's, ...) for all three.

`spectralgrad fit --starts N` with the same flags deals the starts out over
the processes (`cli.fit`); what they exchange goes through JAX itself, so it
works across hosts without a shared filesystem: `agree` (whether every process
passed its checks), `gather_bytes` (each process's outcome, as bytes in a
`process_allgather` of fixed-shape arrays), and `signal_stop` /
`stop_signalled` (Ctrl-C in one process stops the others' fits) and
`wait_for_all` (every process has finished its share), both through the
coordination service's key-value store, which a process polls while its own
work runs.
"""

from __future__ import annotations

import numpy as np

from spectralgrad.errors import ConfigError

__all__ = [
    "add_arguments",
    "join",
    "writes_output",
    "local_copy",
    "agree",
    "gather_bytes",
    "signal_stop",
    "stop_signalled",
    "wait_for_all",
    "leave",
]

_STOP_KEY = "spectralgrad/stop"


def add_arguments(parser, what: str = "one image; process 0 writes it") -> None:
    group = parser.add_argument_group(f"several processes ({what})")
    group.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="process 0's address, the same for every process ('auto': read from the "
        "cluster's environment, e.g. SLURM)",
    )
    group.add_argument("--num-processes", type=int, metavar="N", help="processes in all")
    group.add_argument("--process-id", type=int, metavar="I", help="this process, 0 .. N-1")


def _address(text: str) -> str:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError("--coordinator", "expected HOST:PORT or auto", text)
    return text


def join(args) -> None:
    """Join the processes named by `args` (before JAX starts); nothing without
    `--coordinator`."""
    coordinator = getattr(args, "coordinator", None)
    count, index = getattr(args, "num_processes", None), getattr(args, "process_id", None)
    if coordinator is None:
        if count is not None or index is not None:
            flag = "--num-processes" if count is not None else "--process-id"
            raise ConfigError(flag, "needs --coordinator HOST:PORT")
        return
    import jax

    if coordinator == "auto":
        jax.distributed.initialize()
        return
    _address(coordinator)
    if count is None or index is None:
        flag = "--num-processes" if count is None else "--process-id"
        raise ConfigError(flag, "needed with --coordinator")
    if count < 1:
        raise ConfigError("--num-processes", "expected a positive integer", count)
    if not 0 <= index < count:
        raise ConfigError("--process-id", f"expected 0 .. {count - 1}", index)
    jax.distributed.initialize(
        coordinator_address=coordinator, num_processes=count, process_id=index
    )


def writes_output() -> bool:
    """Whether this process writes the command's output (process 0, or alone)."""
    import jax

    return jax.process_index() == 0


def local_copy(x):
    """A replicated array as this process's copy (the array itself when one
    process holds all of it)."""
    return x if x.is_fully_addressable else x.addressable_data(0)


def agree(ok: bool) -> bool:
    """Whether `ok` holds on every process (a collective: every process calls
    it at the same point; alone, `ok` itself)."""
    import jax

    if jax.process_count() == 1:
        return ok
    from jax.experimental import multihost_utils

    flags = multihost_utils.process_allgather(np.array([int(ok)], np.int32))
    return bool(np.all(np.asarray(flags)))


def gather_bytes(data: bytes) -> list[bytes]:
    """Every process's `data`, in process order, on every process (a
    collective; alone, `[data]`). Two `process_allgather`s: the lengths, then
    the bytes padded to the longest."""
    import jax

    if jax.process_count() == 1:
        return [data]
    from jax.experimental import multihost_utils

    sizes = np.asarray(multihost_utils.process_allgather(np.array([len(data)], np.int32)))
    sizes = sizes.reshape(-1)
    padded = np.zeros(max(1, int(sizes.max())), np.uint8)
    padded[: len(data)] = np.frombuffer(data, np.uint8)
    every = np.asarray(multihost_utils.process_allgather(padded)).reshape(len(sizes), -1)
    return [every[i, : sizes[i]].tobytes() for i in range(len(sizes))]


def _client():
    """The coordination service's client (`None` alone or before `join`)."""
    import jax

    if jax.process_count() == 1:
        return None
    from jax._src import distributed  # the client of jax.distributed.initialize

    return getattr(distributed.global_state, "client", None)


def signal_stop() -> None:
    """Ask every process to stop (Ctrl-C in this one); alone, nothing."""
    client = _client()
    if client is not None:
        client.key_value_set(_STOP_KEY, "1", allow_overwrite=True)


def stop_signalled() -> bool:
    """Whether a process has called `signal_stop` (alone: never)."""
    client = _client()
    if client is None:
        return False
    try:
        return client.key_value_try_get(_STOP_KEY) == "1"
    except Exception:  # not set: the store answers NOT_FOUND as an error
        return False


def wait_for_all(name: str, stop_requested, poll: float = 0.1) -> None:
    """Say that this process has reached `name`, and wait until every process
    has; meanwhile `signal_stop` as soon as `stop_requested()` (Ctrl-C while
    this process waits for the others). Alone, nothing."""
    import time

    import jax

    client = _client()
    if client is None:
        return
    folder = f"spectralgrad/{name}/"
    client.key_value_set(folder + str(jax.process_index()), "1", allow_overwrite=True)
    signalled = False
    while len(client.key_value_dir_get(folder)) < jax.process_count():
        if not signalled and stop_requested():
            signal_stop()
            signalled = True
        time.sleep(poll)


def leave() -> None:
    """Leave the processes that `join` joined, waiting for every one of them
    (`jax.distributed.shutdown`, a barrier): process 0 holds the coordinator,
    and a process that ends without leaving (exit 130 ends at once) makes the
    others still connected abort. Alone, nothing."""
    if _client() is None:
        return
    import jax

    jax.distributed.shutdown()
