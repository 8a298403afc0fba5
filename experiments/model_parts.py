"""What each model part costs, and what it changes in b: tangential force with rotation, rough
walls against smooth walls, neighbour lists against all pairs at small N, float32 against float64.

Measurements, all in one process (speeds as ratios within one run, medians over rounds):

1. cost: particle-steps/s of the paper scene (500 grains, f = 20 Hz, A omega = 600 cm/s, the
   fluidized start; the measurement of :func:`granjax.bench.benchmark`) for the full model and
   with one part switched or changed. Every variant is compiled once, then each of ``--rounds``
   rounds times one chunk of every variant in turn; a ratio is the median over rounds of the
   ratio within a round. The force kernel alone (``contact_forces``) is timed the same way. Smooth walls stiffer than the
   grains also shorten the automatic dt (the lightest grain on a flat wall), so the cost per
   simulated second is reported beside the cost per step.
2. small N: neighbour list against all pairs, N disks in a box with the paper's fill (side
   100 sqrt(N / 500) cm, rough walls); the crossover N where all pairs stops being faster.
3. damping b (eq. 4, container frame) by fast cooling (``--discard`` + ``--average`` cycles,
   ``--seeds`` seeds) at a convective point (20 Hz, 600 cm/s) and a gas point (40 Hz,
   1000 cm/s) for the full model, friction off, smooth walls and float64. Smooth walls of the
   grains' own material (wall_stiffness 1) are tried once per point (they let grains through at
   these drives); the b comparison uses ``--smooth-stiffness`` (default 10).

Writes <out-dir>/model_parts.csv (one row per measurement), model_parts.json (the settings and
the wall time), model_parts.png and model_parts.md (the tables, the commands, the wall time);
``--report-only`` rewrites the last two from the first two.

    python experiments/model_parts.py --quick     # CI-sized: 30 grains, 1 + 1 cycles, one point
    python experiments/model_parts.py             # the full run (about 15 minutes on 2 cores)

This file holds the variants and the command; the measurements are in model_parts_measure.py,
the CSV, the figure and the report in model_parts_report.py.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import results_path  # noqa: E402

from experiments.model_parts_measure import POINTS, SMALL_N_WALLS, box_for  # noqa: E402
from experiments.model_parts_measure import measure_costs, measure_damping, measure_kernels, point_dt  # noqa: E402
from experiments.model_parts_report import plot, read_rows, write_csv, write_md  # noqa: E402

DEFAULT_OUT_DIR = results_path()

FULL = dict(grains=500, steps=2000, rounds=11, small_n=[10, 30, 100, 300], discard=5.0, average=5.0,
            seeds=[0, 1], points=list(POINTS), soft=True)
QUICK = dict(grains=30, steps=200, rounds=2, small_n=[10], discard=1.0, average=1.0, seeds=[0],
             points=["convective"], soft=False)


def cost_variants(smooth_stiffness):
    """name -> scene keyword arguments (changes from the full model)."""
    return {
        "full": {},
        "friction off": dict(friction=False),
        "smooth walls (stiffness 1)": dict(walls="smooth"),
        f"smooth walls (stiffness {smooth_stiffness:g})": dict(walls="smooth", wall_stiffness=smooth_stiffness),
        "friction off + smooth walls": dict(friction=False, walls="smooth"),
        "float64": dict(dtype="float64"),
    }


def damping_variants(smooth_stiffness):
    return {
        "full": {},
        "friction off": dict(friction=False),
        f"smooth walls (stiffness {smooth_stiffness:g})": dict(walls="smooth", wall_stiffness=smooth_stiffness),
        "float64": dict(dtype="float64"),
    }



def build_parser():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="CI-sized run (30 grains, 1 + 1 cycles, one seed)")
    p.add_argument("--grains", type=int, help="grains of the paper scene (full 500, quick 30)")
    p.add_argument("--steps", type=int, help="steps per benchmark repeat, paper scene (full 2000, quick 200)")
    p.add_argument("--rounds", type=int, help="timed rounds over the variants (full 11, quick 2)")
    p.add_argument("--small-n", type=lambda s: [int(x) for x in s.split(",")], help="N list (full 10,30,100,300; quick 10)")
    p.add_argument("--discard", type=float, help="cycles discarded (full 5, quick 1)")
    p.add_argument("--average", type=float, help="cycles averaged (full 5, quick 1)")
    p.add_argument("--seeds", type=lambda s: [int(x) for x in s.split(",")], help="seeds (full 0,1, quick 0)")
    p.add_argument("--points", type=lambda s: s.split(","), help="b at: convective,gas (quick: convective)")
    p.add_argument("--soft", action=argparse.BooleanOptionalAction, default=None,
                   help="also try smooth walls of the grains' own stiffness at each point (full: yes)")
    p.add_argument("--smooth-stiffness", type=float, default=10.0,
                   help="wall_stiffness of the smooth walls in the b comparison (default 10)")
    p.add_argument("--skip", choices=("cost", "kernel", "small_n", "damping"), action="append", default=[],
                   help="leave a section out (repeatable)")
    p.add_argument("--out-dir", default=DEFAULT_OUT_DIR)
    p.add_argument("--report-only", action="store_true",
                   help="measure nothing: rewrite model_parts.md and .png from the .csv and .json in --out-dir")
    return p


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    if args.report_only:
        with open(os.path.join(args.out_dir, "model_parts.json")) as fh:
            info = json.load(fh)
        report(args.out_dir, read_rows(os.path.join(args.out_dir, "model_parts.csv")), info)
        return
    defaults = QUICK if args.quick else FULL
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    args.mode = "quick" if args.quick else "full"
    if any(pt not in POINTS for pt in args.points):
        print(f"model_parts.py: --points must be among {', '.join(POINTS)}", file=sys.stderr)
        raise SystemExit(2)
    if args.grains < 2 or args.steps < 1 or args.rounds < 1 or args.average <= 0:
        print("model_parts.py: --grains >= 2, --steps >= 1, --rounds >= 1 and --average > 0 needed",
              file=sys.stderr)
        raise SystemExit(2)
    os.makedirs(args.out_dir, exist_ok=True)

    started, cpu0 = time.perf_counter(), time.process_time()

    def log(msg):
        print(f"[{time.perf_counter() - started:6.0f} s] {msg}", flush=True)

    import jax

    jax.config.update("jax_enable_x64", True)  # the script's own setting: float64 scenes and ledgers

    n, box = args.grains, box_for(args.grains)
    costs = cost_variants(args.smooth_stiffness)
    damps = damping_variants(args.smooth_stiffness)
    csv_path = os.path.join(args.out_dir, "model_parts.csv")
    dt_full = point_dt({}, n, box)
    dt_ratio = {nm: point_dt(kw, n, box) / dt_full for nm, kw in costs.items()}

    rows = measure_all(args, costs, damps, n, box, dt_full, dt_ratio, csv_path, log)

    wall, cpu = time.perf_counter() - started, time.process_time() - cpu0
    small_ns = args.small_n if "small_n" not in args.skip else []
    run_info = dict(argv=argv, wall=wall, cpu=cpu, date=datetime.date.today().isoformat(), small_ns=small_ns,
                    dt_ratio=dt_ratio, **{k: getattr(args, k) for k in (*FULL, "mode", "smooth_stiffness", "skip")})
    with open(os.path.join(args.out_dir, "model_parts.json"), "w") as fh:
        json.dump(run_info, fh, indent=1)
    report(args.out_dir, rows, run_info)
    log(f"done: {csv_path}, model_parts.md, model_parts.png (wall {wall:.0f} s, CPU {cpu:.0f} s)")


def measure_all(args, costs, damps, n, box, dt_full, dt_ratio, csv_path, log) -> list:
    """Every section not skipped, the CSV rewritten after each."""
    rows = []
    if "cost" not in args.skip:
        log(f"cost: paper scene, {n} grains, {len(costs)} variants x {args.rounds} rounds")
        rows += measure_costs(costs, n=n, box=box, steps=args.steps, rounds=args.rounds,
                              section="cost", log=log)
        for r in rows:
            r["dt"] = dt_full * dt_ratio[r["variant"]]
        write_csv(csv_path, rows)
    if "kernel" not in args.skip:
        kernel_variants = {nm: costs[nm] for nm in ("full", "friction off", "smooth walls (stiffness 1)", "float64")}
        log(f"kernel: the force evaluation alone, {len(kernel_variants)} variants x {args.rounds} rounds")
        rows += measure_kernels(kernel_variants, n=n, box=box, warm_steps=max(args.steps, 100),
                                calls=200 if not args.quick else 20, rounds=args.rounds, log=log)
        write_csv(csv_path, rows)
    if "small_n" not in args.skip:
        log(f"small N: {args.small_n}, list against all pairs")
        for sn in args.small_n:
            steps = args.steps if args.quick else int(min(max(1e5 / sn, 1000), 5000))
            for walls in SMALL_N_WALLS:
                kw = dict(walls=walls)
                if walls == "smooth":  # at the grains' own stiffness small grains escape at this drive
                    kw["wall_stiffness"] = args.smooth_stiffness
                rows += measure_costs({"list": kw, "all_pairs": dict(kw, neighbors="all_pairs")},
                                      n=sn, box=box_for(sn), steps=steps, rounds=args.rounds,
                                      section="small_n", log=log)
                write_csv(csv_path, rows)
    if "damping" not in args.skip:
        plan = [(pt, nm, kw, s) for pt in args.points for nm, kw in damps.items() for s in args.seeds]
        if args.soft:
            plan += [(pt, "smooth walls (stiffness 1)", dict(walls="smooth"), args.seeds[0]) for pt in args.points]
        log(f"damping: {len(plan)} runs of {args.discard:g} + {args.average:g} cycles")
        for pt, nm, kw, s in plan:
            row = measure_damping(pt, kw, n=n, box=box, seed=s, discard=args.discard, average=args.average,
                                  variant=nm)
            rows.append(row)
            if row["status"] == "ok":
                log(f"  {pt} {nm} seed {s}: b = {row['damping']:.4g} 1/s, V = {row['max_collective_velocity']:.3g}, "
                    f"balance {row['balance_error']:.2g}, overlap {row['max_overlap']:.2f} "
                    f"({row['wall_seconds']:.0f} s)")
            else:
                log(f"  {pt} {nm} seed {s}: STOPPED: {row['error']}")
            write_csv(csv_path, rows)
    return rows


def report(out_dir, rows, info):
    """model_parts.md and model_parts.png from the rows and the run's settings (``info``)."""
    args = argparse.Namespace(**info)
    costs, damps = cost_variants(args.smooth_stiffness), damping_variants(args.smooth_stiffness)
    cost_names, damp_names = list(costs), list(damps)
    small_ns, dt_ratio, wall, cpu, argv = info["small_ns"], info["dt_ratio"], info["wall"], info["cpu"], info["argv"]
    write_md(os.path.join(out_dir, "model_parts.md"), rows, args, cost_names, damp_names, small_ns,
             dt_ratio, wall, cpu, argv)
    plot(os.path.join(out_dir, "model_parts.png"), rows, cost_names, damp_names, small_ns, dt_ratio,
         args.points)



if __name__ == "__main__":
    main()
