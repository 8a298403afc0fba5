"""Sweeps over the (A, omega) plane on the batch engine, with a resumable HDF5 store.

A sweep is a :class:`SweepSpec` (the points, the protocol, the seeds and everything that
decides the numbers). Its pending points become tasks (:mod:`granjax.schedule`), run
longest first in this process, on worker processes (one per core by default from the
command line) or on a Dask cluster. Fast cooling: points are sorted by steps per cycle
(similar drives together: a batch runs in lockstep by cycles) and cut into batches of
``batch_size``, a task each. Slow cooling: one chain per frequency and seed, a task each,
run down the velocities, each point starting from the end of the previous one in its chain
(after a failed point the chain starts afresh from the fluidized start, marked
``chain_start``). A task takes nothing from another (no neighbour capacity compiled for
another point), so a point's numbers depend only on its seed and its batch: the same on
one worker, on two, or on a cluster.

The store (:class:`SweepStore`, schema ``granjax.sweep/1``) holds one record per point and
seed (its parameters, the observables of :func:`granjax.protocols.point_summary`, a status
and a message) and, for slow cooling, each chain's last end state. This process is its
only writer: it is rewritten whole under a temporary name and renamed after every finished
task (and every finished rung of a chain), so a killed sweep leaves either the previous or
the new store, never a torn one; ``resume`` skips points already done. The store also keeps
the neighbour capacities its tasks ended with (for the record). A store written for
another spec is refused.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from typing import Optional, Sequence

import numpy as np

from .constants import DEFAULT_INTEGRATOR, DEFAULT_STEPS_PER_CONTACT, DEFAULT_VARIANT, GRAVITY, PAPER_BOX
from .constants import INTEGRATORS, PAPER_N_GRAINS, STATUS, VARIANT_NAMES
from .constants import SWEEP_FIELDS as FIELDS  # noqa: F401  (the observables a point record holds)
from .constants import SWEEP_SCHEMA as SCHEMA
from .engine import run_scenes
from .files import FileError, StoreLock, check_output, check_target, clean_partials
from .io import read_sweep, write_sweep
from .protocols import Chain, HostState, point_summary, run_chains
from .scene import SceneError


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that decides a sweep's numbers (a store remembers it and refuses another)."""

    frequencies: tuple  # Hz, one per point (fast) or the chain frequencies (slow)
    velocities: tuple  # A omega, cm/s, one per point (fast) or the common velocity ladder (slow)
    protocol: str = "fast"
    discard: int = 30
    average: int = 30
    seed: int = 0
    n_grains: int = PAPER_N_GRAINS
    dtype: str = "float32"
    field_cells: int = 20
    variant: str = DEFAULT_VARIANT  # a reading of the paper, granjax.build.VARIANTS
    # the time stepping (granjax.build.make_scene): the defaults are the library's; README,
    # "Speed against accuracy", names gear at 20 steps a contact as the fast setting for b
    integrator: str = DEFAULT_INTEGRATOR
    steps_per_contact: float = DEFAULT_STEPS_PER_CONTACT
    # a seed ensemble: every point once per seed (empty: the one ``seed``); a store keeps a
    # record per point and seed, granjax.sweep.columns gives their mean and standard error
    seeds: tuple = ()
    # the square box's side L in cm (the paper's 100); the wall disks keep their spacing, so
    # their number grows with L; n_grains is the caller's (the same fill: n_grains ~ L^2)
    box_side: float = PAPER_BOX

    def __post_init__(self):
        for name in ("steps_per_contact", "box_side"):  # 20 and 20.0: one spec
            k = getattr(self, name)
            if isinstance(k, (int, np.integer)) and not isinstance(k, bool):
                object.__setattr__(self, name, float(k))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))

    def seed_list(self) -> tuple:
        """The seeds every point runs with (``seeds``, else the one ``seed``)."""
        return self.seeds or (int(self.seed),)

    def members(self):
        """(frequency, velocity, chain, rung, seed) per record, in store order: every point of
        the first seed, then of the next; a slow chain per frequency and seed."""
        base = self.points()
        n_chains = len(self.frequencies) if self.protocol == "slow" else 0
        return [(f, v, c + j * n_chains if c >= 0 else -1, k, s)
                for j, s in enumerate(self.seed_list()) for f, v, c, k in base]

    def points(self):
        """(frequency, velocity, chain index, rung) per point, in store order."""
        if self.protocol == "fast":
            return [(f, v, -1, -1) for f, v in zip(self.frequencies, self.velocities)]
        ladder = sorted(self.velocities, reverse=True)
        return [(f, v, c, k) for c, f in enumerate(self.frequencies) for k, v in enumerate(ladder)]

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        # the fields added later are left out at their defaults: stores written before they
        # existed (all at the defaults) then compare equal and can be resumed
        for k in _LATER_DEFAULTS:
            if d[k] == _LATER_DEFAULTS[k]:
                del d[k]
        if not d["seeds"]:  # likewise the stores written before seed ensembles
            del d["seeds"]
        return json.dumps(d, sort_keys=True)

    def scene_options(self) -> dict:
        """The keyword arguments of :func:`granjax.build.paper_scene` this spec sets."""
        kw = {} if self.variant == DEFAULT_VARIANT else {"variant": self.variant}
        kw.update(integrator=self.integrator, steps_per_contact=float(self.steps_per_contact))
        if self.box_side != _LATER_DEFAULTS["box_side"]:
            kw["box_side"] = float(self.box_side)
        return kw


_LATER_DEFAULTS = {f.name: f.default for f in dataclasses.fields(SweepSpec)
                   if f.name in ("integrator", "steps_per_contact", "box_side")}


def grid_spec(frequencies: Sequence[float], velocities: Sequence[float], **kw) -> SweepSpec:
    """Every frequency with every velocity (fast) or a ladder per frequency (slow)."""
    frequencies = [float(f) for f in frequencies]
    velocities = [float(v) for v in velocities]
    protocol = kw.get("protocol", "fast")
    if protocol == "fast":
        pts = [(f, v) for f in frequencies for v in velocities]
        return SweepSpec(tuple(p[0] for p in pts), tuple(p[1] for p in pts), **kw)
    return SweepSpec(tuple(frequencies), tuple(velocities), **kw)


def scaled_grid(amplitudes: Sequence[float], frequencies: Sequence[float], *, box_side=PAPER_BOX,
                g=GRAVITY, max_velocity: Optional[float] = None, **kw) -> SweepSpec:
    """A grid in the paper's scaled units: A / L and omega / sqrt(g / L) (note [10]).

    ``max_velocity`` (cm/s) drops the grid points with A omega above it (the paper's
    drives reach 2000 cm/s; a rectangular grid in A/L and omega reaches far beyond).
    """
    pts = []
    for w in frequencies:
        omega = float(w) * math.sqrt(g / box_side)
        for a in amplitudes:
            v = float(a) * box_side * omega
            if max_velocity is None or v <= max_velocity * (1 + 1e-9):
                pts.append((omega / (2 * math.pi), v))
    if not pts:
        raise SceneError(f"no grid point has A omega <= {max_velocity} cm/s")
    if kw.get("protocol", "fast") != "fast":
        raise SceneError("a scaled grid is a fast-cooling sweep (slow cooling needs a velocity ladder)")
    return SweepSpec(tuple(p[0] for p in pts), tuple(p[1] for p in pts), box_side=float(box_side), **kw)


def check_spec(spec: SweepSpec):
    if spec.protocol not in ("fast", "slow"):
        raise SceneError(f"protocol must be fast or slow, got {spec.protocol!r}")
    if not spec.frequencies or not spec.velocities:
        raise SceneError("a sweep needs at least one frequency and one velocity")
    if any(not (f > 0 and math.isfinite(f)) for f in spec.frequencies):
        raise SceneError("frequencies must be positive numbers (Hz)")
    if any(not (v > 0 and math.isfinite(v)) for v in spec.velocities):
        raise SceneError("velocities must be positive numbers (cm/s)")
    if spec.discard < 0 or spec.average < 1:
        raise SceneError("need --discard >= 0 and --average >= 1 whole cycles")
    if spec.n_grains < 1:
        raise SceneError("need at least one grain")
    if any(not 0 <= s < 2**32 for s in spec.seeds) or len(set(spec.seeds)) != len(spec.seeds):
        raise SceneError(f"seeds must be distinct whole numbers in 0..{2**32 - 1}, got {list(spec.seeds)}")
    if spec.variant not in VARIANT_NAMES:
        raise SceneError(f"variant must be one of {', '.join(VARIANT_NAMES)}, got {spec.variant!r}")
    if spec.integrator not in INTEGRATORS:
        raise SceneError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {spec.integrator!r}")
    k = spec.steps_per_contact
    if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 0):
        raise SceneError(f"steps per contact must be a positive number, got {k!r}")
    if not (isinstance(spec.box_side, float) and math.isfinite(spec.box_side) and spec.box_side > 0):
        raise SceneError(f"the box side must be a positive number of cm, got {spec.box_side!r}")


@dataclasses.dataclass
class ChainEnd:
    """Where a slow-cooling chain stands: the last rung it stored and that rung's end state,
    from which the chain's next rung (and a resumed sweep) runs on."""

    rung: int
    state: HostState

    def fields(self) -> dict:
        """The store's ``chains/<c>`` group: position, velocity, spin and rung."""
        return dict(position=self.state.position, velocity=self.state.velocity, spin=self.state.spin,
                    rung=self.rung)

    @staticmethod
    def of_fields(group: dict) -> "ChainEnd":
        """A chain's end as the store holds it (:meth:`fields`)."""
        return ChainEnd(int(group["rung"]), HostState(group["position"], group["velocity"], group["spin"]))


class SweepStore:
    """The points of a sweep and their results, in memory and in one HDF5 file.

    A store opened for writing (:meth:`open`) holds the file's writer lock
    (:class:`granjax.files.StoreLock`) until :meth:`close` (or until it is garbage collected,
    or the process ends): a second writer of the same file is refused with the holder's
    pid and host. Use it as a context manager to release the lock at the end of a block.
    """

    def __init__(self, path, spec: SweepSpec, records: list, chain_states: dict, capacities=()):
        self.path = os.fspath(path)
        self.spec = spec
        self.records = records  # one dict per point
        self.chain_states = chain_states  # chain index -> ChainEnd
        # the neighbour capacities the batches so far ended with (granjax.neighbors.Capacity),
        # which short batches may take (run_sweep); stored with the points, so a resumed sweep
        # allocates as the uninterrupted one did (the same numbers)
        self.capacities = list(capacities)
        self.resumed = False  # open(): True when the points came from an existing store
        self.schedule = None  # run_sweep(): counts of the tasks done, resubmitted and lost
        self._lock = None

    @classmethod
    def open(cls, path, spec: SweepSpec, *, resume: bool, overwrite: bool = False):
        """A fresh store, or (``resume``) the one at ``path`` if it was written for ``spec``.

        Checked before any compute (:func:`granjax.files.check_target`): the folder takes a file,
        the name is not a folder; then the writer lock is taken. An existing file is refused
        unless ``resume`` (it must be a sweep store of ``spec``) or ``overwrite`` (it must be
        a sweep store; it is replaced at the first flush). ``resume`` with no file yet starts
        fresh (``store.resumed`` is False): a sweep killed before its first batch left none.
        """
        path = check_target(path)
        lock = StoreLock(path).acquire()
        try:
            store = cls._open_locked(path, spec, resume, overwrite)
        except BaseException:
            lock.release()
            raise
        store._lock = lock
        return store

    @classmethod
    def _open_locked(cls, path, spec, resume, overwrite):
        clean_partials(path)
        if os.path.exists(path) and (resume or not overwrite):
            if not resume:
                raise FileError(f"{path} exists: pass --resume to continue that sweep, or choose another --out",
                                kind="exists", path=path)
            store = read_store(path)
            if store.spec.to_json() != spec.to_json():
                raise FileError(f"{path} holds a sweep with another configuration: {store.spec.to_json()}; "
                                f"resume with the same options or choose another --out", kind="spec", path=path)
            store.resumed = True
            return store
        if os.path.exists(path):
            check_output(path, schema=SCHEMA, overwrite=True)  # only a sweep store is replaced
        records = [dict(frequency=f, velocity=v, amplitude=v / (2 * math.pi * f), chain=c, rung=k, chain_start=0,
                        seed=s, protocol=spec.protocol, status="pending", message="")
                   for f, v, c, k, s in spec.members()]
        return cls(path, spec, records, {})

    def pending(self):
        return [i for i, r in enumerate(self.records) if r["status"] == "pending"]

    def counts(self):
        return {s: sum(r["status"] == s for r in self.records) for s in STATUS}

    def flush(self):
        """Write the whole store under a temporary name and rename it over the old one
        (taking the writer lock first if this store does not hold it yet)."""
        if self._lock is None:
            self._lock = StoreLock(self.path).acquire()
        write_sweep(self.path, spec_json=self.spec.to_json(), records=self.records,
                    chain_states={c: end.fields() for c, end in self.chain_states.items()},
                    capacities=self.capacities,
                    field_cells=self.spec.field_cells, overwrite=True)

    def close(self):
        """Release the writer lock (the store stays readable in memory)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_store(path) -> SweepStore:
    """A store as written (for plots and for resuming), checked on open
    (:func:`granjax.io.read_sweep`: one-line :class:`granjax.files.FileError` if damaged)."""
    from .neighbors import Capacity

    d = read_sweep(path)
    try:
        spec = SweepSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in d["spec"].items()})
    except TypeError as e:
        raise FileError(f"{path} is a damaged sweep store: its spec does not read ({e})", kind="damaged",
                        path=os.fspath(path)) from None
    capacities = [Capacity(*(int(c) for c in row)) for row in d["capacities"]]
    cols = d["columns"]
    n = cols["frequency"].shape[0]
    records = []
    for i in range(n):
        r = {}
        for k, v in cols.items():
            x = v[i]
            r[k] = x.decode() if isinstance(x, bytes) else (x if np.ndim(x) else x.item())
        records.append(r)
    chains = {c: ChainEnd.of_fields(group) for c, group in d["chains"].items()}
    return SweepStore(path, spec, records, chains, capacities)


def columns(store: SweepStore, *, per_seed: bool = False) -> dict:
    """The store's points as numpy columns (what :mod:`granjax.plot` draws and fits).

    One row per point: over a seed ensembles's records, every number is the mean over the
    seeds whose run succeeded (``n_seeds`` of them; the status is ok when one did), and
    ``damping_stderr`` is the standard error of that mean b (NaN below two seeds). Text
    columns and the chain indices are the first seed's. ``per_seed``: one row per record
    instead. Values a point does not have (a failed point's observables and field) are NaN.
    """
    records = store.records if per_seed else mean_over_seeds(store.records)
    return record_columns(records)


def mean_over_seeds(records) -> list:
    """One record per (protocol, frequency, velocity): the mean of the ok seeds' numbers."""
    groups = {}
    one_seed = len({r.get("seed") for r in records}) <= 1
    for i, r in enumerate(records):  # one seed: every record its own point (a grid may repeat one)
        key = i if one_seed else (r.get("protocol"), float(r["frequency"]), float(r["velocity"]), r.get("rung"))
        groups.setdefault(key, []).append(r)
    out = []
    for members in groups.values():
        ok = [r for r in members if r.get("status") == "ok"]
        row = dict(ok[0] if ok else members[0])
        row.update({k: members[0][k] for k in ("chain", "rung", "seed", "chain_start") if k in members[0]})
        for k, v in list(row.items()):
            if k in ("frequency", "velocity", "amplitude", "chain", "rung", "seed", "chain_start"):
                continue
            if isinstance(v, (int, float, np.number, np.ndarray)) and not isinstance(v, bool) and len(ok) > 1:
                row[k] = np.mean([np.asarray(r.get(k, np.nan), np.float64) for r in ok], axis=0)
        b = np.asarray([float(r.get("damping", np.nan)) for r in ok])
        row["n_seeds"] = len(ok)
        row["damping_stderr"] = float(np.std(b, ddof=1) / np.sqrt(b.size)) if b.size > 1 else np.nan
        out.append(row)
    return out


def record_columns(records) -> dict:
    """Records (dicts) as numpy columns, NaN where a record lacks a number."""
    keys = list(dict.fromkeys(k for r in records for k in r))
    out = {}
    for k in keys:
        values = [r.get(k) for r in records]
        shapes = [np.shape(v) for v in values if v is not None and np.ndim(v) > 0]
        if shapes:  # per-point arrays (velocity fields)
            values = [np.asarray(v, np.float64) if v is not None and np.shape(v) == shapes[0]
                      else np.full(shapes[0], np.nan) for v in values]
        elif all(v is None or isinstance(v, (int, float, np.number)) for v in values):
            values = [np.nan if v is None else v for v in values]
        else:
            values = ["" if v is None else v for v in values]
        out[k] = np.asarray(values)
    return out


# --- running -----------------------------------------------------------------------


def point_scene(spec: SweepSpec, frequency, velocity, seed=None):
    from .build import paper_scene

    return paper_scene(frequency=frequency, velocity=velocity, seed=spec.seed if seed is None else int(seed),
                       n_grains=spec.n_grains, dtype=spec.dtype, **spec.scene_options())


def check_scene(spec: SweepSpec, frequency, velocity):
    """Build one point's scene, so that options its rules refuse (a dt above the integrator's
    stability bound, float32 at a drive it cannot resolve) fail with their message before a
    sweep starts. Raises :class:`granjax.SceneError`."""
    point_scene(spec, frequency, velocity)


def _fill(record, summary, result, spec):
    from .observables import velocity_field

    record.update({k: summary.get(k, np.nan) for k in FIELDS})
    record["max_collective_velocity"] = summary.get("max_collective_velocity", np.nan)
    record["gamma"] = summary["gamma"]
    record["scaled_amplitude"] = summary["scaled"]["amplitude"]
    record["scaled_frequency"] = summary["scaled"]["frequency"]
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


def fast_task(payload, emit):
    """A batch of fast-cooling points (a worker's task): returns the capacity the batch ended
    with and one ``(record index, record fields)`` per point. Single-device unless the caller
    gave ``devices``; no neighbour capacity is taken from another task."""
    spec = payload["spec"]
    scenes = [point_scene(spec, f, v, s) for _, f, v, s in payload["points"]]
    br = run_scenes(scenes, cycles=spec.discard + spec.average, snapshot_every_chunk=True,
                    devices=task_devices(payload.get("devices")), progress=False)
    points = [(i, _outcome(spec, res, fail, br)) for (i, *_), res, fail in zip(payload["points"], br.results,
                                                                            br.failures)]
    return {"capacity": br.capacity, "points": points}


def chain_task(payload, emit):
    """One slow-cooling chain from its ``rung`` on (a worker's task): ``emit`` hands over each
    rung as it ends: its record index and fields, whether it started afresh, the end state."""
    spec = payload["spec"]
    seed, indices = payload["seed"], payload["indices"]
    chain = Chain(payload["frequency"], payload["velocities"], rung=payload["rung"], state=payload["state"])

    def on_batch(items, br):
        for _, rung, _, res, fail, fresh in items:
            emit({"index": indices[rung], "record": _outcome(spec, res, fail, br), "fresh": fresh, "rung": rung,
                  "state": None if res is None else HostState.of(res.state), "capacity": br.capacity})

    run_chains([chain], lambda f, v: point_scene(spec, f, v, seed), cycles=spec.discard + spec.average,
               batch_size=1, on_batch=on_batch, scene_kwargs=spec.scene_options(),
               progress=False, devices=task_devices(payload.get("devices")))
    return {}


def point_cost(spec: SweepSpec, scene) -> float:
    """The cost model of the schedule and the progress bar: steps per cycle x cycles x grains."""
    return scene.steps_per_cycle * (spec.discard + spec.average) * spec.n_grains


def fast_tasks(store: SweepStore, batch_size: int, devices=None) -> list:
    """The pending fast-cooling batches as tasks; cost: :func:`point_cost` summed over the batch."""
    from .schedule import Task

    spec = store.spec
    tasks = []
    for indices, scenes in batches_fast(store, batch_size):
        points = [(i, store.records[i]["frequency"], store.records[i]["velocity"], store.records[i].get("seed"))
                  for i in indices]
        costs = [point_cost(spec, s) for s in scenes]
        tasks.append(Task(("fast", indices[0]), fast_task, dict(spec=spec, points=points, devices=devices, costs=costs),
                          sum(costs)))
    return tasks


def chain_tasks(store: SweepStore, devices=None, only=None) -> list:
    """The pending slow-cooling chains as tasks, each resumed at its first pending rung from
    the stored end state of the rung before (which must have ended ok); cost: the pending
    rungs' :func:`point_cost`. ``only``: the chain index to make (a rebuild)."""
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
        costs = [point_cost(spec, point_scene(spec, recs[k]["frequency"], recs[k]["velocity"], seed))
                 for k in range(rung, len(recs))]
        payload = dict(spec=spec, chain=name, indices=idx, frequency=recs[0]["frequency"],
                       velocities=[r["velocity"] for r in recs], rung=rung, state=state, seed=seed, devices=devices,
                       costs=costs)
        tasks.append(Task(("slow", name), chain_task, payload, sum(costs)))
    return tasks


def run_sweep(store: SweepStore, *, batch_size: int = 1, progress: bool = True, devices=None,
              on_batch=None, workers: int = 1, dask: Optional[str] = None) -> SweepStore:
    """Run every pending point of ``store`` as tasks (:mod:`granjax.schedule`): fast-cooling
    batches of ``batch_size`` points, one task per slow-cooling chain (per seed), longest
    first. ``workers``: processes (1: in this process, ``devices`` sharding its batches);
    ``dask``: a Dask scheduler address or ``local:N``. This process is the one writer: a
    finished point is stored (the store flushed) as soon as it is back; ``on_batch(store)``
    after every task. ``store.schedule`` then holds the counts of done, resubmitted and lost
    tasks."""
    return run_sweeps([store], batch_size=batch_size, progress=progress, devices=devices, on_batch=on_batch,
                      workers=workers, dask=dask)[0]


def run_sweeps(stores: Sequence[SweepStore], *, batch_size: int = 1, progress: bool = True, devices=None,
               on_batch=None, workers: int = 1, dask: Optional[str] = None) -> list:
    """:func:`run_sweep` over several stores at once (a figure's two protocols): their tasks
    in one longest-first order on the same workers, so that the points of one keep a core busy
    while a long chain of another runs; each point goes to its own store. A point's numbers are
    those of its store's sweep alone (a task depends on its payload only)."""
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
    if "points" in task.payload:
        return [p[0] for p in task.payload["points"]]
    return list(task.payload["indices"][task.payload["rung"]:])


class SweepProgress:
    """The progress bar of a sweep: the bar and its ETA follow the share of the pending work done,
    weighed by the tasks' cost model (a 2.5 Hz point runs 32 times the steps of an 80 Hz one,
    and the longest-first order runs the dear points first, so a count of points would promise
    too early an end); the points done and failed, over every store, are counted beside it."""

    def __init__(self, stores):
        self.stores = list(stores)
        self.share = {}  # (store, index) -> that point's cost (steps per cycle x cycles x grains)

    def add(self, k, task):
        for i, cost in zip(task_points(task), task.payload["costs"]):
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

    def on_emit(task, m):  # a chain's rung
        i = m["index"]
        if m["fresh"]:
            store.records[i]["chain_start"] = 1
        if m["state"] is not None:
            store.chain_states[task.payload["chain"]] = ChainEnd(m["rung"], m["state"])
        store_point(i, m["record"], m["capacity"])
        store.flush()

    def on_done(task, result):
        for i, rec in result.get("points", ()):
            store_point(i, rec, result["capacity"])
        store.flush()
        if on_batch is not None:
            on_batch(store)

    def rebuild(task):
        if spec.protocol == "fast":
            return task  # nothing of a batch is stored before all of it is
        again = chain_tasks(store, devs, only=task.payload["chain"])
        return again[0] if again else None

    def on_lost(task, reason):
        for i in task_points(task):
            if store.records[i]["status"] == "pending":
                store_point(i, {"status": "failed", "message": f"not run: {reason}"}, None)
        store.flush()

    return tasks, Handlers(on_emit, on_done, rebuild, on_lost)
