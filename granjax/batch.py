"""The step over a leading batch axis, and the sharding of that axis over devices.

A batch is B >= 1 scenes that share a static configuration (the same number of
grains and wall disks, the same model parts and dtype) and differ in anything
that is an array leaf of :class:`granjax.Params`: drive amplitude and frequency,
time step, material constants, radii (so the seed), geometry scalars. Their
parameters and states are stacked along a leading axis and the step is the
single-scene step (:func:`granjax.simulate.step`) under ``jax.vmap``, with one
exception: the neighbour lists are brought up to date by
:func:`granjax.neighbors.update`, which decides a rebuild once for the whole
batch (a ``lax.cond`` inside a vmap would become a select and rebuild every list
on every step). A batch of one runs the single-scene step itself, without vmap:
the vmapped step of a lone member is slower on a CPU (its gathers and scatters
become batched ones that vectorise poorly).

Members advance in lockstep by records: a chunk is ``n_records`` rows per member,
member b taking ``every[b]`` steps between rows (a member with fewer steps per
drive cycle idles at the end of each interval). The host driver that runs chunks,
regrows lists and handles faults is :mod:`granjax.engine`.

Sharding: with several devices the batch axis is split across them
(``jax.shard_map``); each device runs its block of the batch with its own rebuild
decisions and no cross-device traffic per step. The batch is padded with inactive
copies of its first member to a multiple of the device count.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import neighbors as nb
from .scene import Config, Scene, SceneError
from .simulate import (
    advance,
    all_particles,
    evaluation_point,
    initial_state,
    neighbor_positions,
    observe,
    step,
)

ACCELERATOR_BATCH = 16


def stack(trees):
    """Stack a list of pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def member(tree, b: int):
    """Member ``b`` of a stacked pytree."""
    return jax.tree_util.tree_map(lambda x: x[b], tree)


def batch_config(scenes: Sequence[Scene]) -> Config:
    """The configuration a batch of these scenes runs with, or a SceneError saying why none.

    Every static field must agree except the contact cutoff (the largest
    R_i + R_j, which depends on the drawn radii): the batch uses the largest.
    """
    if not scenes:
        raise SceneError("a batch needs at least one scene")
    first = scenes[0].config
    cutoff = max(s.config.cutoff for s in scenes)
    for k, s in enumerate(scenes):
        mismatch = [f.name for f in dataclasses.fields(Config)
                    if f.name != "cutoff" and getattr(s.config, f.name) != getattr(first, f.name)]
        if mismatch:
            raise SceneError(f"scene {k} cannot share a batch with scene 0: they differ in "
                             f"{', '.join(mismatch)} (a static setting; batch scenes that differ only "
                             f"in physical parameters)")
    return dataclasses.replace(first, cutoff=cutoff)


def batch_positions(config: Config, params_b, position_b):
    """(B, N + n_wall, 2): every member's grain and wall-disk centres."""
    return jax.vmap(lambda p, x: all_particles(config, p, x))(params_b, position_b)


def batch_step(config: Config, params_b, state_b, active_b):
    """One step of every active member (inactive members keep their state)."""
    if state_b.step.shape[0] == 1:
        params, state = member(params_b, 0), member(state_b, 0)
        new = lax.cond(active_b[0], lambda s: step(config, params, s), lambda s: s, state)
        return jax.tree_util.tree_map(lambda x: x[None], new)
    ev = jax.vmap(evaluation_point, (None, 0, 0))(config, params_b, state_b)
    positions = jax.vmap(neighbor_positions, (None, 0, 0))(config, params_b, ev)
    nbrs = nb.update(config, lax.stop_gradient(params_b), state_b.nbrs, positions, active_b)
    # one pair-list prefix for the whole batch (a per-member index would turn the kernel's
    # lax.switch into a select that runs every prefix)
    prefix = nb.prefix_index(config, nbrs.j)
    new = jax.vmap(advance, (None, 0, 0, 0, 0, None))(config, params_b, state_b, ev, nbrs, prefix)

    def keep_inactive(n, o):
        mask = active_b.reshape(active_b.shape + (1,) * (n.ndim - 1))
        return jnp.where(mask, n, o)

    # the lists were rebuilt for all members together: keep them for all
    return jax.tree_util.tree_map(keep_inactive, new.replace(nbrs=state_b.nbrs), state_b).replace(nbrs=nbrs)


def batch_rollout(config: Config, params_b, state_b, n_steps: int, active_b=None):
    """``n_steps`` steps of every member in one ``lax.scan`` (pure; jit applies)."""
    if active_b is None:
        active_b = jnp.ones(state_b.step.shape, bool)
    if state_b.step.shape[0] == 1:  # a batch of one: the single-scene scan, skipped when inactive
        params = member(params_b, 0)

        def scan(s):
            return lax.scan(lambda c, _: (step(config, params, c), None), s, None, length=n_steps)[0]

        new = lax.cond(active_b[0], scan, lambda s: s, member(state_b, 0))
        return jax.tree_util.tree_map(lambda x: x[None], new)
    return lax.scan(lambda s, _: (batch_step(config, params_b, s, active_b), None), state_b, None,
                    length=n_steps)[0]


def record_chunk(config: Config, n_records: int, params_b, state_b, every_b, active_b):
    """``n_records`` rows of :func:`granjax.simulate.observe` per member, member b taking
    ``every_b[b]`` steps before each row (idle and inactive members masked). Returns the
    states and the rows, each (n_records, B)."""
    if state_b.step.shape[0] == 1:  # a batch of one: the single-scene loop, no masks
        params = member(params_b, 0)

        def run_one(s, _):
            s = lax.cond(active_b[0],
                         lambda c: lax.fori_loop(0, every_b[0], lambda i, c: step(config, params, c), c),
                         lambda c: c, s)
            return s, observe(config, params, s)

        s, rows = lax.scan(run_one, member(state_b, 0), None, length=n_records)
        return jax.tree_util.tree_map(lambda x: x[None], s), jax.tree_util.tree_map(lambda x: x[:, None], rows)

    def record(s, _):
        def body(k, s):
            return batch_step(config, params_b, s, active_b & (k < every_b))

        s = lax.fori_loop(0, jnp.max(every_b), body, s)
        return s, jax.vmap(observe, (None, 0, 0))(config, params_b, s)

    return lax.scan(record, state_b, None, length=n_records)


def _sharded(fn, mesh, out_specs):
    from jax.sharding import PartitionSpec

    # check_vma=False: jax-md's neighbour update is not written for shard_map's
    # varying-axis type checks; every array here is per member, none is shared.
    return jax.shard_map(fn, mesh=mesh, in_specs=PartitionSpec("batch"), out_specs=out_specs, check_vma=False)


@functools.lru_cache(maxsize=64)
def chunk_fn(config: Config, n_records: int, mesh=None):
    """The jitted :func:`record_chunk` ``(params_b, state_b, every_b, active_b)``; with a device
    mesh, each device runs its block of the batch. Cached by its static arguments only."""
    fn = functools.partial(record_chunk, config, n_records)
    if mesh is not None:
        from jax.sharding import PartitionSpec

        fn = _sharded(fn, mesh, (PartitionSpec("batch"), PartitionSpec(None, "batch")))
    return jax.jit(fn)


@functools.lru_cache(maxsize=64)
def rollout_fn(config: Config, n_steps: int, mesh=None):
    """The jitted :func:`batch_rollout` ``(params_b, state_b, active_b)`` of ``n_steps`` steps,
    per device block with a mesh (as :func:`chunk_fn`)."""

    def fn(params_b, state_b, active_b):
        return batch_rollout(config, params_b, state_b, n_steps, active_b)

    if mesh is not None:
        from jax.sharding import PartitionSpec

        fn = _sharded(fn, mesh, PartitionSpec("batch"))
    return jax.jit(fn)


def default_batch_size() -> int:
    """Scenes per batch by default: one per device on a CPU, ``ACCELERATOR_BATCH`` on a GPU/TPU.

    On a CPU a batch does not make a core faster (every member rebuilds when any member
    needs it, and the vmapped gathers vectorise poorly; docs/performance.md): the gain is
    the other cores, so split the CPU into one host device per core (``granjax sweep`` does).
    """
    local = jax.local_devices()
    return len(local) if local[0].platform == "cpu" else ACCELERATOR_BATCH


def device_mesh(n_members: int, devices=None):
    """(padded batch size, mesh, sharding of the batch axis); mesh None for one device or
    one member."""
    devices = list(jax.local_devices() if devices is None else devices)
    if len(devices) <= 1 or n_members <= 1:
        return n_members, None, None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    padded = -(-n_members // len(devices)) * len(devices)
    mesh = Mesh(np.asarray(devices), ("batch",))
    return padded, mesh, NamedSharding(mesh, PartitionSpec("batch"))


def init_batch(config: Config, scenes: Sequence[Scene], known=(), states=None):
    """Stacked parameters and initial states (neighbour lists with shared capacities; ``known``:
    capacities they may take instead, :func:`granjax.neighbors.reusable`). ``states``: a state
    per member to start from instead (:class:`granjax.State`, all of one capacity)."""
    params_b = stack([s.params for s in scenes])
    if states is not None:
        return params_b, stack(list(states))
    f = config.jnp_dtype
    position = jnp.stack([jnp.asarray(s.position, f) for s in scenes])
    velocity = jnp.stack([jnp.asarray(s.velocity, f) for s in scenes])
    spin = jnp.stack([jnp.asarray(s.spin, f) for s in scenes])
    nbrs = nb.allocate(config, params_b, batch_positions(config, params_b, position), known=known)
    return params_b, _initial_states_fn(config)(params_b, position, velocity, spin, nbrs)


@functools.lru_cache(maxsize=64)
def _initial_states_fn(config: Config):
    return jax.jit(jax.vmap(functools.partial(initial_state, config)))
