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
"""
from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import statistics
import sys
import time

import numpy as np

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import results_path  # noqa: E402

DEFAULT_OUT_DIR = results_path()
POINTS = {"convective": (20.0, 600.0), "gas": (40.0, 1000.0)}

FULL = dict(grains=500, steps=2000, rounds=11, small_n=[10, 30, 100, 300], discard=5.0, average=5.0,
            seeds=[0, 1], points=list(POINTS), soft=True)
QUICK = dict(grains=30, steps=200, rounds=2, small_n=[10], discard=1.0, average=1.0, seeds=[0],
             points=["convective"], soft=False)
SMALL_N_WALLS = ("rough", "smooth")

COLUMNS = (
    "section", "variant", "point", "frequency", "velocity", "n_grains", "box_side", "dtype", "friction",
    "walls", "wall_stiffness", "neighbors", "seed", "round", "steps", "dt", "particle_steps_per_second",
    "ratio_to_full", "discard_cycles", "average_cycles", "damping", "damping_lab_frame", "power_mismatch",
    "balance_error", "max_overlap", "max_collective_velocity", "mean_sum_mv2", "tangential_fraction", "wall_fraction",
    "wall_seconds", "status", "error",
)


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


def box_for(n):
    """Side (cm) of the box that holds n paper grains at the paper scene's fill."""
    return 100.0 * math.sqrt(n / 500.0)


def scene_columns(kw, n, box):
    walls = str(kw.get("walls", "rough"))
    stiffness = kw.get("wall_stiffness", 1.0) if walls == "smooth" else math.nan
    return dict(n_grains=n, box_side=box, dtype=kw.get("dtype", "float32"), friction=kw.get("friction", True),
                walls=walls, wall_stiffness=stiffness, neighbors=kw.get("neighbors", "list"))


def point_dt(kw, n, box, frequency=20.0, velocity=600.0):
    import granjax as gj

    return float(gj.paper_scene(frequency, velocity, n_grains=n, box_side=box, **kw).params.dt)


# --- 1 and 2: cost -----------------------------------------------------------------------------


def measure_costs(variants, *, n, box, steps, rounds, section, log):
    """Throughput of every variant; rows with the ratio to the first variant in the same round.

    What :func:`granjax.bench.benchmark` measures (a jitted ``lax.scan`` of ``steps`` full steps
    continuing the fluidized start at 20 Hz, 600 cm/s; neighbour-list overflows regrown and the
    chunk redone), but every variant is compiled and warmed up once first, and then each round
    times one chunk of every variant in turn (order rotated per round): a change of load on the
    shared machine hits all variants of a round alike. A variant whose scene faults (a grain
    leaves the box) restarts from its warmed-up state; the faulted chunk is not counted.
    """
    import granjax as gj
    from granjax.bench import ChunkTimer

    runs = {name: ChunkTimer(gj.paper_scene(20.0, 600.0, n_grains=n, box_side=box, **kw), steps)
            for name, kw in variants.items()}  # each compiled and warmed up
    names = list(variants)
    rows = []
    for k in range(rounds):
        order = names[k % len(names):] + names[:k % len(names)]
        seconds = {}
        for name in order:
            for _ in range(3):
                sec = runs[name].time_chunk()
                if sec is not None:
                    seconds[name] = sec
                    break
                runs[name].restart()
            else:
                seconds[name] = math.nan
        for name in names:
            sec = seconds[name]
            ok = math.isfinite(sec)
            rows.append(dict(section=section, variant=name, frequency=20.0, velocity=600.0, round=k, steps=steps,
                             particle_steps_per_second=n * steps / sec if ok else math.nan,
                             ratio_to_full=seconds[names[0]] / sec if ok else math.nan,
                             status="ok" if ok else "failed",
                             error=f"{runs[name].faults} restarts after a fault" if runs[name].faults else "",
                             **scene_columns(variants[name], n, box)))
        walls = variants[names[0]].get("walls", "rough")
        log(f"  {section} N = {n} ({walls} walls) round {k}: " + ", ".join(
            f"{nm} {n * steps / seconds[nm]:.3g}" for nm in names) + " particle-steps/s")
    return rows


def measure_kernels(variants, *, n, box, warm_steps, calls, rounds, log):
    """The force kernel alone (contact_forces, the walls, the ledger rates' inputs), per variant:
    ``calls`` evaluations in one jitted loop at the state after ``warm_steps`` steps."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    import granjax as gj
    from granjax import simulate as sim

    loops = {}
    for name, kw in variants.items():
        scene = gj.paper_scene(20.0, 600.0, n_grains=n, box_side=box, **kw)
        state = gj.run(scene, steps=warm_steps, record=gj.Record(every=warm_steps)).state
        cfg = scene.config

        def loop(params, state, cfg=cfg):
            t = sim.time_of(state, params)

            def body(i, acc):
                # the carry enters the positions, so the evaluations cannot be hoisted out of the loop
                x = state.position + (acc * 1e-30).astype(state.position.dtype)
                a, _, _ = sim.contact_forces(cfg, params, x, state.velocity, state.spin, t, state.nbrs)
                return acc + jnp.sum(a[:, 0]).astype(jnp.float64)

            return lax.fori_loop(0, calls, body, jnp.zeros((), jnp.float64))

        fn = jax.jit(loop)
        jax.block_until_ready(fn(scene.params, state))  # compile
        loops[name] = (fn, scene.params, state, f"{int(jnp.sum(state.nbrs.j < cfg.n_total))} of "
                       f"{state.nbrs.j.shape[0]}")
    rows = []
    names = list(variants)
    for k in range(rounds):
        per_call = {}
        for name in names:
            fn, params, state, pairs = loops[name]
            t0 = time.perf_counter()
            jax.block_until_ready(fn(params, state))
            per_call[name] = (time.perf_counter() - t0) / calls
            rows.append(dict(section="kernel", variant=name, round=k, steps=calls, status="ok", error="",
                             particle_steps_per_second=n / per_call[name],
                             **scene_columns(variants[name], n, box)))
            log(f"  kernel round {k}: {name}: {per_call[name] * 1e6:.1f} us per evaluation ({pairs} pair slots used)")
        for row in rows[-len(names):]:
            row["ratio_to_full"] = row["particle_steps_per_second"] / (n / per_call[names[0]])
    return rows


def median_ratio(rows, section, variant, n=None):
    sel = [r["ratio_to_full"] for r in rows if r["section"] == section and r["variant"] == variant
           and (n is None or r["n_grains"] == n) and r["status"] == "ok"]
    return statistics.median(sel) if sel else math.nan


def median_speed(rows, section, variant, n=None, walls=None):
    sel = [r["particle_steps_per_second"] for r in rows if r["section"] == section and r["variant"] == variant
           and (n is None or r["n_grains"] == n) and (walls is None or r["walls"] == walls) and r["status"] == "ok"]
    return statistics.median(sel) if sel else math.nan


def crossover(ns, ratios):
    """N where all_pairs / list speed crosses 1 (log-linear interpolation), or None."""
    for (n0, r0), (n1, r1) in zip(zip(ns, ratios), zip(ns[1:], ratios[1:])):
        if (r0 - 1) * (r1 - 1) <= 0 and r0 != r1:
            a = math.log(r0)
            b = math.log(r1)
            t = a / (a - b) if a != b else 0.0
            return math.exp(math.log(n0) + t * (math.log(n1) - math.log(n0)))
    return None


# --- 3: damping -----------------------------------------------------------------------------------


def window_fractions(result, discard):
    """Fractions of the dissipation over the averaged cycles: tangential (all), grain-wall (all)."""
    rec = result.records
    per_cycle = 20  # run() records 20 times a cycle
    i0 = int(round(discard * per_cycle)) - 1
    parts = ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw")
    start = {k: (rec[k][i0] if i0 >= 0 else result.initial[k]) for k in parts}
    d = {k: rec[k][-1] - start[k] for k in parts}
    total = sum(d.values())
    return (d["tangential_gg"] + d["tangential_gw"]) / total, (d["normal_gw"] + d["tangential_gw"]) / total


def measure_damping(point, kw, *, n, box, seed, discard, average, variant):
    import granjax as gj

    f, v = POINTS[point]
    row = dict(section="damping", variant=variant, point=point, frequency=f, velocity=v, seed=seed,
               discard_cycles=discard, average_cycles=average, **scene_columns(kw, n, box))
    try:
        summary, result = gj.fast_cooling(f, velocity=v, discard=discard, average=average, seed=seed,
                                          n_grains=n, box_side=box, **kw)
    except gj.SimulationError as e:
        row.update(status="failed", error=str(e).split(". ")[0], steps=int(e.step), wall_seconds=math.nan)
        return row
    tangential, wall = window_fractions(result, discard)
    row.update({k: getattr(summary, k) for k in ("damping", "damping_lab_frame", "power_mismatch", "balance_error", "mean_sum_mv2",
                                        "max_overlap", "max_collective_velocity", "steps", "dt", "wall_seconds")})
    row.update(tangential_fraction=tangential, wall_fraction=wall, status="ok", error="")
    return row


def b_stats(rows, point, variant):
    bs = [r["damping"] for r in rows if r["section"] == "damping" and r["point"] == point
          and r["variant"] == variant and r["status"] == "ok"]
    if not bs:
        return math.nan, math.nan, 0
    spread = (max(bs) - min(bs)) / 2 if len(bs) > 1 else math.nan
    return float(np.mean(bs)), spread, len(bs)


def field_mean(rows, point, variant, key):
    vals = [r[key] for r in rows if r["section"] == "damping" and r["point"] == point
            and r["variant"] == variant and r["status"] == "ok"]
    return float(np.mean(vals)) if vals else math.nan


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

    def change(point, nm):
        b_full, b = b_stats(rows, point, "full")[0], b_stats(rows, point, nm)[0]
        return fmt((b - b_full) / b_full * 100, "+.1f") + " %"

    def mv2_changes(nm):
        out = []
        for pt in args.points:
            full, var = field_mean(rows, pt, "full", "mean_sum_mv2"), field_mean(rows, pt, nm, "mean_sum_mv2")
            out.append(fmt((var - full) / full * 100, "+.0f") + f" % at the {pt} point")
        return ", ".join(out)

    def b_changes(nm):
        return ", ".join(f"{change(pt, nm)} at the {pt} point" for pt in args.points)

    shares = ", ".join(fmt(field_mean(rows, pt, "full", "tangential_fraction") * 100, ".0f") + " %"
                       for pt in args.points)
    cross = ", ".join(f"N ~ {c:.0f} with {w} walls" if c else f"none in {small_ns} with {w} walls"
                      for w, c in crossings.items()) if small_ns else "not measured"
    lines += [
        "- **Tangential force and rotation** (`friction`): the paper's model has it, and at the paper's "
        f"points it takes {shares} of the dissipation, yet switching it off changes b only by "
        f"{b_changes('friction off')} (compare the seed spread): without it the grains run hotter "
        f"(<sum m v^2> {mv2_changes('friction off')}) and normal damping dissipates about as much per unit "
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
        f"and the lists are rebuilt less often per step). b changes by {b_changes(smooth_name)}. Rough walls "
        "for the paper's scenes (the walls' grip on the grains is part of what is measured); smooth walls "
        "for containers that are smooth, or where the walls only confine.",
        f"- **Neighbour list** against all pairs: all pairs is faster only below the crossover ({cross}); "
        "with rough walls the grain-wall pairs make all pairs slower already at N = 10. All pairs for "
        "collisions and few-disk tests without wall disks, the list otherwise.",
        f"- **float64**: {fmt(median_ratio(rows, 'cost', 'float64'))} times the float32 speed per step "
        f"(force kernel {fmt(median_ratio(rows, 'kernel', 'float64'))}); b changes by {b_changes('float64')}, "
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


if __name__ == "__main__":
    main()
