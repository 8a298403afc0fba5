"""Sweeps over the (A, omega) plane on the batch engine, with a resumable HDF5 store.

A sweep is a :class:`SweepSpec` (the points, the protocol and everything that
decides the numbers). Fast cooling batches every point: points are sorted by
steps per cycle (similar drives together: a batch runs in lockstep by cycles)
and cut into batches of ``batch_size``. Slow cooling batches across
frequencies: one chain per frequency, run down the velocities in step, each
point starting from the end of the previous one in its chain (after a failed
point the chain starts afresh from the fluidized start, marked ``chain_start``).

The store (:class:`SweepStore`, schema ``granjax.sweep/1``) holds one record
per point (its parameters, the observables of :func:`granjax.protocols.point_summary`,
a status and a message) and, for slow cooling, each chain's last end state.
It is rewritten whole under a temporary name and renamed after every batch,
so a killed sweep leaves either the previous or the new store, never a torn
one; ``resume`` skips points already done. The store also keeps the neighbour
capacities its batches ended with: a short batch (a point at 20 Hz or faster)
takes one of those when it is at most a ladder rung larger than it needs, so
such a sweep compiles its chunk a few times, not at nearly every point (a
compile costs about as much as a whole point at 40-80 Hz on a CPU), and a
resumed sweep allocates exactly as the uninterrupted one would have. A store written for another
spec is refused.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Optional, Sequence

import numpy as np

from .engine import run_scenes
from .io import STATUS, FileError, StoreLock, check_output, check_target, clean_partials, read_sweep, write_sweep
from .io import SWEEP_FIELDS as FIELDS  # noqa: F401  (the observables a point record holds)
from .io import SWEEP_SCHEMA as SCHEMA
from .protocols import Chain, HostState, point_summary, run_chains
from .scene import GRAVITY, PAPER_BOX, SceneError


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that decides a sweep's numbers (a store remembers it and refuses another)."""

    frequencies: tuple  # Hz, one per point (fast) or the chain frequencies (slow)
    velocities: tuple  # A omega, cm/s, one per point (fast) or the common velocity ladder (slow)
    protocol: str = "fast"
    discard: int = 30
    average: int = 30
    seed: int = 0
    n_grains: int = 500
    dtype: str = "float32"
    field_cells: int = 20
    variant: str = "literal"  # a reading of the paper, granjax.build.VARIANTS
    # the time stepping (granjax.build.make_scene): the defaults are the library's; README,
    # "Speed against accuracy", names gear at 20 steps a contact as the fast setting for b
    integrator: str = "verlet"
    steps_per_contact: float = 50.0

    def __post_init__(self):
        k = self.steps_per_contact
        if isinstance(k, (int, np.integer)) and not isinstance(k, bool):  # 20 and 20.0: one spec
            object.__setattr__(self, "steps_per_contact", float(k))

    def points(self):
        """(frequency, velocity, chain index, rung) per point, in store order."""
        if self.protocol == "fast":
            return [(f, v, -1, -1) for f, v in zip(self.frequencies, self.velocities)]
        ladder = sorted(self.velocities, reverse=True)
        return [(f, v, c, k) for c, f in enumerate(self.frequencies) for k, v in enumerate(ladder)]

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        # the time-stepping fields are left out at their defaults: stores written before they
        # existed (all at the defaults) then compare equal and can be resumed
        for k in _STEPPING_DEFAULTS:
            if d[k] == _STEPPING_DEFAULTS[k]:
                del d[k]
        return json.dumps(d, sort_keys=True)

    def scene_options(self) -> dict:
        """The keyword arguments of :func:`granjax.build.paper_scene` this spec sets."""
        kw = {} if self.variant == "literal" else {"variant": self.variant}
        kw.update(integrator=self.integrator, steps_per_contact=float(self.steps_per_contact))
        return kw


_STEPPING_DEFAULTS = {f.name: f.default for f in dataclasses.fields(SweepSpec)
                      if f.name in ("integrator", "steps_per_contact")}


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
    return SweepSpec(tuple(p[0] for p in pts), tuple(p[1] for p in pts), **kw)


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
    from .build import VARIANTS

    if spec.variant not in VARIANTS:
        raise SceneError(f"variant must be one of {', '.join(VARIANTS)}, got {spec.variant!r}")
    from .build import INTEGRATORS

    if spec.integrator not in INTEGRATORS:
        raise SceneError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {spec.integrator!r}")
    k = spec.steps_per_contact
    if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 0):
        raise SceneError(f"steps per contact must be a positive number, got {k!r}")


class SweepStore:
    """The points of a sweep and their results, in memory and in one HDF5 file.

    A store opened for writing (:meth:`open`) holds the file's writer lock
    (:class:`granjax.io.StoreLock`) until :meth:`close` (or until it is garbage collected,
    or the process ends): a second writer of the same file is refused with the holder's
    pid and host. Use it as a context manager to release the lock at the end of a block.
    """

    def __init__(self, path, spec: SweepSpec, records: list, chain_states: dict, capacities=()):
        self.path = os.fspath(path)
        self.spec = spec
        self.records = records  # one dict per point
        self.chain_states = chain_states  # chain index -> dict(position, velocity, spin, rung)
        # the neighbour capacities the batches so far ended with (granjax.neighbors.Capacity),
        # which short batches may take (run_sweep); stored with the points, so a resumed sweep
        # allocates as the uninterrupted one did (the same numbers)
        self.capacities = list(capacities)
        self.resumed = False  # open(): True when the points came from an existing store
        self._lock = None

    @classmethod
    def open(cls, path, spec: SweepSpec, *, resume: bool, overwrite: bool = False):
        """A fresh store, or (``resume``) the one at ``path`` if it was written for ``spec``.

        Checked before any compute (:func:`granjax.io.check_target`): the folder takes a file,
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
                        protocol=spec.protocol, status="pending", message="")
                   for f, v, c, k in spec.points()]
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
                    chain_states=self.chain_states, capacities=self.capacities,
                    field_cells=self.spec.field_cells)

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
    (:func:`granjax.io.read_sweep`: one-line :class:`granjax.io.FileError` if damaged)."""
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
    return SweepStore(path, spec, records, d["chains"], capacities)


def columns(store: SweepStore) -> dict:
    """The store's points as numpy columns (what :mod:`granjax.plot` draws).

    Values a point does not have (a failed point's observables and field) are NaN.
    """
    keys = list(dict.fromkeys(k for r in store.records for k in r))
    out = {}
    for k in keys:
        values = [r.get(k) for r in store.records]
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


def point_scene(spec: SweepSpec, frequency, velocity):
    from .build import paper_scene

    return paper_scene(frequency=frequency, velocity=velocity, seed=spec.seed, n_grains=spec.n_grains,
                       dtype=spec.dtype, **spec.scene_options())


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


def batches_fast(store: SweepStore, batch_size: int):
    """Pending points as (indices, scenes) batches, similar steps per cycle together.

    The order depends only on the spec and on which points are pending, and whole
    batches are stored at once, so a resumed sweep forms the same batches as an
    uninterrupted one would have (and gets the same numbers).
    """
    pend = store.pending()
    scenes = {i: point_scene(store.spec, store.records[i]["frequency"], store.records[i]["velocity"]) for i in pend}
    order = sorted(pend, key=lambda i: (scenes[i].steps_per_cycle, i))
    groups = [order[k:k + batch_size] for k in range(0, len(order), batch_size)]
    return [(g, [scenes[i] for i in g]) for g in groups]


# A batch shorter than this many steps may take a capacity already compiled, up to a rung
# larger than it needs (granjax.neighbors.reusable): a compile costs seconds, a rung up
# 12-30 % more per step, and these balance near 3e5 steps for the paper scene on a CPU core
# (20 Hz and faster drives reuse, 10 Hz and slower allocate what they need; the figures are
# in docs/benchmarks-log.md).
REUSE_STEPS = 300_000


def _known(store: SweepStore, scenes):
    steps = (store.spec.discard + store.spec.average) * max(s.steps_per_cycle for s in scenes)
    return tuple(store.capacities) if steps < REUSE_STEPS else ()


def run_sweep(store: SweepStore, *, batch_size: int = 16, progress: bool = True, devices=None,
              on_batch=None) -> SweepStore:
    """Run every pending point of ``store``, flushing it after each batch."""
    spec = store.spec
    cycles = spec.discard + spec.average
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(store.records), initial=len(store.records) - len(store.pending()),
                   unit="point", desc="sweep")

    def finish(indices, br):
        _finish(store, indices, br, bar)
        store.flush()
        if on_batch is not None:
            on_batch(store)

    try:
        if spec.protocol == "fast":
            for indices, scenes in batches_fast(store, batch_size):
                br = run_scenes(scenes, cycles=cycles, snapshot_every_chunk=True, devices=devices,
                                progress=progress, desc=f"batch of {len(indices)}",
                                known_capacities=_known(store, scenes))
                finish(indices, br)
        else:
            _run_slow(store, batch_size, progress, devices, finish)
    finally:
        if bar is not None:
            bar.close()
    return store


def _finish(store: SweepStore, indices, br, bar):
    """Fill the records of one finished batch."""
    spec = store.spec
    if br.capacity is not None and br.capacity not in store.capacities:
        store.capacities.append(br.capacity)
    for i, res, fail in zip(indices, br.results, br.failures):
        rec = store.records[i]
        if fail is not None:
            _failed(rec, fail)
            # what the point cost, as for the ok ones: the batch's wall time, and the
            # steps it ran before it stopped
            rec["wall_seconds"], rec["steps"] = float(br.wall_seconds), float(fail.step)
        else:
            summary = point_summary(res, discard=spec.discard, average=spec.average, field_cells=spec.field_cells)
            _fill(rec, summary, res, spec)
    if bar is not None:
        bar.update(len(indices))
        sim = sum(float(r.time[-1]) for r in br.results if r is not None)
        bar.set_postfix_str(f"{store.counts()['failed']} failed, last batch {sim:.3g} s simulated "
                            f"in {br.wall_seconds:.0f} s")


def _run_slow(store, batch_size, progress, devices, finish):
    """The slow protocol's chains (one per frequency) through :func:`granjax.protocols.run_chains`,
    each resumed at its first pending rung from the stored end state of the rung before."""
    spec = store.spec
    # every scene of the ladder is built (and so checked) before any compute: a point the
    # scene rules refuse (e.g. float32 at a slow drive) stops the sweep here, not midway
    for i in store.pending():
        point_scene(spec, store.records[i]["frequency"], store.records[i]["velocity"])
    by_chain = {}
    for i, rec in enumerate(store.records):
        by_chain.setdefault(rec["chain"], []).append(i)
    names, chains = [], []
    for name, idx in by_chain.items():
        idx.sort(key=lambda i: store.records[i]["rung"])
        pending = [store.records[i]["rung"] for i in idx if store.records[i]["status"] == "pending"]
        if not pending:
            continue
        rung = min(pending)
        state = None
        if rung > 0 and store.records[idx[rung - 1]]["status"] == "ok" and name in store.chain_states:
            st = store.chain_states[name]
            state = HostState(st["position"], st["velocity"], st["spin"])
        names.append(name)
        chains.append(Chain(store.records[idx[0]]["frequency"], [store.records[i]["velocity"] for i in idx],
                            rung=rung, state=state))
        by_chain[name] = idx

    def on_batch(items, br):
        indices = []
        for k, rung, _, res, _, fresh in items:
            i = by_chain[names[k]][rung]
            if fresh:
                store.records[i]["chain_start"] = 1
            if res is not None:
                st = HostState.of(res.state)
                store.chain_states[names[k]] = dict(position=st.position, velocity=st.velocity, spin=st.spin,
                                                    rung=rung)
            indices.append(i)
        finish(indices, br)

    run_chains(chains, lambda f, v: point_scene(spec, f, v), cycles=spec.discard + spec.average, batch_size=batch_size,
               on_batch=on_batch, known=lambda scenes: _known(store, scenes), scene_kwargs=spec.scene_options(),
               progress=progress, devices=devices)
