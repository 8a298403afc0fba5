"""The jax-md adapter: a lazy import of jax-md's partition and space, the coarse list
granjax carries, and its rebuilds.

The coarse list (:class:`CoarseList`) holds only arrays (each grain's neighbour rows, the
positions they were built at, jax-md's error bits) and static sizes (the cell capacity, the
container side the cell list covers). jax-md keeps the functions it made at allocation in its
NeighborList's static fields, so every allocation would be a new pytree structure and every
jitted program that carries it would compile again; here jax-md's functions are made at trace
time from the configuration and the static fields, and two allocations of the same sizes are
the same pytree structure.

jax-md's package ``__init__`` imports its neural-network modules (flax, e3nn, jraph), which is
several times slower than the two modules granjax uses; :func:`jax_md_modules` imports only
``partition`` and ``space``, lazily.
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import sys
import types
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from ..scene import Config
from .pairs import nth_set_bit, pack_bits

# jax-md's PartitionErrorCode bits (jax_md.partition), kept in CoarseList.error
NEIGHBOR_LIST_OVERFLOW = 1
CELL_LIST_OVERFLOW = 2


def jax_md_modules():
    """(partition, space) from jax-md, without running jax_md/__init__.py."""
    if "jax_md" in sys.modules:
        import jax_md.partition
        import jax_md.space

        return jax_md.partition, jax_md.space
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError("granjax needs jax-md: pip install jax-md")
    stub = types.ModuleType("jax_md")
    stub.__path__ = list(spec.submodule_search_locations)
    stub.__spec__ = spec
    sys.modules["jax_md"] = stub
    try:
        partition = importlib.import_module("jax_md.partition")
        space = importlib.import_module("jax_md.space")
    except Exception:
        del sys.modules["jax_md"]
        import jax_md  # the ordinary (slow) way

        return jax_md.partition, jax_md.space
    # Drop the stub: a later ``import jax_md`` then runs the real __init__,
    # which finds these submodules already loaded.
    del sys.modules["jax_md"]
    return partition, space


@functools.partial(jax.tree_util.register_dataclass, data_fields=["idx", "reference", "error"],
                   meta_fields=["cell_capacity", "box_side"])
@dataclasses.dataclass(frozen=True)
class CoarseList:
    """The jax-md list as granjax carries it: arrays, and the static sizes that shape it."""

    idx: Any  # (N, K) int32 neighbours of each grain; empty slots hold N
    reference: Any  # (N, 2) grain positions in jax-md's box (:func:`shift`) at the last build
    error: Any  # () uint8 jax-md PartitionErrorCode bits (overflows)
    cell_capacity: Optional[int]  # grains a cell holds; None: no cell list (a box under 3 cells a side)
    box_side: float  # the container side the list covers

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


def list_margin(config: Config) -> float:
    """Offset between container coordinates and jax-md's box [0, L + 2 margin)."""
    return config.cutoff + config.coarse_skin


def shift(config: Config, positions):
    """Container coordinates -> jax-md's box."""
    return positions + list_margin(config)


def jaxmd_box(config: Config, box_side: float) -> float:
    return box_side + 2.0 * list_margin(config)


def cell_box(config: Config, box_side: float):
    """jax-md's box as its cell list sees it: jax-md rounds the box to float32."""
    return np.array(np.float32(jaxmd_box(config, box_side)))


def minimum_cell_size(config: Config) -> float:
    """jax-md's cell size: its cutoff plus its skin (r_cutoff + dr_threshold)."""
    return (config.cutoff + config.skin) + (config.coarse_skin - config.skin)


def has_cell_list(config: Config, box_side: float) -> bool:
    """Whether jax-md keeps a cell list for this box (at least 3 cells a side)."""
    return bool(minimum_cell_size(config) < cell_box(config, box_side) / 3.0)


def neighbor_fns(config: Config, box_side: float):
    """jax-md ``NeighborListFns`` for this configuration and box (made anew: cheap closures)."""
    partition, space = jax_md_modules()
    displacement, _ = space.free()
    return partition.neighbor_list(
        displacement,
        jaxmd_box(config, box_side),
        r_cutoff=config.cutoff + config.skin,
        dr_threshold=config.coarse_skin - config.skin,
        capacity_multiplier=config.capacity_multiplier,
        format=partition.NeighborListFormat.Dense,
    )


def cell_list_fns(config: Config, box_side: float):
    partition, _ = jax_md_modules()
    return partition.cell_list(cell_box(config, box_side), minimum_cell_size(config), config.capacity_multiplier)


def empty(config: Config, box_side: float, cell_capacity: Optional[int], slots: int, dtype) -> CoarseList:
    """A list of these sizes with no neighbours, no error bits, and a reference far away
    (so that jax-md's update rebuilds it)."""
    n = config.n_grains
    return CoarseList(jnp.full((n, slots), n, jnp.int32), jnp.full((n, 2), 1e9, dtype), jnp.zeros((), jnp.uint8),
                      cell_capacity, box_side)


def jaxmd_rebuilt(config: Config, coarse: CoarseList, shifted) -> CoarseList:
    """The list rebuilt for grain positions ``shifted`` by jax-md's own update (the error bits
    accumulate, as jax-md's do); the jax-md functions are made here, at trace time."""
    partition, _ = jax_md_modules()
    fns = neighbor_fns(config, coarse.box_side)
    cells = cell_list_fns(config, coarse.box_side) if coarse.cell_capacity is not None else None
    far = jnp.full_like(shifted, 1e9)  # the update rebuilds when a grain moved past its skin
    nl = partition.NeighborList(coarse.idx, far, partition.PartitionError(jnp.asarray(coarse.error, jnp.uint8)),
                                coarse.cell_capacity, coarse.idx.shape[-1], partition.NeighborListFormat.Dense,
                                minimum_cell_size(config), cells, None)
    new = fns.update(shifted, nl)
    return coarse.replace(idx=new.idx.astype(jnp.int32), reference=new.reference_position, error=new.error.code)


def rebuilt(config: Config, coarse: CoarseList, shifted) -> CoarseList:
    """The list rebuilt for grain positions ``shifted`` (jax-md's box): jax-md's cell list,
    then the neighbours within ``cutoff + coarse_skin`` among the 3 x 3 cells around each
    grain, each row compacted into the list's slots by :func:`granjax.neighbors.pairs.nth_set_bit`;
    the same list as :func:`jaxmd_rebuilt` (each grain's neighbours, perhaps in another order
    of its slots, and the overflow bits raised alike; tests/test_neighbors.py), several times
    cheaper: jax-md compacts with a cumsum and a scatter over every candidate, both slow on a
    CPU. jax-md still allocates every list. In a box of fewer than 3 cells a side jax-md keeps
    no cell list: its own update then."""
    if coarse.cell_capacity is None:
        return jaxmd_rebuilt(config, coarse, shifted)
    n, slots = shifted.shape[0], coarse.idx.shape[-1]
    cl = cell_list_fns(config, coarse.box_side).update(shifted, coarse.cell_capacity)
    ids = cl.id_buffer[..., 0]  # (cells y, cells x, capacity); empty slots hold n
    cx, cy = cl.particle_cell_id[:, 0], cl.particle_cell_id[:, 1]  # at least 3 cells a side: 9 distinct
    cells = [(jnp.mod(cy + dy, ids.shape[0]), jnp.mod(cx + dx, ids.shape[1]))
             for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    candidates = jnp.concatenate([ids[y, x] for y, x in cells], axis=1)  # (N, 9 capacity)
    # the candidates' positions from the cell list's own buffer: a gather of whole cells,
    # several times cheaper on a CPU than one of every candidate's row
    other = jnp.concatenate([cl.position_buffer[y, x] for y, x in cells], axis=1)  # (N, 9 capacity, 2)
    dx, dy = shifted[:, None, 0] - other[..., 0], shifted[:, None, 1] - other[..., 1]
    d2 = dx * dx + dy * dy  # (not a sum over the last axis: XLA then materializes `other`, 10 times dearer)
    reach = config.cutoff + config.coarse_skin
    rows = jnp.arange(n, dtype=candidates.dtype)[:, None]
    near = (candidates < n) & (candidates != rows) & (d2 < reach * reach)
    words, word_counts = pack_bits(near)
    occupancy = jnp.sum(word_counts, axis=-1)
    rank = jnp.arange(1, slots + 1, dtype=jnp.int32)[None, :]
    column = nth_set_bit(words[:, None, :], word_counts[:, None, :], rank)
    column = jnp.minimum(column, candidates.shape[1] - 1)  # ranks past the count: masked below
    idx = jnp.where(rank <= occupancy[:, None], jnp.take_along_axis(candidates, column, axis=1), n)
    error = _raised(coarse.error, CELL_LIST_OVERFLOW, cl.did_buffer_overflow)
    error = _raised(error, NEIGHBOR_LIST_OVERFLOW, jnp.max(occupancy) > slots)
    return coarse.replace(idx=idx.astype(coarse.idx.dtype), reference=shifted, error=error)


def _raised(error, bit: int, pred):
    """The error bits with ``bit`` raised where ``pred`` (as jax-md's PartitionError.update)."""
    return error | jnp.where(pred, jnp.array(bit, jnp.uint8), jnp.zeros((), jnp.uint8))


def overflow_kinds(coarse: CoarseList):
    """(cells, slots) host side: whether any (stacked) list's cells or neighbour slots overflowed."""
    code = int(np.bitwise_or.reduce(np.asarray(coarse.error, np.uint8).ravel()))
    return bool(code & CELL_LIST_OVERFLOW), bool(code & NEIGHBOR_LIST_OVERFLOW)


@functools.partial(jax.jit, static_argnums=(0, 1))
def cell_fill(config: Config, box_side: float, shifted_b):
    """(B,) the most grains in one cell of jax-md's cell list, per member."""
    partition, _ = jax_md_modules()
    box = jaxmd_box(config, box_side)
    return jax.vmap(lambda x: jnp.max(partition.count_cell_filling(x, box, minimum_cell_size(config))))(shifted_b)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def allocated(config: Config, box_side: float, cell_capacity: Optional[int], slots: int, shifted_b) -> CoarseList:
    """Each member's list by jax-md's update at these sizes (compiled once per size)."""
    start = empty(config, box_side, cell_capacity, slots, shifted_b.dtype)
    return jax.vmap(lambda x: jaxmd_rebuilt(config, start, x))(shifted_b)


@jax.jit
def occupancy(idx_b):
    """The most neighbours of any grain of any member (jax-md pads with the grain count)."""
    return jnp.max(jnp.sum(idx_b < idx_b.shape[-2], axis=-1))
