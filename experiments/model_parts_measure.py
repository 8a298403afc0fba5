"""model_parts.py's measurements: the cost of each variant of the paper scene (whole steps and the
force kernel alone), the neighbour list against all pairs at small N, b by fast cooling; and
the medians and means the report reads from their rows."""
from __future__ import annotations

import math
import statistics
import time

import numpy as np

POINTS = {"convective": (20.0, 600.0), "gas": (40.0, 1000.0)}
SMALL_N_WALLS = ("rough", "smooth")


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

