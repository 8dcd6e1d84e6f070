"""Splitting a pass's rays across devices.

Every pass is a map over independent rays (texels, camera rays, beam rays), run
in chunks by a loop (`lax.map`) whose iterations XLA runs one after another on
one device. With several devices (GPUs, or a CPU shown as several host devices:
`cli.devices`) a pass runs on a 1-D mesh over the first `structure.devices`
devices (axis `AXIS`):

- `on_devices(fn, count)` runs a whole pass under `jax.shard_map` with every
  input and the output replicated: each device runs the same program on the same
  values, and nothing in it is left to XLA's partitioner (which, given a loop
  outside the split part, shards its carry and adds a collective to each of
  its iterations).
- `split_map(fn, rows, count)` inside it: each device maps `fn` over its share
  of the rows (its slice, by `lax.axis_index`), and the shares are gathered
  once (`all_gather`), so that what follows sees whole arrays, as with one
  device.

The rows are padded to a multiple of the device count with copies of the last
one, and the copies' results dropped: a ray's result depends on that ray only,
so the split changes no value (`tests/test_devices.py` checks every shipped
config against one device). Gradients pass through (the reverse of the gather
sums each device's share of the cotangent; checked against one device).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["AXIS", "mesh", "on_devices", "replicated", "split_map", "split_sum", "chunk_for"]

AXIS = "rays"


@functools.cache
def mesh(count: int) -> Mesh:
    """The 1-D mesh over the first `count` devices (axis `AXIS`)."""
    devices = jax.devices()
    if count > len(devices):
        raise ValueError(f"{count} devices asked for, {len(devices)} available")
    return Mesh(np.array(devices[:count]), (AXIS,))


def _inside() -> bool:
    """Whether the trace is inside `on_devices`'s manual region."""
    return AXIS in jax.sharding.get_abstract_mesh().manual_axes


def on_devices(fn, count: int):
    """`fn` (of positional array pytrees) run on `count` devices at once, every
    input and output replicated (1, or already inside: `fn` itself)."""
    if count == 1:
        return fn

    @functools.wraps(fn)
    def run(*args):
        if _inside():
            return fn(*args)
        specs = tuple(PartitionSpec() for _ in args)
        return jax.shard_map(
            fn, mesh=mesh(count), in_specs=specs, out_specs=PartitionSpec(), check_vma=False
        )(*args)

    return run


def replicated(tree, count: int):
    """The arrays of `tree` replicated on the first `count` devices, as every
    pass returns its arrays (1: as they are). A program compiled for inputs in
    one layout is compiled again for another, so values fed back into a
    compiled function call after call (a fit's solver state) are given this
    one layout rather than whatever layout XLA chose for the previous call's
    outputs."""
    if count == 1:
        return tree
    return jax.device_put(tree, NamedSharding(mesh(count), PartitionSpec()))


def split_map(fn, rows, count: int):
    """`fn(rows)` with the leading axis of every leaf of `rows` split across
    `count` devices (1: `fn(rows)` itself).

    `fn` maps a pytree of (R, ...) arrays to a pytree of (R, ...) arrays, row by
    row (no row's result may depend on another row). Returns the (R, ...)
    results, whole on every device. Outside `on_devices`, it runs inside one of
    its own.
    """
    if count == 1:
        return fn(rows)
    if not _inside():
        return on_devices(lambda r: split_map(fn, r, count), count)(rows)
    n = jax.tree_util.tree_leaves(rows)[0].shape[0]
    out = fn(_share(rows, count, zeros=False))
    return jax.tree_util.tree_map(lambda y: jax.lax.all_gather(y, AXIS, tiled=True)[:n], out)


def split_sum(fn, rows, count: int):
    """`fn(rows)` for a `fn` that sums over rows (a splat into textures): each
    of `count` devices sums its share of the rows, padded with zeros, and the
    sums are added (`psum`)."""
    if count == 1:
        return fn(rows)
    if not _inside():
        return on_devices(lambda r: split_sum(fn, r, count), count)(rows)
    out = fn(_share(rows, count, zeros=True))
    return jax.tree_util.tree_map(lambda y: jax.lax.psum(y, AXIS), out)


def _share(rows, count: int, zeros: bool):
    """This device's slice of every leaf of `rows`, padded to a multiple of
    `count` rows (with copies of the last row, or with zeros)."""
    n = jax.tree_util.tree_leaves(rows)[0].shape[0]
    per = -(-n // count)
    pad = per * count - n
    start = jax.lax.axis_index(AXIS) * per

    def share(x):
        if pad:
            fill = jnp.zeros_like(x[:1]) if zeros else x[-1:]
            x = jnp.concatenate([x, jnp.broadcast_to(fill, (pad,) + x.shape[1:])], axis=0)
        return jax.lax.dynamic_slice_in_dim(x, start, per)

    return jax.tree_util.tree_map(share, rows)


def chunk_for(rows: int, chunk: int, devices: int) -> int:
    """The chunk size for one device's `rows`: `chunk`, or with several devices
    (each with its share of the rows) as many chunks as `chunk` needs, as even as
    a multiple of 512 allows: the room's 529,476 texels on two devices are 5
    chunks of 53,248 each, not of 65,536 (24 % padding)."""
    if devices == 1 or rows <= chunk:
        return chunk
    chunks = -(-rows // chunk)
    per_chunk = -(-rows // chunks)
    return -(-per_chunk // 512) * 512
