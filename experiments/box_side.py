"""Do the laws' L dependence hold? A box-side sweep at the same scaled drives.

The paper's laws, eqs. (6) and (7): b_gas = C_g A omega / L on the gas branch and
b_liquid = C_l g / (A omega) on the liquid branch, the latter independent of L. With the
paper's scaling (note [10]: amplitudes by L, frequencies by sqrt(g/L), velocities by sqrt(L g))
both say that b sqrt(L / g) is a function of u = A omega / sqrt(L g) alone: C_g u on the gas
branch, C_l / u on the liquid one. This script runs the literal model in boxes of side
L = 50, 100, 200 cm at the same scaled frequency (20 Hz at L = 100 cm, so f = 20 sqrt(100 / L)
Hz) and the same scaled velocities u, with the paper's fill (500 grains at L = 100, so
N = 500 (L / 100)^2: 125, 500, 2000; radii as the paper's; the wall disks keep their spacing),
fast cooling, 10 + 10 cycles, seeds 0 and 1. Per L it reports C_g (mean of b L / (A omega) over
the gas points) and C_l (mean of b A omega / g over the liquid points) with standard errors over
seeds, and draws b sqrt(L/g) against u with the laws of the L = 100 cm fit.

    python experiments/box_side.py            # about 20 min on 2 cores
    python experiments/box_side.py --no-run   # the analysis of the stores as they are
    python experiments/box_side.py --quick    # seconds: tiny boxes, 1 + 1 cycles (the tests)

Stores (resumable): <out-dir>/box_side/L<side>-sweep.h5; results <out-dir>/box_side.json and
box_side.png.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402  (switches on float64)

import numpy as np  # noqa: E402

from granjax.constants import GRAVITY as G  # noqa: E402  (cm/s^2)
SIDES = (50.0, 100.0, 200.0)
GRAINS_AT_100 = 500
FREQUENCY_AT_100 = 20.0
# u = A omega / sqrt(L g): sqrt(L g) = 313 cm/s at L = 100; the literal model's minimum of b
# sits near u = 0.68 (212 cm/s), its liquid branch below, its gas branch above
GAS_U = (1.5, 2.2, 3.2)
LIQUID_U = (0.3, 0.45)


def plan(quick=False):
    """(L, grains, frequency, velocities) per box."""
    if quick:
        return [(L, n, 80.0 * math.sqrt(25.0 / L), [u * math.sqrt(L * G) for u in (0.45, 2.2)])
                for L, n in ((25.0, 30), (35.0, 59))]
    return [(L, int(round(GRAINS_AT_100 * (L / 100.0) ** 2)), FREQUENCY_AT_100 * math.sqrt(100.0 / L),
             [u * math.sqrt(L * G) for u in LIQUID_U + GAS_U]) for L in SIDES]


def run_box(L, n, f, velocities, args, cycles):
    from granjax import sweep as sw

    folder = os.path.join(args.out_dir, "box_side-quick" if args.quick else "box_side")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"L{L:g}-sweep.h5")
    spec = sw.grid_spec([f], velocities, protocol="fast", discard=cycles, average=cycles, n_grains=n,
                        dtype="float64", field_cells=0, box_side=L, seeds=(0, 1))
    sw.check_spec(spec)
    if args.no_run:
        return sw.read_store(path) if os.path.exists(path) else None
    t0 = time.perf_counter()
    with sw.SweepStore.open(path, spec, resume=True) as store:
        sw.run_sweep(store, progress=not args.no_progress, workers=common.default_workers(args), dask=args.dask)
    print(f"box_side: L = {L:g} cm, {n} grains, {f:.4g} Hz: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    return sw.read_store(path)


def analyse(L, store, f, n):
    from granjax import sweep as sw

    recs = [r for r in store.records if r["status"] == "ok"]
    by_seed = {}
    for r in recs:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    out = {"box_side": L, "grains": n, "frequency": f, "sqrt_Lg": math.sqrt(L * G),
           "failed": [dict(velocity=float(r["velocity"]), seed=int(r["seed"]), message=r.get("message", ""))
                      for r in store.records if r["status"] != "ok"]}
    for branch, us, const in (("gas", GAS_U, lambda b, v: b * L / v), ("liquid", LIQUID_U, lambda b, v: b * v / G)):
        per_seed = []
        for seed, rs in sorted(by_seed.items()):
            vals = [const(float(r["damping"]), float(r["velocity"])) for r in rs
                    if any(math.isclose(float(r["velocity"]) / math.sqrt(L * G), u, rel_tol=1e-6) for u in us)]
            if vals:
                per_seed.append(float(np.mean(vals)))
        k = len(per_seed)
        out["C_g" if branch == "gas" else "C_l"] = float(np.mean(per_seed)) if k else math.nan
        out[("C_g" if branch == "gas" else "C_l") + "_stderr"] = (float(np.std(per_seed, ddof=1) / math.sqrt(k))
                                                                  if k > 1 else math.nan)
    cols = sw.columns(store)
    ok = cols["status"] == "ok"
    out["points"] = [{"velocity": float(v), "u": float(v) / math.sqrt(L * G), "damping": float(b),
                      "damping_stderr": float(e), "scaled_damping": float(b) * math.sqrt(L / G),
                      "power_mismatch": float(m)}
                     for v, b, e, m, o in zip(cols["velocity"], cols["damping"], cols["damping_stderr"],
                                              cols["power_mismatch"], ok) if o]
    return out


def draw(results, path):
    from granjax import plot

    fig = plot.new_figure(6.0, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    for k, r in enumerate(results):
        pts = r["points"]
        ax.errorbar([p["u"] for p in pts], [p["scaled_damping"] for p in pts],
                    yerr=[p["damping_stderr"] * math.sqrt(r["box_side"] / G) for p in pts], marker="osD^"[k % 4],
                    linestyle="none", capsize=3, label=f"L = {r['box_side']:g} cm ({r['grains']} grains, "
                                                        f"{r['frequency']:.3g} Hz)")
    ref = next((r for r in results if r["box_side"] == 100.0), results[0])
    u = np.geomspace(0.2, 4.0, 100)
    if math.isfinite(ref["C_g"]) and math.isfinite(ref["C_l"]):
        ax.plot(u, ref["C_g"] * u + ref["C_l"] / u, "k-", lw=1,
                label=f"C_g u + C_l / u of L = {ref['box_side']:g} cm (C_g {ref['C_g']:.3f}, C_l {ref['C_l']:.3f})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("u = A omega / sqrt(L g)")
    ax.set_ylabel("b sqrt(L / g)")
    ax.set_title("The laws' L dependence: one curve if they hold")
    plot.add_legend(ax, fontsize=8)
    plot.save_figure(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny boxes, 1 + 1 cycles (for the tests)")
    p.add_argument("--no-run", action="store_true", help="no simulation: the stores as they are")
    common.add_workers(p)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
    args = p.parse_args(argv)
    args.devices = None
    cycles = 1 if args.quick else 10
    results = []
    for L, n, f, velocities in plan(args.quick):
        store = run_box(L, n, f, velocities, args, cycles)
        if store is not None:
            results.append(analyse(L, store, f, n))
    if not results:
        print("box_side: no store yet (run without --no-run)", file=sys.stderr)
        return 2
    for r in results:
        print(f"L = {r['box_side']:5g} cm: C_g = {r['C_g']:.4g} +- {r['C_g_stderr']:.2g}, "
              f"C_l = {r['C_l']:.4g} +- {r['C_l_stderr']:.2g}", flush=True)
    stem = "box_side-quick" if args.quick else "box_side"
    common.write_json(os.path.join(args.out_dir, stem + ".json"),
                      {"gas_u": GAS_U, "liquid_u": LIQUID_U, "cycles": {"discard": cycles, "average": cycles},
                       "seeds": [0, 1], "boxes": results})
    draw(results, os.path.join(args.out_dir, stem + ".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
