"""The ``granjax`` command: a thin layer over the library.

    granjax run      simulate the paper's scene for a few drive cycles, write HDF5
    granjax collide  a binary collision: restitution, contact time, compression
    granjax bench    particle-steps per second of the paper scene, float32 and float64
                     (--batch 1,4,16: total throughput of batches against B)
    granjax sweep    a batched, resumable sweep over the (A, omega) plane -> HDF5 store
    granjax plot     phase-diagram | damping | field, from a sweep store;
                     movie | bed, of a run file with snapshots (bed: also a sweep point's end state)
    granjax export   a run file's snapshots for ParaView/VisIt (xdmf) or OVITO (extxyz)
    granjax sensitivity  d b / d theta at a drive point, with standard errors over seeds
    granjax calibrate    fit gamma_n and Y* (gamma_s, mu) to a restitution table (CSV)
    granjax design       maximise b at a drive point over geometry and material, by gradient

Arguments are checked before any compute (and before JAX is imported); a user
mistake prints one line on stderr and exits with status 2; a simulation that
goes unstable exits with status 3. No traceback for either.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys

# Bounds on what the command line accepts, checked before any compute (docs/output-safety.md);
# granjax.constants holds them (JAX-free), and they are named here as well for the front ends.
from .constants import MAX_BATCH, MAX_BENCH_STEPS, MAX_CYCLES, MAX_DT, MAX_FPS, MAX_FREQUENCY  # noqa: F401
from .constants import MAX_POINTS, MAX_REPEATS, MAX_SEED, MAX_SEED_COUNT, MAX_SPEED, MAX_STEPS  # noqa: F401
from .constants import MAX_FILL, MAX_STEPS_PER_CONTACT, MAX_VELOCITY, RADIUS_RANGE, VARIANT_NAMES  # noqa: F401

EXIT_USAGE = 2
EXIT_UNSTABLE = 3
EXIT_WRITE = 4  # an output could not be written (disk full, quota, folder gone); the result is rescued

# The rows of a run's time series a drive cycle with --snapshots-per-cycle K: the least common
# multiple of these and K, so that any K divides them (granjax.engine.plan_by_cycles).
RECORDS_PER_CYCLE = 20
# The ETA guard: a run is refused when even this throughput (particle-steps/s; faster than
# any measured here: 1.3e7 for one scene on a CPU core, batches on a GPU) would take more than
# --max-hours. It refuses what is certainly absurd, never a run that is merely long.
# sensitivity and design run batches as a sweep does; calibrate batches two-disk rollouts.
FASTEST_RATE = {"run": 3e7, "sweep": 1e8, "sensitivity": 1e8, "design": 1e8, "calibrate": 1e8}
DEFAULT_MAX_HOURS = 24.0


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def number(what, *, lo=None, hi=None, lo_open=False, integer=False):
    """An argparse type: a finite number (``integer``: a whole one) in [lo, hi] ((lo, hi] with
    ``lo_open``). ``what`` names it in messages ("frequency in Hz")."""

    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'a whole number' if integer else 'a number'} "
                                             f"({what}), got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number ({what}), got {text!r}")
        if lo is not None and (value <= lo if lo_open else value < lo):
            if lo_open:
                rule = "must be positive" if lo == 0 else f"must be above {lo:g}"
            else:
                rule = "must not be negative" if lo == 0 else f"must be at least {lo:g}"
            raise argparse.ArgumentTypeError(f"{rule}, got {text}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi:.12g}, got {text}")
        return value

    return parse


def _items(text):
    parts = text.split(",")
    if any(not p.strip() for p in parts):
        raise argparse.ArgumentTypeError(f"empty item in {text!r} (comma-separated numbers, no empty ones)")
    if len(parts) > MAX_POINTS:
        raise argparse.ArgumentTypeError(f"{len(parts)} items, at most {MAX_POINTS}")
    return parts


def float_list(what, hi):
    def parse(text):
        try:
            values = [float(x) for x in _items(text)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers ({what}), got {text!r}") from None
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise argparse.ArgumentTypeError(f"expected positive finite numbers ({what}), got {text!r}")
        if max(values) > hi:
            raise argparse.ArgumentTypeError(f"{what} must be at most {hi:g}, got {max(values):g}")
        return values

    return parse


def _int_list(text):
    values = float_list("batch sizes", MAX_BATCH)(text)
    if not all(v == int(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected whole numbers, got {text!r}")
    return [int(v) for v in values]


def _grid(text):
    try:
        parts = [p.split(":") for p in text.split(",")]
        (a_lo, a_hi, na), (w_lo, w_hi, nw) = parts
        out = (float(a_lo), float(a_hi), int(na), float(w_lo), float(w_hi), int(nw))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A_LO:A_HI:NA,W_LO:W_HI:NW, got {text!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    if not (0 < out[0] <= out[1] and out[2] >= 1 and 0 < out[3] <= out[4] and out[5] >= 1):
        raise argparse.ArgumentTypeError(f"expected 0 < LO <= HI and counts >= 1, got {text!r}")
    if out[2] * out[5] > MAX_POINTS:
        raise argparse.ArgumentTypeError(f"{out[2] * out[5]} grid points, at most {MAX_POINTS}")
    return out


def usable_cores() -> int:
    """The cores this process may run on (``taskset`` and cgroup CPU sets count), at least 1."""
    from .schedule import usable_cores as cores

    return cores()


def per_core(what: str):
    """An argparse type: a whole number of ``what`` from 1 to the usable cores."""

    def parse(text):
        n = number(f"a number of {what}", lo=1, integer=True)(text)
        if n > usable_cores():
            raise argparse.ArgumentTypeError(f"at most the {usable_cores()} usable cores, got {n}")
        return n

    return parse


worker_count = per_core("workers")  # worker processes
device_count = per_core("devices")  # host devices


def seed_set(text):
    """argparse type: ``8`` (seeds 0..7) or ``3,5,9`` (those seeds) -> a tuple of seeds."""
    items = [t.strip() for t in text.split(",")]
    try:
        values = [int(t) for t in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a count (8: seeds 0-7) or seeds 3,5,9, got {text!r}") from None
    if len(values) == 1:
        if not 1 <= values[0] <= MAX_SEED_COUNT:
            raise argparse.ArgumentTypeError(f"a count of seeds is 1 to {MAX_SEED_COUNT}, got {values[0]}")
        return tuple(range(values[0]))
    if any(not 0 <= v <= MAX_SEED for v in values) or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"seeds must be distinct, 0 to {MAX_SEED}, got {text!r}")
    return tuple(values)


def dask_address(text):
    """argparse type: ``tcp://HOST:PORT`` (a running Dask scheduler) or ``local:N``."""
    if text.startswith("local:"):
        n = text.split(":", 1)[1]
        if not n.isdigit() or not 1 <= int(n) <= 1024:
            raise argparse.ArgumentTypeError(f"local:N takes 1 to 1024 workers, got {text!r}")
        return text
    if not re.fullmatch(r"(tcp|tls|ucx|inproc)://[^\s]+", text):
        raise argparse.ArgumentTypeError(f"expected tcp://HOST:PORT or local:N, got {text!r}")
    return text


def host_devices(n):
    """On a CPU, split it into ``n`` (default: one per usable core) host devices for sharding.

    Must run before JAX starts its backend; an XLA_FLAGS setting of the user's wins.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = n or usable_cores()
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={n}").strip()


def _png_path(text):
    if not text.lower().endswith(".png"):
        raise argparse.ArgumentTypeError(f"output must end in .png, got {text!r}")
    return text


def _out_path(text):
    if not text.endswith((".h5", ".hdf5")):
        raise argparse.ArgumentTypeError(f"output must end in .h5 or .hdf5, got {text!r}")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="granjax", description="Vibrated granular materials: a 2D soft-disk DEM in JAX (CGS units).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    seed = number("an integer seed", lo=0, hi=MAX_SEED, integer=True)
    grains = number("a number of grains", lo=1, integer=True)
    cycles = number("a number of cycles", lo=0, hi=MAX_CYCLES, lo_open=True)
    max_hours = number("hours", lo=0, lo_open=True)

    r = sub.add_parser("run", help="simulate the paper's scene", description=(
        "Simulate the scene of Saluena, Poeschel and Esipov (1999): 500 disks, radii U[0.6, 1.4] cm, "
        "box of side 100 cm with rough walls, shaken horizontally x(t) = A sin(2 pi f t)."))
    r.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True),
                   default=20.0, help="drive frequency f in Hz (default 20)")
    drive = r.add_mutually_exclusive_group()
    drive.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY),
                       help="velocity amplitude A omega in cm/s (default 600)")
    drive.add_argument("--amplitude", type=number("an amplitude in cm", lo=0),
                       help="amplitude A in cm")
    r.add_argument("--cycles", type=cycles, default=None,
                   help="drive cycles to simulate without --protocol (default 5)")
    r.add_argument("--protocol", choices=("fast", "slow"),
                   help="the paper's cooling protocols: discard, then average over whole cycles; "
                        "reports the damping b and both dissipation estimates")
    r.add_argument("--discard", type=number("a number of cycles", lo=0, hi=MAX_CYCLES), default=None,
                   help="with --protocol: cycles discarded at each point (default 30)")
    r.add_argument("--average", type=cycles, default=None,
                   help="with --protocol: cycles averaged at each point (default 30)")
    r.add_argument("--start-velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True),
                   default=None,
                   help="with --protocol slow: A omega of the first point, divided by 1.2 down to "
                        "--velocity (default 1000; at 2000 cm/s and f <= 20 Hz the literal model "
                        "crushes grains through each other and stops, see the README)")
    r.add_argument("--seed", type=seed, default=0, help=f"0 to {MAX_SEED} (default 0)")
    r.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    r.add_argument("--integrator", choices=("verlet", "gear", "euler"), default="verlet",
                   help="time-stepping scheme (README, 'Integrators and stability')")
    r.add_argument("--grains", type=grains, default=500,
                   help="number of grains (default 500, the paper's; at most what fills the box to 55 %%)")
    r.add_argument("--dt", type=number("a time step in s", lo=0, hi=MAX_DT, lo_open=True),
                   help="time step in s (default: automatic, t_c/50)")
    r.add_argument("--out", type=_out_path, default="granjax-run.h5", help="HDF5 output (default granjax-run.h5)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out (only a granjax run file)")
    r.add_argument("--max-hours", type=max_hours, default=DEFAULT_MAX_HOURS,
                   help="refuse a run that would take longer even at the fastest known speed (default 24)")
    r.add_argument("--snapshots", action="store_true",
                   help="store positions, velocities and spins at the start and after every cycle "
                        "(or --snapshots-per-cycle times a cycle)")
    r.add_argument("--snapshots-per-cycle", type=number("a number of snapshots a cycle", lo=1, hi=MAX_STEPS,
                                                        integer=True), default=None,
                   help="with --snapshots: snapshots a drive cycle (default 1; e.g. 25 for a movie; at most "
                        "the steps of a cycle); the time series then has lcm(20, K) rows a cycle")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    _collide_and_bench_parsers(sub)
    _sweep_parser(sub, seed, grains, max_hours)
    _sensitivity_parsers(sub, grains)

    _plot_parser(sub)
    _export_parser(sub)
    return p


def _plot_parser(sub):
    from .movie import QUANTITIES

    pl = sub.add_parser("plot", help="figures from a sweep store; a movie or a picture of the bed", description=(
        "phase-diagram, damping, field: figures from a sweep store (PNG). movie: a run file's snapshots "
        "as .mp4 (ffmpeg) or .gif. bed: one state as a PNG, of a run file or of a sweep store's point."))
    pl.add_argument("kind", choices=("phase-diagram", "damping", "field", "movie", "bed"))
    pl.add_argument("store", help="a sweep store written by granjax sweep (movie: a run file; bed: either)")
    pl.add_argument("--out", required=True,
                    help="PNG file (an existing PNG is replaced); movie: .mp4 (a .gif without ffmpeg) or .gif")
    pl.add_argument("--x", choices=("velocity", "gamma"), default=None, help="damping: the abscissa (default velocity)")
    pl.add_argument("--point", type=number("a point index", lo=0, integer=True), default=None,
                    help="field: which point (default: the one with the largest collective velocity); "
                         "bed of a sweep store: the point whose end state is drawn")
    pl.add_argument("--quantity", choices=tuple(QUANTITIES), default=None,
                    help="movie, bed: the grains' colour (default speed, container frame)")
    pl.add_argument("--frame", choices=("lab", "container"), default=None,
                    help="movie, bed: lab frame, where the container moves (default), or container frame")
    pl.add_argument("--fps", type=number("frames a second", lo=0, hi=MAX_FPS, lo_open=True), default=None,
                    help="movie: frames a second (default 10)")
    pl.add_argument("--stride", type=number("a stride", lo=1, hi=MAX_STEPS, integer=True), default=None,
                    help="movie: every n-th snapshot (default 1)")
    pl.add_argument("--snapshot", type=number("a snapshot index", lo=-MAX_STEPS, hi=MAX_STEPS, integer=True),
                    default=None, help="bed of a run file: which snapshot (-1 the last; default: the final state)")
    pl.add_argument("--no-progress", action="store_true", help="movie: no progress bar")


def _export_parser(sub):
    ex = sub.add_parser("export", help="a run file's snapshots for ParaView/VisIt (xdmf) or OVITO (extxyz)")
    ex.add_argument("run_file", help="a run file written by granjax run --snapshots")
    ex.add_argument("--format", choices=("xdmf", "extxyz"), required=True,
                    help="xdmf: a sidecar naming the run file's datasets (no copy); extxyz: text frames")
    ex.add_argument("--out", default=None, help="output (default: the run file with .xdmf or .xyz); an "
                                                "existing file is replaced only if granjax wrote it")
    ex.add_argument("--frame", choices=("container", "lab"), default=None,
                    help="extxyz: the frame of positions and velocities (default container)")
    ex.add_argument("--no-walls", action="store_true", help="extxyz: leave the wall disks out")


def _collide_and_bench_parsers(sub):
    c = sub.add_parser("collide", help="a binary collision under the scene's force law")
    radius = number("a radius in cm", lo=RADIUS_RANGE[0], hi=RADIUS_RANGE[1])
    c.add_argument("--radius1", type=radius, default=1.0)
    c.add_argument("--radius2", type=radius, default=1.0)
    c.add_argument("--speed", type=number("a speed in cm/s", lo=0, hi=MAX_SPEED, lo_open=True), default=100.0,
                   help="relative impact speed in cm/s")
    c.add_argument("--angle", type=number("an angle in degrees"), default=0.0,
                   help="angle between the relative velocity and the line of centres, degrees")
    c.add_argument("--no-damping", action="store_true", help="switch off the normal damping (gamma_n = 0)")
    c.add_argument("--json", action="store_true")

    b = sub.add_parser("bench", help="particle-steps per second of the paper scene")
    b.add_argument("--steps", type=number("a number of steps", lo=1, hi=MAX_BENCH_STEPS, integer=True),
                   default=None, help="steps per timed run (default 2000; 500 with --batch)")
    b.add_argument("--repeats", type=number("a number of repeats", lo=1, hi=MAX_REPEATS, integer=True), default=3)
    b.add_argument("--batch", type=_int_list, default=None,
                   help="comma-separated batch sizes, e.g. 1,4,16,64,256: total particle-steps/s against B")
    b.add_argument("--chart", type=_png_path, default=None,
                   help="with --batch: where to save the chart (default bench-batch.png)")
    b.add_argument("--devices", type=device_count, default=None,
                   help="with --batch on a CPU: host devices to shard over (default: one per core)")
    b.add_argument("--json", action="store_true")


def _sweep_parser(sub, seed, grains, max_hours):
    w = sub.add_parser("sweep", help="a batched, resumable sweep over the (A, omega) plane", description=(
        "Every frequency with every velocity (fast cooling: every point from the standard fluidized "
        "start, batched), or one chain per frequency down the velocities (slow cooling: batched across "
        "frequencies). --grid gives the points in the paper's scaled units instead."))
    w.add_argument("--frequencies", type=float_list("frequencies in Hz", MAX_FREQUENCY), default=None,
                   help="Hz, comma-separated")
    w.add_argument("--velocities", type=float_list("velocities in cm/s", MAX_VELOCITY), default=None,
                   help="A omega in cm/s, comma-separated")
    w.add_argument("--grid", type=_grid, default=None, metavar="A_LO:A_HI:NA,W_LO:W_HI:NW",
                   help="log-spaced scaled amplitudes A/L and scaled frequencies omega/sqrt(g/L) (fast only)")
    w.add_argument("--max-velocity", type=number("a velocity in cm/s", lo=0, lo_open=True), default=None,
                   help="with --grid: drop points with A omega above this (cm/s)")
    w.add_argument("--protocol", choices=("fast", "slow"), default="fast")
    w.add_argument("--cycles", type=number("a number of cycles", lo=1, hi=MAX_CYCLES, integer=True), default=None,
                   help="cycles averaged (default 30); as many again are discarded unless --discard")
    w.add_argument("--discard", type=number("a number of cycles", lo=0, hi=MAX_CYCLES, integer=True), default=None)
    w.add_argument("--seed", type=seed, default=0, help=f"0 to {MAX_SEED} (default 0)")
    w.add_argument("--grains", type=grains, default=500)
    w.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    w.add_argument("--variant", choices=VARIANT_NAMES,
                   default="literal", help="a reading of the paper where it is ambiguous (README, 'Variants')")
    w.add_argument("--integrator", choices=("verlet", "gear", "euler"), default="verlet",
                   help="time-stepping scheme (default verlet; 'gear' with --steps-per-contact 20 is the "
                        "fast setting for b, README 'Speed against accuracy')")
    w.add_argument("--steps-per-contact", type=number("a number of steps", lo=0, hi=MAX_STEPS_PER_CONTACT,
                                                      lo_open=True),
                   default=50.0, help="dt = t_c / this (default 50)")
    w.add_argument("--batch-size", type=number("a batch size", lo=1, hi=MAX_BATCH, integer=True), default=None,
                   help="points per batch (default: on a CPU one per host device, i.e. per core; 16 on an "
                        "accelerator)")
    w.add_argument("--devices", type=device_count, default=None,
                   help="on a CPU with --workers 1: host devices to shard each batch over in one process")
    w.add_argument("--workers", type=worker_count, default=None,
                   help="worker processes, one point or chain each at a time, longest first (default: one "
                        "per usable core on a CPU, 1 on an accelerator; 1: in this process)")
    w.add_argument("--seeds", type=seed_set, default=None, metavar="N|S1,S2,...",
                   help="a seed ensemble: 8 runs every point with seeds 0-7, 3,5,9 with those; the store "
                        "keeps every record, plots use the mean and its standard error")
    w.add_argument("--dask", type=dask_address, default=None, metavar="tcp://HOST:8786|local:N",
                   help="run the points on a Dask cluster (pip install 'granjax[dask]'; docs/sweeps.md)")
    w.add_argument("--out", type=_out_path, default="sweep.h5")
    w.add_argument("--resume", action="store_true",
                   help="continue the sweep stored in --out (none there yet: a fresh sweep, and it says so)")
    w.add_argument("--max-hours", type=max_hours, default=DEFAULT_MAX_HOURS,
                   help="refuse a sweep that would take longer even at the fastest known speed (default 24)")
    w.add_argument("--json", action="store_true", help="print the counts and the store path as JSON")
    w.add_argument("--no-progress", action="store_true")


# --- checks shared by the commands ---------------------------------------------------------


def _refuse(cmd, message):
    raise _UsageError(f"granjax {cmd}: {message}")


def _given_without(cmd, args, names, needed):
    """Refuse options (attribute names, None when left out) that do nothing without ``needed``."""
    for name in names:
        if getattr(args, name) is not None:
            _refuse(cmd, f"--{name.replace('_', '-')} does nothing without {needed}")


def max_grains() -> int:
    """The most grains random sequential addition can place in the paper's box (a MAX_FILL fill
    of its inside: the recipe jams near there)."""
    from .constants import PAPER_RADII, most_grains, paper_box_inside

    return most_grains(PAPER_RADII, paper_box_inside())


def _check_grains(cmd, n):
    most = max_grains()
    if n > most:
        _refuse(cmd, f"--grains {n}: at most {most} fit in the paper's box (a {MAX_FILL:.0%} fill)")


def _guard_steps(cmd, steps, n_total, max_hours, *, fewer=("--cycles, or a longer time step", "--cycles or points")):
    """Refuse before any compute: a run past the int32 step counter, or (ETA guard) a total
    that would take more than ``max_hours`` even at FASTEST_RATE. ``steps``: one per run.
    ``fewer``: what the command can cut, for each refusal (its own options only)."""
    _guard_total(cmd, max(steps), sum(steps), n_total, max_hours, fewer)


def _guard_total(cmd, worst, total, n_total, max_hours, fewer):
    """:func:`_guard_steps` of runs whose longest has ``worst`` steps and all ``total``."""
    if worst > MAX_STEPS:
        _refuse(cmd, f"{worst:.3g} steps in one run exceed the step counter (at most {MAX_STEPS}, an int32): "
                     f"fewer {fewer[0]}")
    hours = total * n_total / FASTEST_RATE[cmd] / 3600.0
    if hours > max_hours:
        _refuse(cmd, f"{total:.3g} steps of {n_total} disks would take at least {hours:.3g} h (at "
                     f"{FASTEST_RATE[cmd]:.0e} particle-steps/s), over --max-hours {max_hours:g}: fewer "
                     f"{fewer[1]}, or a larger --max-hours")


def _guard_cycles(cmd, args, runs, fewer):
    """The ETA guard (:func:`_guard_steps`) of a command whose runs are whole drive cycles of
    the paper scene at --frequency, --velocity, --grains, --dtype; ``runs``: (cycles of a run,
    how many such runs) pairs."""
    from . import paper_scene

    scene = paper_scene(args.frequency, args.velocity, seed=args.seeds[0], n_grains=args.grains, dtype=args.dtype)
    per = scene.steps_per_cycle
    _guard_total(cmd, max(c * per for c, _ in runs), sum(c * per * k for c, k in runs), scene.config.n_total,
                 args.max_hours, fewer)


# The writer locks this command holds (released when main returns).
_HELD = []


def _hold(path):
    """Take the writer lock of an output (:class:`granjax.io.StoreLock`) until the command ends:
    a second granjax process writing the same file is refused before it computes."""
    from .io import StoreLock

    _HELD.append(StoreLock(path).acquire())


def _check_output(cmd, path, *, schema, overwrite, hint):
    from .io import FileError, check_output

    try:
        check_output(path, schema=schema, overwrite=overwrite)
    except FileError as e:
        if e.kind == "exists":
            _refuse(cmd, f"{path} exists; {hint}")
        _refuse(cmd, str(e))


# Library messages name Python arguments; the command line says its options instead.
_CLI_TERMS = (
    (r"Use a smaller dt or dt=None for the automatic rule", "Use a smaller --dt, or leave --dt out"),
    (r"Use dtype='float64' \(or allow_coarse_float32=True to run anyway\)", "Use --dtype float64"),
    (r"a smaller dt \(or the automatic rule\)", "a smaller --dt (or leaving it out)"),
    (r"The last good state \(step \d+\) is attached as \.state; (\w)", lambda m: m.group(1).upper()),
    (r"; make_scene\(fault_overlap=\.\.\.\) relaxes the limit", ""),
    (r"dt=None", "no --dt"),
    (r"n_grains", "--grains"),
    (r"run with snapshots \(granjax\.run\(\.\.\., snapshot_every_chunk=True\) or granjax run --snapshots\)",
     "run it with granjax run --snapshots"),
)


def cli_terms(message) -> str:
    """A library message in the command line's terms, on one line."""
    import re

    message = " ".join(str(message).split())
    for pattern, replacement in _CLI_TERMS:
        message = re.sub(pattern, replacement, message)
    return message


def _resolve_run(args):
    if args.protocol is None:
        _given_without("run", args, ("discard", "average", "start_velocity"), "--protocol")
        args.cycles = 5.0 if args.cycles is None else args.cycles
        _check_snapshot_rate(args)
    else:
        if args.cycles is not None:
            _refuse("run", "--cycles does nothing with --protocol (it runs --discard + --average cycles)")
        if args.dt is not None:
            _refuse("run", "--protocol needs the automatic time step (whole cycles); drop --dt")
        if args.snapshots or args.snapshots_per_cycle is not None:
            _refuse("run", f"--snapshots{'' if args.snapshots else '-per-cycle'} does nothing with --protocol")
        if args.protocol == "fast":
            _given_without("run", args, ("start_velocity",), "--protocol slow")
        args.discard = 30.0 if args.discard is None else args.discard
        args.average = 30.0 if args.average is None else args.average
        args.start_velocity = 1000.0 if args.start_velocity is None else args.start_velocity
    _check_grains("run", args.grains)
    omega = 2 * math.pi * args.frequency
    if args.amplitude is not None and args.amplitude * omega > MAX_VELOCITY:
        _refuse("run", f"--amplitude {args.amplitude:g} at --frequency {args.frequency:g} is A omega = "
                       f"{args.amplitude * omega:.3g} cm/s, at most {MAX_VELOCITY:g}")
    from .io import RUN_SCHEMA

    _check_output("run", args.out, schema=RUN_SCHEMA, overwrite=args.overwrite,
                  hint="pass --overwrite to replace it (a granjax run file only), or choose another --out")
    _hold(args.out)


def _check_snapshot_rate(args):
    """--snapshots-per-cycle K: with --snapshots, K > 1 by whole drive cycles at the automatic dt."""
    k = args.snapshots_per_cycle
    if k is None:
        args.snapshots_per_cycle = 1
        return
    if not args.snapshots:
        _refuse("run", "--snapshots-per-cycle does nothing without --snapshots")
    if k > 1 and args.dt is not None:
        _refuse("run", "--snapshots-per-cycle above 1 needs the automatic time step (whole drive cycles); drop --dt")
    if k > 1 and args.cycles != int(args.cycles):
        _refuse("run", f"--snapshots-per-cycle above 1 needs whole --cycles, got {args.cycles:g}")


def _run_scene(args, velocity):
    """The run's scene; with --snapshots-per-cycle K > 1 its time series has lcm(20, K) rows a
    cycle, and K may be at most the steps of a cycle at 20 rows (the default scene's)."""
    from . import paper_scene

    kw = dict(frequency=args.frequency, velocity=velocity, amplitude=args.amplitude, seed=args.seed,
              dtype=args.dtype, n_grains=args.grains, dt=args.dt, integrator=args.integrator)
    scene = paper_scene(**kw)
    k = args.snapshots_per_cycle
    if k > 1:
        if k > scene.steps_per_cycle:
            _refuse("run", f"--snapshots-per-cycle {k} exceeds the {scene.steps_per_cycle} steps of a drive cycle "
                           f"of this run")
        rows = math.lcm(RECORDS_PER_CYCLE, k)
        if rows != RECORDS_PER_CYCLE:
            scene = paper_scene(records_per_cycle=rows, **kw)
    return scene


# --- the commands ------------------------------------------------------------------------------


def _cmd_run(args):
    _resolve_run(args)
    if args.protocol:
        return _cmd_protocol(args)
    from . import SimulationError, run, run_summary
    from .io import write_run

    velocity = args.velocity if args.velocity is not None else (None if args.amplitude is not None else 600.0)
    scene = _run_scene(args, velocity)
    if args.dt is not None and not scene.steps_per_cycle:
        steps = round(args.cycles * 2 * math.pi / float(scene.params.omega) / args.dt)
        kw = dict(steps=steps)
    else:
        steps = round(args.cycles * scene.steps_per_cycle)
        kw = dict(cycles=int(args.cycles) if args.snapshots_per_cycle > 1 else args.cycles)
    if steps < 1:
        _refuse("run", f"--cycles {args.cycles:g} is less than one time step")
    _guard_steps("run", [steps], scene.config.n_total, args.max_hours)
    try:
        result = run(scene, progress=not args.no_progress, snapshot_every_chunk=args.snapshots,
                     snapshots_per_cycle=args.snapshots_per_cycle, **kw)
    except SimulationError as e:
        print(f"granjax run: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    s = run_summary(result)
    write_run(args.out, result, summary=s, overwrite=args.overwrite)
    s = dict(s, out=args.out)
    if args.json:
        print(json.dumps(s))
    else:
        print(f"granjax run: f = {s['frequency']:g} Hz, A = {s['amplitude']:.4g} cm, "
              f"A omega = {s['velocity']:.4g} cm/s, Gamma = {s['gamma']:.3g}")
        print(f"  {s['steps']} steps of dt = {s['dt']:.3g} s ({s['simulated_time']:.4g} s simulated) "
              f"in {s['wall_seconds']:.1f} s ({s['particle_steps_per_second']:.3g} particle-steps/s, "
              f"compilation included)")
        print(f"  mean kinetic energy (lab) {s['kinetic_energy']:.4g} erg")
        print(f"  wall power {s['wall_power']:.4g} erg/s, dissipation {s['dissipation_power']:.4g} erg/s, "
              f"energy balance residual {s['balance_error']:.2e}")
        print(f"  deepest contact xi/(R_i+R_j) = {s['max_overlap']:.3f}; written {args.out}")
    return 0


def _protocol_plan(args, velocity):
    """The amplitudes a protocol run takes, checked (scene rules, step counter, ETA) before compute."""
    from . import paper_scene
    from .protocols import slow_cooling_amplitudes

    amps = [velocity / (2 * math.pi * args.frequency)]
    if args.protocol == "slow":
        if args.start_velocity < velocity:
            _refuse("run", "--start-velocity must be at least --velocity")
        if velocity <= 0:
            _refuse("run", "--protocol slow needs a positive --velocity (or --amplitude)")
        if math.log(args.start_velocity / velocity) / math.log(1.2) > MAX_POINTS:
            _refuse("run", f"--start-velocity / --velocity gives over {MAX_POINTS} points")
        amps = slow_cooling_amplitudes(args.start_velocity, velocity, args.frequency)
    per_cycle = []
    for a in {max(amps), min(amps)}:  # the fastest drive has the shortest dt; both pass the scene rules
        scene = paper_scene(frequency=args.frequency, amplitude=a, seed=args.seed, dtype=args.dtype,
                            n_grains=args.grains, integrator=args.integrator)
        per_cycle.append(scene.steps_per_cycle)
    steps = round((args.discard + args.average) * max(per_cycle))
    _guard_steps("run", [steps] * len(amps), scene.config.n_total, args.max_hours)
    return amps


def _cmd_protocol(args):
    from . import SimulationError
    from .io import write_run
    from .protocols import fast_cooling, slow_cooling

    omega = 2 * math.pi * args.frequency
    velocity = args.velocity if args.velocity is not None else (
        args.amplitude * omega if args.amplitude is not None else 600.0)
    amps = _protocol_plan(args, velocity)
    common = dict(discard=args.discard, average=args.average, seed=args.seed, dtype=args.dtype,
                  n_grains=args.grains, progress=not args.no_progress, integrator=args.integrator)
    last = {}
    try:
        if args.protocol == "fast":
            summary, result = fast_cooling(args.frequency, velocity, **common)
            summary["protocol"] = "fast"
            points = [summary]
            last["result"] = result
        else:
            def keep(summary, result):
                last["result"] = result

            points = slow_cooling(args.frequency, amps, on_point=keep, **common)
            summary = points[-1]
    except SimulationError as e:
        print(f"granjax run: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    write_run(args.out, last["result"], extra_attrs={"point": json.dumps(summary)}, overwrite=args.overwrite)
    summary = dict(summary, out=args.out)
    if args.protocol == "slow":
        summary["points"] = points
    if args.json:
        print(json.dumps(summary))
    else:
        for p in points:
            print(f"A omega = {p['velocity']:8.4g} cm/s  Gamma = {p['gamma']:8.3g}  b = {p['damping']:.4g} 1/s  "
                  f"P_walls = {p['wall_power']:.4g}  P_diss = {p['dissipation_power']:.4g} erg/s  "
                  f"mismatch {p['power_mismatch']:.2%}  V = {p.get('max_collective_velocity', float('nan')):.4g} cm/s")
        print(f"written {args.out}")
    return 0


def _cmd_collide(args):
    from . import SimulationError
    from .collide import collide

    if not (-90 < args.angle < 90):
        _refuse("collide", "--angle must lie strictly between -90 and 90 degrees")
    try:
        r = collide(args.radius1, args.radius2, args.speed, args.angle, damping=not args.no_damping)
    except SimulationError as e:
        print(f"granjax collide: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    if args.json:
        print(json.dumps(r))
    else:
        for k in ("restitution", "tangential_restitution", "contact_time", "max_compression"):
            print(f"{k:24s} {r[k]:.6g}")
    return 0


def _cmd_bench(args):
    if args.batch:
        return _cmd_bench_batch(args)
    _given_without("bench", args, ("chart", "devices"), "--batch")
    from .bench import benchmark

    out = {}
    for dtype in ("float32", "float64"):
        r = benchmark(dtype, steps=args.steps or 2000, repeats=args.repeats)
        out[dtype] = r["particle_steps_per_second"]
        if not args.json:
            print(f"{dtype}: {r['particle_steps_per_second']:.3g} particle-steps/s "
                  f"({r['seconds_per_step'] * 1e6:.1f} us/step, 500 grains, median of {r['repeats']})")
    if args.json:
        print(json.dumps(out))
    return 0


def _cmd_bench_batch(args):
    args.chart = args.chart or "bench-batch.png"
    _check_output("bench", args.chart, schema="png", overwrite=True, hint="")
    host_devices(args.devices)
    from .bench import benchmark_batch
    from .plot import batch_throughput

    def show(row):
        if not args.json:
            print(f"B = {row['batch']:4d}: {row['particle_steps_per_second']:.3g} particle-steps/s in total "
                  f"({row['devices']} device(s))", flush=True)

    r = benchmark_batch(args.batch, steps=args.steps or 500, repeats=args.repeats,
                        progress=show)
    batch_throughput(r, args.chart)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"single scene (same run): {r['single']:.3g} particle-steps/s; chart {args.chart}")
    return 0


def _sweep_spec(args):
    from .sweep import check_spec, grid_spec, scaled_grid

    average = args.cycles if args.cycles is not None else 30
    discard = args.discard if args.discard is not None else average
    common = dict(protocol=args.protocol, discard=discard, average=average, seed=args.seed,
                  n_grains=args.grains, dtype=args.dtype, variant=args.variant,
                  integrator=args.integrator, steps_per_contact=float(args.steps_per_contact))
    if args.seeds is not None:
        if args.seed != 0:
            _refuse("sweep", "give either --seed or --seeds")
        if len(args.seeds) > 1:
            common["seeds"] = args.seeds
        else:
            common["seed"] = args.seeds[0]
    if args.workers is not None and args.workers > 1 and args.devices is not None:
        _refuse("sweep", "--devices shards the batches of one process: it goes with --workers 1")
    if args.dask is not None and (args.workers is not None or args.devices is not None):
        _refuse("sweep", "--dask runs on the cluster's workers: leave out --workers and --devices")
    if args.dask is not None:
        _check_dask(args.dask)
    _check_grains("sweep", args.grains)
    if args.grid is not None:
        if args.frequencies or args.velocities:
            _refuse("sweep", "give either --grid or --frequencies and --velocities")
        if args.protocol != "fast":
            _refuse("sweep", "--grid is for fast cooling")
        import numpy as np

        a_lo, a_hi, na, w_lo, w_hi, nw = args.grid
        spec = scaled_grid(np.geomspace(a_lo, a_hi, na), np.geomspace(w_lo, w_hi, nw),
                           max_velocity=args.max_velocity, **common)
    else:
        _given_without("sweep", args, ("max_velocity",), "--grid")
        if not args.frequencies or not args.velocities:
            _refuse("sweep", "give --frequencies and --velocities (or --grid)")
        if len(args.frequencies) * len(args.velocities) > MAX_POINTS:
            _refuse("sweep", f"{len(args.frequencies) * len(args.velocities)} points, at most {MAX_POINTS}")
        spec = grid_spec(args.frequencies, args.velocities, **common)
    check_spec(spec)
    if max(spec.velocities) > MAX_VELOCITY or max(spec.frequencies) > MAX_FREQUENCY:
        _refuse("sweep", f"the grid reaches A omega = {max(spec.velocities):.3g} cm/s (at most {MAX_VELOCITY:g}) "
                         f"or f = {max(spec.frequencies):.3g} Hz (at most {MAX_FREQUENCY:g}): use --max-velocity")
    return spec


def _sweep_plan(args, spec):
    """Every point's steps, bounded from above (scene rules, step counter, ETA) before compute.

    dt depends on A omega, not on f (the impact speed the rule plans for is 2 A omega plus the
    fall over the box), so one scene per velocity at the lowest frequency gives every point's
    time step; over 40 velocities, the extreme ones stand for all (a bound, not the count)."""
    from . import paper_scene

    f_low = min(spec.frequencies)
    vs = sorted(set(spec.velocities))
    probe = vs if len(vs) <= 40 else [vs[0], vs[-1]]
    dt = {}
    for v in probe:
        scene = paper_scene(frequency=f_low, velocity=v, seed=spec.seed, n_grains=spec.n_grains,
                            dtype=spec.dtype, **spec.scene_options())
        dt[v] = float(scene.params.dt)
    shortest = min(dt.values())
    cycles = spec.discard + spec.average
    steps = [cycles * math.ceil(1.0 / (f * dt.get(v, shortest))) for f, v, _, _, _ in spec.members()]
    _guard_steps("sweep", steps, scene.config.n_total, args.max_hours)


def _open_store(args, spec):
    from .io import FileError
    from .sweep import SweepStore

    try:
        store = SweepStore.open(args.out, spec, resume=args.resume)
    except FileError as e:
        if e.kind == "exists":
            _refuse("sweep", f"{args.out} exists: pass --resume to continue that sweep, or choose another --out")
        if e.kind == "spec":
            _refuse("sweep", f"{e}".replace("choose another path", "choose another --out"))
        _refuse("sweep", str(e))
    if args.resume and not store.resumed:
        print(f"granjax sweep: --resume: no store at {args.out} yet; starting a fresh sweep", file=sys.stderr)
    return store


def _default_workers(args) -> int:
    """--workers, else one per usable core on a CPU and 1 on an accelerator (whose one device
    takes whole batches: --batch-size)."""
    if args.workers is not None or args.devices is not None or args.dask is not None:
        return args.workers or 1
    import jax

    return usable_cores() if jax.default_backend() == "cpu" else 1


def _check_dask(address):
    """--dask: dask.distributed installed, and a scheduler answering at a tcp:// or tls://
    address within granjax.schedule.DASK_CONNECT_TIMEOUT seconds (before any compute)."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        _refuse("sweep", "--dask needs dask.distributed: pip install 'granjax[dask]' (or 'dask[distributed]')")
    from .schedule import ClusterError, check_scheduler

    try:
        check_scheduler(address)
    except ClusterError as e:
        _refuse("sweep", f"--dask: {e}")


def _stored_so_far(path) -> str:
    """What an interrupted sweep leaves, read from the store on disk (the words after
    "interrupted")."""
    if not os.path.exists(path):
        return " before the first batch was stored; nothing written"
    from .sweep import read_store

    counts = read_store(path).counts()
    return f"; {counts['ok'] + counts['failed']} points are stored in {path}; rerun with --resume to continue"


def _cmd_sweep(args):
    spec = _sweep_spec(args)
    store = _open_store(args, spec)  # the writer lock, held from here to the end
    _on_interrupt(lambda: _stored_so_far(args.out))
    try:
        _sweep_plan(args, spec)
        if args.devices is not None:
            host_devices(args.devices)
        from .sweep import run_sweep

        workers = _default_workers(args)
        if args.batch_size is None:
            from .batch import default_batch_size

            args.batch_size = default_batch_size()
        try:
            run_sweep(store, batch_size=args.batch_size, progress=not args.no_progress, workers=workers,
                      dask=args.dask)
        except KeyboardInterrupt:
            done = store.counts()["ok"] + store.counts()["failed"]
            where = (f"{done} points are stored in {args.out}; rerun with --resume to continue"
                     if os.path.exists(args.out) else "before the first batch was stored; nothing written")
            print(f"granjax sweep: interrupted {where}", file=sys.stderr)
            return 130
    finally:
        store.close()
    counts = store.counts()
    if args.json:
        print(json.dumps({"out": args.out, **counts}))
    else:
        print(f"granjax sweep: {counts['ok']} points done, {counts['failed']} failed; written {args.out}")
        for r in store.records:
            if r["status"] == "failed":
                print(f"  failed: f = {r['frequency']:g} Hz, A omega = {r['velocity']:.4g} cm/s: "
                      f"{cli_terms(r['message'])}")
    return 0


def _given_for(args, kinds):
    """Refuse the movie and bed options given to a plot kind they do nothing for."""
    for name, used in (("quantity", ("movie", "bed")), ("frame", ("movie", "bed")), ("fps", ("movie",)),
                       ("stride", ("movie",)), ("snapshot", ("bed",))):
        if getattr(args, name) is not None and args.kind not in used:
            _refuse("plot", f"--{name} is for the {' and '.join(used)} plot{'s' if len(used) > 1 else ''}")
    if args.no_progress and args.kind != "movie":
        _refuse("plot", "--no-progress is for the movie")
    if args.x is not None and args.kind != "damping":
        _refuse("plot", "--x is for the damping plot")
    if args.point is not None and args.kind not in kinds:
        _refuse("plot", "--point is for the field plot and the bed of a sweep store")


def _input_kind(cmd, path, allowed):
    """The schema of an input file (one of ``allowed``), or one line saying what it is instead."""
    from .io import SCHEMA_NAMES, file_schema

    if os.path.isdir(path):
        _refuse(cmd, f"{path} is a folder, not {' or '.join(SCHEMA_NAMES[a] for a in allowed)}")
    if not os.path.exists(path):
        _refuse(cmd, f"no such file {path}")
    found = file_schema(path)
    if found not in allowed:
        what = SCHEMA_NAMES.get(found, "not a granjax file" if found is None else f"of schema {found}")
        _refuse(cmd, f"{path} is {what}, not {' or '.join(SCHEMA_NAMES[a] for a in allowed)}")
    return found


def _cmd_movie(args):
    import warnings

    from .export import load_snapshots
    from .io import RUN_SCHEMA
    from .movie import movie, movie_path

    if not args.out.lower().endswith((".mp4", ".gif")):
        _refuse("plot", f"--out: a movie must end in .mp4 or .gif, got {args.out!r}")
    _input_kind("plot", args.store, (RUN_SCHEMA,))
    snaps = load_snapshots(args.store)  # one line if the run file holds none
    path = movie_path(args.out)
    _check_output("plot", path, schema=os.path.splitext(path)[1][1:].lower(), overwrite=True, hint="")
    if path != args.out:
        print(f"granjax plot: ffmpeg is not on PATH: writing the GIF {path} instead of {args.out}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the fallback to GIF, said above in the CLI's words
        m = movie(snaps, args.out, quantity=args.quantity or "speed", frame=args.frame or "lab",
                  fps=args.fps or 10.0, stride=args.stride or 1, progress=not args.no_progress)
    print(f"written {m.path} ({m.frames} frames of {m.size[0]} x {m.size[1]} pixels, {m.writer})")
    return 0


def _sweep_point_snapshots(args):
    """The end state of sweep point --point as a Snapshots (radii, walls and drive from its scene)."""
    import numpy as np

    from .export import scene_snapshots
    from .sweep import columns, point_scene, read_store

    store = read_store(args.store)
    if args.point is None:
        _refuse("plot", "the bed of a sweep store needs --point K (the point whose end state is drawn)")
    cols, k = columns(store), args.point
    if k >= len(store.records):
        _refuse("plot", f"point {k} is not in {args.store} (it has {len(store.records)} points, 0 to "
                        f"{len(store.records) - 1})")
    if cols["status"][k] != "ok":
        _refuse("plot", f"point {k} of {args.store} was not run to the end (status {cols['status'][k]})")
    if "final_position" not in cols or not np.all(np.isfinite(cols["final_position"][k])):
        _refuse("plot", f"{args.store} keeps no end state of point {k} (written before sweep stores kept them)")
    rec = store.records[k]
    scene = point_scene(store.spec, rec["frequency"], rec["velocity"])
    if scene.n_grains != cols["final_position"].shape[1]:
        _refuse("plot", f"point {k}'s end state has {cols['final_position'].shape[1]} disks, its scene "
                        f"{scene.n_grains}")
    t = float(cols["final_time"][k])
    step = int(round(t / float(scene.params.dt)))
    return scene_snapshots(scene, [t], [step], cols["final_position"][k][None], cols["final_velocity"][k][None],
                           cols["final_spin"][k][None], path=args.store, source="final")


def _cmd_bed(args):
    from .export import load_snapshots
    from .io import RUN_SCHEMA, SWEEP_SCHEMA
    from .movie import bed

    _png_out(args.out)
    kind = _input_kind("plot", args.store, (RUN_SCHEMA, SWEEP_SCHEMA))
    if kind == SWEEP_SCHEMA:
        if args.snapshot is not None:
            _refuse("plot", "--snapshot is for a run file; a sweep store keeps each point's end state (--point)")
        snaps, index = _sweep_point_snapshots(args), 0
    else:
        if args.point is not None:
            _refuse("plot", "--point is for a sweep store; for a run file's snapshots use --snapshot")
        which = "final" if args.snapshot is None else "snapshots"
        snaps, index = load_snapshots(args.store, which=which), args.snapshot or 0
        if not -len(snaps) <= index < len(snaps):
            _refuse("plot", f"--snapshot {index} is out of range: {args.store} holds {len(snaps)} snapshots "
                            f"(0 to {len(snaps) - 1}, or -1 for the last)")
    _check_output("plot", args.out, schema="png", overwrite=True, hint="")
    bed(snaps, args.out, index, quantity=args.quantity or "speed", frame=args.frame or "lab")
    print(f"written {args.out}")
    return 0


def _png_out(path):
    try:
        _png_path(path)
    except argparse.ArgumentTypeError as e:
        _refuse("plot", f"--out: {e}")


def _cmd_plot(args):
    import numpy as np

    from . import plot
    from .sweep import columns, read_store

    _given_for(args, ("field", "bed"))
    if args.kind == "movie":
        return _cmd_movie(args)
    if args.kind == "bed":
        return _cmd_bed(args)
    _png_out(args.out)
    store = read_store(args.store)  # checked on open: one line if it is not a sound sweep store
    _check_output("plot", args.out, schema="png", overwrite=True, hint="")
    cols = columns(store)
    ok = cols["status"] == "ok"
    if not ok.any():
        _refuse("plot", f"{args.store} holds no finished point yet")
    if args.kind == "phase-diagram":
        plot.phase_diagram(cols, args.out)
    elif args.kind == "damping":
        plot.damping(cols, args.out, x=args.x or "velocity")
    else:
        if "field_vx" not in cols:
            _refuse("plot", f"{args.store} holds no velocity fields")
        k = args.point
        if k is None:
            v = np.where(ok, cols["max_collective_velocity"].astype(float), -np.inf)
            k = int(np.nanargmax(v))
        if k >= len(ok) or not ok[k]:
            _refuse("plot", f"point {k} is not a finished point of {args.store}")
        from .scene import PAPER_BOX as L
        cells = cols["field_vx"].shape[-1]
        centres = (np.arange(cells) + 0.5) * L / cells
        field = {"vx": cols["field_vx"][k], "vy": cols["field_vy"][k], "x": centres, "y": centres,
                 "occupancy": cols["field_occupancy"][k],
                 "max_collective_velocity": float(cols["max_collective_velocity"][k])}
        plot.velocity_field(field, args.out, title=f"f = {cols['frequency'][k]:g} Hz, "
                            f"A omega = {cols['velocity'][k]:.4g} cm/s")
    print(f"written {args.out}")
    return 0


# --- sensitivity and calibration (granjax.sensitivity, granjax.calibrate) -------------------

MAX_SEEDS = 1024
MAX_HOURS = number("hours", lo=0, lo_open=True)  # --max-hours
# granjax.sensitivity.DEFAULT_DISCARD (not imported here: JAX must not start before the checks)
SETTLE_CYCLES = 12
MAX_SENS_CYCLES = 10_000


def _param_list(text):
    from .sensitivity import PARAMETERS

    names = [t.strip() for t in text.split(",")]
    bad = [n for n in names if n not in PARAMETERS]
    if bad or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct names among {','.join(PARAMETERS)}, got {text!r}")
    return names


def _sensitivity_parsers(sub, grains):
    whole = number("a number of cycles", lo=0, hi=MAX_SENS_CYCLES, integer=True)
    s = sub.add_parser("sensitivity", help="d b / d theta at a drive point, with standard errors over seeds")
    s.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True), default=20.0)
    s.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True), default=600.0)
    s.add_argument("--params", type=_param_list, default=["gamma_n", "amplitude", "box_side"],
                   help="comma-separated parameters (default gamma_n,amplitude,box_side)")
    s.add_argument("--seeds", type=seed_set, default=tuple(range(8)), metavar="N|S1,S2,...",
                   help="8: seeds 0-7 (the default); 3,5,9: those seeds; at least 2")
    s.add_argument("--spinup", type=whole, default=10, help="cycles at the base parameters, once per seed")
    s.add_argument("--discard", type=whole, default=SETTLE_CYCLES,
                   help=f"cycles each perturbed copy settles (default {SETTLE_CYCLES}: the bed's relaxation, "
                        "docs/sensitivity.md)")
    s.add_argument("--average", type=number("a number of cycles", lo=1, hi=MAX_SENS_CYCLES, integer=True), default=4)
    s.add_argument("--rel-step", type=number("a relative step", lo=0, hi=0.5, lo_open=True), default=None,
                   help="h / theta for every parameter (default: per parameter, docs/sensitivity.md)")
    s.add_argument("--grains", type=grains, default=500)
    s.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    s.add_argument("--max-hours", type=MAX_HOURS, default=DEFAULT_MAX_HOURS,
                   help="refuse a request that would take longer even at the fastest known speed (default 24)")
    s.add_argument("--json", action="store_true")
    c = sub.add_parser("calibrate", help="fit the material to a restitution table (CSV)")
    c.add_argument("table", help="CSV (UTF-8) with a header: speed,e_n[,contact_time][,angle,e_t]")
    c.add_argument("--fit", default=None, help="comma-separated among gamma_n,modulus,gamma_s,mu "
                   "(default gamma_n,modulus with contact times, else gamma_n)")
    c.add_argument("--radius", type=number("a radius in cm", lo=RADIUS_RANGE[0], hi=RADIUS_RANGE[1]), default=1.0)
    c.add_argument("--accept-unconverged", action="store_true",
                   help="exit 0 with a fit that did not converge or whose errors exceed its values (default: exit 3)")
    c.add_argument("--max-hours", type=MAX_HOURS, default=DEFAULT_MAX_HOURS,
                   help="refuse a table that would take longer even at the fastest known speed (default 24)")
    c.add_argument("--json", action="store_true")
    _design_parser(sub, grains, whole)


def _bounds(text):
    """argparse type: ``box_side=80:120,wall_radius=0.6:1.5`` -> {name: (lo, hi)}, each bound a
    value the parameter can take (:func:`granjax.sensitivity.check_value`: box_side > 0, ...)."""
    from .scene import SceneError
    from .sensitivity import PARAMETERS, check_value

    out = {}
    for item in text.split(","):
        m = re.fullmatch(r"\s*(\w+)\s*=\s*([^:]+):(.+)", item)
        if not m or m.group(1) not in PARAMETERS or m.group(1) in out:
            raise argparse.ArgumentTypeError(f"expected NAME=LO:HI,... with distinct names among "
                                             f"{','.join(PARAMETERS)}, got {text!r}")
        lo, hi = (number(f"a bound of {m.group(1)}")(v.strip()) for v in (m.group(2), m.group(3)))
        if not hi > lo:
            raise argparse.ArgumentTypeError(f"{m.group(1)}: the upper bound must exceed the lower, got {item!r}")
        try:
            check_value(m.group(1), lo)
        except SceneError as e:
            raise argparse.ArgumentTypeError(f"{item.strip()}: {e}") from None
        out[m.group(1)] = (lo, hi)
    return out


def _design_parser(sub, grains, whole):
    d = sub.add_parser("design", help="maximise b at a drive point over geometry and material, by gradient")
    d.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True), default=20.0)
    d.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True), default=300.0)
    d.add_argument("--params", type=_param_list, default=["box_side", "wall_radius"],
                   help="comma-separated design parameters (default box_side,wall_radius)")
    d.add_argument("--bounds", type=_bounds, default=None, metavar="NAME=LO:HI,...",
                   help="bounds of every design parameter (default: its baseline value +- 20 %%)")
    d.add_argument("--objective", choices=("damping", "damping_per_mass"), default="damping",
                   help="b (default), or b per gram of grains (differs where the grains' mass changes: "
                        "radius_scale)")
    d.add_argument("--seeds", type=seed_set, default=tuple(range(4)), metavar="N|S1,S2,...",
                   help="seeds of the estimates (default 4: seeds 0-3; at least 2)")
    d.add_argument("--confirm-seeds", type=number("a number of seeds", lo=2, hi=MAX_SEEDS, integer=True),
                   default=None,
                   help="fresh seeds (10000, 10001, ...) of the confirmation (default: as many as --seeds)")
    d.add_argument("--spinup", type=whole, default=5, help="cycles at the baseline, once per seed (default 5)")
    d.add_argument("--discard", type=whole, default=SETTLE_CYCLES,
                   help=f"cycles each design settles (default {SETTLE_CYCLES})")
    d.add_argument("--average", type=number("a number of cycles", lo=1, hi=MAX_SENS_CYCLES, integer=True), default=4,
                   help="cycles averaged (default 4)")
    d.add_argument("--iterations", type=number("a number of iterations", lo=1, hi=1000, integer=True), default=5)
    d.add_argument("--learning-rate", type=number("a learning rate", lo=0, hi=1, lo_open=True), default=0.15,
                   help="Adam's first step in the bounds' scale (default 0.15; decays by 0.7 an iteration)")
    d.add_argument("--grains", type=grains, default=500)
    d.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    d.add_argument("--out", type=_out_path, default="granjax-design.h5",
                   help="the path store, written after every iteration (default granjax-design.h5)")
    d.add_argument("--resume", action="store_true", help="continue the design in --out")
    d.add_argument("--plot", type=_png_path, default=None, help="draw the path and the confirmation (PNG)")
    d.add_argument("--json", action="store_true", help="print the result as one JSON object")
    d.add_argument("--max-hours", type=MAX_HOURS, default=DEFAULT_MAX_HOURS,
                   help="refuse a design that would take longer even at the fastest known speed (default 24)")


def _guard_design(args):
    """Refuse before any compute a design whose bounds reach a bed that cannot exist (the
    grains fill more of the smallest box, or at the largest radius_scale, than random placement
    reaches: :func:`granjax.build.check_fill`) or whose cost is past --max-hours."""
    from .build import check_fill
    from .scene import PAPER_BOX, PAPER_RADII, SceneError

    bounds = args.bounds or {n: (0.8 * v, 1.2 * v) for n, v in (("box_side", PAPER_BOX), ("radius_scale", 1.0))
                             if n in args.params}  # the default: the baseline +- 20 %
    box, scale = bounds.get("box_side", (PAPER_BOX,))[0], bounds.get("radius_scale", (1.0, 1.0))[1]
    try:
        check_fill(args.grains, (PAPER_RADII[0] * scale, PAPER_RADII[1] * scale), box)
    except SceneError as e:
        _refuse("design", f"--bounds reach a bed that cannot exist (box_side {box:g}, radius_scale {scale:g}): {e}")
    seeds, members = len(args.seeds), 2 * len(args.params) + 1
    confirm = args.confirm_seeds or seeds
    runs = [(args.spinup, seeds), (args.discard + args.average, seeds * members * args.iterations),
            (args.spinup + args.discard + args.average, 2 * confirm)]
    _guard_cycles("design", args, runs, ("cycles (--spinup, --discard, --average)",
                                         "--seeds, --params, --iterations, --confirm-seeds or cycles"))


def _cmd_design(args):
    from . import SimulationError
    from .design import design
    from .io import DESIGN_SCHEMA

    _check_grains("design", args.grains)
    if len(args.seeds) < 2:
        _refuse("design", "--seeds: at least 2 (a standard error over seeds)")
    if args.bounds is not None and set(args.bounds) != set(args.params):
        _refuse("design", f"--bounds: give bounds for exactly the --params {','.join(args.params)}")
    _guard_design(args)
    if os.path.exists(args.out) and not args.resume:
        _refuse("design", f"{args.out} exists: pass --resume to continue that design, or choose another --out")
    _check_output("design", args.out, schema=DESIGN_SCHEMA, overwrite=True, hint="")
    if args.plot:
        _check_output("design", args.plot, schema="png", overwrite=True, hint="")
    try:
        r = design(args.frequency, args.velocity, params=tuple(args.params), bounds=args.bounds,
                   objective=args.objective, seeds=list(args.seeds), spinup=args.spinup, discard=args.discard,
                   average=args.average, iterations=args.iterations, learning_rate=args.learning_rate,
                   store=args.out, confirm_seeds=args.confirm_seeds or len(args.seeds), n_grains=args.grains,
                   dtype=args.dtype)
    except SimulationError as e:
        print(f"granjax design: {cli_terms(e)} (the path so far is in {args.out}; --resume continues it)",
              file=sys.stderr)
        return EXIT_UNSTABLE
    if args.plot:
        from . import plot

        plot.design_path(r, args.plot)
    if args.json:
        print(json.dumps(r))
        return 0
    for k, step in enumerate(r["path"]):
        where = ", ".join(f"{n} = {v:.4g}" for n, v in step["theta"].items())
        print(f"  {k}: {where}: {r['objective']} {step['objective']:.4g} +- {step['objective_stderr']:.2g}")
    c = r["confirmation"]
    print(f"confirmed on {len(c['seeds'])} fresh seeds: b {c['baseline_damping']:.4g} +- {c['baseline_stderr']:.2g} "
          f"-> {c['optimum_damping']:.4g} +- {c['optimum_stderr']:.2g} 1/s, gain {c['gain']:.3f} +- "
          f"{c['gain_stderr']:.3f} ({r['wall_seconds']:.0f} s); written {args.out}"
          + (f" and {args.plot}" if args.plot else ""))
    return 0


def _cmd_sensitivity(args):
    from . import SimulationError
    from .sensitivity import sensitivity

    _check_grains("sensitivity", args.grains)
    if len(args.seeds) < 2:
        _refuse("sensitivity", "--seeds: at least 2 (a standard error over seeds)")
    seeds, members = len(args.seeds), 2 * len(args.params) + 1  # a seed's batch: the base and theta +- h
    _guard_cycles("sensitivity", args, [(args.spinup, seeds), (args.discard + args.average, seeds * members)],
                  ("cycles (--spinup, --discard, --average)", "--seeds, --params or cycles (--spinup, --discard, "
                                                              "--average)"))
    try:
        r = sensitivity(args.frequency, args.velocity, params=tuple(args.params), seeds=list(args.seeds),
                        spinup=args.spinup, discard=args.discard, average=args.average, rel_step=args.rel_step,
                        n_grains=args.grains, dtype=args.dtype)
    except SimulationError as e:
        print(f"granjax sensitivity: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"b = {r['damping']:.4g} +- {r['damping_stderr']:.2g} 1/s over {len(r['seeds'])} seeds "
          f"({r['wall_seconds']:.0f} s)")
    for name, v in r["sensitivity"].items():
        print(f"  d b / d {name:12s} {v['value']:+.4g} +- {v['stderr']:.2g}   elasticity {v['elasticity']:+.3g}")
    return 0


def _cmd_calibrate(args):
    from .calibrate import ITERATIONS, MATERIAL, calibrate, doubts, read_table, rollout_steps

    table = read_table(args.table)  # checked: UTF-8 text, columns, rows, physical ranges
    if args.fit is None:
        fit = ("gamma_n", "modulus") if "contact_time" in table else ("gamma_n",)
    else:
        fit = tuple(t.strip() for t in args.fit.split(","))
        if not fit or any(f not in MATERIAL for f in fit):
            _refuse("calibrate", f"--fit: names among {','.join(MATERIAL)}, got {args.fit!r}")
    # every impact is a two-disk rollout at each L-BFGS iteration (at least one evaluation each)
    per_impact = rollout_steps() * ITERATIONS
    _guard_total("calibrate", per_impact, per_impact * table["speed"].size, 2, args.max_hours,
                 ("impacts", "impacts (rows of the table)"))
    r = calibrate(table, fit=fit, radius=args.radius)
    doubt = doubts(r)
    if args.json:
        print(json.dumps(r))
    else:
        for name in r["fit"]:
            print(f"{name:10s} {r['values'][name]:.6g} +- {r['stderr'][name]:.2g}")
        print(f"residual rms {r['residual_rms']:.3g} over {r['n_values']} values"
              + (f"; NOT TO BE TRUSTED: {'; '.join(doubt)}" if doubt else ""))
    if not doubt:
        return 0
    accepted = " (accepted: --accept-unconverged)" if args.accept_unconverged else \
        " (exit 3; --accept-unconverged takes it anyway)"
    print(f"granjax calibrate: the fit is not to be trusted: {'; '.join(doubt)}{accepted}", file=sys.stderr)
    return 0 if args.accept_unconverged else EXIT_UNSTABLE


def _cmd_export(args):
    from .export import load_snapshots, output_path, write_extxyz, write_xdmf
    from .io import RUN_SCHEMA

    if args.format == "xdmf":
        if args.frame is not None or args.no_walls:
            _refuse("export", f"--{'frame' if args.frame is not None else 'no-walls'} is for --format extxyz "
                              "(the XDMF sidecar names the stored container-frame arrays)")
        suffixes = (".xdmf", ".xmf")
    else:
        suffixes = (".xyz", ".extxyz")
    if args.out is not None and not args.out.lower().endswith(suffixes):
        _refuse("export", f"--out: --format {args.format} must end in {' or '.join(suffixes)}, got {args.out!r}")
    _input_kind("export", args.run_file, (RUN_SCHEMA,))
    load_snapshots(args.run_file)  # one line if the run file holds none
    out = output_path(args.run_file, args.format, args.out)
    _check_output("export", out, schema=args.format, overwrite=True, hint="")
    if args.format == "xdmf":
        write_xdmf(args.run_file, out)
    else:
        write_extxyz(args.run_file, out, frame=args.frame or "container", walls=not args.no_walls)
    print(f"written {out}")
    return 0


# --- interrupts ------------------------------------------------------------------------------

COMMANDS = ("run", "collide", "bench", "sweep", "plot", "export", "sensitivity", "calibrate", "design")


class Interrupts:
    """SIGINT and SIGTERM at any moment of a command (JAX compiling included): one line on
    stderr, the worker processes ended, exit 128 + the signal (130, 143).

    Why not Python's KeyboardInterrupt: it is raised wherever the main thread next runs Python
    code, which may be a garbage-collection callback of XLA (there it is swallowed with a
    traceback and the run goes on) or the end of a long compilation; and a return from main()
    then finalises the interpreter while XLA's threads still run, which can segfault. Here the
    Python handlers do nothing: the signal's number wakes a watcher thread
    (``signal.set_wakeup_fd``), which writes the line and leaves by ``os._exit``. A file being
    written stays under its ``.partial`` name (removed at the next start); a finished one is
    whole (written by rename). ``note``: a function giving the command's words after
    "interrupted" (a sweep: how many points are stored)."""

    active = None  # the instance main() installed, if any

    def __init__(self, command=None):
        self.command, self.note, self._old = command, None, None

    def __enter__(self):
        import signal
        import socket
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self  # handlers can only be set from the main thread
        self._read, self._write = socket.socketpair()
        self._write.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._write.fileno(), warn_on_full_buffer=False)
        self._old = {sig: signal.signal(sig, lambda *_: None) for sig in (signal.SIGINT, signal.SIGTERM)}
        threading.Thread(target=self._watch, name="granjax-interrupts", daemon=True).start()
        Interrupts.active = self
        return self

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            for sig, handler in self._old.items():
                signal.signal(sig, handler)
            signal.set_wakeup_fd(self._old_fd)
            self._write.close()  # the watcher reads the end of its socket and returns
            Interrupts.active = None

    def _watch(self):
        import signal

        while True:
            try:
                data = self._read.recv(64)
            except OSError:
                return
            if not data:
                self._read.close()
                return
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self.leave(signum)

    def leave(self, signum):
        """Write the line, end the worker processes, exit 128 + ``signum`` (no finalisation)."""
        import multiprocessing
        import signal

        try:
            note = self.note() if self.note is not None else ""
        except Exception:  # noqa: BLE001 (the line must come whatever the note does)
            note = ""
        name = f"granjax {self.command}" if self.command else "granjax"
        how = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
        for child in multiprocessing.active_children():
            child.terminate()
        try:
            sys.stdout.flush()
            sys.stderr.write(("\n" if sys.stderr.isatty() else "") + f"{name}: interrupted{how}{note}\n")
            sys.stderr.flush()
        finally:
            os._exit(128 + signum)


def _on_interrupt(note):
    """Let the line of an interrupt say ``note()`` after "interrupted" (when main() watches)."""
    if Interrupts.active is not None:
        Interrupts.active.note = note


def main(argv=None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    with Interrupts(next((w for w in words[:1] if w in COMMANDS), None)):
        return _main(argv)


def _main(argv=None) -> int:
    import jax

    # the command's own setting (importing granjax changes none): float64 scenes and the
    # float64 energy ledger need JAX's 64-bit types
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
    except _UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_USAGE
    from .io import WriteError
    from .scene import SceneError

    try:
        return {"run": _cmd_run, "collide": _cmd_collide, "bench": _cmd_bench, "sweep": _cmd_sweep,
                "plot": _cmd_plot, "export": _cmd_export,
                "sensitivity": _cmd_sensitivity, "calibrate": _cmd_calibrate,
                "design": _cmd_design}[args.command](args)
    except WriteError as e:  # the disk took nothing: the result is in the rescue folder
        print(f"granjax {args.command}: {e}", file=sys.stderr)
        return EXIT_WRITE
    except SceneError as e:  # io.FileError included
        print(f"granjax {args.command}: {cli_terms(e)}", file=sys.stderr)
        return EXIT_USAGE
    except _UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"granjax {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        while _HELD:
            _HELD.pop().release()


if __name__ == "__main__":
    sys.exit(main())
