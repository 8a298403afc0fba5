"""Fig. 1 of Saluena, Poeschel and Esipov (1999): cycle-averaged velocity fields.

f = 20 Hz and A omega = 1900, 1250, 600, 100, 15 cm/s, fast cooling (30 cycles discarded, 30
averaged): the convection rolls of the liquid regime, the gas above, the frozen solid below.
Writes <out-dir>/fig1.h5 (points table and the fields), fig1.csv and fig1.png (one quiver
panel per point).

    python experiments/fig1.py --quick            # seconds: 60 grains, 1 + 1 cycles, 2 points
    python experiments/fig1.py                    # the paper's parameters
"""
from __future__ import annotations

import os
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402

FULL = dict(frequencies=[20.0], velocities=[1900.0, 1250.0, 600.0, 100.0, 15.0], discard=30.0, average=30.0,
            grains=500)
QUICK = dict(frequencies=[20.0], velocities=[1250.0, 100.0], discard=1.0, average=1.0, grains=60)


def main(argv=None):
    p = common.parser(__doc__.splitlines()[0], quick=QUICK, full=FULL)
    args = common.resolve(p.parse_args(argv), quick=QUICK, full=FULL)
    total = len(args.frequencies) * len(args.velocities)
    rec = common.Recorder(args.out_dir, "fig1", args, total)
    print(f"fig1 ({args.mode}): {total} points, {args.grains} grains, {args.discard:g} + {args.average:g} cycles",
          flush=True)
    rows = common.run_points(rec, args, args.frequencies, args.velocities, "fast", keep_field=True)

    from granjax import plot

    letters = "abcdefghijklmnopqrstuvwxyz"
    titles = [f"({letters[k % 26]}) {r['frequency']:g} Hz, A$\\omega$ = {r['velocity']:g} cm/s" for k, r in enumerate(rows)]
    fields = [rec.fields.get(r["index"]) for r in rows]
    png = os.path.join(args.out_dir, "fig1.png")
    plot.velocity_fields(fields, titles, png)
    common.finish(rec, [png])
    return 0


if __name__ == "__main__":
    sys.exit(main())
