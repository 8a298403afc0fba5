"""What the figure scripts share about points (common.py re-exports it all): the point columns,
recording every point (failed ones too) to HDF5 and CSV as the run goes, running the points on
the library's sweep engine, and reading a points CSV back. Units are CGS (cm, g, s)."""
from __future__ import annotations

import csv
import json
import math
import os
import sys
import time

import numpy as np

from granjax.constants import DEFAULT_INTEGRATOR, DEFAULT_STEPS_PER_CONTACT, DEFAULT_VARIANT, GRAVITY
from granjax.constants import EXPERIMENT_SCHEMA as SCHEMA
from granjax.constants import MAX_DAMPING, PAPER_BOX, gamma, scaled_units

from experiments import results_path

DEFAULT_OUT_DIR = results_path()  # experiments/results, from whichever folder a script runs

# One row per point; every script writes these columns (NaN / "" where a point has no value).
COLUMNS = (
    "index", "protocol", "frequency", "velocity", "amplitude", "gamma",
    "scaled_amplitude", "scaled_frequency", "scaled_velocity",
    "n_grains", "seed", "dtype", "discard_cycles", "average_cycles", "dt", "steps",
    "damping", "damping_lab_frame", "wall_power", "dissipation_power", "power_mismatch",
    "mean_sum_mv2", "max_collective_velocity", "balance_error", "max_overlap", "wall_seconds",
    "chain_start", "status", "error", "error_step", "error_time", "variant",
    "integrator", "steps_per_contact", "n_seeds", "damping_stderr",
)
TEXT_COLUMNS = ("protocol", "dtype", "status", "error", "variant", "integrator")
# What a points CSV without a column (one of an earlier granjax) stands for: the library's
# defaults (granjax.sweep.SweepSpec's), one seed; see _upgrade_row.
COLUMN_DEFAULTS = {"integrator": DEFAULT_INTEGRATOR, "steps_per_contact": DEFAULT_STEPS_PER_CONTACT, "n_seeds": 1.0,
                   "damping_stderr": math.nan}
# Eq. (4) is a steady-state rate: a point counts as steady (for the fits and the onset of
# convection) when its two dissipation estimates agree this well.
STEADY_MISMATCH = 0.1


def usage_error(message):
    """A user mistake: one line on stderr, exit status 2 (as the granjax command does)."""
    print(f"{os.path.basename(sys.argv[0])}: {message}", file=sys.stderr)
    raise SystemExit(2)



# --- points ------------------------------------------------------------------------------


def _plain(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def describe(row) -> str:
    """One progress line for a point."""
    head = (f"{row['protocol']:4s} f = {row['frequency']:g} Hz, A omega = {row['velocity']:.4g} cm/s, "
            f"Gamma = {row['gamma']:.3g}")
    if row["status"] != "ok":
        return f"{head}: FAILED ({row['error'].split('. ')[0]})"
    return (f"{head}: b = {row['damping']:.4g} 1/s (lab frame {row['damping_lab_frame']:.4g}), "
            f"V = {row['max_collective_velocity']:.4g} cm/s, mismatch {row['power_mismatch']:.2%}, "
            f"max overlap {row['max_overlap']:.2f} ({row['wall_seconds']:.1f} s)")


class Recorder:
    """Collects the points of one script and rewrites ``<name>.h5`` and ``<name>.csv`` after
    each (under temporary names, then a rename: :func:`granjax.files.atomic_h5`), so an
    interrupted run keeps what it measured. ``total`` is the number of points planned (for
    the progress lines). Checked when made, before any compute (the output policy,
    :func:`granjax.files.check_output`): the folder can take the files, and an existing file
    there is replaced only if it is this kind of file (a granjax experiment file, a points CSV)."""

    def __init__(self, out_dir, name, args, total):
        self.out_dir, self.name, self.args, self.total = out_dir, name, args, total
        try:
            os.makedirs(out_dir, exist_ok=True)
        except OSError as e:
            usage_error(f"--out-dir {out_dir}: cannot create it ({e.strerror or e})")
        self._check()
        self.rows = []
        self.fields = {}  # row index -> velocity field dict (fig1)
        self.started = time.perf_counter()

    def _check(self):
        from granjax.files import FileError, check_output, check_target, clean_partials

        try:
            check_output(self.h5_path, schema=SCHEMA, overwrite=True)
            check_target(self.csv_path)
            clean_partials(self.csv_path)
        except FileError as e:
            usage_error(f"--out-dir: {e}")
        if os.path.exists(self.csv_path) and not _is_points_csv(self.csv_path):
            usage_error(f"--out-dir: {self.csv_path} is not a points CSV of these scripts; granjax replaces "
                        f"only its own kind of file")

    @property
    def h5_path(self):
        return os.path.join(self.out_dir, self.name + ".h5")

    @property
    def csv_path(self):
        return os.path.join(self.out_dir, self.name + ".csv")

    def add(self, row, field=None):
        row = dict(row, index=len(self.rows))
        self.rows.append(row)
        if field is not None:
            self.fields[row["index"]] = field
        elapsed = time.perf_counter() - self.started
        print(f"{self.name} [{len(self.rows)}/{self.total}] {describe(row)} [{elapsed:.0f} s so far]", flush=True)
        self.write()
        return row

    def columns(self):
        return {k: [r.get(k, "" if k in TEXT_COLUMNS else math.nan) for r in self.rows] for k in COLUMNS}

    def write(self):
        from granjax.files import atomic_text

        atomic_text(self.csv_path, self._write_csv)
        self._write_h5()

    def _write_csv(self, fh):
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in self.rows:
            writer.writerow({k: r.get(k, "") for k in COLUMNS})

    def _write_h5(self):
        from granjax.io import write_experiment

        fields = {i: dict(fd, frequency=self.rows[i]["frequency"], velocity=self.rows[i]["velocity"])
                  for i, fd in self.fields.items()}
        write_experiment(self.h5_path, attrs={
            "script": self.name, "argv": json.dumps(sys.argv),
            "parameters": json.dumps({k: v for k, v in vars(self.args).items()}),
            "n_points": len(self.rows)}, columns=self.columns(), text_columns=TEXT_COLUMNS, fields=fields,
            overwrite=True)


def _is_points_csv(path):
    """A CSV these scripts wrote: its header names the point columns."""
    try:
        with open(path, newline="") as fh:
            header = next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return False
    return {"index", "frequency", "velocity", "status"} <= set(header) and set(header) <= set(COLUMNS)


def write_json(path, data):
    """JSON with NaN written as null, atomically."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        x = _plain(x)
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    from granjax.files import atomic_text

    atomic_text(path, lambda fh: json.dump(clean(data), fh, indent=2))


# --- the points, on the batched sweep engine ----------------------------------------------------


def same(a, b):
    return math.isclose(float(a), float(b), rel_tol=1e-9)


def run_points(recorder, args, frequencies, velocities, protocol, *, keep_field=False, progress=True):
    """Every frequency with every velocity, by ``protocol``, on :func:`granjax.sweep.run_sweep`.

    Fast cooling: each point from the same fluidized start. Slow cooling: one chain per
    frequency down the velocities (largest first); after a failed point (recorded with its
    reason) the chain starts afresh, ``chain_start`` = True. Returns the rows, in frequency order.
    """
    return run_protocols(recorder, args, frequencies, velocities, (protocol,), keep_field=keep_field,
                         progress=progress)


def run_protocols(recorder, args, frequencies, velocities, protocols, *, keep_field=False, progress=True):
    """:func:`run_points` for several protocols in one pass of the sweep engine
    (:func:`granjax.sweep.run_sweeps`): all their tasks longest first on the same workers, so
    that the fast-cooling points keep a core busy while the longest slow chain runs. The rows
    are recorded protocol by protocol, in ``protocols``' order; returns them."""
    from granjax import sweep as sw

    stores = {protocol: _open_sweep(recorder.name, args, frequencies, velocities, protocol) for protocol in protocols}
    try:
        sw.run_sweeps(list(stores.values()), batch_size=args.batch_size, progress=progress,
                      workers=getattr(args, "workers", 1), dask=getattr(args, "dask", None))
    finally:
        for store in stores.values():
            store.close()
    rows = []
    for protocol in protocols:
        new = _rows_of(stores[protocol], args, protocol, keep_field)
        for f in frequencies:
            for row, field in ((r, fd) for r, fd in new if same(r["frequency"], f)):
                rows.append(recorder.add(row, field))
    return rows


def _open_sweep(name, args, frequencies, velocities, protocol):
    """The sweep store of one protocol's points, opened (its writer lock held)."""
    from granjax import SceneError
    from granjax import sweep as sw

    seeds = tuple(getattr(args, "seeds", None) or ())
    spec = sw.grid_spec(frequencies, velocities, protocol=protocol, discard=int(args.discard),
                        average=int(args.average), seed=args.seed, n_grains=args.grains, dtype=args.dtype,
                        field_cells=20, variant=getattr(args, "variant", DEFAULT_VARIANT), seeds=seeds, **stepping(args))
    try:  # options the scene rules refuse (a dt above the stability bound): before any compute
        sw.check_spec(spec)
        sw.check_scene(spec, frequencies[0], velocities[0])
    except SceneError as e:
        usage_error(f"{e}")
    variant = getattr(args, "variant", DEFAULT_VARIANT)
    tag = "" if variant == DEFAULT_VARIANT else f"-{variant}"
    path = os.path.join(args.out_dir, f"{name}{tag}-{protocol}-sweep.h5")
    try:  # the writer lock from here; without --resume an earlier store of this script is replaced
        return sw.SweepStore.open(path, spec, resume=args.resume, overwrite=not args.resume)
    except SceneError as e:  # a store of other options or another writer: say so, do not mix
        usage_error(f"{e}".replace("choose another path", "choose another --out-dir"))


def _rows_of(store, args, protocol, keep_field):
    """The rows (and velocity fields) of a finished store, one per point (the mean over the
    seeds of an ensemble: the store keeps each seed's record)."""
    from granjax import sweep as sw

    variant = getattr(args, "variant", DEFAULT_VARIANT)
    out = []
    L, g = PAPER_BOX, GRAVITY
    for r in (sw.mean_over_seeds(store.records) if store.spec.seeds else store.records):
        row = {k: math.nan for k in COLUMNS if k not in TEXT_COLUMNS}
        row.update({k: _plain(r[k]) for k in COLUMNS if k in r and k not in TEXT_COLUMNS})
        row.update(protocol=protocol, n_grains=args.grains, seed=r.get("seed", args.seed), dtype=args.dtype,
                   n_seeds=int(r.get("n_seeds", 1)), damping_stderr=float(r.get("damping_stderr", math.nan)),
                   discard_cycles=args.discard, average_cycles=args.average,
                   scaled_velocity=r["velocity"] / math.sqrt(L * g),
                   chain_start=bool(r.get("chain_start", 0)) if protocol == "slow" else False,
                   status=r["status"], error=r.get("message", ""), variant=variant, **stepping(args),
                   error_step=int(r.get("error_step", -1)) if r["status"] == "failed" else -1,
                   error_time=float(r.get("error_time", math.nan)))
        if r["status"] != "ok":
            omega = 2 * math.pi * r["frequency"]
            scaled = scaled_units(r["amplitude"], omega, L, g)
            row.update(gamma=gamma(r["amplitude"], omega, g), scaled_amplitude=scaled["amplitude"],
                       scaled_frequency=scaled["frequency"])
        field = None
        if keep_field and r["status"] == "ok":
            cells = np.asarray(r["field_vx"]).shape[-1]
            centres = (np.arange(cells) + 0.5) * L / cells
            field = {"vx": r["field_vx"], "vy": r["field_vy"], "occupancy": r["field_occupancy"],
                     "x": centres, "y": centres, "max_collective_velocity": r["max_collective_velocity"]}
        out.append((row, field))
    return out


def ok_rows(rows):
    return [r for r in rows if r["status"] == "ok"]


def read_csv(path):
    """The rows of a CSV the scripts wrote, numbers as floats, checked: an ok row must have a
    finite positive frequency and velocity and a finite damping in [0, MAX_DAMPING]
    (ValueError otherwise, naming the row)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for i, r in enumerate(rows):
        if r.get("status") == "ok":
            _check_ok_row(i, r)
    for r in rows:
        out.append(_upgrade_row({k: (v if k in TEXT_COLUMNS else _to_float(v)) for k, v in r.items()}))
    return out


def _upgrade_row(row: dict) -> dict:
    """A points CSV row as this granjax writes it: the columns an earlier one had not
    (empty or missing) at :data:`COLUMN_DEFAULTS`."""
    for k, v in COLUMN_DEFAULTS.items():
        if k not in row or row[k] in ("", None) or (isinstance(row[k], float) and math.isnan(row[k])):
            row[k] = v
    return row


def _check_ok_row(i, r):
    for key, lo, hi in (("frequency", 0.0, math.inf), ("velocity", 0.0, math.inf), ("damping", 0.0, MAX_DAMPING)):
        if key not in r:
            continue
        v = _to_float(r[key])
        if not (math.isfinite(v) and lo <= v <= hi and (key == "damping" or v > 0)):
            raise ValueError(f"row {i + 1} is marked ok with {key} {r[key]!r}")


def stepping(args) -> dict:
    """The time-stepping options of a script's arguments (absent: the library's defaults)."""
    return dict(integrator=getattr(args, "integrator", COLUMN_DEFAULTS["integrator"]),
                steps_per_contact=float(getattr(args, "steps_per_contact", COLUMN_DEFAULTS["steps_per_contact"])))


def _to_float(text):
    if text in ("True", "False"):
        return float(text == "True")
    try:
        return float(text)
    except ValueError:
        return math.nan


def finish(recorder, figures):
    """Print where everything went."""
    failed = sum(r["status"] != "ok" for r in recorder.rows)
    print(f"{recorder.name}: {len(recorder.rows)} points ({failed} failed) in "
          f"{time.perf_counter() - recorder.started:.0f} s; wrote {recorder.h5_path}, {recorder.csv_path}"
          + "".join(f", {p}" for p in figures), flush=True)
