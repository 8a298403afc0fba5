"""One damper design from the paper scene: maximise the damping b at an operating point over
the box side and the wall-disk radius (granjax.design), confirm the optimum against the paper's
design on fresh seeds, write experiments/results/design.json (the path and the confirmation)
, the path's figure design.png and the resumable path store design.h5 beside it (the same run
as `granjax design --frequency 20 --velocity 300 --params box_side,wall_radius --bounds
box_side=80:120,wall_radius=0.6:1.5 --seeds 4 --confirm-seeds 8 --max-iterations 8 --out design.h5 --plot
design.png`).

    python experiments/design.py                # 20 Hz, 300 cm/s, the paper scene
    python experiments/design.py --quick        # a 50-grain scene in a 25 cm box, at most 2 iterations
"""
from __future__ import annotations

import argparse
import os
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402,F401  (switches on JAX's 64-bit types)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a small scene, few cycles (for the tests)")
    p.add_argument("--frequency", type=common.number("a frequency in Hz", lo=0, hi=1e4, lo_open=True), default=20.0)
    p.add_argument("--velocity", type=common.number("a velocity in cm/s", lo=0, hi=1e5, lo_open=True), default=300.0)
    p.add_argument("--max-iterations", "--iterations", dest="max_iterations",
                   type=common.number("iterations", lo=1, hi=1000, integer=True), default=8,
                   help="the design loop's safety cap (default 8; it stops earlier on its test)")
    p.add_argument("--seeds", type=common.number("seeds", lo=2, hi=256, integer=True), default=4)
    p.add_argument("--confirm-seeds", type=common.number("seeds", lo=2, hi=256, integer=True), default=8,
                   help="fresh seeds of the confirmation (default 8)")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
    args = p.parse_args(argv)
    from granjax import Ensemble, LoopOptions, design
    os.makedirs(args.out_dir, exist_ok=True)
    store = os.path.join(args.out_dir, "design-quick.h5" if args.quick else "design.h5")
    if args.quick:
        kw = dict(n_grains=50, box_side=25.0, dtype="float64", bounds={"box_side": (20.0, 30.0),
                  "wall_radius": (0.6, 1.5)}, ensemble=Ensemble(2, settle=0, average=1, spinup=0),
                  loop=LoopOptions(max_iterations=2), confirm_seeds=2, frequency=80.0)
    else:
        kw = dict(bounds={"box_side": (80.0, 120.0), "wall_radius": (0.6, 1.5)},
                  ensemble=Ensemble(args.seeds, settle=10, average=4, spinup=5),
                  loop=LoopOptions(max_iterations=args.max_iterations), confirm_seeds=args.confirm_seeds,
                  frequency=args.frequency)
    out = design.design(velocity=args.velocity, params=("box_side", "wall_radius"), store=store, **kw).as_dict()
    path = os.path.join(args.out_dir, "design-quick.json" if args.quick else "design.json")
    common.write_json(path, out)
    from granjax import plot

    plot.design_path(out, os.path.join(args.out_dir, "design-quick.png" if args.quick else "design.png"))
    c = out["confirmation"]
    print(f"gain {c['gain']:.3f} +- {c['gain_stderr']:.3f} (b {c['baseline_damping']:.4g} -> "
          f"{c['optimum_damping']:.4g} 1/s); written {path}")


if __name__ == "__main__":
    main()
