"""design_gap.py's two further designs: length and grain size together (against a grid), and
the length for a band of drives (against a scan at each drive). Run through
``python experiments/design_gap.py --two --band``."""
from __future__ import annotations

import math
import os
import time

import numpy as np

from experiments.design_gap import BAND, BASE, write

GRID_LENGTHS = (1.6, 1.95, 2.3, 2.65, 3.0)
# cm, the grains' mean radius (range +- 20 %); 20 grains of 0.15 cm cannot be placed at random
# in a cavity 1.35 cm long (the design's central differences reach 10 % beyond the bounds)
GRID_RADII = (0.08, 0.0925, 0.105, 0.1175, 0.13)
START_2D = {"length": 2.9, "grain_radius": 0.09}
BAND_LENGTHS = (1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0)


def grid_optimum(values_a, values_b, per_seed, resamples=200, seed=0) -> dict:
    """The vertex of a quadratic surface fitted to the grid's means (weighted), with its
    bootstrap spread over the seeds; the best grid point where the surface has no maximum."""
    a, b = np.meshgrid(values_a, values_b, indexing="ij")

    def vertex(table):
        mean = np.nanmean(table, -1)
        err = np.nanstd(table, -1, ddof=1) / np.sqrt(np.sum(np.isfinite(table), -1))
        x, y, z, w = a.ravel(), b.ravel(), mean.ravel(), 1.0 / np.maximum(err.ravel(), 1e-12)
        design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], 1)
        c = np.linalg.lstsq(design * w[:, None], z * w, rcond=None)[0]
        hess = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
        if np.all(np.linalg.eigvalsh(hess) < 0):
            v = np.linalg.solve(hess, -c[1:3])
            if values_a[0] <= v[0] <= values_a[-1] and values_b[0] <= v[1] <= values_b[-1]:
                return v
        k = np.unravel_index(np.nanargmax(mean), mean.shape)
        return np.array([values_a[k[0]], values_b[k[1]]])

    rng = np.random.default_rng(seed)
    n = per_seed.shape[-1]
    boot = np.array([vertex(per_seed[..., rng.integers(0, n, n)]) for _ in range(resamples)])
    best = vertex(per_seed)
    return {"length": float(best[0]), "grain_radius": float(best[1]), "length_stderr": float(boot[:, 0].std(ddof=1)),
            "grain_radius_stderr": float(boot[:, 1].std(ddof=1))}


def two_d(args, seeds, loop_seeds):
    """Length and the grains' mean radius (20 grains: a larger grain is a heavier fill)."""
    from granjax.cavity_design import Ensemble, LoopOptions, Runner, design_cavity
    from granjax.cavity_design import member_options, scan

    ensemble = Ensemble(seeds, *args.cycles)
    runner = Runner()
    t0 = time.perf_counter()
    table = []
    for r in GRID_RADII:
        base = member_options(BASE, {"grain_radius": r})
        table.append([row["per_seed"] for row in scan(base, "length", GRID_LENGTHS, "specific_damping", ensemble,
                                                     runner=runner)])
    per_seed = np.transpose(np.array(table), (1, 0, 2))  # (length, radius, seed)
    print(f"grid: {len(GRID_LENGTHS)} x {len(GRID_RADII)} x {len(seeds)} in {time.perf_counter() - t0:.0f} s")
    bounds = {"length": (GRID_LENGTHS[0], GRID_LENGTHS[-1]), "grain_radius": (GRID_RADII[0], GRID_RADII[-1])}
    loop = design_cavity(BASE, ["length", "grain_radius"], bounds, start=START_2D,
                         ensemble=Ensemble(loop_seeds, *args.cycles), loop=LoopOptions(args.max_iterations))
    print(f"loop: {len(loop['path'])} iterations: {loop['stopped_because']}")
    best = grid_optimum(np.array(GRID_LENGTHS), np.array(GRID_RADII), per_seed)
    mean = np.nanmean(per_seed, -1)
    err = np.nanstd(per_seed, -1, ddof=1) / math.sqrt(per_seed.shape[-1])
    out = {"scene": BASE, "objective": "specific_damping", "seeds": list(seeds), "loop_seeds": list(loop_seeds),
           "settle": args.cycles[0], "average": args.cycles[1],
           "grid": [{"length": L, "grain_radius": r, "objective": float(mean[i, j]), "stderr": float(err[i, j])}
                    for i, L in enumerate(GRID_LENGTHS) for j, r in enumerate(GRID_RADII)],
           "grid_optimum": best, "loop": _loop_record(loop, ["length", "grain_radius"]),
           "particle_steps": {"grid": runner.particle_steps, "loop": loop["particle_steps"]},
           "cost_ratio": loop["particle_steps"] / runner.particle_steps}
    out["agreement"] = {n: {"loop_minus_grid": loop["optimum"][n] - best[n],
                            "within_grid_uncertainty": bool(abs(loop["optimum"][n] - best[n]) <= 2 * best[n + "_stderr"])}
                        for n in ("length", "grain_radius")}
    write(args, "design_gap_2d", out)
    draw_2d(out, os.path.join(args.out_dir, "design_gap_2d.png"))
    return out


def _loop_record(loop, names) -> dict:
    path = []
    for p in loop["path"]:
        row = {n: float(p["theta"][k]) for k, n in enumerate(names)}
        row.update(objective=float(p["objective"]), objective_stderr=float(p["objective_stderr"]),
                   gradient=[float(g) for g in p["gradient"]], gradient_stderr=[float(g) for g in p["gradient_stderr"]],
                   held=p.get("held", {}))
        path.append(row)
    return {"path": path, "stopped_because": loop["stopped_because"], "converged": loop["converged"],
            "optimum": loop["optimum"], "optimum_stderr": loop["optimum_stderr"],
            "optimum_objective": loop["optimum_objective"]}


def band_design(args, seeds, loop_seeds):
    """The length for a band of drives (Gamma 2, 4, 8 at 20 Hz, weights 1, 2, 1)."""
    from granjax.cavity_design import Ensemble, LoopOptions, Runner, band_of, design_cavity, scan

    ensemble = Ensemble(seeds, *args.cycles)
    runner = Runner()
    points, weights = band_of(BASE, BAND)
    per_drive = [scan(p, "length", BAND_LENGTHS, "specific_damping", ensemble, runner=runner) for p in points]
    w = np.asarray(weights) / np.sum(weights)
    band_scan = []
    for k, L in enumerate(BAND_LENGTHS):
        band_scan.append({"length": L, "objective": float(sum(wi * rows[k]["objective"] for wi, rows in zip(w, per_drive))),
                          "stderr": float(math.sqrt(sum((wi * rows[k]["stderr"]) ** 2 for wi, rows in zip(w, per_drive)))),
                          "per_seed": np.sum([wi * np.asarray(rows[k]["per_seed"]) for wi, rows in zip(w, per_drive)],
                                             0).tolist()})
    loop = design_cavity(BASE, ["length"], {"length": (BAND_LENGTHS[0], BAND_LENGTHS[-1])}, start={"length": 2.9},
                         ensemble=Ensemble(loop_seeds, *args.cycles), band=BAND,
                         loop=LoopOptions(args.max_iterations))
    from experiments.design_gap import scan_optimum

    best = scan_optimum(band_scan)
    out = {"scene": BASE, "band": BAND, "band_base": BASE, "objective": "specific_damping (weighted over the band)",
           "seeds": list(seeds), "loop_seeds": list(loop_seeds), "settle": args.cycles[0], "average": args.cycles[1],
           "scan": [{k: r[k] for k in ("length", "objective", "stderr")} for r in band_scan],
           "scan_per_drive": [[{k: r[k] for k in ("length", "objective", "stderr")} for r in rows] for rows in per_drive],
           "scan_optimum": best, "loop": _loop_record(loop, ["length"]),
           "particle_steps": {"scan": runner.particle_steps, "loop": loop["particle_steps"]},
           "cost_ratio": loop["particle_steps"] / runner.particle_steps}
    out["agreement"] = {"loop_minus_scan": loop["optimum"]["length"] - best["length"],
                        "within_scan_uncertainty": bool(abs(loop["optimum"]["length"] - best["length"])
                                                        <= 2 * best["stderr"])}
    write(args, "design_gap_band", out)
    from experiments.design_gap import draw

    draw(out, os.path.join(args.out_dir, "design_gap_band.png"))
    return out


def draw_2d(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = out["grid"]
    lengths = sorted({g["length"] for g in grid})
    radii = sorted({g["grain_radius"] for g in grid})
    z = np.array([[next(g["objective"] for g in grid if g["length"] == L and g["grain_radius"] == r) for L in lengths]
                  for r in radii])
    fig, ax = plt.subplots(figsize=(6, 4.5))
    c = ax.contourf(lengths, radii, z, levels=12, cmap="viridis")
    fig.colorbar(c, label="c_eff / M (1/s)")
    path_ = out["loop"]["path"]
    ax.plot([p["length"] for p in path_], [p["grain_radius"] for p in path_], "-x", color="w", label="design loop")
    best = out["grid_optimum"]
    ax.errorbar([best["length"]], [best["grain_radius"]], xerr=[best["length_stderr"]], yerr=[best["grain_radius_stderr"]],
                fmt="o", color="C3", label="grid's optimum +- 1 s.e.")
    ax.set_xlabel("cavity length along the drive (cm)")
    ax.set_ylabel("grains' mean radius (cm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
