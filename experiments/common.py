"""What the figure scripts share: arguments, running points with the library's protocols,
recording every point (failed ones too) to HDF5 and CSV as the run goes.

The scripts run no simulation loop of their own: every point goes through the library's
sweep engine (:mod:`granjax.sweep`: fast-cooling batches and slow-cooling chains as tasks on
one worker process per core by default, ``--workers``, or a Dask cluster, ``--dask``), whose store ``<out-dir>/<script>-<protocol>-sweep.h5`` makes
an interrupted script resumable (``--resume``).
Units are CGS (cm, g, s).

This file holds the arguments; the points (their columns, the recorder, the sweeps, the CSV
reader) are in common_points.py, and re-exported here: scripts use ``common.NAME`` for both.
"""
from __future__ import annotations

import argparse
import math

import jax

jax.config.update("jax_enable_x64", True)  # the scripts' own setting: float64 scenes and ledgers

from granjax.constants import DEFAULT_VARIANT, DTYPES  # noqa: E402
from granjax.constants import INTEGRATORS, VARIANT_NAMES  # noqa: E402
# Bounds of the options, as the granjax command's (granjax.cli).
from granjax.constants import MAX_BATCH, MAX_CYCLES, MAX_SEED, MAX_STEPS_PER_CONTACT  # noqa: E402

from granjax.cli.args import device_count as devices, number, seed_set  # noqa: E402,F401  (the command's types)

from experiments.common_points import (  # noqa: E402,F401  (the points: columns, recorder, sweeps, CSV)
    COLUMN_DEFAULTS, COLUMNS, DEFAULT_OUT_DIR, SCHEMA, STEADY_MISMATCH, TEXT_COLUMNS, Recorder, describe, finish,
    ok_rows, read_csv, run_points, run_protocols, same, stepping, usage_error, write_json)


# --- arguments ---------------------------------------------------------------------------


def float_list(text):
    """argparse type: "5,10,20" or "5 10 20" -> [5.0, 10.0, 20.0] (no empty items)."""
    if any(not t.strip() for t in text.split(",")):
        raise argparse.ArgumentTypeError(f"empty item in {text!r}")
    try:
        values = [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as the granjax command
        usage_error(f"{message} (see --help)")


def parser(description, *, quick, full):
    """The arguments every figure script takes. ``quick`` and ``full`` are the defaults of
    the two modes (dicts keyed like the arguments); an option given explicitly wins."""

    def mode_help(key, unit=""):
        return f"(quick: {_fmt(quick[key])}{unit}; full: {_fmt(full[key])}{unit})"

    p = _Parser(description=description)
    p.add_argument("--quick", action="store_true",
                   help="CI-sized run: few grains, 1 discarded + 1 averaged cycle, 2-3 points (seconds)")
    p.add_argument("--frequencies", type=float_list, metavar="F1,F2,...",
                   help="drive frequencies f in Hz " + mode_help("frequencies"))
    p.add_argument("--velocities", type=float_list, metavar="V1,V2,...",
                   help="velocity amplitudes A omega in cm/s " + mode_help("velocities"))
    cycles = number("a number of cycles", lo=0, hi=MAX_CYCLES)
    p.add_argument("--discard", type=cycles, help="cycles discarded at each point " + mode_help("discard"))
    p.add_argument("--average", type=cycles, help="cycles averaged at each point " + mode_help("average"))
    p.add_argument("--grains", type=number("a number of grains", lo=1, integer=True),
                   help="number of grains " + mode_help("grains"))
    p.add_argument("--seed", type=number("an integer seed", lo=0, hi=MAX_SEED, integer=True), default=0,
                   help="seed of the fluidized start (default 0)")
    p.add_argument("--seeds", type=seed_set, default=None, metavar="N|S1,S2,...",
                   help="a seed ensemble, as granjax sweep --seeds: 8 runs every point with seeds 0-7, 3,5,9 with "
                        "those; the store keeps every seed's record, the CSV, the fits and the plots the mean over "
                        "seeds with its standard error (damping_stderr)")
    # float64: the slowest drives of the paper (A omega below ~24 cm/s) are refused in float32
    # (positions in a 100 cm box cannot resolve a step of the container there)
    p.add_argument("--dtype", choices=DTYPES, default="float64", help="default float64")
    p.add_argument("--out-dir", default=DEFAULT_OUT_DIR, help="output folder (default experiments/results)")
    p.add_argument("--batch-size", type=number("a batch size", lo=1, hi=MAX_BATCH, integer=True), default=None,
                   help="points per batch of the sweep engine (default: on a CPU one per host device, "
                        "i.e. one scene per core; on an accelerator 16)")
    p.add_argument("--devices", type=devices, default=None,
                   help="on a CPU with --workers 1: host devices to shard each batch over in one process")
    add_workers(p)
    p.add_argument("--variant", default=DEFAULT_VARIANT, choices=VARIANT_NAMES,
                   help="a reading of the paper where it is ambiguous (granjax.build.VARIANTS; default literal)")
    p.add_argument("--integrator", default=COLUMN_DEFAULTS["integrator"], choices=INTEGRATORS,
                   help="time-stepping scheme (default verlet; README, 'Speed against accuracy': "
                        "gear with --steps-per-contact 20 is the fast setting for b)")
    p.add_argument("--steps-per-contact", type=number("a number of steps", lo=0, hi=MAX_STEPS_PER_CONTACT,
                                                      lo_open=True), default=COLUMN_DEFAULTS["steps_per_contact"],
                   help="dt = t_c / this (default 50, the library's)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep stores of an interrupted run of the same script and options")
    return p


def add_workers(p):
    """--workers and --dask, as the granjax sweep command's (:func:`granjax.cli.args.worker_count`)."""
    from granjax.cli.args import dask_address, worker_count

    p.add_argument("--workers", type=worker_count, default=None,
                   help="worker processes of the sweep engine, a point or chain each at a time, longest first "
                        "(default: one per usable core on a CPU, 1 on an accelerator; 1: in this process)")
    p.add_argument("--dask", type=dask_address, default=None, metavar="tcp://HOST:8786|local:N",
                   help="run the points on a Dask cluster instead (docs/sweeps.md)")


def default_workers(args) -> int:
    """--workers, else one per usable core on a CPU and 1 on an accelerator. Starts JAX: call
    it after :func:`default_batch_size`."""
    if args.dask is not None and (args.workers is not None or args.devices is not None):
        usage_error("--dask runs on the cluster's workers: leave out --workers and --devices")
    if args.workers is not None and args.workers > 1 and args.devices is not None:
        usage_error("--devices shards the batches of one process: it goes with --workers 1")
    if args.dask is not None:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            usage_error("--dask needs dask.distributed: pip install 'granjax[dask]'")
    if args.workers is not None or args.devices is not None or args.dask is not None:
        return args.workers or 1
    from granjax.schedule import usable_cores

    return usable_cores() if jax.default_backend() == "cpu" else 1


def _fmt(value):
    if value is None:
        return "the --start-velocity/--stop-velocity grid"
    if isinstance(value, (list, tuple)):
        return ",".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def resolve(args, *, quick, full):
    """Fill the options left out with the defaults of the chosen mode; check them."""
    defaults = quick if args.quick else full
    for key, value in defaults.items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    problems = []
    if args.discard < 0:
        problems.append(f"--discard must be >= 0, got {args.discard}")
    if args.average <= 0:
        problems.append(f"--average must be > 0, got {args.average}")
    from granjax.cli import max_grains

    if not 1 <= args.grains <= max_grains():
        problems.append(f"--grains must lie in 1..{max_grains()} (what fits the paper's box), got {args.grains}")
    if args.discard != int(args.discard) or args.average != int(args.average):
        problems.append("--discard and --average must be whole numbers of cycles")
    if args.batch_size is not None and args.batch_size < 1:
        problems.append(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.devices is not None and args.devices < 1:
        problems.append(f"--devices must be >= 1, got {args.devices}")
    if not (math.isfinite(args.steps_per_contact) and args.steps_per_contact > 0):
        problems.append(f"--steps-per-contact must be a positive number, got {args.steps_per_contact:g}")
    if getattr(args, "seeds", None) is not None:
        if args.seed != 0:
            problems.append("give either --seed or --seeds")
        if len(args.seeds) == 1:  # one seed: the single-seed run of that seed
            args.seed, args.seeds = args.seeds[0], None
    if problems:
        usage_error("; ".join(problems))
    args.mode = "quick" if args.quick else "full"
    batch = default_batch_size(args.devices)
    if args.batch_size is None:
        args.batch_size = batch
    args.workers = default_workers(args)
    return args


def default_batch_size(devices=None):
    """With ``devices``, split a CPU into that many host devices (an ``XLA_FLAGS`` setting of
    the user's wins), as ``granjax sweep --devices`` does; return the default batch: one scene
    per device on a CPU (one: a worker's batch), 16 on an accelerator
    (:func:`granjax.batch.default_batch_size`). Must run before JAX starts its backend."""
    from granjax.cli.args import host_devices

    if devices is not None:
        host_devices(devices)
    from granjax.batch import default_batch_size as per_device

    return per_device()


def velocity_grid(start, stop, factor=1.2):
    """A omega from ``start`` down to >= ``stop``, divided by ``factor`` each time (cm/s):
    the library's slow-cooling rule (:func:`granjax.protocols.slow_cooling_amplitudes`)."""
    from granjax import SceneError
    from granjax.protocols import slow_cooling_amplitudes

    omega = 2 * math.pi  # at f = 1 Hz amplitudes and velocities differ by 2 pi
    try:
        return [a * omega for a in slow_cooling_amplitudes(start, stop, 1.0, factor, end_on_stop=False)]
    except SceneError as e:
        usage_error(f"--start-velocity {start:g}, --stop-velocity {stop:g}, --factor {factor:g}: {e}")


