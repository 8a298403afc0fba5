"""The HDF5 schemas granjax writes and reads (h5py), each through :mod:`granjax.files`' atomic
writer, output policy and checked open.

Schemas (docs/output-safety.md says what each holds and what is checked on reading):

- ``granjax.run/1``: one simulation (:func:`write_run`, :func:`read_run`);
- ``granjax.sweep/1``: a sweep store, one record per point (:func:`write_sweep`, :func:`read_sweep`);
- ``granjax.experiment/1``: the points of a figure script (:func:`write_experiment`);
- ``granjax.design/1``: a damper design's path, resumable (:func:`write_design`, :func:`read_design`).

The writers store what they are given. A reader upgrades what a file of an earlier granjax
lacks in one function per schema (:func:`_upgrade_sweep`).
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os

import h5py
import numpy as np

from .constants import DAMPER_FIELDS, DESIGN_SCHEMA, EXPERIMENT_SCHEMA, MAX_DAMPING, RUN_SCHEMA, STATUS, SWEEP_FIELDS
from .constants import SWEEP_SCHEMA
from .constants import SCHEMA_NAMES, __version__  # noqa: F401  (re-exported for the command line)
from .files import FileError, StoreLock, WriteError, atomic_h5, check_output, file_schema, open_checked  # noqa: F401
from .walls import container_position, container_velocity, scene_walls

SCHEMA = RUN_SCHEMA
# One row of a design's path per iteration (granjax.optimise.optimise).
DESIGN_PATH_KEYS = ("u", "theta", "objective", "objective_stderr", "damping", "damping_stderr", "gradient",
                    "gradient_stderr", "u_next")
# The loop's state after each iteration (granjax.optimise): why each parameter was held (a
# code per parameter), its step size and the sign of its last significant gradient (for the
# resume), and whether the stopping test held (a code). Written where every row has them; a
# store of the fixed-count Adam loop lacks them and is read without them.
DESIGN_LOOP_KEYS = ("hold", "step_size", "sign", "stop")

PARAM_SCALARS = ("modulus", "gamma_n", "gamma_s", "mu", "g", "amplitude", "frequency", "omega",
                 "box_side", "box_height", "wall_radius", "dt")

# The sweep store: a record per point; the observables SWEEP_FIELDS per point (NaN where a point has none).
_SWEEP_FLOATS = ("frequency", "velocity", "amplitude", "gamma", "scaled_amplitude", "scaled_frequency",
                 "error_step", "error_time") + SWEEP_FIELDS
_SWEEP_INTS = ("chain", "rung", "chain_start")
_SWEEP_TEXT = ("status", "message", "protocol")
_FIELD_KEYS = ("field_vx", "field_vy", "field_occupancy")
# Each ok point's end state (container frame, float as run; NaN for points not run or failed):
# (P, N, 2), (P, N, 2), (P, N), (P,); a store may have none (see _upgrade_sweep).
FINAL_KEYS = ("final_position", "final_velocity", "final_spin", "final_time")

# --- the run file ---------------------------------------------------------------------------


def _seed_attr(seed):
    if seed is None:
        return -1
    seed = int(seed)
    return seed if -2**63 <= seed < 2**63 else str(seed)  # HDF5 integers are 64-bit


def scene_attrs(scene) -> dict:
    p = scene.params
    attrs = {
        "schema": RUN_SCHEMA,
        "granjax_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "units": "CGS (cm, g, s, dyn, erg)",
        "config": json.dumps(dataclasses.asdict(scene.config)),
        "steps_per_cycle": int(scene.steps_per_cycle),
        "seed": _seed_attr(scene.seed),
        "n_grains": int(scene.n_grains),
        "frequency": float(scene.frequency),
    }
    for name in PARAM_SCALARS:
        attrs[name] = float(getattr(p, name))
    attrs["amplitude"] = float(scene.amplitude)  # as asked, not rounded to the run's dtype
    return attrs


def _write_h5(path, schema, overwrite, write) -> None:
    """The output policy (:func:`check_output`: an existing file only with ``overwrite`` and
    only granjax's own of ``schema``), then :func:`atomic_h5`."""
    atomic_h5(check_output(path, schema=schema, overwrite=overwrite), write)


def write_run(path, result, *, summary=None, extra_attrs=None, overwrite=False) -> None:
    """Write a :class:`granjax.engine.RunResult` to ``path`` (schema ``granjax.run/1``); an
    existing file is replaced only with ``overwrite`` and only if it is a run file.

    Args:
      path, result: the file to write; the :class:`granjax.RunResult`.
      summary: the run's :func:`granjax.observables.run_summary` (computed here if not given).
      extra_attrs: further file attributes, {name: value}.
      overwrite: replace an existing run file.

    Returns:
      None (a refused path: FileError, nothing written).
    """
    if summary is None:
        from .observables import run_summary

        summary = run_summary(result)

    def write(f):
        for k, v in scene_attrs(result.scene).items():
            f.attrs[k] = v
        f.attrs["summary"] = json.dumps(summary)
        for k, v in (extra_attrs or {}).items():
            f.attrs[k] = v
        _write_run_groups(f, result)

    _write_h5(path, RUN_SCHEMA, overwrite, write)


def _write_run_groups(f, result) -> None:
    """A run file's groups: disks, walls, initial and final state, time series, snapshots."""
    scene, state = result.scene, result.state
    d = f.create_group("disks")
    d["radius"] = np.asarray(scene.params.radius)
    d["mass"] = np.asarray(scene.params.mass)
    f["walls/position"] = scene_walls(scene)
    ini = f.create_group("initial")
    ini["position"], ini["velocity"], ini["spin"] = scene.position, scene.velocity, scene.spin
    fin = f.create_group("final")
    fin["position"] = np.asarray(state.position)
    fin["velocity"] = np.asarray(state.velocity)
    fin["spin"] = np.asarray(state.spin)
    fin.attrs["step"] = int(state.step)
    fin.attrs["time"] = float(state.step) * float(scene.params.dt)
    ts = f.create_group("timeseries")
    for k, v in result.records.items():
        ts[k] = np.asarray(v)
    for k, v in result.initial.items():
        ts.attrs["initial_" + k] = v
    if result.snapshots:
        sn = f.create_group("snapshots")
        for k, v in result.snapshots.items():
            sn[k] = v
        # the container's lab-frame position and velocity at each snapshot (positions +
        # container_position e_x are the lab-frame positions), in float64 on the host
        t = np.asarray(result.snapshots["time"], np.float64)
        drive = (float(scene.amplitude), 2.0 * math.pi * float(scene.frequency))
        sn["container_position"] = container_position(t, *drive, xp=np)
        sn["container_velocity"] = container_velocity(t, *drive, xp=np)


def read_run(path) -> dict:
    """Everything in a run file as plain Python / numpy objects."""
    out = {}
    with open_checked(path, RUN_SCHEMA) as f:
        out["attrs"] = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        out["summary"] = json.loads(out["attrs"]["summary"])
        out["config"] = json.loads(out["attrs"]["config"])

        def grab(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        f.visititems(grab)
    return out


# --- the sweep store -----------------------------------------------------------------------


def write_sweep(path, *, spec_json, records, chain_states, capacities, field_cells, overwrite=False) -> None:
    """The whole sweep store (schema ``granjax.sweep/1``), atomically; an existing file is
    replaced only with ``overwrite`` and only if it is a sweep store.

    Args:
      path, spec_json: the store's path; the sweep's spec as JSON text.
      records, chain_states: the point records; {chain: its stored end state and rung}.
      capacities, field_cells: the neighbour capacities, (K, 3); the velocity fields' cells a side.
      overwrite: replace an existing sweep store.

    Returns:
      None (a refused path: FileError, nothing written).
    """
    n = len(records)

    def write(f):
        f.attrs["schema"] = SWEEP_SCHEMA
        f.attrs["spec"] = spec_json
        f.attrs["granjax_version"] = __version__
        f.attrs["units"] = "CGS (cm, g, s, dyn, erg)"
        f.attrs["capacities"] = np.asarray(capacities, np.int64).reshape(-1, 3)
        g = f.create_group("points")
        for k in _SWEEP_FLOATS:
            g[k] = np.asarray([float(r.get(k, np.nan)) for r in records], np.float64)
        g["chain"] = np.asarray([r["chain"] for r in records], np.int32)
        g["rung"] = np.asarray([r["rung"] for r in records], np.int32)
        g["chain_start"] = np.asarray([int(r.get("chain_start", 0)) for r in records], np.int32)
        g["seed"] = np.asarray([int(r.get("seed", 0)) for r in records], np.int64)
        for k in _SWEEP_TEXT:
            g[k] = np.asarray([r[k] for r in records], dtype=h5py.string_dtype())
        if field_cells:
            for k in _FIELD_KEYS:
                g[k] = np.stack([np.asarray(r.get(k, np.full((field_cells, field_cells), np.nan)), np.float64)
                                 for r in records]) if n else np.zeros((0, field_cells, field_cells))
        write_final_states(g, records)
        ch = f.create_group("chains")
        for c, st in chain_states.items():
            h = ch.create_group(str(c))
            for k in ("position", "velocity", "spin"):
                h[k] = np.asarray(st[k], np.float64)
            h.attrs["rung"] = int(st["rung"])

    _write_h5(path, SWEEP_SCHEMA, overwrite, write)


def write_final_states(group, records) -> None:
    """``points/final_*`` (:data:`FINAL_KEYS`) from the records that hold an end state; NaN rows
    for the others. Nothing is written when no record holds one.

    Args:
      group, records: the open HDF5 ``points`` group; the point records.

    Returns:
      None.
    """
    kept = [np.asarray(r["final_position"]) for r in records if np.ndim(r.get("final_position")) == 2]
    if not kept:
        return
    n = kept[0].shape[0]
    dtype = kept[0].dtype if kept[0].dtype in (np.float32, np.float64) else np.float64
    for k, shape in (("final_position", (n, 2)), ("final_velocity", (n, 2)), ("final_spin", (n,)), ("final_time", ())):
        rows = [np.asarray(r[k], dtype) if r.get(k) is not None and np.shape(r[k]) == shape
                else np.full(shape, np.nan, dtype) for r in records]
        group[k] = np.stack(rows)


def read_sweep(path) -> dict:
    """A sweep store's content, checked: ``spec`` (dict), ``capacities`` (rows of 3 ints),
    ``columns`` (name -> array, one row per point), ``chains`` (index -> state dict).

    Refused with :class:`FileError` (one line): not a file, not HDF5, another schema, a
    missing or misshapen dataset, an unknown status, an ok point whose drive or damping is
    not finite and in range (b in [0, MAX_DAMPING]), a chain state that is not finite.
    """
    path = os.fspath(path)
    try:
        with open_checked(path, SWEEP_SCHEMA) as f:
            spec = json.loads(f.attrs["spec"])
            capacities = np.asarray(f.attrs.get("capacities", np.zeros((0, 3))), np.int64).reshape(-1, 3)
            cols = {k: f["points"][k][()] for k in f["points"]}
            chains = {int(c): {"rung": int(h.attrs["rung"]),
                               **{k: np.asarray(h[k][()], np.float64) for k in ("position", "velocity", "spin")}}
                      for c, h in f["chains"].items()}
    except FileError:
        raise
    except (KeyError, OSError, ValueError, TypeError, RuntimeError) as e:
        raise FileError(f"{path} is a damaged sweep store ({type(e).__name__}: "
                        f"{str(e).splitlines()[0][:80] if str(e) else 'unreadable'})", kind="damaged",
                        path=path) from None
    _check_sweep(path, spec, cols, chains)
    return {"spec": spec, "capacities": capacities, "columns": _upgrade_sweep(spec, cols), "chains": chains}


def _upgrade_sweep(spec: dict, columns: dict) -> dict:
    """The columns of a sweep store of an earlier granjax, as this one writes them.

    ``points/seed`` (a record's seed) is filled with the spec's one ``seed`` where a store has
    none, and the damper measures (:data:`granjax.constants.DAMPER_FIELDS`) with NaN (its
    runs' ledgers are not kept: they cannot be computed afterwards). What else such a store
    lacks stays absent, by design: ``points/final_*``
    (:data:`FINAL_KEYS`: its points keep no end state) and spec fields (they read as
    :class:`granjax.sweep.SweepSpec`'s defaults).
    """
    n = columns["frequency"].shape[0]
    if "seed" not in columns:
        columns = dict(columns, seed=np.full(n, int(spec.get("seed", 0)), np.int64))
    missing = [k for k in DAMPER_FIELDS if k not in columns]
    if missing:
        columns = dict(columns, **{k: np.full(n, np.nan) for k in missing})
    return columns


def _damaged(path, what):
    return FileError(f"{path} is a damaged sweep store: {what}", kind="damaged", path=path)


def _check_sweep(path, spec, cols, chains):
    if not isinstance(spec, dict) or not isinstance(spec.get("frequencies"), list):
        raise _damaged(path, "its spec is not a sweep's")
    # an earlier granjax's store has no damper columns (_upgrade_sweep adds them as NaN)
    missing = [k for k in _SWEEP_FLOATS + _SWEEP_INTS + _SWEEP_TEXT if k not in cols and k not in DAMPER_FIELDS]
    if missing:
        raise _damaged(path, f"no dataset points/{missing[0]}")
    n = cols["frequency"].shape[0] if cols["frequency"].ndim == 1 else -1
    expected = len(spec["frequencies"]) * (len(spec.get("velocities", [])) if spec.get("protocol") == "slow" else 1)
    expected *= max(1, len(spec.get("seeds") or ()))  # a record per point and seed
    if n != expected:
        raise _damaged(path, f"{n} points where its spec has {expected}")
    for k, v in cols.items():
        if v.shape[:1] != (n,) or (k in _FIELD_KEYS and v.ndim != 3):
            raise _damaged(path, f"points/{k} has shape {v.shape} for {n} points")
    if "final_position" in cols:
        shape = cols["final_position"].shape
        want = {"final_position": shape, "final_velocity": shape, "final_spin": shape[:2], "final_time": shape[:1]}
        for k, s in want.items():
            if len(shape) != 3 or shape[2] != 2 or k not in cols or cols[k].shape != s:
                raise _damaged(path, f"points/{k} has shape {cols[k].shape if k in cols else None} (expected "
                                     f"{s}: a state of {shape[1:2]} disks per point)")
    status = np.asarray([s.decode() if isinstance(s, bytes) else str(s) for s in cols["status"]])
    unknown = sorted(set(status) - set(STATUS))
    if unknown:
        raise _damaged(path, f"unknown status {unknown[0]!r}")
    ok = status == "ok"
    for k, lo, hi in (("frequency", 0.0, math.inf), ("velocity", 0.0, math.inf), ("damping", 0.0, MAX_DAMPING)):
        v = cols[k][ok].astype(np.float64)
        bad = ~(np.isfinite(v) & (v >= lo) & (v <= hi))
        if k != "damping":
            bad |= v == 0
        if bad.any():
            i = int(np.flatnonzero(ok)[np.argmax(bad)])
            raise _damaged(path, f"point {i} is marked ok with {k} {cols[k][i]!r} (finite, in "
                                 f"[{lo:g}, {hi:g}] expected)")
    for c, st in chains.items():
        if not all(np.all(np.isfinite(st[k])) for k in ("position", "velocity", "spin")):
            raise _damaged(path, f"chain {c}'s end state is not finite")


# --- the experiment file -----------------------------------------------------------------------


def write_experiment(path, *, attrs, columns, text_columns, fields, overwrite=False) -> None:
    """A figure script's points (schema ``granjax.experiment/1``), atomically (an existing file
    only with ``overwrite``, and only an experiment file).

    Args:
      path, attrs: the file; its attributes, {name: value}.
      columns: name -> list of values per point (``text_columns`` as strings, the rest as float64).
      text_columns: the names of the text columns.
      fields: point index -> dict of velocity-field arrays and scalars.
      overwrite: replace an existing experiment file.

    Returns:
      None (a refused path: FileError, nothing written).
    """
    def write(f):
        f.attrs["schema"] = EXPERIMENT_SCHEMA
        f.attrs["granjax_version"] = __version__
        f.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        f.attrs["units"] = "CGS (cm, g, s, dyn, erg)"
        for k, v in attrs.items():
            f.attrs[k] = v
        points = f.create_group("points")
        for k, values in columns.items():
            if k in text_columns:
                points.create_dataset(k, data=np.array([str(v) for v in values], dtype=h5py.string_dtype()))
            else:
                points.create_dataset(k, data=np.asarray(values, np.float64))
        if fields:
            group = f.create_group("fields")
            for index, field in fields.items():
                g = group.create_group(f"point_{index}")
                for key in ("vx", "vy", "occupancy", "x", "y"):
                    g.create_dataset(key, data=np.asarray(field[key], np.float64))
                for key in ("max_collective_velocity", "frequency", "velocity"):
                    g.attrs[key] = float(field[key])

    _write_h5(path, EXPERIMENT_SCHEMA, overwrite, write)


# --- the design store ----------------------------------------------------------------------


def write_design(path, *, names, lower, upper, rows, optimiser, attrs, overwrite=False) -> None:
    """A design's path so far (schema ``granjax.design/1``), atomically: ``rows`` (one dict of
    :data:`DESIGN_PATH_KEYS`, and of :data:`DESIGN_LOOP_KEYS` where every row has them, per
    iteration), the optimiser's state leaves (none for :mod:`granjax.optimise`), the bounds. An
    existing file is replaced only with ``overwrite`` and only if it is a design store.

    Args:
      path, names: the store; the design parameters.
      lower, upper: their bounds, in the parameters' units.
      rows, optimiser: the path's rows; the optimiser's state leaves (arrays).
      attrs, overwrite: the file attributes; replace an existing design store.

    Returns:
      None (a refused path: FileError, nothing written).
    """
    def write(f):
        f.attrs["schema"] = DESIGN_SCHEMA
        f.attrs["granjax_version"] = __version__
        f.attrs["units"] = "CGS (cm, g, s); damping b in 1/s"
        for k, v in attrs.items():
            f.attrs[k] = v
        f.attrs["names"] = ",".join(names)
        f["lower"], f["upper"] = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        loop = [k for k in DESIGN_LOOP_KEYS if rows and all(k in r for r in rows)]
        for key in DESIGN_PATH_KEYS + tuple(loop):
            f[f"path/{key}"] = np.asarray([r[key] for r in rows], np.float64)
        for k, leaf in enumerate(optimiser):
            f[f"optimiser/{k}"] = np.asarray(leaf)

    _write_h5(path, DESIGN_SCHEMA, overwrite, write)


def annotate_design(path, **attrs) -> None:
    """Add attributes (JSON-able values, stored as JSON text) to a design store, atomically.

    Args:
      path, attrs: the design store; {name: value}.

    Returns:
      None.
    """
    def write(f):
        with open_checked(path, DESIGN_SCHEMA) as src:
            for k, v in src.attrs.items():
                f.attrs[k] = v
            for k in src:
                src.copy(src[k], f, name=k)
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v)

    _write_h5(path, DESIGN_SCHEMA, True, write)


def read_design(path) -> dict:
    """``names``, ``lower``, ``upper``, ``attrs``, ``rows`` and ``optimiser`` (leaves) of a
    design store; :class:`FileError` for another schema or a damaged store."""
    f = open_checked(path, DESIGN_SCHEMA)
    try:
        with f:
            names = tuple(str(f.attrs["names"]).split(","))
            keys = DESIGN_PATH_KEYS + tuple(k for k in DESIGN_LOOP_KEYS if f"path/{k}" in f)
            cols = {k: f[f"path/{k}"][()] for k in keys}
            n = len(cols["u"])
            if any(len(v) != n for v in cols.values()) or not all(np.all(np.isfinite(v)) for v in cols.values()):
                raise _damaged(path, "its path columns differ in length or hold non-finite values")
            return {"names": names, "lower": f["lower"][()], "upper": f["upper"][()],
                    "attrs": {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()},
                    "rows": [{k: cols[k][i] for k in keys} for i in range(n)],
                    "optimiser": [f[f"optimiser/{k}"][()] for k in range(len(f.get("optimiser", {})))]}
    except KeyError as e:
        raise _damaged(path, f"it lacks {e}") from None
