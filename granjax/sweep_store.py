"""A sweep's store (:class:`SweepStore`, schema ``granjax.sweep/1``): one record per point and
seed, each slow-cooling chain's end state (:class:`ChainEnd`) and the neighbour capacities its
tasks ended with, rewritten whole and renamed after every finished task; read back with
:func:`read_store`, as numpy columns with :func:`columns` (a seed ensemble's mean and error)."""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from .constants import STATUS
from .constants import SWEEP_SCHEMA as SCHEMA
from .files import FileError, StoreLock, check_output, check_target, clean_partials
from .io import read_sweep, write_sweep
from .protocols import HostState
from .sweep_spec import SweepSpec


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
    ``damping_stderr`` is the standard error of that mean b (NaN below two seeds; likewise
    ``loss_factor_stderr`` and ``mass_ratio_stderr``, :data:`STDERR_FIELDS`). Text
    columns and the chain indices are the first seed's. Values a point does not have (a failed
    point's observables and field) are NaN.

    Args:
      store: the :class:`SweepStore`.
      per_seed: one row per record instead.

    Returns:
      {column name: numpy array}.
    """
    records = store.records if per_seed else mean_over_seeds(store.records)
    return record_columns(records)


# The observables whose seed-ensemble mean comes with its standard error (``NAME_stderr``).
STDERR_FIELDS = ("damping", "loss_factor", "mass_ratio")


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
        row["n_seeds"] = len(ok)
        for k in STDERR_FIELDS:
            x = np.asarray([float(r.get(k, np.nan)) for r in ok])
            row[f"{k}_stderr"] = float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else np.nan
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
