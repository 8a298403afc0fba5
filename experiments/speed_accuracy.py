"""Speed against accuracy: error against cost for every integrator, time
step and precision.

For each integrator (verlet, gear, euler) x steps per contact k (dt = t_c / k, t_c the automatic
rule's contact time: the lightest pair at the planned impact speed 2 A omega + sqrt(2 g L)) x
dtype (float32, float64):

cost  wall seconds per simulated second of the paper scene (500 grains, f = 20 Hz,
      A omega = 600 cm/s): granjax.bench.benchmark's seconds_per_step divided by the paper
      scene's dt. The simple cost model measures seconds_per_step once, at the default dt (k = 50),
      and assumes a step costs the same at any dt (column cost_model). Measured, it does not:
      neighbour maintenance is paid per distance moved, i.e. per simulated time (verlet float64:
      2.95 times the k = 50 figure at k = 10, 0.59 times at k = 400). So seconds_per_step is
      measured at every k (cost), over the same stretch of simulated time as at k = 50
      (benchmark's steps scaled by k / 50), and at the gas point for the (d) grid (cost_gas).
(a)   a binary collision against the independent scipy reference (tests/reference.py): two
      R = 0.6 grains (the lightest pair, the one t_c is taken from), head-on at the planned
      impact speed of the paper point (1643 cm/s), paper damping, meeting near x = 95 cm (float32
      positions spaced 7.6e-6 cm there); RMS over 8 phases of the first touch within a step of
      the restitution error e - e_ref and of the relative contact-time error.
(b)   the largest relative excursion |E(t) - E(0)| / E(0) of the total energy, over 20 records
      a cycle, of a conservative scene: the paper scene's disks and fluidized start (rough walls,
      neighbour list) with damping, friction, gravity and the drive switched off by their
      parameters (gamma_n = gamma_s = 0, g = 0, A = 0), for one drive period (0.05 s), mean over
      seeds. (It runs the very program of (c) and (d): only parameters differ.)
(c)   the energy-balance residual (granjax.observables.balance_error) of the shaken paper scene
      over its first 2 cycles from the fluidized start, mean over seeds.
(d)   the damping b (eq. 4, container frame; point_summary(discard, average).damping) at two
      points of the paper, a convective point (f = 20 Hz, A omega = 600 cm/s: Fig. 1c's rolls)
      and a gas point (f = 40 Hz, A omega = 1000 cm/s, Gamma = 256), against a reference run
      (gear, float64, the smallest dt of this part), on the same seeds: the relative error is the
      seed average of the paired differences b(k) - b_ref over the mean b_ref, the error bar
      their standard error (the dynamics are chaotic: averages are compared, not trajectories).

Runs of the paper scene go through granjax.run_scenes, the seeds of one integrator x dtype
x k in one batch (members of one batch run in lockstep: batching different k would make the
short-step members pay for the long ones). Each new neighbour capacity compiles the step
again, so the script turns on JAX's persistent compilation cache in a temporary folder
(``--compile-cache`` to keep one), which makes a recompilation of the same program a load.

Writes <out-dir>/speed_accuracy.csv (one row per integrator, dtype and k), .md (the table),
speed_accuracy.png
(error against cost, one panel per error measure, Pareto fronts per integrator and dtype) and
speed_accuracy.json (everything: per-seed values, timings, options).

    python experiments/speed_accuracy.py --quick   # CI-sized (~1 minute): 20 grains in a box of 20 cm,
                                                   # f = 80 Hz, k = 25, 35, 50, 2 seeds, 1 + 1 cycles
    python experiments/speed_accuracy.py           # the full grid (about 25 minutes on 2 cores)

``--quick`` writes to a temporary folder unless ``--out-dir`` is given. ``--parts cost,a`` reruns
some parts and keeps the others from the JSON of an earlier run in the same folder (b, c and d
are run together); ``--resume`` keeps everything there and runs only what is missing (the JSON
is rewritten after every batch).

This file holds the options and the command; the measurements are in speed_accuracy_runs.py,
the table, the CSV and the chart in speed_accuracy_report.py.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(ROOT)
from experiments import results_path  # noqa: E402
from experiments.speed_accuracy_report import build_rows, markdown_table, plot, write_csv  # noqa: E402
from experiments.speed_accuracy_runs import REFERENCE, collision_errors, log, measure_cost, paper_runs  # noqa: E402

DEFAULT_OUT_DIR = results_path()
QUICK_OUT_DIR = os.path.join(tempfile.gettempdir(), "granjax-speed-accuracy-quick")

PARTS = ("cost", "a", "b", "c", "d")

FULL = dict(ks=[10, 20, 50, 150, 400], d_ks=[10, 20, 50], ref_k=150, points={"conv": [20.0, 600.0], "gas": [40.0, 1000.0]}, seeds=6,
            c_seeds=2, discard=3, average=5, grains=500, box=100.0, neighbors="list", bench_steps=2000,
            bench_repeats=5, phases=8, b_cycles=1, frequency=20.0, bench_gas=True, bench_scale_steps=True)
QUICK = dict(ks=[25, 35, 50], d_ks=[25, 35], ref_k=50, points={"conv": [80.0, 600.0], "gas": [160.0, 1000.0]}, seeds=2, c_seeds=2,
             discard=1, average=1, grains=20, box=20.0, neighbors="all_pairs", bench_steps=100,
             bench_repeats=3, phases=8, b_cycles=2, frequency=80.0, bench_gas=False, bench_scale_steps=False)


# --- main ------------------------------------------------------------------------------------


def kept_results(args, cfg, parts, json_path) -> tuple:
    """(results, timings) kept from an earlier speed_accuracy.json: everything with --resume,
    else the parts not asked for (the others are measured again)."""
    results, timings = {}, {}
    if args.resume or set(parts) != set(PARTS):
        if os.path.exists(json_path):
            with open(json_path) as fh:
                old = json.load(fh)
            if old.get("config") != cfg:
                raise SystemExit(f"{json_path} was written with other options; run all parts")
            results = {k: v for k, v in old.get("results", {}).items() if args.resume or k not in parts}
            timings.update({k: v for k, v in old.get("timings", {}).items() if k in results or k == "b+c+d"})
            drop = set() if args.resume else set(parts) | ({"c", "d"} if {"c", "d"} & set(parts) else set())
            runs = results.get("paper", {}).get("runs", {})
            results["paper"] = {"runs": {k: v for k, v in runs.items() if k.split("/")[0] not in drop}}
    return results, timings


def write_report(out_dir, results, timings, rows):
    """speed_accuracy.md: the table and the runs that stopped."""
    with open(os.path.join(out_dir, "speed_accuracy.md"), "w") as fh:
        fh.write(f"# Speed against accuracy\n\nWritten by `python experiments/speed_accuracy.py {' '.join(sys.argv[1:])}` "
                 f"on {time.strftime('%Y-%m-%d')}; parts' wall times (s): "
                 f"{json.dumps({k: v for k, v in timings.items() if k != 'total'})}. "
                 "The measures are defined in the script's docstring; cost in wall s per simulated s; (d) the paired "
                 "relative difference of b from the reference, +- its standard error over seeds.\n\n"
                 + results["table"] + "\n\nRuns that stopped:\n\n"
                 + "".join(f"- {r['integrator']} {r['dtype']} k = {r['steps_per_contact']}: {r['failures']}\n"
                           for r in rows if r["failures"]) + "\n")


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="CI-sized run (20 grains, all pairs, k = 25, 35, 50)")
    p.add_argument("--out-dir", help=f"output folder (default experiments/results; --quick: {QUICK_OUT_DIR})")
    p.add_argument("--parts", default=",".join(PARTS),
                   help="comma-separated parts to run, of cost,a,b,c,d (default all); the others are kept "
                        "from speed_accuracy.json in the output folder")
    p.add_argument("--resume", action="store_true",
                   help="keep everything in speed_accuracy.json (same options) and run only what is missing")
    p.add_argument("--seeds", type=int, help="seeds of (d) (quick 2, full 6)")
    p.add_argument("--compile-cache", help="folder of JAX's persistent compilation cache (default: a temporary one)")
    return p


def start_jax(compile_cache):
    """JAX's persistent compilation cache in ``compile_cache`` (a temporary folder by default),
    and float64."""
    import jax

    cache = compile_cache or tempfile.mkdtemp(prefix="granjax-jax-cache-")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_enable_x64", True)  # the script's own setting: float64 scenes and ledgers


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    if args.seeds:
        cfg["seeds"] = args.seeds
        cfg["c_seeds"] = min(cfg["c_seeds"], args.seeds)
    parts = [s.strip() for s in args.parts.split(",") if s.strip()]
    bad = [s for s in parts if s not in PARTS]
    if bad:
        p.error(f"unknown parts {bad}; choose from {PARTS}")
    out_dir = args.out_dir or (QUICK_OUT_DIR if args.quick else DEFAULT_OUT_DIR)
    os.makedirs(out_dir, exist_ok=True)
    json_path = os.path.join(out_dir, "speed_accuracy.json")

    t_start = time.perf_counter()
    start_jax(args.compile_cache)

    results, timings = kept_results(args, cfg, parts, json_path)
    scene_kw = dict(n_grains=cfg["grains"], box_side=cfg["box"], neighbors=cfg["neighbors"])
    log(f"speed_accuracy ({'quick' if args.quick else 'full'}): k = {cfg['ks']}, (d) at k = {cfg['d_ks']} against "
        f"{REFERENCE[0]} {REFERENCE[1]} k = {cfg['ref_k']}, {cfg['seeds']} seeds, {cfg['grains']} grains; "
        f"parts {parts}")

    def save():
        with open(json_path + ".tmp", "w") as fh:
            json.dump({"config": cfg, "argv": sys.argv[1:], "results": results, "timings": timings,
                       "created": time.strftime("%Y-%m-%d %H:%M:%S")}, fh, indent=1, default=float)
        os.replace(json_path + ".tmp", json_path)

    for part in ("cost", "a"):
        if part in parts and part not in results:
            t0 = time.perf_counter()
            results[part] = measure_cost(cfg, scene_kw) if part == "cost" else collision_errors(cfg, cfg["box"])
            timings[part] = time.perf_counter() - t0
            save()
    if {"b", "c", "d"} & set(parts):
        t0 = time.perf_counter()
        results["paper"] = {"runs": results.get("paper", {}).get("runs", {})}
        paper_runs(cfg, scene_kw, parts, results["paper"]["runs"], save)
        prev = timings.get("b+c+d", 0.0) if args.resume else 0.0  # a resumed run adds its part
        timings["b+c+d"] = (prev if isinstance(prev, float) else 0.0) + time.perf_counter() - t0
        save()

    rows = build_rows(cfg, results, scene_kw)
    write_csv(os.path.join(out_dir, "speed_accuracy.csv"), rows)
    plot(rows, os.path.join(out_dir, "speed_accuracy.png"),
         f"granjax speed against accuracy ({cfg['grains']} grains{', quick' if args.quick else ''}): "
         f"filled float64, open float32; lines: Pareto front of each integrator and dtype", cfg["points"])
    timings["total"] = time.perf_counter() - t_start
    results["table"] = markdown_table(rows, cfg["points"])
    save()
    write_report(out_dir, results, timings, rows)
    log(results["table"])
    log(f"wrote {out_dir}/speed_accuracy.csv, .png, .json; parts {', '.join(f'{k} {v:.0f} s' for k, v in timings.items() if isinstance(v, float))}")


if __name__ == "__main__":
    main()
