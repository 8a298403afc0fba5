"""Batches: many scenes advanced by one jit-compiled step, sharded across devices.

A batch is B scenes that share a static configuration (the same number of
grains and wall disks, the same model parts and dtype) and differ in anything
that is an array leaf of :class:`granjax.Params`: drive amplitude and frequency,
time step, material constants, radii (so the seed), geometry scalars. Their
parameters and states are stacked along a leading batch axis and the step is
the single-scene step under ``jax.vmap``, with one exception: the neighbour
lists are brought up to date by :func:`granjax.neighbors.update`, which
decides a rebuild once for the whole batch (a ``lax.cond`` inside a vmap would
become a select and rebuild every list on every step).

Members run in lockstep by drive cycles: one chunk is one drive cycle of every
member (20 records of ``steps_per_cycle / 20`` steps each). A member with fewer
steps per cycle (a slower drive allows a longer dt) idles at the end of each
record interval; sweeps group points so that batch members have similar counts.

Failures are per member: after each chunk the host reads every member's fault
flags; a member that went unstable is reported (step, time, reason), put back to
its state at the chunk start and frozen, and the others go on. A neighbour-list
overflow of any member grows the lists of the whole batch and redoes the chunk,
so no contact is ever dropped.

Sharding: with several local devices the batch axis is split across them
(``jax.sharding``); the batch is padded with frozen copies of its first member
to a multiple of the device count. Nothing else changes: XLA partitions the
same program. Multi-host runs use ``jax.distributed.initialize()`` before
granjax is used (README, "Sharding").
"""
from __future__ import annotations

import dataclasses
import functools
import time as _time
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import neighbors as nb
from .scene import Config, Scene, SceneError
from .simulate import (
    RunResult,
    _all_particles,
    _fault_message,
    advance,
    evaluation_point,
    initial_state,
    neighbor_positions,
    observe,
    step,
    time_of,
)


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


def batch_step(config: Config, params_b, state_b, active_b):
    """One step of every active member (inactive members keep their state)."""
    if state_b.step.shape[0] == 1:
        return _one_member_step(config, params_b, state_b, active_b)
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


def _one_member_step(config: Config, params_b, state_b, active_b):
    """A batch of one (what each device runs in a CPU sweep): the single-scene step, no vmap.

    The vmapped step of a lone member costs more than the single-scene step (measured
    2026-12-16, float64, one core: 74 against 57 us at 20 Hz, 600 cm/s; 201 against 128 us in
    the settled bed at the end of a 10 Hz slow chain): vmap turns the pair kernel's gathers and
    scatters into batched ones that vectorise poorly here. Same phases, same rebuild rule.
    """
    params, state = member(params_b, 0), member(state_b, 0)
    new = lax.cond(active_b[0], lambda s: step(config, params, s), lambda s: s, state)
    return jax.tree_util.tree_map(lambda x: x[None], new)


def batch_rollout(config: Config, params_b, state_b, n_steps: int, active_b=None):
    """``n_steps`` steps of every member in one ``lax.scan`` (pure; jit applies)."""
    if active_b is None:
        active_b = jnp.ones(state_b.step.shape, bool)
    return lax.scan(lambda s, _: (batch_step(config, params_b, s, active_b), None), state_b, None,
                    length=n_steps)[0]


def _chunk(config: Config, n_records: int, params_b, state_b, every_b, active_b):
    """``n_records`` rows per member, each after ``every_b[b]`` steps (idle members masked)."""

    def record(s, _):
        def body(k, s):
            return batch_step(config, params_b, s, active_b & (k < every_b))

        s = lax.fori_loop(0, jnp.max(every_b), body, s)
        return s, jax.vmap(observe, (None, 0, 0))(config, params_b, s)

    return lax.scan(record, state_b, None, length=n_records)


@functools.lru_cache(maxsize=64)
def _batch_chunk_fn(config: Config, n_records: int, mesh=None):
    """The jitted chunk; with a device mesh, each device runs its block of the batch
    (``shard_map``), with its own rebuild decisions and no cross-device traffic per step."""
    fn = functools.partial(_chunk, config, n_records)
    if mesh is not None:
        from jax.sharding import PartitionSpec

        spec = PartitionSpec("batch")
        rows = PartitionSpec(None, "batch")  # records are (n_records, B)
        # check_vma=False: jax-md's neighbour update is not written for shard_map's
        # varying-axis type checks; every array here is per-member, none is shared.
        fn = jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=(spec, rows), check_vma=False)
    return jax.jit(fn)


@functools.lru_cache(maxsize=64)
def batch_rollout_fn(config: Config, n_steps: int, mesh=None):
    """A jitted ``batch_rollout(params_b, state_b, active_b)`` of ``n_steps`` steps, per
    device block with a mesh (as :func:`_batch_chunk_fn`)."""

    def fn(params_b, state_b, active_b):
        return batch_rollout(config, params_b, state_b, n_steps, active_b)

    if mesh is not None:
        from jax.sharding import PartitionSpec

        spec = PartitionSpec("batch")
        fn = jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    return jax.jit(fn)


ACCELERATOR_BATCH = 16


def default_batch_size() -> int:
    """Scenes per batch by default: one per device on a CPU, ``ACCELERATOR_BATCH`` on a GPU/TPU.

    On a CPU a batch does not make a core faster: one device ran a batch of 16 at 0.37 times
    the single scene's throughput, and in fast cooling a batch of 4 cost 195 us per
    member-step against 134 for batches of one (every member rebuilds when any member needs
    it, and the vmapped gathers vectorise poorly; README "Sweeps on a CPU"). The gain is the
    other cores: split the CPU into one host device per core first (``granjax sweep`` does).
    """
    local = jax.local_devices()
    return len(local) if local[0].platform == "cpu" else ACCELERATOR_BATCH


@dataclasses.dataclass
class MemberFailure:
    """Why a batch member stopped: the step and time of the first fault, and the reason."""

    step: int
    time: float
    fault_code: int
    message: str


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_batch` returns: one RunResult per member (None where it failed)."""

    results: list  # RunResult or None
    failures: list  # MemberFailure or None
    wall_seconds: float
    reallocations: int
    steps: int  # batch steps taken (the largest member's step count)
    capacity: Optional[nb.Capacity] = None  # the neighbour capacities the batch ended with

    @property
    def ok(self):
        return [f is None for f in self.failures]


def _mesh(n_members: int, devices=None):
    """(padded batch size, mesh, sharding of the batch axis); mesh None on one device."""
    devices = list(jax.local_devices() if devices is None else devices)
    if len(devices) <= 1:
        return n_members, None, None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    padded = -(-n_members // len(devices)) * len(devices)
    mesh = Mesh(np.asarray(devices), ("batch",))
    return padded, mesh, NamedSharding(mesh, PartitionSpec("batch"))


def init_batch(config: Config, scenes: Sequence[Scene], known=()):
    """Stacked parameters and initial states (neighbour lists with shared capacities; ``known``:
    capacities they may take instead, :func:`granjax.neighbors.reusable`)."""
    f = config.jnp_dtype
    params_b = stack([s.params for s in scenes])
    position = jnp.stack([jnp.asarray(s.position, f) for s in scenes])
    velocity = jnp.stack([jnp.asarray(s.velocity, f) for s in scenes])
    spin = jnp.stack([jnp.asarray(s.spin, f) for s in scenes])
    positions_all = jax.vmap(lambda p, x: _all_particles(config, p, x))(params_b, position)
    nbrs = nb.allocate(config, params_b, positions_all, known=known)
    state_b = _initial_states_fn(config)(params_b, position, velocity, spin, nbrs)
    return params_b, state_b


@functools.lru_cache(maxsize=64)
def _initial_states_fn(config: Config):
    return jax.jit(jax.vmap(functools.partial(initial_state, config)))


def run_batch(scenes: Sequence[Scene], *, cycles: int, snapshot_every_chunk: bool = False,
              progress: bool = False, desc: str = "batch", devices=None, known_capacities=()) -> BatchResult:
    """Run every scene for ``cycles`` whole drive cycles, in lockstep, as one batch.

    Returns per-member :class:`RunResult` objects, which the observables
    (:func:`granjax.damping`, :func:`granjax.velocity_field`,
    :func:`granjax.protocols.point_summary`) read as they read a single run.
    ``devices``: the devices to shard the batch over (default: all local ones).
    ``known_capacities``: neighbour capacities (:class:`granjax.neighbors.Capacity`) already
    compiled, which the batch takes where one is at most a rung above what it needs
    (:func:`granjax.neighbors.reusable`; a sweep passes them for short batches, where a compile
    of 5-8 s on a CPU outweighs dearer steps). The result's ``capacity`` is what the batch
    ended with.
    """
    scenes = list(scenes)
    config = batch_config(scenes)
    cycles = int(cycles)
    if cycles < 1:
        raise SceneError(f"cycles must be a positive whole number for a batch, got {cycles}")
    for k, s in enumerate(scenes):
        if not s.steps_per_cycle or s.steps_per_cycle % 20:
            raise SceneError(f"scene {k}: a batch runs by drive cycles and needs a driven scene with the "
                             f"automatic dt (a whole number of steps per cycle, a multiple of 20)")
    n = len(scenes)
    padded, mesh, sharding = _mesh(n, devices)
    members = scenes + [scenes[0]] * (padded - n)
    params_b, state_b = init_batch(config, members, known_capacities)
    every = np.array([s.steps_per_cycle // 20 for s in members], np.int32)
    active = np.arange(padded) < n
    if sharding is not None:
        params_b, state_b = jax.device_put((params_b, state_b), sharding)
    fn = _batch_chunk_fn(config, 20, mesh)

    initial = [dict() for _ in range(padded)]
    obs0 = jax.device_get(jax.vmap(observe, (None, 0, 0))(config, params_b, state_b))
    for b in range(padded):
        initial[b] = {k: float(v[b]) for k, v in obs0.items()}
    rows = []
    snaps = {"step": [], "time": [], "position": [], "velocity": [], "spin": []}

    def snapshot(s):
        host = jax.device_get((s.step, s.position, s.velocity, s.spin))
        snaps["step"].append(np.asarray(host[0]))
        snaps["time"].append(np.asarray(host[0]) * np.asarray(params_b.dt, np.float64))
        snaps["position"].append(np.asarray(host[1]))
        snaps["velocity"].append(np.asarray(host[2]))
        snaps["spin"].append(np.asarray(host[3]))

    if snapshot_every_chunk:
        snapshot(state_b)
    failures: list = [None] * padded
    reallocations, retries = 0, 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cycles, unit="cycle", desc=desc, leave=True)
    t_start = _time.perf_counter()
    done = 0
    try:
        while done < cycles:
            new_state, rec = fn(params_b, state_b, jnp.asarray(every), jnp.asarray(active))
            over = nb.overflowed(config, new_state.nbrs) & active
            if over.any():
                # more room, growing with the retries of this chunk (see granjax.simulate.run)
                reallocations += 1
                retries += 1
                positions = jax.vmap(lambda p, x: _all_particles(config, p, x))(params_b, state_b.position)
                state_b = state_b.replace(nbrs=nb.grown(config, params_b, positions, new_state.nbrs, retries,
                                                        known_capacities))
                if sharding is not None:
                    state_b = jax.device_put(state_b, sharding)
                continue
            retries = 0
            codes = np.asarray(new_state.fault_code)
            bad = active & (codes != 0)
            if bad.any():
                fault_steps = np.asarray(new_state.fault_step)
                dts = np.asarray(params_b.dt, np.float64)
                for b in np.flatnonzero(bad):
                    code = int(codes[b])
                    failures[b] = MemberFailure(int(fault_steps[b]), float(fault_steps[b] * dts[b]), code,
                                                _fault_message(code))
                # freeze the failed members at the chunk start (finite) and redo the chunk for
                # the rest: a failed member must not steer the others' rebuilds or fill the lists
                active = active & ~bad
                if not active.any():
                    break
                continue
            state_b = new_state
            rows.append(jax.device_get(rec))
            done += 1
            if snapshot_every_chunk:
                snapshot(state_b)
            if bar is not None:
                bar.update(1)
                t_max = float(np.max(np.asarray(state_b.step) * np.asarray(params_b.dt, np.float64)))
                bar.set_postfix_str(f"t={t_max:.4g} s, {int(active[:n].sum())}/{n} running")
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - t_start

    results = []
    for b in range(n):
        if failures[b] is not None or not rows:
            results.append(None)
            continue
        records = {k: np.concatenate([np.asarray(r[k])[:, b] for r in rows]) for k in rows[0]}
        snapshots = {k: np.stack([np.asarray(v)[b] for v in vs]) for k, vs in snaps.items()} \
            if snapshot_every_chunk else {}
        state = member(state_b, b)
        results.append(RunResult(scenes[b], state, initial[b], records, snapshots,
                                 int(np.asarray(state_b.step)[b]),
                                 wall, reallocations, record_every=int(every[b])))
    return BatchResult(results, failures[:n], wall, reallocations,
                       int(np.max(np.asarray(state_b.step))), nb.capacity_of(state_b.nbrs))

