"""speed_accuracy.py's measurements: the cost (seconds per step, per integrator x dtype x k), (a)
the binary collision against the scipy reference, and (b), (c), (d): the paper scene in
batches of seeds (granjax.run_scenes)."""
from __future__ import annotations

import math
import time

import numpy as np

INTEGRATORS = ("verlet", "gear", "euler")
DTYPES = ("float32", "float64")
MAIN = "conv"  # the point of the cost and of (c): cfg["points"]["conv"] = [f (Hz), A omega (cm/s)]
REFERENCE = ("gear", "float64")  # (d)'s reference, at the smallest k of (d)

# (a): the lightest pair of the paper scene at its planned impact speed
COLLISION_RADIUS = 0.6
COLLISION_X = 95.0
DEFAULT_K = 50.0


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


def collide(name, dtype, r, c, speed, t_c, dt, approach, n_steps):
    """Head-on collisions of two disks of radius ``r`` near ``c`` at ``speed``, one per entry of
    ``dt``, ``approach`` (the gap closed before the first touch) and ``n_steps``, in one vmapped
    run of scheme ``name`` in ``dtype``: the positions and velocities at the end (float64) and
    the dt the scheme really used."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    import granjax as gj
    from granjax import neighbors as nb
    from granjax import simulate as sim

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
    return xs, vs, dts


def collision_errors(cfg, box):
    """RMS over phases of e - e_ref and t / t_ref - 1 per integrator x dtype x k."""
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
            xs, vs, dts = collide(name, dtype, r, c, speed, t_c, dt, approach, n_steps)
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


def energy_drift(res):
    """(b)'s summary of a run: the largest relative excursion of the total energy, and whether
    the disks collided."""
    e, e0 = res.records["total_lab"], res.initial["total_lab"]
    return {"energy_drift": float(np.max(np.abs(e - e0)) / abs(e0)),
            "collided": float(np.max(res.records["elastic"]) > 0)}


def shaken(cfg, in_d):
    """The summary of a shaken run: (c)'s balance residual after 2 cycles, and with ``in_d``
    (d)'s damping over discard + average cycles."""
    from granjax.observables import balance_error
    from granjax.protocols import point_summary

    def summary(res):
        i2 = 2 * 20 - 1  # 20 records a cycle: the row after 2 cycles
        out = {"balance_2_cycles": balance_error(res.initial, {k: float(v[i2]) for k, v in res.records.items()}),
               "max_overlap": float(np.max(res.records["max_overlap"]))}
        if in_d:
            ps = point_summary(res, discard=cfg["discard"], average=cfg["average"], field_cells=0)
            out.update(damping=ps.damping, power_mismatch=ps.power_mismatch)
        return out
    return summary


def paper_runs(cfg, scene_kw, parts, runs, save):
    """Batches of seeds per integrator x dtype x k (x point). (b): the conservative scene,
    ``b_cycles`` cycles; (d) grid and reference: discard + average cycles at both points;
    (c): the first 2 cycles at the convective point of those, or a 2-cycle run where (d) has none.
    Each batch is added to ``runs`` and ``save()`` called; a batch already in ``runs`` is
    skipped (--resume)."""
    import granjax as gj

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
                    batch(f"{'d' if in_d else 'c'}/{tag}/{pt}", scenes, n_cycles if in_d else 2, shaken(cfg, in_d))
    return runs


