"""The optimal gap of a particle damper, found by the design loop and proved against brute force.

A horizontally driven cavity (drive along x, gravity across it, smooth frictionless walls)
2 cm high holds 20 steel spheres of radius 1-1.5 mm (modulus softened 1000 times, e kept) at
20 Hz and Gamma = 4 (A = 2.5 mm). Its length along the drive sets the gap the grains fly
across: too short and they ride with the container (little relative motion, little loss),
too long and they seldom reach a wall. The objective is the specific damping c_eff / M
(granjax.container_response: the viscous damping coefficient of the same mean power, per gram
of grains).

1. The scan: 9 lengths from 1.25 to 3.25 cm x ``--seeds`` (8) fresh beds, each settled 4
   cycles and averaged over 8 (granjax.cavity_design.scan); the scan's optimum by a weighted
   parabola through the best points, its uncertainty by resampling the seeds.
2. The loop: granjax.cavity_design.design_cavity from a length of 3.1 cm (far from the
   optimum) on seeds of its own; it stops when the gradient is within two standard errors of
   zero. Its optimum is compared with the scan's, and its cost in particle-steps with the scan's.
3. ``--two``: the same with the grains' mean radius as a second parameter (0.08-0.16 cm),
   against a 5 x 5 grid. ``--band``: the length designed for a band of drives (Gamma 2, 4, 8,
   weights 1, 2, 1) against a scan at each.

    python experiments/design_gap.py               # the 1-D design, about 20 min on 2 cores
    python experiments/design_gap.py --two --band  # and the 2-D and band designs
    python experiments/design_gap.py --quick       # seconds: 3 lengths, 2 seeds, 1 + 1 cycles (the tests)

A results JSON already written is read back, not recomputed (``--rerun`` recomputes it): the
script resumes at the first part not done. Each result holds ``confirmation``: the loop's
optimum against its start by forward runs on fresh seeds (granjax.cavity_design.confirm).

Results: experiments/results/design_gap.json (keys ``scan``: [{length, objective, stderr}],
``loop``: {path, stopped_because, optimum, optimum_stderr}, ``cost_ratio``, and the scan's
optimum), design_gap.png (the scan with error bars and the loop's path over it);
design_gap_2d.json / .png and design_gap_band.json / .png with ``--two`` / ``--band``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common, results_path  # noqa: E402,F401  (common switches on float64)

import numpy as np  # noqa: E402

BASE = dict(frequency=20.0, gamma=4.0, length=2.0, width=2.0, axis="x", n_grains=20, material="steel",
            soften=1000.0, steps_per_contact=20, dtype="float32")
LENGTHS = tuple(1.25 + 0.25 * k for k in range(9))  # below 1.25 cm the 20 grains cannot be placed at random
START = 3.1
BAND = [{"frequency": 20.0, "gamma": 2.0, "weight": 1.0}, {"frequency": 20.0, "gamma": 4.0, "weight": 2.0},
        {"frequency": 20.0, "gamma": 8.0, "weight": 1.0}]


def scan_optimum(rows, name="length", top=5, resamples=200, seed=0) -> dict:
    """The scan's optimum: the vertex of a weighted parabola through the ``top`` best points,
    with its standard deviation over seed resamplings (bootstrap)."""
    values = np.array([r[name] for r in rows])
    per_seed = np.array([r["per_seed"] for r in rows])

    def vertex(table):
        mean = np.nanmean(table, 1)
        err = np.nanstd(table, 1, ddof=1) / np.sqrt(np.sum(np.isfinite(table), 1))
        best = np.argsort(-mean)[:top]
        x, y, w = values[best], mean[best], 1.0 / np.maximum(err[best], 1e-12) ** 2
        a, b, _ = np.polyfit(x, y, 2, w=np.sqrt(w))
        return -b / (2 * a) if a < 0 else x[np.argmax(y)]

    rng = np.random.default_rng(seed)
    boot = [vertex(per_seed[:, rng.integers(0, per_seed.shape[1], per_seed.shape[1])]) for _ in range(resamples)]
    return {name: float(vertex(per_seed)), "stderr": float(np.std(boot, ddof=1)),
            "best_point": float(values[int(np.argmax([r["objective"] for r in rows]))])}


def one_d(args, base, seeds, loop_seeds, ensemble_cycles, lengths, start=START, tag="design_gap"):
    from granjax.cavity_design import Ensemble, LoopOptions, Runner, design_cavity, scan

    settle, average = ensemble_cycles
    runner = Runner()
    t0 = time.perf_counter()
    rows = scan(base, "length", lengths, "specific_damping", Ensemble(seeds, settle, average), runner=runner)
    scan_seconds = time.perf_counter() - t0
    print(f"scan: {len(rows)} lengths x {len(seeds)} seeds in {scan_seconds:.0f} s", flush=True)
    t0 = time.perf_counter()
    loop = design_cavity(base, ["length"], {"length": (min(lengths), max(lengths))}, start={"length": start},
                         ensemble=Ensemble(loop_seeds, settle, average), loop=LoopOptions(args.max_iterations))
    print(f"loop: {len(loop['path'])} iterations in {time.perf_counter() - t0:.0f} s: {loop['stopped_because']}")
    best = scan_optimum(rows) if len(rows) >= 5 else {"length": math.nan, "stderr": math.nan}
    out = {"scene": base, "objective": "specific_damping", "seeds": list(seeds), "loop_seeds": list(loop_seeds),
           "settle": settle, "average": average,
           "scan": [{k: r[k] for k in ("length", "objective", "stderr")} for r in rows],
           "scan_per_seed": [r["per_seed"] for r in rows], "scan_optimum": best,
           "loop": {"path": [{"length": float(p["theta"][0]), "objective": float(p["objective"]),
                              "objective_stderr": float(p["objective_stderr"]), "gradient": float(p["gradient"][0]),
                              "gradient_stderr": float(p["gradient_stderr"][0]), "held": p.get("held", {})}
                             for p in loop["path"]],
                    "stopped_because": loop["stopped_because"], "converged": loop["converged"],
                    "optimum": loop["optimum"], "optimum_stderr": loop["optimum_stderr"],
                    "optimum_objective": loop["optimum_objective"],
                    "optimum_location_stderr": loop.get("optimum_location_stderr")},
           "particle_steps": {"scan": runner.particle_steps, "loop": loop["particle_steps"]},
           "cost_ratio": loop["particle_steps"] / runner.particle_steps}
    gap = abs(loop["optimum"]["length"] - best["length"])
    out["agreement"] = {"loop_minus_scan": loop["optimum"]["length"] - best["length"],
                        "within_scan_uncertainty": bool(gap <= 2 * best["stderr"])}
    write(args, tag, out)
    draw(out, os.path.join(args.out_dir, tag + ("-quick" if args.quick else "") + ".png"))
    return out


def confirmed(args, out, names, tag):
    """``out`` with the loop's optimum confirmed against its start on fresh seeds (1000, 1001,
    ...), both designs of a seed in one batch; written back."""
    from granjax.cavity_design import Ensemble, confirm

    if "confirmation" not in out:
        fresh = Ensemble(tuple(1000 + k for k in range(len(out["seeds"]))), out["settle"], out["average"])
        start = {n: out["loop"]["path"][0][n] for n in names}
        base = out.get("band_base", out["scene"])
        if "band" in out:
            from granjax.cavity_design import band_of

            points, weights = band_of(base, out["band"])
            checks = [confirm(p, start, out["loop"]["optimum"], "specific_damping", fresh) for p in points]
            out["confirmation"] = {"per_drive": checks, "weights": weights, "band": band_gain(checks, weights)}
        else:
            out["confirmation"] = confirm(base, start, out["loop"]["optimum"], "specific_damping", fresh)
        write(args, tag, out)
    return out


def band_gain(checks, weights) -> dict:
    """The band's objective (the weighted mean over its drives) of the start and of the optimum
    on the same fresh seeds, and their gain with its paired standard error (delta method)."""
    w = np.asarray(weights, np.float64) / np.sum(weights)
    per_seed = sum(wi * np.asarray(c["per_seed"]) for wi, c in zip(w, checks))  # (seeds, 2)
    m0, m1 = per_seed.mean(0)
    cov = np.cov(per_seed.T, ddof=1) / len(per_seed)
    gain = m1 / m0
    var = gain**2 * (cov[1, 1] / m1**2 + cov[0, 0] / m0**2 - 2 * cov[0, 1] / (m0 * m1))
    return {"baseline_objective": float(m0), "baseline_stderr": float(math.sqrt(cov[0, 0])),
            "optimum_objective": float(m1), "optimum_stderr": float(math.sqrt(cov[1, 1])), "gain": float(gain),
            "gain_stderr": float(math.sqrt(max(var, 0.0)))}


def stored(args, tag):
    path = os.path.join(args.out_dir, tag + ("-quick" if args.quick else "") + ".json")
    if os.path.exists(path) and not args.rerun:
        with open(path) as f:
            return json.load(f)
    return None


def write(args, tag, out):
    os.makedirs(args.out_dir, exist_ok=True)
    with open(os.path.join(args.out_dir, tag + ("-quick" if args.quick else "") + ".json"), "w") as f:
        json.dump(out, f, indent=1, default=float)


def draw(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granjax.plot import add_legend, save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    scan = out["scan"]
    ax.errorbar([r["length"] for r in scan], [r["objective"] for r in scan], [r["stderr"] for r in scan], fmt="o",
                capsize=3, label=f"scan ({len(out['seeds'])} seeds a length)")
    path_ = out["loop"]["path"]
    ax.errorbar([p["length"] for p in path_], [p["objective"] for p in path_], [p["objective_stderr"] for p in path_],
                fmt="-x", color="C3", label="design loop")
    for k, p in enumerate(path_):
        ax.annotate(str(k), (p["length"], p["objective"]), fontsize=7, color="C3")
    opt = out["scan_optimum"]
    if np.isfinite(opt["length"]):
        ax.axvspan(opt["length"] - opt["stderr"], opt["length"] + opt["stderr"], color="C0", alpha=0.15,
                   label="scan's optimum +- 1 s.e.")
    ax.axvline(out["loop"]["optimum"]["length"], color="C3", ls=":", label="loop's optimum")
    ax.set_xlabel("cavity length along the drive (cm)")
    ax.set_ylabel("c_eff / M (1/s)")
    add_legend(ax, fontsize=8)
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 lengths, 2 seeds, 1 + 1 cycles (seconds)")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--max-iterations", type=int, default=12)
    ap.add_argument("--two", action="store_true", help="also the 2-parameter design (length, grain radius)")
    ap.add_argument("--band", action="store_true", help="also the design over a band of drives")
    ap.add_argument("--rerun", action="store_true", help="recompute what a results JSON already holds")
    ap.add_argument("--cycles", type=int, nargs=2, default=(4, 8), metavar=("SETTLE", "AVERAGE"),
                    help="cycles each bed settles and is averaged over (default 4 8)")
    ap.add_argument("--out-dir", default=results_path())
    args = ap.parse_args(argv)
    if args.quick:
        args.max_iterations, args.rerun = 2, True
        return confirmed(args, one_d(args, BASE, (0, 1), (100, 101), (1, 1), (1.5, 2.0, 2.5), start=2.4),
                         ["length"], "design_gap")
    seeds, loop_seeds = tuple(range(args.seeds)), tuple(100 + k for k in range(args.seeds))
    out = stored(args, "design_gap") or one_d(args, BASE, seeds, loop_seeds, tuple(args.cycles), LENGTHS)
    out = confirmed(args, out, ["length"], "design_gap")
    print(json.dumps({k: out[k] for k in ("scan_optimum", "cost_ratio", "agreement")}, default=float))
    if args.two:
        from experiments.design_gap_more import two_d

        two = stored(args, "design_gap_2d") or two_d(args, seeds, loop_seeds)
        confirmed(args, two, ["length", "grain_radius"], "design_gap_2d")
    if args.band:
        from experiments.design_gap_more import band_design

        band = stored(args, "design_gap_band") or band_design(args, seeds, loop_seeds)
        confirmed(args, band, ["length"], "design_gap_band")
    return out


if __name__ == "__main__":
    main()
