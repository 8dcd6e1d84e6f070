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
"""

from __future__ import annotations

from spectralgrad.errors import ConfigError

__all__ = ["add_arguments", "join", "writes_output", "local_copy"]


def add_arguments(parser) -> None:
    group = parser.add_argument_group("several processes (one image; process 0 writes it)")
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
