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
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(ROOT)
from experiments import results_path  # noqa: E402

DEFAULT_OUT_DIR = results_path()
QUICK_OUT_DIR = os.path.join(tempfile.gettempdir(), "granjax-speed-accuracy-quick")
INTEGRATORS = ("verlet", "gear", "euler")
DTYPES = ("float32", "float64")
PARTS = ("cost", "a", "b", "c", "d")
MAIN = "conv"  # the point of the cost and of (c): cfg["points"]["conv"] = [f (Hz), A omega (cm/s)]
REFERENCE = ("gear", "float64")  # (d)'s reference, at the smallest k of (d)

FULL = dict(ks=[10, 20, 50, 150, 400], d_ks=[10, 20, 50], ref_k=150, points={"conv": [20.0, 600.0], "gas": [40.0, 1000.0]}, seeds=6,
            c_seeds=2, discard=3, average=5, grains=500, box=100.0, neighbors="list", bench_steps=2000,
            bench_repeats=5, phases=8, b_cycles=1, frequency=20.0, bench_gas=True, bench_scale_steps=True)
QUICK = dict(ks=[25, 35, 50], d_ks=[25, 35], ref_k=50, points={"conv": [80.0, 600.0], "gas": [160.0, 1000.0]}, seeds=2, c_seeds=2,
             discard=1, average=1, grains=20, box=20.0, neighbors="all_pairs", bench_steps=100,
             bench_repeats=3, phases=8, b_cycles=2, frequency=80.0, bench_gas=False, bench_scale_steps=False)

# (a): the lightest pair of the paper scene at its planned impact speed
COLLISION_RADIUS = 0.6
COLLISION_X = 95.0
DEFAULT_K = 50.0

CSV_COLUMNS = (
    "integrator", "dtype", "steps_per_contact", "dt", "dt_gas", "seconds_per_step", "seconds_per_step_gas",
    "cost", "cost_model", "cost_gas",
    "restitution_error", "contact_time_error", "energy_drift", "balance_residual", "balance_residual_sd",
    "c_seeds_ok",
    "damping_conv", "damping_conv_sd", "damping_error_conv", "damping_error_conv_se", "d_seeds_ok_conv",
    "damping_gas", "damping_gas_sd", "damping_error_gas", "damping_error_gas_se", "d_seeds_ok_gas",
    "d_reference", "failures",
)
MEASURES = (  # (column, panel title, error-bar column)
    ("restitution_error", "(a) collision: |e - e_ref| (RMS over phases)", None),
    ("contact_time_error", "(a) collision: |t_c / t_ref - 1|", None),
    ("energy_drift", "(b) conservative paper scene, 1 period: max |E - E0| / E0", None),
    ("balance_residual", "(c) paper scene, 2 cycles: balance residual", None),
    ("damping_error_conv", "(d) b, convective point ({conv}): |b / b_ref - 1|", "damping_error_conv_se"),
    ("damping_error_gas", "(d) b, gas point ({gas}): |b / b_ref - 1|", "damping_error_gas_se"),
)


def log(msg):
    print(msg, flush=True)


def planned_impact(velocity, box):
    return 2.0 * velocity + math.sqrt(2.0 * 981.0 * box)


# --- cost ----------------------------------------------------------------------------------


def measure_cost(cfg, scene_kw):
    """granjax.bench.benchmark's seconds_per_step per integrator x dtype x k (x point).

    The simple cost model measures it once, at k = 50, and divides by dt (a step costs the same at
    any dt). It does not hold here (neighbour maintenance is paid per distance moved, so per
    simulated time, not per step): so every k is measured, over the same stretch of simulated
    time as at k = 50 (benchmark's ``steps`` scaled by k / 50: its untimed first call and each
    of its timed repeats then cover the same part of the run from the fluidized start). The
    model's cost is kept beside the measured one. At the gas point the (d) grid only. (--quick,
    all pairs, no neighbour list: the same steps at every k, one compilation per scheme; the gas
    point not measured, the convective point's seconds per step used.)"""
    from granjax.bench import benchmark

    out = {"per_step": {}}
    for name in INTEGRATORS:
        for dtype in DTYPES:
            t0 = time.perf_counter()
            for pt in cfg["points"] if cfg["bench_gas"] else [MAIN]:
                f, v = cfg["points"][pt]
                ks = cfg["ks"] if pt == MAIN else cfg["d_ks"]
                for k in sorted(ks, key=lambda k: k != DEFAULT_K):  # k = 50 first
                    steps = max(int(round(cfg["bench_steps"] * k / DEFAULT_K)), 20) if cfg["bench_scale_steps"] \
                        else cfg["bench_steps"]
                    try:
                        r = benchmark(dtype, steps=steps, repeats=cfg["bench_repeats"], integrator=name,
                                      steps_per_contact=float(k), frequency=f, velocity=v, **scene_kw)
                    except RuntimeError as err:  # the scheme fails at this dt: no cost to chart
                        out.setdefault("failures", {})[f"{name}/{dtype}/{k}/{pt}"] = str(err)
                        log(f"cost {name} {dtype} k={k} at the {pt} point: {err}")
                        out["per_step"][f"{name}/{dtype}/{k}/{pt}"] = math.nan
                        continue
                    out["per_step"][f"{name}/{dtype}/{k}/{pt}"] = r["seconds_per_step"]
            ps = {k: out["per_step"][f"{name}/{dtype}/{k}/{MAIN}"] for k in cfg["ks"]}
            log(f"cost {name:6s} {dtype}: us/step at the convective point " + ", ".join(f"k={k}: {t * 1e6:.0f}" for k, t in ps.items())
                + f"; at k = 50 {cfg['grains'] * 1 / ps[DEFAULT_K]:.3g} particle-steps/s"
                + f" ({time.perf_counter() - t0:.1f} s)")
    return out


# --- (a) binary collision -------------------------------------------------------------------


def collision_errors(cfg, box):
    """RMS over phases of e - e_ref and t / t_ref - 1 per integrator x dtype x k."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    import granjax as gj
    from granjax import neighbors as nb
    from granjax import simulate as sim
    from granjax.scene import PAPER_DENSITY, PAPER_MODULUS
    from granjax.build import hertz_contact_time

    from tests.reference import collision as reference_collision  # the tests' closed-form reference

    r = COLLISION_RADIUS
    speed = planned_impact(cfg["points"][MAIN][1], box)
    m = PAPER_DENSITY * math.pi * r * r
    m_eff, r_eff = m / 2, r / 2
    t_c = hertz_contact_time(m_eff, r_eff, speed, PAPER_MODULUS)
    ref = reference_collision(r, r, speed, friction=False)
    ks = np.asarray(cfg["ks"], float)
    phases = np.arange(cfg["phases"]) / cfg["phases"]
    kk, pp = (a.ravel() for a in np.meshgrid(ks, phases, indexing="ij"))
    dt = t_c / kk
    approach = (pp + 0.5) * dt  # first touch (pp + 0.5) steps after the start
    n_steps = np.ceil(pp + 0.5 + 3.0 * kk).astype(np.int32)  # 3 contact times
    out = {"speed": speed, "t_c": t_c, "reference": {"restitution": ref["restitution"],
                                                     "contact_time": ref["contact_time"]}, "rows": {}}
    c = np.array([COLLISION_X, 50.0])
    for name in INTEGRATORS:
        for dtype in DTYPES:
            t0 = time.perf_counter()
            scene = gj.make_scene([c - [1.5 * r, 0.0], c + [1.5 * r, 0.0]], [r, r], np.zeros((2, 2)),
                                  box_side=100.0, walls=False, gravity=False, friction=False,
                                  neighbors="all_pairs", dtype=dtype, integrator=name, dt=t_c / 1000)
            nbrs = jax.tree_util.tree_map(lambda x: x[0], nb.allocate(
                scene.config, jax.tree_util.tree_map(lambda x: x[None], scene.params),
                jnp.asarray(scene.position, dtype)[None]))
            state0 = jax.jit(sim.initial_state, static_argnums=0)(
                scene.config, scene.params, jnp.asarray(scene.position, dtype), jnp.zeros((2, 2), dtype),
                jnp.zeros(2, dtype), nbrs)
            f = np.dtype(dtype)
            g0 = np.array([speed, 0.0])
            half = 0.5 * (np.array([2 * r, 0.0])[None] + g0[None] * approach[:, None])  # (x2 - x1) / 2
            pos = np.stack([c - half, c + half], axis=1)
            vel = np.broadcast_to(np.stack([0.5 * g0, -0.5 * g0]), pos.shape)

            def one(dt_i, pos_i, vel_i, n_i):
                p = scene.params.replace(dt=dt_i)
                s = state0.replace(position=pos_i, velocity=vel_i)
                s = lax.fori_loop(0, n_i, lambda i, s: sim.step(scene.config, p, s), s)
                return s.position, s.velocity

            xs, vs = jax.jit(jax.vmap(one))(jnp.asarray(dt, f), jnp.asarray(pos, f), jnp.asarray(vel, f),
                                            jnp.asarray(n_steps))
            xs, vs = np.asarray(xs, np.float64), np.asarray(vs, np.float64)
            dts = np.asarray(jnp.asarray(dt, f), np.float64)  # the dt the scheme really used
            d = xs[:, 0] - xs[:, 1]  # from disk 2 to disk 1
            g = vs[:, 0] - vs[:, 1]
            dg, gg, dd = np.sum(d * g, -1), np.sum(g * g, -1), np.sum(d * d, -1)
            tau = (dg - np.sqrt(dg * dg - gg * (dd - (2 * r) ** 2))) / gg  # free flight back to |d| = 2R
            n_out = (d - g * tau[:, None]) / (2 * r)
            e = np.sum(g * n_out, -1) / speed
            t_contact = n_steps * dts - tau - (pp + 0.5) * dts
            e_err = (e - ref["restitution"]).reshape(len(ks), -1)
            t_err = (t_contact / ref["contact_time"] - 1.0).reshape(len(ks), -1)
            for i, k in enumerate(cfg["ks"]):
                out["rows"][f"{name}/{dtype}/{k}"] = dict(
                    restitution_error=float(np.sqrt(np.mean(e_err[i] ** 2))),
                    contact_time_error=float(np.sqrt(np.mean(t_err[i] ** 2))),
                    restitution_bias=float(np.mean(e_err[i])), contact_time_bias=float(np.mean(t_err[i])))
            log(f"(a) {name:6s} {dtype}: |e - e_ref| " + ", ".join(
                f"k={k}: {out['rows'][f'{name}/{dtype}/{k}']['restitution_error']:.1e}" for k in cfg["ks"])
                + f"; |t/t_ref - 1| " + ", ".join(
                f"{out['rows'][f'{name}/{dtype}/{k}']['contact_time_error']:.1e}" for k in cfg["ks"])
                + f" ({time.perf_counter() - t0:.1f} s)")
    return out


# --- (b), (c) and (d): the paper scene in batches of seeds ----------------------------------


def conservative_scene(cfg, seed, k, name, dtype, scene_kw):
    """(b)'s scene: the paper scene's disks and fluidized start with every part that exchanges
    energy switched off by its parameter (gamma_n = gamma_s = 0, g = 0, A = 0), so that it
    runs the same compiled program (the same Config) as the shaken scenes of (c) and (d)."""
    import granjax as gj

    return gj.paper_scene(frequency=cfg["frequency"], velocity=0.0, seed=seed, steps_per_contact=float(k),
                          integrator=name, dtype=dtype, gamma_n=0.0, gamma_s=0.0, g=0.0, **scene_kw)


def paper_runs(cfg, scene_kw, parts, runs, save):
    """Batches of seeds per integrator x dtype x k (x point). (b): the conservative scene,
    ``b_cycles`` cycles; (d) grid and reference: discard + average cycles at both points;
    (c): the first 2 cycles at the convective point of those, or a 2-cycle run where (d) has none.
    Each batch is added to ``runs`` and ``save()`` called; a batch already in ``runs`` is
    skipped (--resume)."""
    import granjax as gj
    from granjax.observables import balance_error
    from granjax.protocols import point_summary

    n_cycles = cfg["discard"] + cfg["average"]
    if n_cycles < 2:
        raise SystemExit("speed_accuracy: discard + average must be at least 2 cycles")

    def batch(key, scenes, cycles, summary):
        if key in runs:
            return
        t0 = time.perf_counter()
        br = gj.run_scenes(scenes, cycles=cycles)
        wall = time.perf_counter() - t0
        rec = dict(seeds=[s.seed for s in scenes], cycles=cycles, wall_seconds=wall, loop_seconds=br.wall_seconds,
                   steps_per_cycle=[s.steps_per_cycle for s in scenes], dt=[float(s.params.dt) for s in scenes],
                   reallocations=br.reallocations, failures=[], values={})
        for s, (res, fail) in enumerate(zip(br.results, br.failures)):
            rec["failures"].append(None if fail is None else f"seed {scenes[s].seed}: step {fail.step} ({fail.message})")
            for name, value in (summary(res) if res is not None else {}).items():
                rec["values"].setdefault(name, [math.nan] * len(scenes))[s] = value
        runs[key] = rec
        save()
        failed = [f for f in rec["failures"] if f]
        shown = ", ".join(f"{n} {np.nanmean(v):.4g}" for n, v in rec["values"].items() if np.any(np.isfinite(v)))
        log(f"{key}: {len(scenes)} seeds x {cycles} cycles, {wall:.1f} s ({br.reallocations} reallocations); "
            f"{shown}" + (f"; {len(failed)} failed: {failed}" if failed else ""))

    def energy_drift(res):
        e, e0 = res.records["total_lab"], res.initial["total_lab"]
        return {"energy_drift": float(np.max(np.abs(e - e0)) / abs(e0)),
                "collided": float(np.max(res.records["elastic"]) > 0)}

    def shaken(in_d):
        def summary(res):
            i2 = 2 * 20 - 1  # 20 records a cycle: the row after 2 cycles
            out = {"balance_2_cycles": balance_error(res.initial, {k: float(v[i2]) for k, v in res.records.items()}),
                   "max_overlap": float(np.max(res.records["max_overlap"]))}
            if in_d:
                ps = point_summary(res, discard=cfg["discard"], average=cfg["average"], field_cells=0)
                out.update(damping=ps.damping, power_mismatch=ps.power_mismatch)
            return out
        return summary

    for name in INTEGRATORS:
        for dtype in DTYPES:
            for k in cfg["ks"]:
                tag = f"{name}/{dtype}/{k}"
                if "b" in parts:
                    batch(f"b/{tag}", [conservative_scene(cfg, s, k, name, dtype, scene_kw)
                                       for s in range(cfg["c_seeds"])], cfg["b_cycles"], energy_drift)
                is_ref = (name, dtype) == REFERENCE and k == cfg["ref_k"]
                in_d = "d" in parts and (k in cfg["d_ks"] or is_ref)
                for pt, (f, v) in cfg["points"].items():
                    if not in_d and (pt != MAIN or "c" not in parts):
                        continue
                    seeds = range(cfg["seeds"] if in_d else cfg["c_seeds"])
                    scenes = [gj.paper_scene(frequency=f, velocity=v, seed=s,
                                             steps_per_contact=float(k), integrator=name, dtype=dtype, **scene_kw)
                              for s in seeds]
                    batch(f"{'d' if in_d else 'c'}/{tag}/{pt}", scenes, n_cycles if in_d else 2, shaken(in_d))
    return runs


# --- the table ------------------------------------------------------------------------------


def seed_mean(x):
    """Mean over the seeds that ran (NaN marks a stopped seed); NaN when none did."""
    x = np.asarray(x, float)
    return float(np.nanmean(x)) if np.any(np.isfinite(x)) else math.nan


def seed_sd(x):
    """Sample standard deviation over the seeds that ran; NaN below two."""
    x = np.asarray(x, float)
    return float(np.nanstd(x, ddof=1)) if np.sum(np.isfinite(x)) > 1 else math.nan


def build_rows(cfg, results, scene_kw):
    import granjax as gj

    dts = {}
    for pt, (f, v) in cfg["points"].items():
        for k in cfg["ks"]:
            dts[k, pt] = float(gj.paper_scene(frequency=f, velocity=v, seed=0, steps_per_contact=float(k),
                                              **scene_kw).params.dt)
    runs = results.get("paper", {"runs": {}})["runs"]
    rows = []
    for name in INTEGRATORS:
        for dtype in DTYPES:
            for k in cfg["ks"]:
                key = f"{name}/{dtype}/{k}"
                per_step = results.get("cost", {}).get("per_step", {})
                sps = per_step.get(f"{key}/{MAIN}", math.nan)
                sps_50 = per_step.get(f"{name}/{dtype}/{DEFAULT_K:g}/{MAIN}", math.nan)
                sps_gas = per_step.get(f"{key}/gas", sps)
                row = dict(integrator=name, dtype=dtype, steps_per_contact=k, dt=dts[k, MAIN],
                           dt_gas=dts[k, "gas"], seconds_per_step=sps,
                           seconds_per_step_gas=sps_gas, cost=sps / dts[k, MAIN],
                           cost_model=sps_50 / dts[k, MAIN], cost_gas=sps_gas / dts[k, "gas"])
                a = results.get("a", {}).get("rows", {}).get(key, {})
                row["restitution_error"] = a.get("restitution_error", math.nan)
                row["contact_time_error"] = a.get("contact_time_error", math.nan)
                failures = [f"cost/{ck}: {msg}" for ck, msg in results.get("cost", {}).get("failures", {}).items()
                            if ck.startswith(key + "/")]
                for rk, run in runs.items():
                    if rk.split("/", 1)[1].startswith(key + "/") or rk.split("/", 1)[1] == key:
                        failures += [f"{rk}: {f}" for f in run["failures"] if f]
                drift = np.asarray(runs.get(f"b/{key}", {}).get("values", {}).get("energy_drift", []), float)
                row["energy_drift"] = seed_mean(drift)
                main = runs.get(f"d/{key}/{MAIN}") or runs.get(f"c/{key}/{MAIN}")
                bal = np.asarray((main or {}).get("values", {}).get("balance_2_cycles", [])[: cfg["c_seeds"]], float)
                row["balance_residual"], row["balance_residual_sd"] = seed_mean(bal), seed_sd(bal)
                row["c_seeds_ok"] = int(np.sum(np.isfinite(bal)))
                row["d_reference"] = int((name, dtype) == REFERENCE and k == cfg["ref_k"])
                for tag in cfg["points"]:
                    cols = {f"damping_{tag}": math.nan, f"damping_{tag}_sd": math.nan,
                            f"damping_error_{tag}": math.nan, f"damping_error_{tag}_se": math.nan,
                            f"d_seeds_ok_{tag}": 0}
                    run = runs.get(f"d/{key}/{tag}")
                    ref = runs.get(f"d/{REFERENCE[0]}/{REFERENCE[1]}/{cfg['ref_k']}/{tag}")
                    if run is not None and ref is not None:
                        b = np.asarray(run["values"].get("damping", [math.nan] * len(run["seeds"])), float)
                        b_ref = np.asarray(ref["values"].get("damping", [math.nan] * len(ref["seeds"])), float)
                        ok = np.isfinite(b) & np.isfinite(b_ref)
                        cols[f"damping_{tag}"], cols[f"damping_{tag}_sd"] = seed_mean(b), seed_sd(b)
                        cols[f"d_seeds_ok_{tag}"] = int(ok.sum())
                        if ok.any():
                            diff = b[ok] - b_ref[ok]
                            scale = float(np.mean(b_ref[ok]))
                            cols[f"damping_error_{tag}"] = float(np.mean(diff) / scale)
                            cols[f"damping_error_{tag}_se"] = (float(np.std(diff, ddof=1) / math.sqrt(ok.sum()) / scale)
                                                               if ok.sum() > 1 else math.nan)
                    row.update(cols)
                row["failures"] = "; ".join(failures)
                rows.append(row)
    return rows


def write_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def markdown_table(rows, points):
    def f(x, fmt=".1e"):
        return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)

    head = ["integrator", "dtype", "k", "dt (s)", "cost (s/s)", "(a) e", "(a) t_c", "(b) drift", "(c) balance"]
    head += [f"(d) b {pt} ({f:g} Hz, {v:g} cm/s)" for pt, (f, v) in points.items()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["integrator"], r["dtype"], str(r["steps_per_contact"]), f(r["dt"], ".3g"), f(r["cost"], ".3g"),
                 f(r["restitution_error"]), f(r["contact_time_error"]), f(r["energy_drift"]),
                 f(r["balance_residual"])]
        for tag in points:
            if r["d_reference"]:
                cells.append(f"reference: b = {f(r[f'damping_{tag}'], '.4f')}")
            elif math.isfinite(r.get(f"damping_error_{tag}", math.nan)):
                cells.append(f"{r[f'damping_error_{tag}']:+.2%} +- {f(r[f'damping_error_{tag}_se'] * 100, '.2f')}%")
            else:
                cells.append("")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- the chart ------------------------------------------------------------------------------


def pareto(points):
    """Indices of the points no other point beats in both cost and error (lower is better)."""
    keep = []
    for i, (c, e) in enumerate(points):
        if not (math.isfinite(c) and math.isfinite(e)):
            continue
        if not any(c2 <= c and e2 <= e and (c2 < c or e2 < e) for j, (c2, e2) in enumerate(points)
                   if j != i and math.isfinite(c2) and math.isfinite(e2)):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def plot(rows, path, title, points):
    from matplotlib.ticker import FuncFormatter

    from granjax.plot import add_legend as _legend, new_figure as _figure, save_figure as _save

    colours = {"verlet": "C0", "gear": "C1", "euler": "C2"}
    fig = _figure(15.0, 9.0)
    axes = fig.subplots(2, 3)
    for ax, (col, label, se_col) in zip(axes.ravel(), MEASURES):
        cost_col = "cost_gas" if col.endswith("_gas") else "cost"
        everything = []
        for name in INTEGRATORS:
            for dtype in DTYPES:
                sub = [r for r in rows if r["integrator"] == name and r["dtype"] == dtype]
                c = np.array([r[cost_col] for r in sub], float)
                e = np.abs(np.array([r[col] for r in sub], float))
                ks = [r["steps_per_contact"] for r in sub]
                ref = np.array([bool(r["d_reference"]) for r in sub]) if col.startswith("damping") else \
                    np.zeros(len(sub), bool)
                ok = np.isfinite(c) & np.isfinite(e) & ~ref & (e > 0)
                if not ok.any():
                    continue
                style = dict(color=colours[name], marker="o" if dtype == "float64" else "s",
                             mfc=colours[name] if dtype == "float64" else "white", ms=6, ls="none")
                if se_col:
                    se = np.array([r[se_col] for r in sub], float)
                    se = np.where(np.isfinite(se), se, 0.0)
                    lower = np.minimum(se, 0.95 * e)
                    ax.errorbar(c[ok], e[ok], yerr=[lower[ok], se[ok]], capsize=2, elinewidth=0.8, **style)
                else:
                    ax.plot(c[ok], e[ok], **style)
                front = pareto([(c[i], e[i]) if ok[i] else (math.nan, math.nan) for i in range(len(sub))])
                ax.plot(c[front], e[front], color=colours[name], ls="-" if dtype == "float64" else "--", lw=1.2,
                        label=f"{name} {dtype}")
                if name == "verlet" and dtype == "float64":
                    for i in np.flatnonzero(ok):
                        ax.annotate(f"{ks[i]}", (c[i], e[i]), textcoords="offset points", xytext=(4, 4),
                                    fontsize=7, color="0.3")
                everything += [(c[i], e[i]) for i in np.flatnonzero(ok)]
        front = pareto(everything)
        if front:
            ax.plot([everything[i][0] for i in front], [everything[i][1] for i in front], color="0.6", lw=5,
                    alpha=0.35, zorder=0, label="front of all")
        if se_col:
            se_all = np.array([r[se_col] for r in rows], float)
            if np.any(np.isfinite(se_all) & (se_all > 0)):
                ax.axhline(2 * np.nanmedian(se_all[se_all > 0]), color="0.4", ls=":", lw=1,
                           label="2 x median std. error")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
        ax.xaxis.set_minor_formatter(FuncFormatter(  # label 2, 3, 5 x 10^n only
            lambda x, _: f"{x:g}" if round(x / 10 ** math.floor(math.log10(x))) in (2, 3, 5) else ""))
        ax.set_title(label.format(**{pt: f"{f:g} Hz, {v:g} cm/s" for pt, (f, v) in points.items()}), fontsize=9)
        ax.set_xlabel("cost: wall s per simulated s (paper scene, " + ("gas point)" if cost_col == "cost_gas"
                                                                        else "convective point)"), fontsize=8)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(labelsize=7)
    _legend(axes[0, 0], fontsize=7, loc="best")
    _legend(axes[1, 1], fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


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


def main(argv=None):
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
    import jax

    cache = args.compile_cache or tempfile.mkdtemp(prefix="granjax-jax-cache-")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import jax

    jax.config.update("jax_enable_x64", True)  # the script's own setting: float64 scenes and ledgers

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
