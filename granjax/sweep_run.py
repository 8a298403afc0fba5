"""Running a sweep: its pending points as tasks (:mod:`granjax.schedule`): fast-cooling batches
(:func:`fast_tasks`) and slow-cooling chains (:func:`chain_tasks`), run longest first by
:func:`run_sweep` / :func:`run_sweeps`, each finished point stored as soon as it is back, with a
progress bar weighed by the tasks' cost (:class:`SweepProgress`)."""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from .constants import SWEEP_FIELDS as FIELDS  # the observables a point record holds
from .engine import Record, run_scenes
from .protocols import Chain, HostState, point_summary, run_chains
from .sweep_spec import SweepSpec
from .sweep_store import ChainEnd, SweepStore


class PointTask(NamedTuple):
    """A fast-cooling point of a task: its record index in the store, its drive and its seed
    (None: the spec's)."""

    index: int
    frequency: float
    velocity: float
    seed: Optional[int]


@dataclasses.dataclass(frozen=True)
class FastBatch:
    """A fast-cooling task's payload (pickled to a worker): the spec, the batch's points
    (:class:`PointTask`), each point's cost in the same order, the devices (None: one)."""

    spec: SweepSpec
    points: tuple
    costs: tuple
    devices: Any = None

    def stored_points(self) -> list:
        """The store indices of the points the task stores, in the order of ``costs``."""
        return [p.index for p in self.points]


@dataclasses.dataclass(frozen=True)
class ChainRun:
    """A slow-cooling chain's task payload (pickled to a worker): the spec, the chain's name,
    its rungs' store indices, frequency and velocities A omega (largest first), the rung to
    resume at and the end state of the rung before it (:class:`granjax.protocols.HostState`;
    None: afresh), the seed, the pending rungs' costs, the devices (None: one)."""

    spec: SweepSpec
    chain: Any
    indices: tuple
    frequency: float
    velocities: tuple
    rung: int
    state: Any
    seed: Any
    costs: tuple
    devices: Any = None

    def stored_points(self) -> list:
        """The store indices of the rungs the task stores (the pending ones), in the order of
        ``costs``."""
        return list(self.indices[self.rung:])


class RungStored(NamedTuple):
    """What a chain task emits as a rung ends: the rung's store index and record fields,
    whether it started afresh, the rung, its end state (None: it failed) and the neighbour
    capacity its batch ended with."""

    index: int
    record: dict
    fresh: bool
    rung: int
    state: Any
    capacity: Any


class TaskDone(NamedTuple):
    """A task's last word: the neighbour capacity it ended with (None: a chain, whose rungs
    were emitted) and one ``(record index, record fields)`` per point it stores now."""

    capacity: Any = None
    points: tuple = ()


def point_scene(spec: SweepSpec, frequency, velocity, seed=None):
    """A point's scene: the paper's box, or the spec's cavity (:func:`granjax.cavity_scene`, its
    fill in the cavity's options) from its seeded start.

    Args:
      spec: the :class:`granjax.sweep_spec.SweepSpec`.
      frequency, velocity: the point's drive, Hz and cm/s (A omega).
      seed: its seed (None: the spec's).

    Returns:
      the :class:`granjax.Scene`.
    """
    from .build import paper_scene

    seed = spec.seed if seed is None else int(seed)
    if spec.cavity:
        from .cavity import cavity_scene

        return cavity_scene(frequency, velocity=velocity, seed=seed, dtype=spec.dtype, **spec.cavity_options(),
                            **spec.scene_options())
    return paper_scene(frequency=frequency, velocity=velocity, seed=seed, n_grains=spec.n_grains, dtype=spec.dtype,
                       **spec.scene_options())


def check_scene(spec: SweepSpec, frequency, velocity):
    """Build one point's scene, so that options its rules refuse (a dt above the integrator's
    stability bound, float32 at a drive it cannot resolve) fail with their message before a
    sweep starts.

    Args:
      spec, frequency, velocity: as :func:`point_scene`'s (Hz, cm/s).

    Raises:
      SceneError: the scene's rules refuse the point.
    """
    point_scene(spec, frequency, velocity)


def _fill(record, summary, result, spec):
    from .observables import velocity_field

    columns = summary.as_dict()
    record.update({k: columns.get(k, np.nan) for k in FIELDS})
    record["max_collective_velocity"] = columns.get("max_collective_velocity", np.nan)
    record["gamma"] = summary.gamma
    record["scaled_amplitude"] = summary.scaled["amplitude"]
    record["scaled_frequency"] = summary.scaled["frequency"]
    if spec.field_cells:
        field = velocity_field(result, discard_cycles=spec.discard, cycles=spec.average, cells=spec.field_cells)
        record["field_vx"], record["field_vy"] = field["vx"], field["vy"]
        record["field_occupancy"] = field["occupancy"]
    st = result.state  # the end state (points/final_*), so a point's bed can be drawn
    record["final_position"], record["final_velocity"] = np.asarray(st.position), np.asarray(st.velocity)
    record["final_spin"] = np.asarray(st.spin)
    record["final_time"] = float(st.step) * float(result.scene.params.dt)
    record["status"], record["message"] = "ok", ""


def _failed(record, failure):
    record["status"] = "failed"
    record["error_step"], record["error_time"] = failure.step, failure.time
    record["message"] = f"unstable at step {failure.step} (t = {failure.time:.4g} s): {failure.message}"


def _outcome(spec, res, fail, br) -> dict:
    """A finished member's record fields (what the store's record is updated with)."""
    rec = {}
    if fail is not None:
        _failed(rec, fail)
        # what the point cost, as for the ok ones: the batch's wall time, and the steps it ran
        rec["wall_seconds"], rec["steps"] = float(br.wall_seconds), float(fail.step)
    else:
        summary = point_summary(res, discard=spec.discard, average=spec.average, field_cells=spec.field_cells)
        _fill(rec, summary, res, spec)
    return rec


def batches_fast(store: SweepStore, batch_size: int):
    """Pending points as (indices, scenes) batches, similar steps per cycle together.

    The order depends only on the spec and on which points are pending, and whole
    batches are stored at once, so a resumed sweep forms the same batches as an
    uninterrupted one would have (and gets the same numbers).

    Args:
      store, batch_size: the :class:`granjax.sweep_store.SweepStore`; points a batch.

    Returns:
      a list of (point indices, scenes).
    """
    pend = store.pending()
    recs = store.records
    scenes = {i: point_scene(store.spec, recs[i]["frequency"], recs[i]["velocity"], recs[i].get("seed"))
              for i in pend}
    order = sorted(pend, key=lambda i: (scenes[i].steps_per_cycle, i))
    groups = [order[k:k + batch_size] for k in range(0, len(order), batch_size)]
    return [(g, [scenes[i] for i in g]) for g in groups]


def task_devices(devices):
    import jax

    return list(devices) if devices is not None else jax.local_devices()[:1]


def fast_task(payload: FastBatch, emit) -> TaskDone:
    """A batch of fast-cooling points (a worker's task). Single-device unless the caller gave
    ``devices``; no neighbour capacity is taken from another task.

    Args:
        payload: the batch.
        emit: unused (a batch is stored whole, when it is done).

    Returns:
        The capacity the batch ended with and one ``(record index, record fields)`` per point.
    """
    spec = payload.spec
    scenes = [point_scene(spec, p.frequency, p.velocity, p.seed) for p in payload.points]
    br = run_scenes(scenes, cycles=spec.discard + spec.average, record=Record(snapshots=True),
                    devices=task_devices(payload.devices), progress=False)
    points = tuple((p.index, _outcome(spec, res, fail, br))
                   for p, res, fail in zip(payload.points, br.results, br.failures))
    return TaskDone(br.capacity, points)


def chain_task(payload: ChainRun, emit) -> TaskDone:
    """One slow-cooling chain from its ``rung`` on (a worker's task).

    Args:
        payload: the chain.
        emit: called with a :class:`RungStored` as each rung ends.

    Returns:
        An empty :class:`TaskDone` (every rung was emitted).
    """
    spec = payload.spec
    chain = Chain(payload.frequency, payload.velocities, rung=payload.rung, state=payload.state)

    def on_batch(items, br):
        for item in items:
            res = item.result
            emit(RungStored(payload.indices[item.rung], _outcome(spec, res, item.failure, br), item.fresh, item.rung,
                            None if res is None else HostState.of(res.state), br.capacity))

    run_chains([chain], lambda f, v: point_scene(spec, f, v, payload.seed), cycles=spec.discard + spec.average,
               batch_size=1, on_batch=on_batch, scene_kwargs=spec.scene_options(),
               progress=False, devices=task_devices(payload.devices))
    return TaskDone()


def point_cost(spec: SweepSpec, scene) -> float:
    """The cost model of the schedule and the progress bar: steps per cycle x cycles x grains.

    Args:
      spec, scene: the sweep's spec (its cycles) and the point's scene.

    Returns:
      the cost, in particle-steps.
    """
    return scene.steps_per_cycle * (spec.discard + spec.average) * scene.n_grains


def fast_tasks(store: SweepStore, batch_size: int, devices=None) -> list:
    """The pending fast-cooling batches as tasks; cost: :func:`point_cost` summed over the batch.

    Args:
      store, batch_size: the sweep's store; points a batch.
      devices: the devices a batch is sharded over (None: the default).

    Returns:
      a list of :class:`granjax.schedule.Task`.
    """
    from .schedule import Task

    spec = store.spec
    tasks = []
    for indices, scenes in batches_fast(store, batch_size):
        points = tuple(PointTask(i, store.records[i]["frequency"], store.records[i]["velocity"],
                                 store.records[i].get("seed")) for i in indices)
        costs = tuple(point_cost(spec, s) for s in scenes)
        tasks.append(Task(("fast", indices[0]), fast_task, FastBatch(spec, points, costs, devices), sum(costs)))
    return tasks


def chain_tasks(store: SweepStore, devices=None, only=None) -> list:
    """The pending slow-cooling chains as tasks, each resumed at its first pending rung from
    the stored end state of the rung before (which must have ended ok); cost: the pending
    rungs' :func:`point_cost`.

    Args:
      store: the sweep's store.
      devices: the devices a batch is sharded over (None: the default).
      only: the chain index to make (a rebuild); None: every chain.

    Returns:
      a list of :class:`granjax.schedule.Task`.
    """
    from .schedule import Task

    spec = store.spec
    by_chain = {}
    for i, rec in enumerate(store.records):
        by_chain.setdefault(rec["chain"], []).append(i)
    tasks = []
    for name, idx in by_chain.items():
        if only is not None and name != only:
            continue
        idx.sort(key=lambda i: store.records[i]["rung"])
        recs = [store.records[i] for i in idx]
        pending = [r["rung"] for r in recs if r["status"] == "pending"]
        if not pending:
            continue
        rung = min(pending)
        state = None
        if rung > 0 and recs[rung - 1]["status"] == "ok" and name in store.chain_states:
            state = store.chain_states[name].state
        seed = recs[0].get("seed", spec.seed)
        # every scene of the ladder is built (and so checked) before any compute: a point the
        # scene rules refuse (e.g. float32 at a slow drive) stops the sweep here, not midway
        costs = tuple(point_cost(spec, point_scene(spec, recs[k]["frequency"], recs[k]["velocity"], seed))
                      for k in range(rung, len(recs)))
        payload = ChainRun(spec, name, tuple(idx), recs[0]["frequency"], tuple(r["velocity"] for r in recs), rung,
                           state, seed, costs, devices)
        tasks.append(Task(("slow", name), chain_task, payload, sum(costs)))
    return tasks


def run_sweep(store: SweepStore, *, batch_size: int = 1, progress: bool = True, devices=None,
              on_batch=None, workers: int = 1, dask: Optional[str] = None) -> SweepStore:
    """Run every pending point of ``store`` as tasks (:mod:`granjax.schedule`): fast-cooling
    batches of ``batch_size`` points, one task per slow-cooling chain (per seed), longest
    first. This process is the one writer: a finished point is stored (the store flushed) as
    soon as it is back. ``store.schedule`` then holds the counts of done, resubmitted and lost
    tasks.

    Args:
      store: the sweep's :class:`granjax.sweep_store.SweepStore`, open for writing.
      batch_size, progress: points a fast-cooling batch; whether to show a progress bar.
      devices: the devices a batch is sharded over (with ``workers`` 1).
      on_batch: ``on_batch(store)`` after every task.
      workers: processes (1: in this process, ``devices`` sharding its batches).
      dask: a Dask scheduler address or ``local:N``.

    Returns:
      the store.
    """
    return run_sweeps([store], batch_size=batch_size, progress=progress, devices=devices, on_batch=on_batch,
                      workers=workers, dask=dask)[0]


def run_sweeps(stores: Sequence[SweepStore], *, batch_size: int = 1, progress: bool = True, devices=None,
               on_batch=None, workers: int = 1, dask: Optional[str] = None) -> list:
    """:func:`run_sweep` over several stores at once (a figure's two protocols): their tasks
    in one longest-first order on the same workers, so that the points of one keep a core busy
    while a long chain of another runs; each point goes to its own store. A point's numbers are
    those of its store's sweep alone (a task depends on its payload only).

    Args:
      stores: the sweeps' stores, open for writing.
      batch_size, progress, devices, on_batch, workers, dask: as :func:`run_sweep`'s.

    Returns:
      the stores, as a list.
    """
    from .schedule import Handlers, run_tasks

    local = dask is None and workers <= 1
    devs = devices if local else None
    bar = SweepProgress(stores) if progress else None
    tasks, handlers = [], []
    for k, store in enumerate(stores):
        own, h = _plan(store, batch_size, devs, None if bar is None else functools.partial(bar.point, k), on_batch)
        for t in own:
            if bar is not None:
                bar.add(k, t)
            t.key = (k, t.key)
        tasks += own
        handlers.append(h)
    if bar is not None:
        bar.start()

    def inner(task):  # the task as its store's handlers know it
        return dataclasses.replace(task, key=task.key[1])

    def outer(k, task):
        return None if task is None else dataclasses.replace(task, key=(k, task.key))

    combined = Handlers(on_emit=lambda t, m: handlers[t.key[0]].on_emit(inner(t), m),
                        on_done=lambda t, r: handlers[t.key[0]].on_done(inner(t), r),
                        rebuild=lambda t: outer(t.key[0], handlers[t.key[0]].rebuild(inner(t))),
                        on_lost=lambda t, why: handlers[t.key[0]].on_lost(inner(t), why))
    try:
        counts = run_tasks(tasks, combined, workers=workers, dask=dask)
    finally:
        if bar is not None:
            bar.close()
    for store in stores:
        store.schedule = counts
    return list(stores)


def task_points(task) -> list:
    """The store indices of the points a task will store (a chain: its pending rungs), in the
    order of the payload's ``costs``."""
    return task.payload.stored_points()


class SweepProgress:
    """The progress bar of a sweep: the bar and its ETA follow the share of the pending work done,
    weighed by the tasks' cost model (a 2.5 Hz point runs 32 times the steps of an 80 Hz one,
    and the longest-first order runs the dear points first, so a count of points would promise
    too early an end); the points done and failed, over every store, are counted beside it."""

    def __init__(self, stores):
        self.stores = list(stores)
        self.share = {}  # (store, index) -> that point's cost (steps per cycle x cycles x grains)

    def add(self, k, task):
        for i, cost in zip(task_points(task), task.payload.costs):
            self.share[(k, i)] = cost

    def start(self, file=None):
        from tqdm.auto import tqdm

        self.points = sum(len(st.records) for st in self.stores)
        self.bar = tqdm(total=sum(self.share.values()) or 1.0, desc="sweep", smoothing=0.1, file=file,
                        postfix=self.text(),
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")

    def point(self, k, i):
        self.bar.set_postfix_str(self.text(), refresh=False)
        self.bar.update(self.share.pop((k, i), 0.0))

    def text(self):
        done = sum(len(st.records) - len(st.pending()) for st in self.stores)
        failed = sum(st.counts()["failed"] for st in self.stores)
        return f"{done}/{self.points} points, {failed} failed"

    def close(self):
        if hasattr(self, "bar"):
            self.bar.close()


def _plan(store: SweepStore, batch_size, devs, on_point, on_batch):
    """The tasks of one store's pending points and the handlers that store their results;
    ``on_point(index)`` after each stored point (the progress bar)."""
    from .schedule import Handlers

    spec = store.spec
    tasks = fast_tasks(store, batch_size, devs) if spec.protocol == "fast" else chain_tasks(store, devs)

    def store_point(i, rec, capacity):
        store.records[i].update(rec)
        if capacity is not None and capacity not in store.capacities:
            store.capacities.append(capacity)
        if on_point is not None:
            on_point(i)

    def on_emit(task, rung: RungStored):  # a chain's rung
        if rung.fresh:
            store.records[rung.index]["chain_start"] = 1
        if rung.state is not None:
            store.chain_states[task.payload.chain] = ChainEnd(rung.rung, rung.state)
        store_point(rung.index, rung.record, rung.capacity)
        store.flush()

    def on_done(task, result: TaskDone):
        for i, rec in result.points:
            store_point(i, rec, result.capacity)
        store.flush()
        if on_batch is not None:
            on_batch(store)

    def rebuild(task):
        if spec.protocol == "fast":
            return task  # nothing of a batch is stored before all of it is
        again = chain_tasks(store, devs, only=task.payload.chain)
        return again[0] if again else None

    def on_lost(task, reason):
        for i in task_points(task):
            if store.records[i]["status"] == "pending":
                store_point(i, {"status": "failed", "message": f"not run: {reason}"}, None)
        store.flush()

    return tasks, Handlers(on_emit, on_done, rebuild, on_lost)
