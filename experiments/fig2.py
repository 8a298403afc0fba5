"""Fig. 2 of Saluena, Poeschel and Esipov (1999): the maximum collective velocity V over A omega.

V is the longest arrow of the cycle-averaged velocity field (Fig. 1), for f = 5, 10, 20, 40,
80 Hz; A omega from 2000 cm/s down to 10 cm/s, divided by 1.2 per point; fast cooling by
default (30 cycles discarded, 30 averaged). The onset of convection (A omega)_cr is estimated
per frequency over the steady points: walking down in A omega from the rolls (the largest
V / A omega), the last point with V >= threshold * A omega (:func:`granjax.fit.critical_velocity`). Writes <out-dir>/fig2.h5, fig2.csv and fig2.png.

    python experiments/fig2.py --quick            # seconds: 60 grains, 1 + 1 cycles, 2 points
    python experiments/fig2.py                    # the paper's frequencies and range
"""
from __future__ import annotations

import os
import statistics
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402

FULL = dict(frequencies=[5.0, 10.0, 20.0, 40.0, 80.0], velocities=None, discard=30.0, average=30.0, grains=500,
            start_velocity=2000.0, stop_velocity=10.0)
QUICK = dict(frequencies=[40.0], velocities=[300.0, 30.0], discard=1.0, average=1.0, grains=60,
             start_velocity=300.0, stop_velocity=30.0)
THRESHOLD = 0.5  # = granjax.fit.ONSET_THRESHOLD (not imported here: the import of granjax is slow)
# V of a bed still relaxing from its start is not the steady flow
MAX_MISMATCH = common.STEADY_MISMATCH


def critical_by_frequency(rows, threshold=THRESHOLD, max_mismatch=MAX_MISMATCH):
    """{frequency: (A omega)_cr or None} from the ok, steady rows (see granjax.fit.critical_velocity).

    Steady: the two dissipation estimates agree within ``max_mismatch`` (at 40 and 80 Hz the
    slow fast-cooling points are not: their V is the fluidized start still settling)."""
    from granjax.fit import critical_velocity

    out = {}
    for f in sorted({r["frequency"] for r in rows}):
        sel = [r for r in rows if r["frequency"] == f and r["status"] == "ok"
               and (max_mismatch is None or r["power_mismatch"] <= max_mismatch)]
        out[f] = critical_velocity([r["velocity"] for r in sel], [r["max_collective_velocity"] for r in sel],
                                   threshold=threshold)
    return out


def main(argv=None):
    p = common.parser(__doc__.splitlines()[0], quick=QUICK, full=FULL)
    p.add_argument("--start-velocity", type=float, help="largest A omega when --velocities is not given "
                   "(full: 2000)")
    p.add_argument("--stop-velocity", type=float, help="smallest A omega, reached by dividing by --factor (full: 10)")
    p.add_argument("--factor", type=float, default=1.2, help="ratio of successive A omega (default 1.2)")
    p.add_argument("--protocol", choices=("fast", "slow"), default="fast", help="cooling protocol (default fast)")
    p.add_argument("--threshold", type=float, default=THRESHOLD,
                   help=f"onset of convection: V >= threshold * A omega (default {THRESHOLD})")
    args = common.resolve(p.parse_args(argv), quick=QUICK, full=FULL)
    if args.velocities is None:
        args.velocities = common.velocity_grid(args.start_velocity, args.stop_velocity, args.factor)
    total = len(args.frequencies) * len(args.velocities)
    rec = common.Recorder(args.out_dir, "fig2", args, total)
    print(f"fig2 ({args.mode}, {args.protocol} cooling): {total} points, {args.grains} grains, "
          f"{args.discard:g} + {args.average:g} cycles", flush=True)
    common.run_points(rec, args, args.frequencies, args.velocities, args.protocol)

    critical = critical_by_frequency(rec.rows, args.threshold)
    for f, v in critical.items():
        print(f"fig2: f = {f:g} Hz: onset of convection (V >= {args.threshold:g} A omega) at "
              + (f"A omega = {v:.4g} cm/s" if v is not None else "no bracketed jump on this grid"), flush=True)
    found = [v for v in critical.values() if v is not None]

    from granjax import plot

    png = os.path.join(args.out_dir, "fig2.png")
    plot.collective_velocity(rec.rows, png, critical=statistics.median(found) if found else None)
    common.finish(rec, [png])
    return 0


if __name__ == "__main__":
    sys.exit(main())
