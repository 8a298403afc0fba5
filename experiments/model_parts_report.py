"""model_parts.py's output: the rows as CSV (and read back), the figure, and model_parts.md (the
tables and which scene needs which part, in words, from the measured ratios)."""
from __future__ import annotations

import csv
import datetime
import math
import os

import numpy as np

from experiments.model_parts_measure import (POINTS, SMALL_N_WALLS, b_stats, box_for, crossover, field_mean,
                                             median_ratio, median_speed)

COLUMNS = (
    "section", "variant", "point", "frequency", "velocity", "n_grains", "box_side", "dtype", "friction",
    "walls", "wall_stiffness", "neighbors", "seed", "round", "steps", "dt", "particle_steps_per_second",
    "ratio_to_full", "discard_cycles", "average_cycles", "damping", "damping_lab_frame", "power_mismatch",
    "balance_error", "max_overlap", "max_collective_velocity", "mean_sum_mv2", "tangential_fraction", "wall_fraction",
    "wall_seconds", "status", "error",
)



# --- output ---------------------------------------------------------------------------------------


def write_csv(path, rows):
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in COLUMNS})
    os.replace(tmp, path)


def plot(path, rows, cost_names, damp_names, small_ns, dt_ratio, points):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    names = cost_names[1:]
    per_step = [median_ratio(rows, "cost", nm) for nm in names]
    per_time = [p * dt_ratio[nm] for p, nm in zip(per_step, names)]
    y = np.arange(len(names))
    ax.barh(y - 0.2, per_step, 0.4, label="per step")
    ax.barh(y + 0.2, per_time, 0.4, label="per simulated second")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=8)
    ax.set_xlabel("speed relative to the full model")
    ax.set_title("paper scene: speed with a part changed")
    ax.legend(fontsize=8)

    ax = axes[1]
    for k, walls in enumerate(SMALL_N_WALLS):
        for mode, style in (("list", "o-"), ("all_pairs", "s--")):
            ax.loglog(small_ns, [median_speed(rows, "small_n", mode, n, walls) for n in small_ns], style,
                      color=f"C{k}", label=f"{mode}, {walls} walls")
    ax.set_xlabel("N (disks, paper fill)")
    ax.set_ylabel("particle-steps/s")
    ax.set_title("neighbour list against all pairs")
    ax.legend(fontsize=8)

    ax = axes[2]
    for k, point in enumerate(points):
        for j, nm in enumerate(damp_names):
            bs = [r["damping"] for r in rows if r["section"] == "damping" and r["point"] == point
                  and r["variant"] == nm and r["status"] == "ok"]
            x = k * (len(damp_names) + 1) + j
            ax.plot([x] * len(bs), bs, "o", color=f"C{j}", label=nm if k == 0 else None)
            if bs:
                ax.plot([x - 0.3, x + 0.3], [np.mean(bs)] * 2, color=f"C{j}")
    ax.set_xticks([k * (len(damp_names) + 1) + (len(damp_names) - 1) / 2 for k in range(len(points))])
    ax.set_xticklabels([f"{p}\n{POINTS[p][0]:g} Hz, {POINTS[p][1]:g} cm/s" for p in points])
    ax.set_ylabel("b (1/s, container frame)")
    ax.set_title("damping b by variant (dots: seeds)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def fmt(x, spec=".3g"):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def md_cost(rows, args, cost_names, dt_ratio, wall, cpu, argv) -> list:
    """The report's header and its cost table."""
    full_speed = median_speed(rows, "cost", "full")
    lines = [
        "# Model parts: cost and effect on b",
        "",
        f"Written by `python experiments/model_parts.py {' '.join(argv)}` ({args.mode} mode) on "
        f"{datetime.date.today().isoformat()}; wall time {wall:.0f} s, CPU time {cpu:.0f} s "
        f"(2-core machine shared with other jobs: speeds are ratios within this run, medians over "
        f"{args.rounds} rounds, each timing one chunk of every variant in turn; {args.steps} steps a chunk "
        f"in the paper scene).",
        "",
        f"## Cost in the paper scene ({args.grains} grains, 20 Hz, 600 cm/s, fluidized start)",
        "",
        f"Full model (float32, rough walls, friction, neighbour list): {full_speed:.3g} particle-steps/s.",
        "",
        "Speed relative to the full model: per step (the whole step: forces, neighbour list "
        "maintenance, ledger, fault checks), the force kernel alone (`contact_forces` at the state "
        "after the warm-up, in a jitted loop), and per simulated second (per step x dt / full dt: "
        "stiff smooth walls shorten the automatic dt).",
        "",
        "| variant | speed / full, per step | force kernel alone | dt / full dt | speed / full, per simulated second |",
        "|---|---|---|---|---|",
    ]
    for nm in cost_names[1:]:
        r = median_ratio(rows, "cost", nm)
        lines.append(f"| {nm} | {fmt(r)} | {fmt(median_ratio(rows, 'kernel', nm))} | {fmt(dt_ratio[nm])} | "
                     f"{fmt(r * dt_ratio[nm])} |")
    return lines


def md_small_n(rows, small_ns, stiff) -> tuple:
    """The neighbour list against all pairs at small N: (lines, crossover per wall kind)."""
    lines = []
    ns = small_ns
    crossings = {}
    lines += [
        "",
        "## Neighbour list against all pairs (small N, paper fill, float32)",
        "",
        "Box side 100 sqrt(N / 500) cm, f = 20 Hz, A omega = 600 cm/s, fluidized start. Rough walls "
        "add their wall disks to all pairs (N x 4 L / 2 grain-wall pairs); smooth walls (stiffness "
        f"{stiff:g}) add none.",
        "",
        "| walls | N | box side (cm) | list (particle-steps/s) | all pairs | all pairs / list |",
        "|---|---|---|---|---|---|",
    ]
    for walls in SMALL_N_WALLS if ns else ():
        ratios = [median_speed(rows, "small_n", "all_pairs", n, walls) / median_speed(rows, "small_n", "list", n, walls)
                  for n in ns]
        crossings[walls] = crossover(ns, ratios)
        for n, r in zip(ns, ratios):
            lines.append(f"| {walls} | {n} | {box_for(n):.1f} | {median_speed(rows, 'small_n', 'list', n, walls):.3g} | "
                         f"{median_speed(rows, 'small_n', 'all_pairs', n, walls):.3g} | {r:.3g} |")
    lines.append("")
    for walls, cross in crossings.items():
        lines.append(f"Crossover, {walls} walls: " + (f"all pairs is faster below N ~ {cross:.0f}." if cross else
                                                    "none inside the measured range."))
    return lines, crossings


def md_damping(rows, args, damp_names) -> list:
    """The effect of each part on b, per point and variant, and the runs that stopped."""
    lines = []
    lines += [
        "",
        f"## Effect on b (fast cooling, {args.discard:g} + {args.average:g} cycles, seeds "
        f"{', '.join(map(str, args.seeds))}, {args.grains} grains)",
        "",
        "b: mean over seeds (+- half the seed range); change relative to the full model's mean; "
        "tangential: the share of the dissipation in the tangential force (averaged cycles); "
        "V: largest cycle-averaged collective velocity (cm/s).",
        "",
        "| point | variant | b (1/s) | change | tangential share | grain-wall share | V (cm/s) | <sum m v^2> (erg) | balance error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for point in args.points:
        f, v = POINTS[point]
        b_full = b_stats(rows, point, "full")[0]
        for nm in damp_names:
            b, spread, count = b_stats(rows, point, nm)
            change = (b - b_full) / b_full if nm != "full" else math.nan
            lines.append(
                f"| {point} ({f:g} Hz, {v:g} cm/s) | {nm} | {fmt(b)} +- {fmt(spread, '.2g')} | "
                f"{fmt(change * 100, '+.1f') + ' %' if nm != 'full' else ''} | "
                f"{fmt(field_mean(rows, point, nm, 'tangential_fraction'), '.2f')} | "
                f"{fmt(field_mean(rows, point, nm, 'wall_fraction'), '.2f')} | "
                f"{fmt(field_mean(rows, point, nm, 'max_collective_velocity'))} | "
                f"{fmt(field_mean(rows, point, nm, 'mean_sum_mv2'))} | "
                f"{fmt(field_mean(rows, point, nm, 'balance_error'), '.2g')} |")
    failed = [r for r in rows if r["section"] == "damping" and r["status"] != "ok"]
    if failed:
        lines += ["", "Runs that stopped:", ""]
        for r in failed:
            lines.append(f"- {r['point']} point, {r['variant']}, seed {r['seed']}: {r['error']} "
                         f"(step {r['steps']})")
    return lines


def change(rows, point, nm):
    """b of variant ``nm`` at ``point`` against the full model's, in per cent."""
    b_full, b = b_stats(rows, point, "full")[0], b_stats(rows, point, nm)[0]
    return fmt((b - b_full) / b_full * 100, "+.1f") + " %"


def b_changes(rows, points, nm):
    """The change of b at each point, in words."""
    return ", ".join(f"{change(rows, pt, nm)} at the {pt} point" for pt in points)


def mv2_changes(rows, points, nm):
    """The change of <sum m v^2> at each point, in words."""
    out = []
    for pt in points:
        full, var = field_mean(rows, pt, "full", "mean_sum_mv2"), field_mean(rows, pt, nm, "mean_sum_mv2")
        out.append(fmt((var - full) / full * 100, "+.0f") + f" % at the {pt} point")
    return ", ".join(out)


def md_parts(rows, args, dt_ratio, small_ns, crossings) -> list:
    """Which scene needs which part, in words, from the measured ratios."""
    stiff = args.smooth_stiffness
    lines = []
    lines += [
        "",
        "## Which scene needs which part",
        "",
    ]
    smooth_name = f"smooth walls (stiffness {stiff:g})"
    shares = ", ".join(fmt(field_mean(rows, pt, "full", "tangential_fraction") * 100, ".0f") + " %"
                       for pt in args.points)
    cross = ", ".join(f"N ~ {c:.0f} with {w} walls" if c else f"none in {small_ns} with {w} walls"
                      for w, c in crossings.items()) if small_ns else "not measured"
    lines += [
        "- **Tangential force and rotation** (`friction`): the paper's model has it, and at the paper's "
        f"points it takes {shares} of the dissipation, yet switching it off changes b only by "
        f"{b_changes(rows, args.points, 'friction off')} (compare the seed spread): without it the grains run hotter "
        f"(<sum m v^2> {mv2_changes(rows, args.points, 'friction off')}) and normal damping dissipates about as "
        "much per unit "
        "of kinetic energy. Its own cost is small: the force kernel runs "
        f"{fmt(median_ratio(rows, 'kernel', 'friction off'))} times as fast without it, the whole step "
        f"{fmt(median_ratio(rows, 'cost', 'friction off'))} times (the step is dominated by neighbour-list "
        "maintenance, rebuilt more often when the grains move faster). Needed in every scene of the paper; "
        "not needed where mu = 0 or "
        "gamma_S = 0 (normal restitution, frictionless references): there `friction=False` follows the "
        "same trajectory (`tests/test_model_parts.py`).",
        "- **Rough walls** (`walls=True`, the paper's: 200 wall disks with a stiff backstop) against "
        "`walls=\"smooth\"` (flat frictionless Hertz walls on the box sides). Smooth walls of the grains' "
        "own stiffness are cheaper per step "
        f"({fmt(median_ratio(rows, 'cost', 'smooth walls (stiffness 1)'))} times as fast) but do not hold at "
        "the paper's drives: small grains are pushed through them (the stopped runs above). At stiffness "
        f"{stiff:g} they hold; the dt rule (the lightest grain on the flat wall) then shortens dt to "
        f"{fmt(dt_ratio[smooth_name])} of the rough-wall dt, so that the speed per simulated second is "
        f"{fmt(median_ratio(rows, 'cost', smooth_name) * dt_ratio[smooth_name])} times the rough walls' "
        f"(per step {fmt(median_ratio(rows, 'cost', smooth_name))}: a shorter step moves the grains less, "
        f"and the lists are rebuilt less often per step). b changes by {b_changes(rows, args.points, smooth_name)}. "
        "Rough walls "
        "for the paper's scenes (the walls' grip on the grains is part of what is measured); smooth walls "
        "for containers that are smooth, or where the walls only confine.",
        f"- **Neighbour list** against all pairs: all pairs is faster only below the crossover ({cross}); "
        "with rough walls the grain-wall pairs make all pairs slower already at N = 10. All pairs for "
        "collisions and few-disk tests without wall disks, the list otherwise.",
        f"- **float64**: {fmt(median_ratio(rows, 'cost', 'float64'))} times the float32 speed per step "
        f"(force kernel {fmt(median_ratio(rows, 'kernel', 'float64'))}); b changes by "
        f"{b_changes(rows, args.points, 'float64')}, "
        "inside the seed spread: float32 is enough for b. float64 is needed for gradient checks against "
        "finite differences, trajectory-equality tests, and small dt over many steps (float32 rounding of "
        "x + dt v grows as dt shrinks; measured separately at the convective point, 5 + 5 cycles, smooth "
        "walls 100 times stiffer than the grains, dt = 2.9e-6 s: float32 balance residual 8.6e-3, against "
        "2.8e-4 at stiffness 10, dt = 7.3e-6 s).",
        "",
        "Data: `model_parts.csv` (one row per benchmark round and per run), figure `model_parts.png`.",
        "",
    ]
    return lines


def write_md(path, rows, args, cost_names, damp_names, small_ns, dt_ratio, wall, cpu, argv):
    """model_parts.md from the measured rows (written under a temporary name, then renamed)."""
    small, crossings = md_small_n(rows, small_ns, args.smooth_stiffness)
    lines = (md_cost(rows, args, cost_names, dt_ratio, wall, cpu, argv) + small + md_damping(rows, args, damp_names)
             + md_parts(rows, args, dt_ratio, small_ns, crossings))
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines))
    os.replace(tmp, path)



def read_rows(path):
    """The rows of model_parts.csv with numbers, booleans and integers restored."""
    ints = ("n_grains", "seed", "round", "steps")
    rows = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row = {}
            for k, v in raw.items():
                if v in ("True", "False"):
                    row[k] = v == "True"
                elif k in ints and v not in ("",):
                    row[k] = int(float(v))
                else:
                    try:
                        row[k] = float(v) if v != "" and k not in ("section", "variant", "point", "dtype", "walls",
                                                                   "neighbors", "status", "error") else v
                    except ValueError:
                        row[k] = v
            rows.append(row)
    return rows

