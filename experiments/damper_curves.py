"""The damper's response against the drive's strength, as the particle-damper literature
measures it: the loss factor eta and the apparent mass |M*| / M against Gamma = A omega^2 / g.

Two scenes, each at a fixed frequency, Gamma from 1.5 to 30 (amplitude varied):
- vertical: an open-top cavity 2 cm wide and 2 cm deep driven along gravity (the published
  rigs' geometry: Masmoudi et al., Granular Matter 18, 71 (2016); Ferreyra et al. 2020),
  30 steel spheres of radius 1-1.5 mm (modulus softened 1000 times, e kept: deepest
  contacts of a few per cent of R_i + R_j, reported), 50 Hz;
- horizontal: the paper's scene (500 disks, rough square box, across gravity), 20 Hz.

Each point: the seeds' fresh beds, settled and averaged (:data:`CYCLES`: 6 + 10 cycles and 4
seeds for the damper bed, 30 + 10 cycles and 2 seeds for the paper's bed, which cools from its
fluidized start for tens of cycles); granjax.container_response; mean and standard error over
seeds. The decay
exponents k of eta ~ Gamma^k and |M*| / M ~ Gamma^k are fitted by weighted least squares in
log-log over Gamma >= ``--fit-from``, with the slope's standard error from the points' error
bars (and the scatter about the line where that is larger).

    python experiments/damper_curves.py            # about 30 min on 2 cores
    python experiments/damper_curves.py --no-run   # the analysis of the per-seed table as it is
    python experiments/damper_curves.py --quick    # seconds: 2-3 points, 2 seeds, 1 + 1 cycles (the tests)

Results: experiments/results/damper_curves-seeds.csv (every seed's response),
damper_curves.csv (means and errors), damper_curves.json (the fitted exponents and their
errors), damper_curves.png.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from types import SimpleNamespace

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common, results_path  # noqa: E402,F401  (common switches on float64)

import numpy as np  # noqa: E402

GAMMAS = {"vertical": (1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0), "horizontal": (2.0, 4.0, 8.0, 16.0, 30.0)}
SCENES = {
    "vertical": dict(frequency=50.0, length=2.0, width=2.0, axis="y", lid=False, n_grains=30,
                     material="steel", soften=1000.0, steps_per_contact=20, dtype="float32"),
    "horizontal": dict(frequency=20.0, dtype="float64"),  # float32 cannot resolve the weakest drives in a 100 cm box
}
# (settle, average, seeds) per scene: the damper bed forgets its start in a few cycles; the
# paper's 500 nearly elastic disks cool from their fluidized start for tens of cycles (the
# paper discards 30)
CYCLES = {"vertical": (6, 10, 4), "horizontal": (30, 10, 2)}
COLUMNS = ("scene", "gamma", "seeds", "loss_factor", "loss_factor_stderr", "mass_ratio", "mass_ratio_stderr",
           "mass_real_ratio", "mass_loss_ratio", "c_eff_per_mass", "c_eff_per_mass_stderr", "power_mismatch",
           "max_overlap")


def make(scene: str, gamma: float, seed: int, quick: bool):
    import granjax as gj
    from granjax.constants import GRAVITY

    options = dict(SCENES[scene])
    if scene == "vertical":  # one headroom for every Gamma (a static setting: one batch), the strongest's
        omega = 2 * math.pi * options["frequency"]
        top = gj.cavity.open_top_headroom(max(GAMMAS[scene]) * GRAVITY / omega**2, omega, options["length"])
        return gj.cavity_scene(gamma=gamma, seed=seed, headroom=top, **options)
    omega = 2 * math.pi * options["frequency"]
    n = {"n_grains": 60, "box_side": 35.0} if quick else {}
    return gj.paper_scene(options["frequency"], gamma * GRAVITY / omega, seed=seed, dtype=options["dtype"], **n)


def measure(scene: str, gammas, seeds, settle: int, average: int, quick: bool) -> list:
    """One ContainerResponse dict per (Gamma, seed) that ran through, with its scene and seed."""
    import granjax as gj

    scenes = [make(scene, g, s, quick) for g in gammas for s in seeds]
    batch = gj.run_scenes(scenes, cycles=settle + average, progress=not quick, desc=scene)
    out = []
    for k, (result, failure) in enumerate(zip(batch.results, batch.failures)):
        if failure is None:
            r = gj.container_response(result, discard_cycles=settle, cycles=average).as_dict()
            out.append({"scene": scene, "seed": seeds[k % len(seeds)], "gamma_set": gammas[k // len(seeds)], **r})
    return out


def summaries(per_seed) -> list:
    """One row per (scene, Gamma): the seeds' mean and standard error of each measure."""
    rows = []
    for scene in SCENES:
        for g in sorted({r["gamma_set"] for r in per_seed if r["scene"] == scene}):
            got = [SimpleNamespace(**r) for r in per_seed if r["scene"] == scene and r["gamma_set"] == g]
            rows.append(summarise(scene, g, got))
    return rows


def summarise(scene, gamma, got) -> dict:
    def stat(values):
        v = np.asarray(values, np.float64)
        v = v[np.isfinite(v)]
        return (float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v)))) if len(v) > 1 else (math.nan, math.nan)

    eta, eta_err = stat([r.loss_factor for r in got])
    ratio, ratio_err = stat([r.mass_ratio for r in got])
    ceff, ceff_err = stat([r.c_eff_per_mass for r in got])
    return {"scene": scene, "gamma": gamma, "seeds": len(got), "loss_factor": eta, "loss_factor_stderr": eta_err,
            "mass_ratio": ratio, "mass_ratio_stderr": ratio_err,
            "mass_real_ratio": stat([r.mass_real / r.grain_mass for r in got])[0],
            "mass_loss_ratio": stat([r.mass_loss / r.grain_mass for r in got])[0],
            "c_eff_per_mass": ceff, "c_eff_per_mass_stderr": ceff_err,
            "power_mismatch": stat([r.power_mismatch for r in got])[0],
            "max_overlap": max((r.max_overlap for r in got), default=math.nan)}


def power_law(rows, key: str, fit_from: float) -> dict:
    """k and its standard error of key ~ Gamma^k by weighted least squares in log-log."""
    pts = [(r["gamma"], r[key], r[key + "_stderr"]) for r in rows
           if r["gamma"] >= fit_from and r[key] > 0 and np.isfinite(r[key + "_stderr"])]
    if len(pts) < 3:
        return {"exponent": math.nan, "stderr": math.nan, "points": len(pts), "fit_from": fit_from}
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    sy = np.maximum(np.array([p[2] / p[1] for p in pts]), 1e-12)  # the error of log(value)
    w = 1.0 / sy**2
    design = np.stack([np.ones_like(x), x], 1)
    cov = np.linalg.inv(design.T @ (design * w[:, None]))
    coef = cov @ design.T @ (w * y)
    chi2 = float(np.sum(w * (y - design @ coef) ** 2)) / max(len(pts) - 2, 1)
    err = math.sqrt(cov[1, 1] * max(chi2, 1.0))  # the points' bars, or their scatter where larger
    return {"exponent": float(coef[1]), "stderr": err, "points": len(pts), "fit_from": fit_from,
            "reduced_chi2": chi2}


def draw(rows, fits, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granjax.plot import add_legend, save_figure
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    for ax, key, label in ((axes[0], "loss_factor", "loss factor eta"), (axes[1], "mass_ratio", "|M*| / M")):
        for scene, marker in (("vertical", "o"), ("horizontal", "s")):
            mine = [r for r in rows if r["scene"] == scene and r[key] > 0]
            if not mine:
                continue
            fit = fits[scene][key]
            ax.errorbar([r["gamma"] for r in mine], [r[key] for r in mine], [r[key + "_stderr"] for r in mine],
                        fmt=marker, capsize=3, label=f"{scene}: k = {fit['exponent']:.2f} +- {fit['stderr']:.2f}")
        g = np.array([3.0, 30.0])
        ax.plot(g, 0.5 * (g / 3.0) ** -1.0, "k--", lw=1, label="Gamma^-1")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({r["gamma"] for r in rows})
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.set_xlabel("Gamma = A omega^2 / g")
        ax.set_ylabel(label)
        add_legend(ax, fontsize=8)
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2-3 points, 2 seeds, 1 + 1 cycles (seconds)")
    ap.add_argument("--no-run", action="store_true", help="the analysis of the per-seed table as it is")
    ap.add_argument("--fit-from", type=float, default=3.0, help="fit the power laws over Gamma >= this")
    ap.add_argument("--out-dir", default=results_path())
    args = ap.parse_args(argv)
    stem = "damper_curves-quick" if args.quick else "damper_curves"
    seeds_csv = os.path.join(args.out_dir, stem + "-seeds.csv")
    t0 = time.perf_counter()
    if args.no_run:
        with open(seeds_csv) as f:
            per_seed = [{k: (v if k in ("scene", "axis") else float(v)) for k, v in r.items()} for r in csv.DictReader(f)]
    else:
        per_seed = []
        for scene in SCENES:
            settle, average, seeds = (1, 1, 2) if args.quick else CYCLES[scene]
            gammas = GAMMAS[scene][1::3] if args.quick else GAMMAS[scene]
            per_seed += measure(scene, gammas, list(range(seeds)), settle, average, args.quick)
        os.makedirs(args.out_dir, exist_ok=True)
        with open(seeds_csv, "w", newline="") as f:
            writer = csv.DictWriter(f, list(per_seed[0]))
            writer.writeheader()
            writer.writerows(per_seed)
    rows = summaries(per_seed)
    fits = {s: {k: power_law([r for r in rows if r["scene"] == s], k, args.fit_from)
                for k in ("loss_factor", "mass_ratio")} for s in SCENES}
    with open(os.path.join(args.out_dir, stem + ".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    previous = os.path.join(args.out_dir, stem + ".json")
    seconds = time.perf_counter() - t0
    if args.no_run and os.path.exists(previous):  # the run's own time, not the analysis's
        with open(previous) as f:
            seconds = json.load(f).get("wall_seconds", seconds)
    summary = {"scenes": SCENES, "gammas": {s: sorted({r["gamma"] for r in rows if r["scene"] == s}) for s in SCENES},
               "cycles": {s: dict(zip(("settle", "average", "seeds"), CYCLES[s])) for s in SCENES},
               "quick": args.quick, "fits": fits, "wall_seconds": seconds}
    with open(os.path.join(args.out_dir, stem + ".json"), "w") as f:
        json.dump(summary, f, indent=1)
    draw(rows, fits, os.path.join(args.out_dir, stem + ".png"))
    for s in SCENES:
        print(f"{s}: eta ~ Gamma^{fits[s]['loss_factor']['exponent']:.2f} +- {fits[s]['loss_factor']['stderr']:.2f}, "
              f"|M*|/M ~ Gamma^{fits[s]['mass_ratio']['exponent']:.2f} +- {fits[s]['mass_ratio']['stderr']:.2f}")
    return summary


if __name__ == "__main__":
    main()
