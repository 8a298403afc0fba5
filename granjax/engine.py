"""The host driver: B >= 1 scenes advanced in jitted chunks, one way for every caller.

A single run is a batch of one (:func:`run`), a sweep batch is a batch of many
(:func:`run_scenes`), the benchmark times plain chunks (:meth:`Driver.rollout`): all go
through :class:`Driver`, which between jitted chunks

- reads the neighbour lists' overflow flags: a member whose list overflowed has every
  member's lists regrown (:func:`granjax.neighbors.grown`, more room in the level that
  overflowed, growing with the retries of this chunk only) and the chunk redone, so no
  contact is ever dropped;
- reads the fault flags (NaN, a compression past ``Config.fault_overlap``, a disk outside
  the container): a member that faulted is recorded (:class:`MemberFailure`: the step,
  time and reason, and its state at the start of the chunk), frozen, and the chunk redone
  for the others; a single run turns that into a :class:`granjax.SimulationError` with
  the last good state.

What a run keeps is a :class:`Record`: ``records_per_cycle`` rows of
:func:`granjax.simulate.observe` per drive cycle (the scene's, 20 by default) when run by
cycles, a row every ``Record.every`` steps when run by steps; with ``Record.snapshots``, the
positions, velocities and spins at the start and after every chunk.
"""
from __future__ import annotations

import dataclasses
import math
import operator
import time as _time
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as nb
from .batch import (
    batch_config,
    batch_positions,
    chunk_fn,
    device_mesh,
    init_batch,
    member,
    rollout_fn,
)
from .build import check_params
from .scene import Scene, SceneError
from .simulate import FAULT_NONFINITE, FAULT_OUTSIDE, SimulationError, State, fault_message, observe, rollout

SNAPSHOT_FIELDS = ("step", "time", "position", "velocity", "spin")


@dataclasses.dataclass
class MemberFailure:
    """Why a member stopped: the step and time of its first fault, the reason, and its state
    at the start of the chunk it faulted in (``start``, for re-running to the last good step)."""

    step: int
    time: float
    fault_code: int
    message: str
    start: Optional[State] = None  # the member's State (granjax.simulate)


@dataclasses.dataclass
class RunResult:
    """One member's run: its final state and time series."""

    scene: Scene
    state: State
    initial: dict  # observe() at the start
    records: dict  # name -> (n_records,) float64 array
    snapshots: dict  # "step", "time", "position", "velocity", "spin": arrays per snapshot
    steps: int
    wall_seconds: float
    reallocations: int
    record_every: int = 1

    @property
    def time(self):
        return self.records["time"]


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_scenes` returns: one RunResult per member (None where it failed)."""

    results: list  # RunResult or None
    failures: list  # MemberFailure or None
    wall_seconds: float
    reallocations: int
    steps: int  # batch steps taken (the largest member's step count)
    capacity: Optional[nb.Capacity] = None  # the neighbour capacities the batch ended with

    @property
    def ok(self):
        return [f is None for f in self.failures]


class Driver:
    """B >= 1 scenes on the host: stacked parameters and states, the device mesh, which
    members are still running, and the chunk loop with regrowth and faults."""

    def __init__(self, scenes: Sequence[Scene], *, states=None, devices=None, known_capacities=()):
        self.scenes = list(scenes)
        self.n = len(self.scenes)
        self.config = batch_config(self.scenes)
        padded, self.mesh, self.sharding = device_mesh(self.n, devices)
        pad = padded - self.n
        members = self.scenes + [self.scenes[0]] * pad
        if states is not None:
            states = list(states) + [states[0]] * pad
        self.known = tuple(known_capacities)
        self.params, self.state = init_batch(self.config, members, self.known, states)
        self.active = np.arange(padded) < self.n
        self.failures: list = [None] * padded
        self.reallocations = 0
        self.regrown_start = None  # the state after the last regrowth, lists grown (see rollout)
        self._put()

    def _put(self):
        if self.sharding is not None:
            self.params, self.state = jax.device_put((self.params, self.state), self.sharding)

    @property
    def capacity(self) -> nb.Capacity:
        return nb.capacity_of(self.state.nbrs)

    def observe(self) -> list:
        """:func:`granjax.simulate.observe` of every member, as host floats."""
        obs = jax.device_get(jax.vmap(observe, (None, 0, 0))(self.config, self.params, self.state))
        return [{k: float(v[b]) for k, v in obs.items()} for b in range(self.n)]

    def snapshot(self) -> dict:
        """(B, ...) host copies of every member's step, time, positions, velocities, spins."""
        step, x, v, w = jax.device_get((self.state.step, self.state.position, self.state.velocity,
                                        self.state.spin))
        t = np.asarray(step) * np.asarray(self.params.dt, np.float64)
        return dict(zip(SNAPSHOT_FIELDS, (np.asarray(step), t, np.asarray(x), np.asarray(v), np.asarray(w))))

    def chunk(self, n_records: int, every) -> Optional[dict]:
        """Advance ``n_records`` record intervals (member b: ``every[b]`` steps each); return the
        rows (name -> (n_records, B) host arrays), or None when no member is left running."""
        fn = chunk_fn(self.config, int(n_records), self.mesh)
        every = np.asarray(every, np.int32).reshape(-1)
        every = jnp.asarray(np.concatenate([every, np.full(self.active.size - every.size, every[0], np.int32)]))
        return self._until_clean(lambda: fn(self.params, self.state, every, jnp.asarray(self.active)))

    def rollout(self, n_steps: int, *, rewind_after_regrowth: bool = False) -> tuple:
        """Advance ``n_steps`` steps without records (the benchmark's chunk). Returns (seconds of
        the last call, whether that call was the first: a regrown list compiles again). With
        ``rewind_after_regrowth``, a call that regrew the lists leaves the state at its start
        (with the grown lists), so that the same steps can be timed again, compiled."""
        regrowths = self.reallocations
        fn = rollout_fn(self.config, int(n_steps), self.mesh)
        timing = {}

        def call():
            t0 = _time.perf_counter()
            new = fn(self.params, self.state, jnp.asarray(self.active))
            jax.block_until_ready(new.position)
            timing["retries"] = timing.get("retries", -1) + 1
            timing["seconds"] = _time.perf_counter() - t0
            return new, None

        self._until_clean(call)
        if rewind_after_regrowth and self.reallocations > regrowths:
            self.state = self.regrown_start
        return timing["seconds"], timing["retries"] == 0

    def _until_clean(self, call):
        retries = 0
        while self.active.any():
            new, rows = call()
            over = nb.overflowed(self.config, new.nbrs) & self.active
            if over.any():
                retries += 1
                self._regrow(new, retries)
                continue
            codes = np.asarray(new.fault_code)
            bad = self.active & (codes != 0)
            if bad.any():
                self._fail(new, bad, codes)
                continue
            self.state = new
            return None if rows is None else jax.device_get(rows)
        return None

    def _regrow(self, over_state, attempt: int):
        """Every member's lists again with more room (growing with this chunk's retries: room
        that grew with every overflow of a long strong drive made each step dearer)."""
        self.reallocations += 1
        positions = batch_positions(self.config, self.params, self.state.position)
        nbrs = nb.grown(self.config, self.params, positions, over_state.nbrs, attempt, known=self.known)
        self.state = self.state.replace(nbrs=nbrs)
        self._put()
        self.regrown_start = self.state

    def _fail(self, new, bad, codes):
        """Freeze the members that faulted at the chunk start (finite) and record why: a failed
        member must not steer the others' rebuilds or fill the lists."""
        steps = np.asarray(new.fault_step)
        dts = np.asarray(self.params.dt, np.float64)
        for b in np.flatnonzero(bad):
            code = int(codes[b])
            self.failures[b] = MemberFailure(int(steps[b]), float(steps[b] * dts[b]), code, fault_message(code),
                                             start=member(self.state, b))
        self.active = self.active & ~bad

    def result(self, b: int, initial: dict, rows: list, snapshots: list, wall: float, record_every) -> Optional[RunResult]:
        """Member ``b``'s :class:`RunResult` (None if it failed or ran nothing)."""
        if self.failures[b] is not None or not rows:
            return None
        records = {k: np.concatenate([np.asarray(r[k])[:, b] for r in rows]) for k in rows[0]}
        snaps = {k: np.stack([s[k][b] for s in snapshots]) for k in SNAPSHOT_FIELDS} if snapshots else {}
        state = member(self.state, b)
        return RunResult(self.scenes[b], state, initial, records, snaps, int(np.asarray(self.state.step)[b]),
                         wall, self.reallocations, record_every=int(record_every[b]))


def _whole(name: str, value, minimum: int = 1, field=None) -> int:
    """``value`` as an int >= ``minimum``, refusing fractions, bools and non-numbers
    (:class:`SceneError` about ``field``)."""
    try:
        number = operator.index(value)
    except TypeError:
        if isinstance(value, float) and value.is_integer():
            number = int(value)
        else:
            raise SceneError(f"{name} must be a whole number, got {value!r}", field=field) from None
    if isinstance(value, bool) or number < minimum:
        raise SceneError(f"{name} must be a whole number >= {minimum}, got {value!r}", field=field)
    return number


@dataclasses.dataclass(frozen=True)
class Record:
    """What :func:`run` and :func:`run_scenes` keep besides the end state (checked when made).

    Args:
        every: steps between two rows of :func:`granjax.simulate.observe` when run by steps
            (and by a fraction of a drive cycle); None: the scene's ``records_per_cycle`` rows a
            drive cycle where a cycle is a whole number of steps, else every 50 steps. By whole
            drive cycles in chunks of a fraction of a cycle (``per_cycle`` > 1, or
            :func:`run_scenes`), the rows are the scene's ``records_per_cycle`` a cycle and
            ``every`` is not read.
        chunk_steps: steps of one jitted chunk when run by steps (None: one drive cycle, else
            50 rows); by whole drive cycles, not read.
        snapshots: keep the positions, velocities and spins at the start and after every
            chunk (the cycle-averaged velocity fields and the movies are drawn from them).
        per_cycle: by whole drive cycles, the chunks (so the snapshots) a drive cycle; it must
            divide the scene's ``records_per_cycle`` (a snapshot is taken at a record).

    Raises:
        SceneError: a value that is not a whole number >= 1 (``snapshots``: not a bool), its
            ``field`` the argument's name.
    """

    every: Optional[int] = None
    chunk_steps: Optional[int] = None
    snapshots: bool = False
    per_cycle: int = 1

    def __post_init__(self):
        for name in ("every", "chunk_steps"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _whole(f"Record {name}", getattr(self, name), field=name))
        object.__setattr__(self, "per_cycle", _whole("Record per_cycle", self.per_cycle, field="per_cycle"))
        if not isinstance(self.snapshots, (bool, np.bool_)):
            raise SceneError(f"Record snapshots must be True or False, got {self.snapshots!r}", field="snapshots")
        object.__setattr__(self, "snapshots", bool(self.snapshots))


def _record(record) -> "Record":
    """``record`` (None: the default :class:`Record`), refusing anything else."""
    if record is None:
        return Record()
    if not isinstance(record, Record):
        raise SceneError(f"record must be a granjax.Record, got {type(record).__name__}", field="record")
    return record


def plan_by_cycles(scenes: Sequence[Scene], cycles, per_cycle: int = 1) -> tuple:
    """(chunks, record_every): ``per_cycle`` chunks a drive cycle of every member (a snapshot
    can follow each), ``records_per_cycle`` rows a cycle; chunks is a list of
    (n_records, every (B,)).

    Args:
      scenes: the batch's members (driven, the automatic dt, one ``records_per_cycle``).
      cycles, per_cycle: whole drive cycles; chunks a cycle (dividing records_per_cycle).

    Returns:
      (chunks, (B,) int32 steps between records).
    """
    cycles = _whole("cycles", cycles)
    per = _whole("per_cycle", per_cycle, field="per_cycle")
    rpc = {s.records_per_cycle for s in scenes}
    if len(rpc) != 1:
        raise SceneError("the scenes of a batch must record the same number of rows per cycle")
    rpc = rpc.pop()
    for k, s in enumerate(scenes):
        if not s.steps_per_cycle or s.steps_per_cycle % rpc:
            raise SceneError(f"scene {k}: running by drive cycles needs a driven scene with the automatic dt "
                             f"(a whole number of steps per cycle, a multiple of records_per_cycle = {rpc})")
    if rpc % per:
        raise SceneError(f"Record per_cycle ({per}) must divide the scene's records_per_cycle ({rpc}): "
                         f"a snapshot is taken at a record", field="per_cycle")
    every = np.array([s.steps_per_cycle // rpc for s in scenes], np.int32)
    return [(rpc // per, every)] * (cycles * per), every


def plan_by_steps(scenes: Sequence[Scene], steps, record_every=None, chunk_steps=None) -> tuple:
    """(chunks, record_every): ``steps`` steps of every member, a row every ``record_every``
    (default: ``records_per_cycle`` rows a drive cycle where a cycle is whole, else every 50
    steps), chunks of ``chunk_steps`` (default: one drive cycle, else 50 records).

    Args:
      scenes: the batch's members.
      steps, record_every, chunk_steps: whole numbers of steps.

    Returns:
      (chunks, (B,) int32 steps between records).
    """
    steps = _whole("steps", steps)
    spc = scenes[0].steps_per_cycle if all(s.steps_per_cycle == scenes[0].steps_per_cycle for s in scenes) else 0
    rpc = scenes[0].records_per_cycle
    if record_every is None:
        record_every = spc // rpc if spc and spc % rpc == 0 else 50
    every = min(_whole("every", record_every, field="every"), steps)
    if chunk_steps is None:
        chunk_steps = spc if spc else 50 * every
    per_chunk = max(1, _whole("chunk_steps", chunk_steps, field="chunk_steps") // every)
    chunks, done = [], 0
    while done < steps:
        n_rec = min(per_chunk, (steps - done) // every)
        step_every = every
        if n_rec == 0:  # a tail shorter than one record interval
            n_rec, step_every = 1, steps - done
        chunks.append((n_rec, np.full(len(scenes), step_every, np.int32)))
        done += n_rec * step_every
    return chunks, np.full(len(scenes), every, np.int32)


def run_scenes(scenes: Sequence[Scene], *, cycles=None, steps=None, states=None, record: Optional[Record] = None,
               progress: bool = False, desc: str = "granjax", devices=None, known_capacities=()) -> BatchResult:
    """Run every scene for ``cycles`` whole drive cycles or ``steps`` steps, together.

    The per-member :class:`RunResult` objects are read by the observables
    (:func:`granjax.damping`, :func:`granjax.velocity_field`) as they read a single run.

    Args:
        scenes: the members of the batch.
        cycles: whole drive cycles of every member (give this or ``steps``).
        steps: steps of every member.
        states: a state per scene to start from (None: the scenes' own).
        record: what to keep (:class:`Record`; None: ``Record()``). By cycles a chunk is
            1 / ``record.per_cycle`` of a drive cycle.
        progress: show a progress bar; ``desc`` is its label.
        devices: the devices to shard the batch over (None: all local ones).
        known_capacities: neighbour capacities (:class:`granjax.neighbors.Capacity`) already
            compiled, which the batch takes where one is at most a rung above what it needs
            (:func:`granjax.neighbors.reusable`).

    Returns:
        A :class:`BatchResult`: a RunResult per member (None where it failed) and the failures.
    """
    scenes, record = list(scenes), _record(record)
    if (steps is None) == (cycles is None):
        raise SceneError("give exactly one of steps or cycles")
    for scene in scenes:
        check_params(scene.params)  # a NaN or negative material constant is bad input, not a dt problem
    if cycles is not None:
        chunks, record_every = plan_by_cycles(scenes, cycles, record.per_cycle)
    else:
        chunks, record_every = plan_by_steps(scenes, steps, record.every, record.chunk_steps)
    driver = Driver(scenes, states=states, devices=devices, known_capacities=known_capacities)
    initial = driver.observe()
    snapshots = [driver.snapshot()] if record.snapshots else []
    by_cycles = cycles is not None
    bar = _bar(progress, desc, int(cycles) if by_cycles else sum(n * int(e[0]) for n, e in chunks),
               "cycle" if by_cycles else "step")
    t_start = _time.perf_counter()
    try:
        rows = _advance(driver, chunks, record, bar, by_cycles, snapshots)
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - t_start
    results = [driver.result(b, initial[b], rows, snapshots, wall, record_every) for b in range(driver.n)]
    return BatchResult(results, driver.failures[:driver.n], wall, driver.reallocations,
                       int(np.max(np.asarray(driver.state.step))), driver.capacity)


def _advance(driver: Driver, chunks: list, record: Record, bar, by_cycles: bool, snapshots: list) -> list:
    """Run the planned chunks (until no member is left running): the rows, a block per chunk;
    with ``record.snapshots``, a snapshot after each chunk is appended to ``snapshots``."""
    rows = []
    for n_rec, every in chunks:
        rec = driver.chunk(n_rec, every)
        if rec is None:
            break
        rows.append(rec)
        if record.snapshots:
            snapshots.append(driver.snapshot())
        if bar is not None:
            bar.update(1 / record.per_cycle if by_cycles else n_rec * int(every[0]))
            t_max = float(np.max(np.asarray(driver.state.step) * np.asarray(driver.params.dt, np.float64)))
            bar.set_postfix_str(f"t={t_max:.4g} s" + (f", {int(driver.active[:driver.n].sum())}/{driver.n} "
                                                      f"running" if driver.n > 1 else ""))
    return rows


def _bar(progress: bool, desc: str, total: int, unit: str):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit=unit, unit_scale=unit == "step", desc=desc, leave=True)


def run(scene: Scene, *, steps=None, cycles=None, state: Optional[State] = None, record: Optional[Record] = None,
        progress: bool = False) -> RunResult:
    """Run one scene for ``steps`` steps or ``cycles`` drive cycles (a batch of one).

    Args:
        scene: the scene.
        steps: steps to run (give this or ``cycles``).
        cycles: drive cycles to run; fractional here (rounded to whole steps) unless
            ``record.per_cycle`` > 1, which needs whole cycles.
        state: the state to start from (None: the scene's own).
        record: what to keep (:class:`Record`; None: ``Record()``): a row of
            :func:`granjax.simulate.observe` every ``record.every`` steps (default: the
            scene's ``records_per_cycle`` rows a drive cycle, else every 50 steps), chunks of
            one drive cycle by default; ``Record(snapshots=True)`` keeps the positions,
            velocities and spins at the start and after every chunk (``per_cycle`` of them a
            cycle): the cycle-averaged velocity fields are computed from them.
        progress: show a progress bar.

    Returns:
        The :class:`RunResult`.

    Raises:
        granjax.SimulationError: the run went unstable (it holds the last good state).
    """
    record = _record(record)
    if cycles is not None and steps is None and record.per_cycle == 1:
        if not scene.steps_per_cycle:
            raise SceneError("cycles needs a driven scene with dt=None (a whole number of steps per cycle)")
        if isinstance(cycles, bool) or not (isinstance(cycles, (int, float)) and cycles > 0 and math.isfinite(cycles)):
            raise SceneError(f"cycles must be a positive number, got {cycles!r}")
        steps, cycles = max(1, int(round(cycles * scene.steps_per_cycle))), None
    br = run_scenes([scene], steps=steps, cycles=cycles, states=None if state is None else [state],
                    record=record, progress=progress, devices=jax.local_devices()[:1])
    if br.failures[0] is not None:
        raise_failure(scene, br.failures[0])
    return br.results[0]


def raise_failure(scene: Scene, failure: MemberFailure):
    """Re-run from the failed chunk's start to the step before the fault; raise
    :class:`granjax.SimulationError` with that state.

    Args:
      scene, failure: the member's scene and its :class:`MemberFailure`.

    Raises:
      SimulationError: always, the last good state attached.
    """
    config, params = scene.config, scene.params
    good = failure.start
    n_good = failure.step - 1 - int(good.step)
    if n_good > 0:
        good = jax.jit(rollout, static_argnums=(0, 3))(config, params, good, n_good)
    advice = "unstable_dt" if failure.fault_code & (FAULT_NONFINITE | FAULT_OUTSIDE) else "deep_overlap"
    raise SimulationError(
        f"simulation unstable at step {failure.step} (t = {failure.time:.6g} s): {failure.message}.",
        step=failure.step, time=failure.time, state=good, fault_code=failure.fault_code, advice=advice)
