"""Several starts of one fit, spread over the devices.

A fit from one start finds the minimum of the basin it starts in; from several
starts it also shows how many basins the loss has and which start found the
lowest. `run_starts` runs a list of starts with one worker thread per device,
each device running its own starts one at a time (`jax.default_device`): JAX
releases the GIL while a compiled program runs, so two CPU devices run two
fits at once, one on each core.

Inside a batch every scene renders on its one device (`render.devices = 1`;
split across all devices, each start's render would wait for the others') and
its arrays live there (uncommitted, as the loader makes them). The compiled steps are cached per
device: the first start on a device compiles them, the device's later starts
reuse them.

- `draw_starts(spec, count, seed)`: start 0 at the fit's initial values, the
  others drawn uniformly within the free parameters' bounds.
- `run_starts(spec, initials, devices)`: the fits, as a `Batch` of `StartRun`s.
- `one_start_spec(spec, choice)`: a single fit's spec under the same
  `--devices` rule (on a CPU, every scene on one device).
- `best_start`, `spread`: the start with the lowest final loss, and each
  parameter's minimum, median and maximum over the converged starts.
- `deal(count, processes, process)`: which starts a process runs when several
  processes share a batch (`spectralgrad fit --coordinator`), and
  `pack_batch` / `unpack_batch`: a process's share of the batch as bytes, for
  process 0 to write as if it had run every start itself.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError
from spectralgrad.fit.layout import fmt, resolve_free
from spectralgrad.fit.result import FitResult
from spectralgrad.fit.spec import FitSpec
from spectralgrad.scene.structure import Scene

__all__ = [
    "StartRun",
    "Batch",
    "random_initial",
    "draw_starts",
    "on_device",
    "one_start_spec",
    "run_starts",
    "best_start",
    "spread",
    "device_name",
    "deal",
    "pack_batch",
    "unpack_batch",
]


@dataclasses.dataclass
class StartRun:
    """One start of a batch: its initial values, the device it ran on, and its
    result (`None` if the batch stopped before it began)."""

    index: int
    initial: dict[str, Any]
    device: str | None = None
    result: FitResult | None = None
    process: int = 0


@dataclasses.dataclass
class Batch:
    """What `run_starts` returns: every start in order, whether an interrupt
    stopped the batch, its wall time and the devices it ran on."""

    runs: list[StartRun]
    interrupted: bool
    wall_time: float
    devices: list[str]


def device_name(device) -> str:
    return f"{device.platform}:{device.id}"


def random_initial(spec: FitSpec, rng, where: str = "starts") -> dict[str, Any]:
    """Initial values drawn uniformly within every free parameter's bounds
    (a hair inside them: a start on a bound is not allowed). A parameter with
    an infinite bound raises `ConfigError` at `where`, naming it."""
    layout = resolve_free(spec.free, [t.scene or spec.scene for t in spec.targets])
    for s in layout.slots:
        low = layout.low[s.offset : s.offset + s.size]
        high = layout.high[s.offset : s.offset + s.size]
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ConfigError(
                where,
                f"free parameter {s.name} has bounds [{fmt(low)}, {fmt(high)}]; random "
                "starts are drawn within the bounds, so give it finite ones",
            )
    margin = 1e-6 * (layout.high - layout.low)
    x = rng.uniform(layout.low + margin, layout.high - margin)
    return {
        s.name: x[s.offset : s.offset + s.size].reshape(s.shape).tolist()
        if s.shape
        else float(x[s.offset])
        for s in layout.slots
    }


def draw_starts(spec: FitSpec, count: int, seed: int = 0, where: str = "starts") -> list[dict]:
    """`count` starts: the fit's own initial values (an empty dict), then
    `count - 1` drawn by `random_initial` from `numpy.random.default_rng(seed)`."""
    if count < 1:
        raise ConfigError(where, "expected a positive integer", count)
    if count == 1:
        return [{}]
    rng = np.random.default_rng(seed)
    return [{}] + [random_initial(spec, rng, where) for _ in range(count - 1)]


def _uncommitted(tree, device):
    """The arrays of `tree` copied to `device`, uncommitted (as the loader
    makes them): `jax.device_put` would commit them, and a step whose inputs
    are committed is another compile than its first step, whose point is not."""
    with jax.default_device(device):
        return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), tree)


def on_device(spec: FitSpec, device) -> FitSpec:
    """The spec with every scene rendering on one device (`render.devices = 1`)
    and its arrays on `device`."""
    moved: dict[int, Scene] = {}

    def move(scene: Scene | None) -> Scene | None:
        if scene is None:
            return None
        if id(scene) not in moved:
            one = dataclasses.replace(scene.structure, devices=1)
            moved[id(scene)] = Scene(
                one,
                _uncommitted(scene.data, device),
                _uncommitted(scene.params, device),
                scene.config,
                scene.base_dir,
                scene.surface_names,
            )
        return moved[id(scene)]

    targets = [dataclasses.replace(t, scene=move(t.scene)) for t in spec.targets]
    return dataclasses.replace(spec, scene=move(spec.scene), targets=targets)


def batch_devices(choice: str = "auto") -> list:
    """The devices a batch of starts runs on: `"all"`, every device of JAX's
    default backend that this process holds (`jax.local_devices()`); `"1"`,
    the first; `"auto"`, every device except on a CPU,
    where one device measured faster (each device compiles the fit, and one fit
    already keeps every core busy: docs/performance.md, "Batched fits")."""
    devices = jax.local_devices()
    if choice == "auto":
        choice = "1" if jax.default_backend() == "cpu" else "all"
    if choice == "all":
        return devices
    if choice == "1":
        return devices[:1]
    raise ValueError(f"expected auto, all or 1, got {choice!r}")


def one_start_spec(spec: FitSpec, choice: str = "auto") -> FitSpec:
    """The spec a fit from one start runs, given `--devices` (`choice`): where
    `batch_devices(choice)` is one device (`"1"`, or `"auto"` on a CPU),
    every scene renders on it; otherwise each scene keeps its
    `render.devices`. On a CPU one device is the faster and smaller fit too:
    a fit's wall time is mostly compiling, and a program split across
    devices compiles slower (`spectralgrad fit configs/fit_dispersion.toml`
    cold on 2 cores of an AMD EPYC, 2026-12-22: 46 s and 2.3 GB on one
    device, 69 s and 3.3 GB on two; docs/performance.md)."""
    devices = batch_devices(choice)
    scenes = [spec.scene] + [t.scene for t in spec.targets]
    if len(devices) == 1 and any(s is not None and s.structure.devices > 1 for s in scenes):
        return on_device(spec, devices[0])
    return spec


def run_starts(
    spec: FitSpec,
    initials: Sequence[dict[str, Any]],
    devices: Sequence | None = None,
    *,
    indices: Sequence[int] | None = None,
    overrides: Callable[[int], dict[str, Any]] | None = None,
    callback: Callable[[int], Callable[[dict[str, Any]], None] | None] | None = None,
    on_done: Callable[[StartRun], None] | None = None,
    stop_requested: Callable[[], bool] | None = None,
) -> Batch:
    """Fit `spec` from each of `initials`, spread over `devices`.

    **Arguments:**

    - `spec`: the fit.
    - `initials`: one dict per start, initial values keyed by free parameter
      name (`FitSpec.with_initial`; `{}` is the spec's own start).
    - `devices`: the devices to use (default: every device of JAX's default
      backend that this process holds); each has one worker thread, which
      takes the next start not yet taken until none is left.
    - `indices`: each start's number in a larger batch (a process's share of
      one, `deal`); default `0 .. len(initials) - 1`. `StartRun.index` and the
      `i` of `overrides` and `callback` are these.
    - `overrides(i)`: keywords for `FitSpec.run` of start `i` (another solver,
      noise drawn per start, `uncertainty=False`).
    - `callback(i)`: the progress callback of start `i` (called in its worker
      thread), or `None`.
    - `on_done(run)`: called in the calling thread as each start finishes.
    - `stop_requested()`: polled by the calling thread; when true the batch
      stops as on Ctrl-C.

    **Returns:**

    A `Batch`. Ctrl-C (a `KeyboardInterrupt` in the calling thread, also one
    raised by `on_done`) stops every running fit at its next step, keeps what
    each had reached (`interrupted=True` in its result), starts no other, and
    returns with `interrupted=True`; `on_done` is not called after it. An
    exception in a worker stops the batch and is raised here.
    """
    devices = list(devices) if devices is not None else jax.local_devices()
    if not devices:
        raise ValueError("run_starts needs at least one device")
    numbers = list(indices) if indices is not None else list(range(len(initials)))
    if len(numbers) != len(initials):
        raise ValueError(f"{len(numbers)} indices for {len(initials)} starts")
    process = jax.process_index()
    runs = [StartRun(k, dict(init), process=process) for k, init in zip(numbers, initials)]
    devices = devices[: max(1, min(len(devices), len(runs)))]
    todo: queue.SimpleQueue[int] = queue.SimpleQueue()
    for i in range(len(runs)):
        todo.put(i)
    done: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
    stop = threading.Event()

    def stopping(inner):
        def call(info):
            if stop.is_set():
                raise KeyboardInterrupt
            if inner is not None:
                inner(info)

        return call

    def work(device) -> None:
        try:
            with jax.default_device(device):
                local = on_device(spec, device)
                while not stop.is_set():
                    try:
                        i = todo.get_nowait()
                    except queue.Empty:
                        break
                    run = runs[i]
                    run.device = device_name(device)
                    kw = dict(overrides(run.index)) if overrides is not None else {}
                    inner = callback(run.index) if callback is not None else None
                    kw["callback"] = stopping(inner)
                    run.result = local.with_initial(run.initial).run(**kw)
                    done.put(("done", i))
        except BaseException as e:  # handed to the calling thread
            stop.set()
            done.put(("error", e))
        finally:
            done.put(("exit", None))

    start = time.perf_counter()
    workers = [
        threading.Thread(target=work, args=(d,), name=f"fit-{device_name(d)}", daemon=True)
        for d in devices
    ]
    for w in workers:
        w.start()
    interrupted, error, running = False, None, len(workers)
    while running:
        try:
            if stop_requested is not None and stop_requested() and not stop.is_set():
                interrupted = True
                stop.set()
            try:
                kind, value = done.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "exit":
                running -= 1
            elif kind == "error":
                error = error or value
            elif on_done is not None and not stop.is_set():
                on_done(runs[value])
        except KeyboardInterrupt:
            interrupted = True
            stop.set()
    for w in workers:
        w.join()
    if error is not None:
        raise error
    interrupted = interrupted or any(r.result is not None and r.result.interrupted for r in runs)
    return Batch(runs, interrupted, time.perf_counter() - start, [device_name(d) for d in devices])


def _loss(run: StartRun) -> float:
    if run.result is None or not math.isfinite(run.result.loss):
        return math.inf
    return run.result.loss


def best_start(runs: Sequence[StartRun]) -> StartRun | None:
    """The start with the lowest final loss (the first of equals; `None` if no
    start has a result)."""
    finished = [r for r in runs if r.result is not None]
    if not finished:
        return None
    return min(finished, key=lambda r: (_loss(r), r.index))


def spread(runs: Sequence[StartRun]) -> dict[str, dict[str, Any]]:
    """Each free parameter's `min`, `median` and `max` (element by element) over
    the converged starts, and `count`, their number; `{}` if none converged."""
    good = [r.result for r in runs if r.result is not None and r.result.converged]
    if not good:
        return {}
    out = {}
    for name in good[0].parameters:
        values = np.asarray([np.asarray(g.values[name], np.float64) for g in good])
        out[name] = {
            "min": fmt(values.min(axis=0)),
            "median": fmt(np.median(values, axis=0)),
            "max": fmt(values.max(axis=0)),
            "count": len(good),
        }
    return out


def deal(count: int, processes: int, process: int) -> list[int]:
    """The starts (of `0 .. count - 1`) that `process` of `processes` runs:
    start k on process k % processes, so that every process's share differs by
    at most one start and start 0 (the config's own) is process 0's."""
    return list(range(process, count, processes))


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")


def pack_batch(batch: Batch) -> bytes:
    """`batch` as bytes (`unpack_batch` rebuilds it): every result's fields as
    JSON (floats exactly, NaN and infinities too), its parameter vector and
    report images as arrays (an `.npz`; no pickle)."""
    header, arrays = [], {}
    for n, run in enumerate(batch.runs):
        entry = dataclasses.asdict(dataclasses.replace(run, result=None))
        r = run.result
        if r is not None:
            entry["result"] = {
                k: getattr(r, k) for k in r.__dataclass_fields__ if k not in ("images", "x")
            }
            if r.x is not None:
                arrays[f"{n}/x"] = np.asarray(r.x)
            entry["images"] = []  # [target, kind, key], in the result's order
            for name, im in r.images.items():
                for kind, a in im.items():
                    key = f"{n}/image/{len(entry['images'])}"
                    arrays[key] = np.asarray(a)
                    entry["images"].append([name, kind, key])
        header.append(entry)
    head = {
        "runs": header,
        "interrupted": batch.interrupted,
        "wall_time": batch.wall_time,
        "devices": batch.devices,
    }
    text = json.dumps(head, default=_plain).encode()
    buffer = io.BytesIO()
    np.savez(buffer, header=np.frombuffer(text, np.uint8), **arrays)
    return buffer.getvalue()


def unpack_batch(data: bytes) -> Batch:
    """The `Batch` that `pack_batch` made `data` of."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        head = json.loads(npz["header"].tobytes())
        runs = []
        for n, entry in enumerate(head["runs"]):
            fields = entry.pop("result")
            where = entry.pop("images", [])
            run = StartRun(**entry)
            if fields is not None:
                images: dict[str, dict[str, np.ndarray]] = {}
                for name, kind, key in where:
                    images.setdefault(name, {})[kind] = npz[key]
                x = npz[f"{n}/x"] if f"{n}/x" in npz.files else None
                run.result = FitResult(**fields, images=images, x=x)
            runs.append(run)
    return Batch(runs, head["interrupted"], head["wall_time"], head["devices"])
