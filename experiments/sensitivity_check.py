"""Checks of the damping sensitivities (granjax.sensitivity) at the paper scene, each a part:

- ``reference``: an independent reference for d b / d theta. Per parameter, the bed is made
  afresh at theta (1 + delta) for five offsets delta (+-w, +-w/2, 0; w = 30 % for gamma_n,
  20 % for the amplitude and the box side): the fluidized start of a seed (seeds 100-107,
  none of the estimator's) mapped onto each value, spun up there, then b averaged. The slope
  is regressed over the offsets per seed; the reference is the mean slope over seeds with its
  standard error. Nothing is shared with the estimator: not the seeds, not the spun-up bed,
  not the finite-difference formula, not the step.
- ``settle``: the estimator as a function of its settling D, seeds 0-15, every D from the
  same runs; ``report`` takes from it the standard error over 16 seeds against that of four
  disjoint sets of 4 (expected ratio 2 = sqrt(16 / 4)).
- ``ad_memory``: the peak resident memory of the guarded AD path (forward and reverse mode of
  ``window_damping`` over 0.4 cycle of the paper scene, float64), each in a fresh process.

    python experiments/sensitivity_check.py reference    # about 15 min on one core
    python experiments/sensitivity_check.py settle       # about 17 min on one core (--seed-range 0:8, 8:16)
    python experiments/sensitivity_check.py ad_memory    # about 2 min
    python experiments/sensitivity_check.py report       # the comparison, from what is written
    # the box side settled longer, as docs/sensitivity.md quotes:
    python experiments/sensitivity_check.py reference --params box_side --spinup-reference 20 --tag=-long
    python experiments/sensitivity_check.py settle --params box_side --cycles 32 --tag=-long --seed-range 0:8

Each part writes ``experiments/results/sensitivity_check_<part>.json``; ``report`` combines them
with the committed estimates (``sensitivity_20hz_600.json``, at the default settling, and
``sensitivity_20hz_600_discard2.json``) into ``sensitivity_check.json``.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import subprocess
import sys
import time

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402  (switches on JAX's 64-bit types)

import numpy as np  # noqa: E402

FREQUENCY, VELOCITY = 20.0, 600.0
PARAMS = ("gamma_n", "amplitude", "box_side")
WIDTH = {"gamma_n": 0.3, "amplitude": 0.2, "box_side": 0.2}
OFFSETS = (-1.0, -0.5, 0.0, 0.5, 1.0)  # times WIDTH
REFERENCE_SEEDS = tuple(range(100, 108))
# `granjax sensitivity --frequency 20 --velocity 600 --params gamma_n,amplitude,box_side --seeds 8 --json`
# at the default settling (10 cycles), and the same at the first default (--discard 2)
ESTIMATE = os.path.join(common.DEFAULT_OUT_DIR, "sensitivity_20hz_600.json")
ESTIMATE_DISCARD2 = os.path.join(common.DEFAULT_OUT_DIR, "sensitivity_20hz_600_discard2.json")


def out_path(out_dir, part):
    return os.path.join(out_dir, f"sensitivity_check_{part}.json")


def reference(args):
    import granjax as gj
    from granjax.build import with_parameter
    from granjax.sensitivity import parameter_value

    rows, t0 = [], time.perf_counter()
    for seed in REFERENCE_SEEDS:
        start = gj.paper_scene(FREQUENCY, VELOCITY, seed=seed, dtype=args.dtype)
        scenes, labels = [start], [(None, 0.0)]
        for name in args.params:
            theta = parameter_value(start, name)
            for d in OFFSETS:
                if d != 0.0:
                    scenes.append(with_parameter(start, name, theta * (1 + d * WIDTH[name])))
                    labels.append((name, d * WIDTH[name]))
        br = gj.run_scenes(scenes, cycles=args.spinup + args.average)
        for (name, rel), r, fail in zip(labels, br.results, br.failures):
            b = float("nan") if fail is not None else gj.damping(r, discard_cycles=args.spinup,
                                                                  cycles=args.average)["damping"]
            rows.append({"seed": seed, "param": name, "rel": rel, "damping": b})
        print(f"reference: seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    out = {"frequency": FREQUENCY, "velocity": VELOCITY, "dtype": args.dtype, "seeds": list(REFERENCE_SEEDS),
           "cycles": {"spinup": args.spinup, "average": args.average}, "width": WIDTH, "offsets": OFFSETS,
           "theta": {n: parameter_value(gj.paper_scene(FREQUENCY, VELOCITY, dtype=args.dtype), n) for n in PARAMS},
           "runs": rows, "wall_seconds": time.perf_counter() - t0}
    out["params"] = list(args.params)
    out["slopes"] = slopes(out, args.params)
    common.write_json(out_path(args.out_dir, "reference" + args.tag), out)


def slopes(ref, names=PARAMS):
    """Per parameter: the least-squares slope d b / d theta per seed over the offsets (the
    base run shared), then the mean over seeds, its standard error, and the pooled fit."""
    out = {}
    for name in names:
        theta = ref["theta"][name]
        per_seed = []
        xs_all, ys_all = [], []
        for seed in ref["seeds"]:
            pts = [(0.0, r["damping"]) for r in ref["runs"] if r["seed"] == seed and r["param"] is None]
            pts += [(r["rel"], r["damping"]) for r in ref["runs"] if r["seed"] == seed and r["param"] == name]
            pts = [(theta * (1 + x), y) for x, y in pts if math.isfinite(y)]
            if len(pts) >= 3:
                x, y = np.array(pts).T
                per_seed.append(float(np.polyfit(x, y, 1)[0]))
                xs_all += list(x)
                ys_all += list(y)
        k = len(per_seed)
        x, y = np.asarray(xs_all), np.asarray(ys_all)
        coef, cov = np.polyfit(x, y, 2, cov=True)  # the curvature shows, the slope at theta is kept
        slope_at = float(2 * coef[0] * theta + coef[1])
        grad = np.array([2 * theta, 1.0, 0.0])
        out[name] = {"value": float(np.mean(per_seed)), "stderr": float(np.std(per_seed, ddof=1) / math.sqrt(k)),
                     "per_seed": per_seed, "seeds": k,
                     "quadratic_slope_at_theta": slope_at,
                     "quadratic_slope_stderr": float(math.sqrt(grad @ cov @ grad)),
                     "curvature": float(2 * coef[0])}
    return out


SETTLE_SEEDS = tuple(range(16))
SETTLE_CYCLES = 16  # every member runs this long; b is read over [D, D + 4] for each D


def settle(args):
    """The estimator as a function of its settling: per seed (0-15) the committed estimator's
    members (the base and theta +- h from the bed spun up 10 cycles at the base) run
    SETTLE_CYCLES cycles once, and b is read over cycles [D, D + average] for D = 0 ..
    SETTLE_CYCLES - average, so every D's estimate comes from the same runs."""
    import granjax as gj
    from granjax.sensitivity import members, parameter_value, spun_up, steps_for

    t0, rows = time.perf_counter(), []
    steps = None
    lo, hi = args.seed_range
    names, cycles = tuple(args.params), args.cycles or SETTLE_CYCLES
    for seed in SETTLE_SEEDS[lo:hi]:
        start = spun_up(FREQUENCY, VELOCITY, [seed], 10, dtype=args.dtype)[0]
        steps = steps_for([start], names, None) if steps is None else steps
        br = gj.run_scenes(members(start, names, steps), cycles=cycles)
        if any(f is not None for f in br.failures):
            print(f"settle: seed {seed} has a failed member; left out", flush=True)
            continue
        rows.append({"seed": seed, "b": [[gj.damping(r, discard_cycles=d, cycles=args.average)["damping"]
                                          for d in range(cycles - args.average + 1)] for r in br.results]})
        print(f"settle: seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    theta = {n: parameter_value(gj.paper_scene(FREQUENCY, VELOCITY, dtype=args.dtype), n) for n in PARAMS}
    common.write_json(out_path(args.out_dir, f"settle{args.tag}_{lo}-{hi}"), {
        "frequency": FREQUENCY, "velocity": VELOCITY, "dtype": args.dtype, "spinup": 10, "average": args.average,
        "cycles": cycles, "steps": steps, "theta": theta, "params": names, "runs": rows,
        "wall_seconds": time.perf_counter() - t0})


def settle_estimates(d, discard, seeds=None):
    """central_estimates of the settle runs at ``discard`` (the seeds in ``seeds``, else all)."""
    from granjax.sensitivity import central_estimates

    runs = [r for r in d["runs"] if seeds is None or r["seed"] in seeds]
    table = np.array([[member[discard] for member in r["b"]] for r in runs])
    return central_estimates(table, d["steps"], d["params"], d["theta"])


def ad_memory(args):
    """Each AD mode in a fresh process; its peak RSS (ru_maxrss of the child)."""
    code = r'''
import resource, sys, time, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, granjax as gj
from granjax.sensitivity import window_damping
mode = sys.argv[1]
scene = gj.paper_scene(20.0, 600.0, dtype="float64")
warm = gj.run(scene, cycles=2)
state = warm.state
n = int(0.4 * scene.steps_per_cycle)
config, params = scene.config, scene.params
def b_of(g):
    return window_damping(config, params.replace(gamma_n=g), state, n)["damping"]
g0 = params.gamma_n
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
if mode == "forward":
    out = jax.jit(lambda g: jax.jvp(b_of, (g,), (jnp.ones_like(g),)))(g0)
else:
    out = jax.jit(jax.value_and_grad(b_of))(g0)
jax.block_until_ready(out)
print(mode, n, float(out[0]), float(out[1]), time.perf_counter() - t0, base,
      resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
'''
    env = dict(os.environ, JAX_ENABLE_X64="1")
    results = {}
    for mode in ("forward", "reverse"):
        p = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, env=env, check=True)
        _, n, b, db, seconds, base, peak = p.stdout.split()[-7:]
        results[mode] = {"steps": int(n), "damping": float(b), "derivative": float(db), "seconds": float(seconds),
                         "peak_rss_gb": float(peak) / 1024**2, "rss_before_ad_gb": float(base) / 1024**2}
        print(mode, results[mode], flush=True)
    common.write_json(out_path(args.out_dir, "ad_memory"), {"window": "0.4 cycle, 20 Hz, 600 cm/s, float64, "
                      "checkpointed chunks of 150 steps", "param": "gamma_n", **results})


def load_part(out_dir, name):
    """The JSON of a part (its name, or a path ending in .json); None where it is not there."""
    path = name if name.endswith(".json") else out_path(out_dir, name)
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def compare(e, ref):
    """Each parameter's estimate in ``e`` against the reference slope in ``ref``: z over the
    combined standard error."""
    rows = {}
    for name in [n for n in PARAMS if n in ref["slopes"] and n in e["sensitivity"]]:
        a, r = e["sensitivity"][name], ref["slopes"][name]
        z = (a["value"] - r["value"]) / math.hypot(a["stderr"], r["stderr"])
        rows[name] = {"estimate": a["value"], "estimate_stderr": a["stderr"], "reference": r["value"],
                      "reference_stderr": r["stderr"], "z": z, "agree_within_2_combined_stderr": abs(z) <= 2}
    return rows


def seed_scaling(st, n_d):
    """The settle runs' standard error over all their seeds against over sets of 4, at each of
    the ``n_d`` discards (the ratio is sqrt(seeds / 4) where the error falls as 1 / sqrt(seeds))."""
    seeds = [r["seed"] for r in st["runs"]]
    scaling = {}
    for d in range(n_d):
        per = {}
        for n in PARAMS:
            v = np.asarray(settle_estimates(st, d)["sensitivity"][n]["per_seed"])
            k = len(v)
            e_all = float(np.std(v, ddof=1) / math.sqrt(k))
            g4 = [float(np.std(v[j:j + 4], ddof=1) / 2.0) for j in range(0, k - 3, 4)]
            per[n] = {"stderr_all": e_all, "seeds_all": k, "stderr_4_sets": g4,
                      "ratio_rms_4_over_all": float(math.sqrt(np.mean(np.square(g4))) / e_all)}
        scaling[d] = per
    return {"seeds": seeds, "by_discard": scaling,
            "expected_ratio": math.sqrt(len(seeds) / 4)}


def report(args):
    """Combine the parts: the estimator (committed, and from the settle runs at each D) against
    the reference; the standard error over 4 and 16 seeds; the AD path's memory."""
    def load(name):
        return load_part(args.out_dir, name)

    est, ref, mem = load(ESTIMATE), load("reference"), load("ad_memory")
    ref_long = load("reference-long")  # box_side's beds settled 20 cycles (the 8 of ``ref`` are short there)
    st = None  # the settle runs, written in parts (--seed-range): their runs together
    for path in sorted(glob.glob(out_path(args.out_dir, "settle_[0-9]*"))):
        part = load(path)
        st = part if st is None else {**st, "runs": st["runs"] + part["runs"]}
    if st:
        st["runs"].sort(key=lambda r: r["seed"])
    out = {"reference_method": "per parameter five values theta (1 + delta), delta in +-w, +-w/2, 0 (w: "
                               f"{WIDTH}), each bed made afresh at its value from a fluidized start (seeds "
                               f"{REFERENCE_SEEDS[0]}-{REFERENCE_SEEDS[-1]}), spun up there, b averaged; "
                               "the slope regressed per seed, mean and standard error over seeds"}

    if ref:
        out["reference"] = {n: ref["slopes"][n] for n in PARAMS}
        out["reference_cycles"] = ref["cycles"]
    if ref_long:
        out["reference_long"] = {"cycles": ref_long["cycles"], **ref_long["slopes"]}
    for key, e in (("committed_estimate", est), ("committed_estimate_discard2", load(ESTIMATE_DISCARD2))):
        if not (e and ref):
            continue
        out[key] = {"cycles": e["cycles"], "seeds": e["seeds"], "wall_seconds": e["wall_seconds"], **compare(e, ref)}
        if ref_long:
            out[key]["vs_reference_long"] = compare(e, ref_long)
        for n in PARAMS:
            row = out[key][n]
            print(f"committed (discard {e['cycles']['discard']}): {n:10s} {row['estimate']:+.4g} +- "
                  f"{row['estimate_stderr']:.2g}  reference {row['reference']:+.4g} +- {row['reference_stderr']:.2g}"
                  f"  z = {row['z']:+.2f}")
    if st:
        n_d = len(st["runs"][0]["b"][0])
        by_d = {}
        for d in range(n_d):
            e = settle_estimates(st, d)
            by_d[d] = {"damping": e["damping"], "damping_stderr": e["damping_stderr"],
                       **({"vs_reference": compare(e, ref)} if ref else {}),
                       **({"vs_reference_long": compare(e, ref_long)} if ref_long else {}),
                       **{n: {k: e["sensitivity"][n][k] for k in ("value", "stderr", "curvature", "curvature_stderr")}
                          for n in PARAMS}}
            line = "  ".join(f"{n} {e['sensitivity'][n]['value']:+.3g} +- {e['sensitivity'][n]['stderr']:.2g}"
                             + (f" (z {by_d[d]['vs_reference'][n]['z']:+.1f})" if ref else "") for n in PARAMS)
            if ref_long:
                line += "".join(f"  ({n} z {z['z']:+.1f} against the 20-cycle reference)"
                                for n, z in by_d[d]["vs_reference_long"].items())
            print(f"settle D = {d:2d}: b {e['damping']:.4g}  {line}")
        out["by_discard"] = by_d
        out["scaling"] = seed_scaling(st, n_d)
    if mem:
        out["ad_memory"] = {m: mem[m] for m in ("forward", "reverse")}
    common.write_json(os.path.join(args.out_dir, "sensitivity_check.json"), out)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("part", choices=("reference", "settle", "ad_memory", "report"))
    p.add_argument("--average", type=int, default=None, help="cycles averaged (reference: 8, settle: 4)")
    p.add_argument("--params", type=lambda t: tuple(t.split(",")), default=PARAMS,
                   help="reference, settle: the parameters (default gamma_n,amplitude,box_side)")
    p.add_argument("--cycles", type=int, default=None, help=f"settle: cycles each member runs (default {SETTLE_CYCLES})")
    p.add_argument("--spinup-reference", dest="spinup", type=int, default=8,
                   help="reference: cycles each bed settles at its value (default 8)")
    p.add_argument("--tag", default="", help="reference, settle: a suffix of the output's name (another setting)")
    p.add_argument("--seed-range", type=lambda t: tuple(int(x) for x in t.split(":")), default=(0, 16),
                   help="settle: the seeds SETTLE_SEEDS[LO:HI] as LO:HI (default 0:16), to run in parts")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="as the committed estimate (granjax sensitivity's default)")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
    args = p.parse_args(argv)
    if args.average is None:
        args.average = 8 if args.part == "reference" else 4
    {"reference": reference, "settle": settle, "ad_memory": ad_memory, "report": report}[args.part](args)


if __name__ == "__main__":
    main()
