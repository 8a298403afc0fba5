"""Checks of the damping sensitivities (granjax.sensitivity) at the paper scene, each a part:

- ``reference``: an independent reference for d b / d theta. Per parameter, the bed is made
  afresh at theta (1 + delta) for five offsets delta (+-w, +-w/2, 0; w = 30 % for gamma_n,
  20 % for the amplitude and the box side): the fluidized start of a seed (seeds 100-107,
  none of the estimator's) mapped onto each value, spun up there, then b averaged. The slope
  is regressed over the offsets per seed; the reference is the mean slope over seeds with its
  standard error. Nothing is shared with the estimator: not the seeds, not the spun-up bed,
  not the finite-difference formula, not the step.
- ``scaling``: the estimator with 16 seeds (0-15); its standard error against that of four
  disjoint sets of 4 seeds (expected ratio 2 = sqrt(16 / 4)); seeds 0-7 against the committed
  8-seed estimate (the same per-seed values: a seed's members depend on that seed alone).
- ``ad_memory``: the peak resident memory of the guarded AD path (forward and reverse mode of
  ``window_damping`` over 0.4 cycle of the paper scene, float64), each in a fresh process.

    python experiments/sensitivity_check.py reference    # about 15 min on one core
    python experiments/sensitivity_check.py scaling      # about 7 min on one core
    python experiments/sensitivity_check.py ad_memory    # about 2 min
    python experiments/sensitivity_check.py report       # the comparison, from what is written

Each part writes ``experiments/results/sensitivity_check_<part>.json``; ``report`` combines them
with ``sensitivity_20hz_600.json`` into ``sensitivity_check.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))
import common  # noqa: E402  (switches on JAX's 64-bit types)

import numpy as np  # noqa: E402

FREQUENCY, VELOCITY = 20.0, 600.0
PARAMS = ("gamma_n", "amplitude", "box_side")
WIDTH = {"gamma_n": 0.3, "amplitude": 0.2, "box_side": 0.2}
OFFSETS = (-1.0, -0.5, 0.0, 0.5, 1.0)  # times WIDTH
REFERENCE_SEEDS = tuple(range(100, 108))
ESTIMATE = os.path.join(common.DEFAULT_OUT_DIR, "sensitivity_20hz_600.json")


def out_path(out_dir, part):
    return os.path.join(out_dir, f"sensitivity_check_{part}.json")


def reference(args):
    import granjax as gj
    from granjax.sensitivity import parameter_value, with_parameter

    rows, t0 = [], time.perf_counter()
    for seed in REFERENCE_SEEDS:
        start = gj.paper_scene(FREQUENCY, VELOCITY, seed=seed, dtype=args.dtype)
        scenes, labels = [start], [(None, 0.0)]
        for name in PARAMS:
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
    out["slopes"] = slopes(out)
    common.write_json(out_path(args.out_dir, "reference"), out)


def slopes(ref):
    """Per parameter: the least-squares slope d b / d theta per seed over the offsets (the
    base run shared), then the mean over seeds, its standard error, and the pooled fit."""
    out = {}
    for name in PARAMS:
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


def scaling(args):
    import granjax as gj

    r = gj.sensitivity(FREQUENCY, VELOCITY, params=PARAMS, seeds=16, spinup=10, discard=2, average=4,
                       dtype=args.dtype)
    common.write_json(out_path(args.out_dir, "scaling"), r)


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


def report(args):
    def load(name):
        path = name if os.path.isabs(name) else out_path(args.out_dir, name)
        if not os.path.exists(path):
            return None
        with open(path) as fh:
            return json.load(fh)

    est = load(ESTIMATE)
    ref, sc, mem = load("reference"), load("scaling"), load("ad_memory")
    out = {}
    if est and ref:
        rows = {}
        for name in PARAMS:
            e, r = est["sensitivity"][name], ref["slopes"][name]
            z = (e["value"] - r["value"]) / math.hypot(e["stderr"], r["stderr"])
            rows[name] = {"estimate": e["value"], "estimate_stderr": e["stderr"], "reference": r["value"],
                          "reference_stderr": r["stderr"], "z": z, "agree_within_2_combined_stderr": abs(z) <= 2}
            print(f"{name:10s} estimator {e['value']:+.4g} +- {e['stderr']:.2g}   reference {r['value']:+.4g} +- "
                  f"{r['stderr']:.2g}   z = {z:+.2f}")
        out["reference"] = rows
    if sc:
        k16 = {n: sc["sensitivity"][n]["stderr"] for n in PARAMS}
        groups = {}
        for n in PARAMS:
            v = np.asarray(sc["sensitivity"][n]["per_seed"])
            g4 = [float(np.std(v[4 * j:4 * j + 4], ddof=1) / 2.0) for j in range(4)]
            groups[n] = {"stderr_16": k16[n], "stderr_4_sets": g4, "ratio_mean_4_over_16": float(np.mean(g4) / k16[n]),
                         "ratio_rms_4_over_16": float(math.sqrt(np.mean(np.square(g4))) / k16[n])}
            print(f"{n:10s} stderr K=16 {k16[n]:.3g}, K=4 sets {', '.join(f'{x:.3g}' for x in g4)}: rms ratio "
                  f"{groups[n]['ratio_rms_4_over_16']:.2f} (expected 2)")
        out["scaling"] = groups
        if est:
            same = {n: bool(np.allclose(sc["sensitivity"][n]["per_seed"][:8], est["sensitivity"][n]["per_seed"],
                                        rtol=1e-9, atol=0)) for n in PARAMS}
            out["seeds_0_7_reproduce_the_8_seed_estimate"] = same
            print("seeds 0-7 of the 16-seed run reproduce the 8-seed estimate:", same)
    if mem:
        out["ad_memory"] = {m: mem[m] for m in ("forward", "reverse")}
    common.write_json(os.path.join(args.out_dir, "sensitivity_check.json"), out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("part", choices=("reference", "scaling", "ad_memory", "report"))
    p.add_argument("--spinup", type=int, default=8, help="reference: cycles each bed settles at its value (default 8)")
    p.add_argument("--average", type=int, default=8, help="reference: cycles averaged (default 8)")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="as the committed estimate (granjax sensitivity's default)")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
    args = p.parse_args(argv)
    {"reference": reference, "scaling": scaling, "ad_memory": ad_memory, "report": report}[args.part](args)


if __name__ == "__main__":
    main()
