"""Fig. 4 of Saluena, Poeschel and Esipov (1999): the damping b over the scaled (A, omega) plane.

A log-spaced grid of scaled amplitudes A/L and scaled frequencies omega/sqrt(g/L) (the
paper's note [10]), fast cooling at every point, run as one batched, resumable sweep
(:mod:`granjax.sweep`); b drawn in grey scale with the regime lines Gamma = 1,
A omega = sqrt(R g), A omega = sqrt(L g) and A = L (:func:`granjax.plot.phase_diagram`).

Writes <out-dir>/fig4-sweep.h5 (the sweep store: every point, its parameters, observables,
status), fig4.csv (the same points as a table) and fig4.png.

    python experiments/fig4.py --quick      # CI-sized: 30 grains, 2 x 2 points, 1 + 1 cycles
    python experiments/fig4.py              # 6 x 6 grid (A omega <= 2000 cm/s), 500 grains, 10 + 10 cycles
    python experiments/fig4.py --resume     # continue an interrupted run
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import time

import numpy as np

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402

# scaled frequency 5..160 is f = 2.5..80 Hz in the paper's box; A/L from 1e-3 to 0.5
FULL = dict(amplitudes=(1e-3, 0.5, 6), frequencies=(5.0, 160.0, 6), discard=10, average=10, grains=500)
QUICK = dict(amplitudes=(0.01, 0.05, 2), frequencies=(40.0, 80.0, 2), discard=1, average=1, grains=30)
COLUMNS = ("frequency", "velocity", "amplitude", "gamma", "scaled_amplitude", "scaled_frequency", "damping",
           "damping_lab_frame", "wall_power", "dissipation_power", "power_mismatch", "max_collective_velocity",
           "balance_error", "max_overlap", "dt", "steps", "status", "message", "n_seeds", "damping_stderr")


def _range(text):
    try:
        lo, hi, n = text.split(":")
        out = (float(lo), float(hi), int(n))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO:HI:N, got {text!r}") from None
    if not (0 < out[0] <= out[1] and out[2] >= 1):
        raise argparse.ArgumentTypeError(f"expected 0 < LO <= HI and N >= 1, got {text!r}")
    return out


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="CI-sized run (seconds)")
    p.add_argument("--amplitudes", type=_range, help="A/L as LO:HI:N, log-spaced (full: 0.001:0.5:6)")
    p.add_argument("--frequencies", type=_range, help="omega/sqrt(g/L) as LO:HI:N, log-spaced (full: 5:160:6)")
    for name, done in (("discard", "discarded"), ("average", "averaged")):
        p.add_argument(f"--{name}", type=int, help=f"cycles {done} per point (full: 10)")
    p.add_argument("--grains", type=int, help="number of grains (full: 500)")
    p.add_argument("--max-velocity", type=float, default=2000.0,
                   help="drop grid points with A omega above this (cm/s; default 2000, the paper's range)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=common.seed_set, default=None, metavar="N|S1,S2,...",
                   help="a seed ensemble (as granjax sweep --seeds): the store keeps every seed's record, the CSV "
                        "and the plot the mean over seeds (damping_stderr, n_seeds)")
    # float64: the grid's slowest drives (A omega ~ 2 cm/s) are below what float32 resolves
    # in a 100 cm box (make_scene refuses them in float32)
    p.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    p.add_argument("--batch-size", type=int, default=None,
                   help="points per batch (default: on a CPU one per host device, i.e. per core; else 16)")
    p.add_argument("--devices", type=int, default=None,
                   help="on a CPU with --workers 1: host devices to shard each batch over in one process")
    common.add_workers(p)
    p.add_argument("--resume", action="store_true", help="continue the store of an interrupted run")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
    return p


def write_table(csv_path, cols, n):
    """fig4.csv: the ``n`` points of the store's columns ``cols`` (:data:`COLUMNS`), atomically."""
    from granjax.files import atomic_text

    def write_csv(fh):
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for k in range(n):
            w.writerow([cols[c][k] if c in cols else "" for c in COLUMNS])

    atomic_text(csv_path, write_csv)


def main(argv=None):
    args = build_parser().parse_args(argv)
    for k, v in (QUICK if args.quick else FULL).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if (args.discard < 0 or args.average < 1 or args.grains < 1
            or (args.batch_size is not None and args.batch_size < 1)
            or (args.devices is not None and args.devices < 1)):
        common.usage_error("need --discard >= 0, --average >= 1, --grains >= 1, --batch-size >= 1, --devices >= 1")
    batch = common.default_batch_size(args.devices)  # host devices first, before JAX starts
    if args.batch_size is None:
        args.batch_size = batch
    args.workers = common.default_workers(args)

    from granjax import SceneError, plot
    from granjax import sweep as sw

    amplitudes = np.geomspace(args.amplitudes[0], args.amplitudes[1], args.amplitudes[2])
    frequencies = np.geomspace(args.frequencies[0], args.frequencies[1], args.frequencies[2])
    try:
        seed = args.seeds[0] if args.seeds else args.seed
        spec = sw.scaled_grid(amplitudes, frequencies, discard=args.discard, average=args.average, seed=seed,
                              n_grains=args.grains, dtype=args.dtype, max_velocity=args.max_velocity,
                              seeds=tuple(args.seeds) if args.seeds and len(args.seeds) > 1 else ())
    except SceneError as e:
        common.usage_error(str(e))
    os.makedirs(args.out_dir, exist_ok=True)
    path = os.path.join(args.out_dir, "fig4-sweep.h5")
    if os.path.exists(path) and not args.resume:
        os.remove(path)
    try:
        store = sw.SweepStore.open(path, spec, resume=True)
    except SceneError as e:
        common.usage_error(str(e))
    n = len(spec.frequencies)
    print(f"fig4: {n} points ({len(frequencies)} frequencies x {len(amplitudes)} amplitudes, A omega <= "
          f"{args.max_velocity:g} cm/s), {args.grains} grains, "
          f"{args.discard} + {args.average} cycles, {len(store.pending())} to run", flush=True)
    t0 = time.perf_counter()
    sw.run_sweep(store, batch_size=args.batch_size, progress=True, workers=args.workers, dask=args.dask)
    wall = time.perf_counter() - t0

    cols = sw.columns(store)
    csv_path = os.path.join(args.out_dir, "fig4.csv")
    write_table(csv_path, cols, n)
    png = os.path.join(args.out_dir, "fig4.png")
    plot.phase_diagram(cols, png)
    counts = store.counts()
    print(f"fig4: {counts['ok']} points ok, {counts['failed']} failed, {wall:.0f} s in this run; wrote {path}, "
          f"{csv_path}, {png}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
