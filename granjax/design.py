"""Damper design by gradient: maximise the damping b (or b per gram of grains) at an operating
point over geometry and material parameters within bounds.

Each iteration estimates b and d b / d theta by :func:`granjax.sensitivity.estimate` (central
differences, common random numbers) at the current design, from the same spun-up beds every
iteration (the seeds' start states mapped onto the design: common random numbers across
iterations too), and takes one optax Adam step (decreasing learning rate) on the parameters
scaled to [0, 1] within their bounds, projected back into them. The path (parameters, b, its
standard error, the gradient and its standard error, the optimiser's state) is written after
every iteration to an HDF5 store (:func:`granjax.io.write_design`, atomic): a run that stops
resumes from the last iteration written. :func:`confirm` then compares the optimum with the baseline by
forward runs on fresh seeds (paired: both designs from each fresh seed's bed).
"""
from __future__ import annotations

import json
import math
import os
import time as _time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .build import paper_scene, with_parameter
from .engine import run_scenes
from .files import StoreLock
from .io import annotate_design, read_design, write_design
from .observables import damping
from .errors import Field
from .scene import SceneError
from .sensitivity import DEFAULT_DISCARD, check_names, estimate, parameter_value, spun_up, steps_for

# What a design maximises: the damping b itself (eq. 4, 1/s), or b per gram of grains (a
# lighter fill that damps as much wins; differs from b only where a parameter changes the
# grains' mass: radius_scale).
OBJECTIVES = ("damping", "damping_per_mass")


def at_design(starts, values: dict) -> list:
    """The starts (spun-up beds) with the design parameters set to ``values``."""
    out = []
    for s in starts:
        for name, v in values.items():
            s = with_parameter(s, name, v)
        out.append(s)
    return out


def grain_mass(scene) -> float:
    """The grains' total mass in g."""
    return float(np.sum(np.asarray(scene.params.mass, np.float64)))


def _stored_problem(d) -> dict:
    """The problem a design store was written for (its ``problem`` attribute)."""
    text = d["attrs"].get("problem")
    return json.loads(text) if text else {}


def _resume(path, problem: dict):
    """(rows, optimiser leaves) from an existing store of the same problem, else ([], None).
    A store of another problem is refused naming every field that differs."""
    if path is None or not os.path.exists(path):
        return [], None
    d = read_design(path)
    stored = _stored_problem(d)
    if not stored:
        raise SceneError(f"{path} holds another design (its problem was not stored with it): give a new store")
    differ = [k for k in sorted(set(stored) | set(problem)) if stored.get(k) != problem.get(k)]
    if differ:
        what = [piece for k in differ for piece in ("; ", Field(k), f" {_show(stored.get(k))} there, "
                                                                    f"{_show(problem.get(k))} here")][1:]
        raise SceneError(f"{path} holds another design (", *what, "): resume with the same options, or give a "
                         "new store", field=tuple(differ))
    return d["rows"], d["optimiser"]


def _show(value) -> str:
    if isinstance(value, list):
        return ",".join(_show(v) for v in value)
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def problem_of(names, lower, upper, *, learning_rate, decay, meta) -> dict:
    """Everything that defines a design's path, as plain JSON values: what a resumed store must
    match (``meta`` holds the operating point, seeds, cycles, objective and scene options)."""
    import json

    problem = {"params": list(names), "lower": [float(x) for x in lower], "upper": [float(x) for x in upper],
               "learning_rate": float(learning_rate), "decay": float(decay), **meta}
    return json.loads(json.dumps(problem))  # tuples as lists, as the store gives them back


def optimise(estimator: Callable, names, lower, upper, start, *, iterations: int = 5, learning_rate: float = 0.15,
             decay: float = 0.7, store: Optional[str] = None, meta: Optional[dict] = None) -> list:
    """Projected Adam ascent of an objective. ``estimator(values) -> dict`` with ``objective``,
    ``objective_stderr``, ``gradient``, ``gradient_stderr`` (lists by parameter, in theta's
    units) and optionally ``damping``, ``damping_stderr`` (else the objective's). Parameters are
    scaled u = (theta - lo) / (hi - lo); the learning rate decays by ``decay`` every
    iteration. Returns the path (one row per iteration, :data:`granjax.io.DESIGN_PATH_KEYS`);
    with ``store``, written after each iteration and resumed from."""
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if not np.all(hi > lo):
        raise SceneError("every upper bound must exceed its lower bound")
    u0 = (np.asarray(start, np.float64) - lo) / (hi - lo)
    if not np.all((u0 >= 0) & (u0 <= 1)):
        raise SceneError("the start lies outside the bounds")
    meta = dict(meta or {})
    meta.setdefault("objective", "damping")
    problem = problem_of(names, lo, hi, learning_rate=learning_rate, decay=decay, meta=meta)
    opt = optax.adam(optax.exponential_decay(learning_rate, 1, decay))
    rows, leaves = _resume(store, problem)
    u = jnp.asarray(u0)
    state = opt.init(u)
    if rows:  # resume: the optimiser's state and the next iterate as written
        state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), [jnp.asarray(x) for x in leaves])
        u = jnp.asarray(rows[-1]["u_next"])
    for _ in range(len(rows), iterations):
        theta = lo + np.asarray(u) * (hi - lo)
        e = estimator(dict(zip(names, theta.tolist())))
        g_u = -np.asarray(e["gradient"], np.float64) * (hi - lo)  # ascent: minimise -objective
        updates, state = opt.update(jnp.asarray(g_u), state, u)
        u_next = jnp.clip(optax.apply_updates(u, updates), 0.0, 1.0)
        rows.append({"u": np.asarray(u), "theta": theta, "objective": e["objective"],
                     "objective_stderr": e["objective_stderr"], "damping": e.get("damping", e["objective"]),
                     "damping_stderr": e.get("damping_stderr", e["objective_stderr"]),
                     "gradient": np.asarray(e["gradient"]), "gradient_stderr": np.asarray(e["gradient_stderr"]),
                     "u_next": np.asarray(u_next)})
        if store is not None:
            write_design(store, names=names, lower=lo, upper=hi, rows=rows,
                         optimiser=jax.tree_util.tree_leaves(state), overwrite=True,
                         attrs={**{k: v for k, v in meta.items() if isinstance(v, (int, float, str))},
                                "problem": json.dumps(problem)})
        u = u_next
    return rows


def objective_estimator(starts, names, objective: str = "damping", *, discard: int = DEFAULT_DISCARD,
                        average: int = 4, rel_step=None) -> Callable:
    """The estimator :func:`optimise` climbs: b and d b / d theta at a design by
    :func:`granjax.sensitivity.estimate` from ``starts`` mapped onto it (common random
    numbers), turned into ``objective``. For b / M the mass M(theta) is exact (no noise): its
    slope is a central difference over the same steps (M is quadratic in radius_scale, so the
    difference is exact), and d(b/M) = d b / M - b dM / M^2; the standard errors are the
    estimator's divided by M (M carries none)."""
    if objective not in OBJECTIVES:
        raise SceneError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")

    def estimator(values):
        at = at_design(starts, values)
        out = estimate(at, names, discard=discard, average=average, rel_step=rel_step)
        s = out["sensitivity"]
        # radius_scale is relative to the scene it changes (1 in every mapped start): d b / d s
        # of the design is the estimate over the design's s
        per = {n: 1.0 / values[n] if n == "radius_scale" else 1.0 for n in names}
        b, b_err = out["damping"], out["damping_stderr"]
        grad = [s[n]["value"] * per[n] for n in names]
        grad_err = [s[n]["stderr"] * per[n] for n in names]
        if objective == "damping":
            return {"objective": b, "objective_stderr": b_err, "damping": b, "damping_stderr": b_err,
                    "gradient": grad, "gradient_stderr": grad_err}
        steps = steps_for(at, names, rel_step)
        m = grain_mass(at[0])
        dm = []
        for n in names:
            here = parameter_value(at[0], n)
            dm.append((grain_mass(with_parameter(at[0], n, here + steps[n]))
                       - grain_mass(with_parameter(at[0], n, here - steps[n]))) / (2 * steps[n]) * per[n])
        return {"objective": b / m, "objective_stderr": b_err / m, "damping": b, "damping_stderr": b_err,
                "gradient": [g / m - b * d / m**2 for g, d in zip(grad, dm)],
                "gradient_stderr": [e / m for e in grad_err]}

    return estimator


def default_bounds(starts, names, spread: float = 0.2) -> dict:
    """(1 - spread, 1 + spread) times each parameter's baseline value."""
    return {n: ((1 - spread) * parameter_value(starts[0], n), (1 + spread) * parameter_value(starts[0], n))
            for n in names}


def design(frequency: float = 20.0, velocity: float = 300.0, params=("box_side", "wall_radius"), *,
           bounds: Optional[dict] = None, objective: str = "damping", seeds=4, spinup: int = 5,
           discard: int = DEFAULT_DISCARD, average: int = 4, iterations: int = 5, learning_rate: float = 0.15,
           decay: float = 0.7, rel_step=None, store: Optional[str] = None, confirm_seeds=4, **scene_kw) -> dict:
    """Maximise ``objective`` (b, or b per gram of grains) at (f, A omega) over ``params``
    within ``bounds`` ({name: (lo, hi)}; default the baseline +- 20 %); confirm the optimum
    against the baseline on fresh seeds. Returns the path and ``confirmation``."""
    names = check_names(params)
    if objective not in OBJECTIVES:
        raise SceneError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if bounds is not None and set(bounds) != set(names):
        raise SceneError(f"give bounds (lo, hi) for each of {', '.join(names)}")
    seeds = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise SceneError(f"need at least 2 distinct seeds, got {seeds!r}")
    t0 = _time.perf_counter()
    # everything that can be refused is refused before the spin-up
    first = paper_scene(frequency, velocity, seed=seeds[0], **scene_kw)
    baseline = {n: parameter_value(first, n) for n in names}
    bounds = default_bounds([first], names) if bounds is None else bounds
    lo = [float(bounds[n][0]) for n in names]
    hi = [float(bounds[n][1]) for n in names]
    for n, a, z in zip(names, lo, hi):
        if not (math.isfinite(a) and math.isfinite(z) and z > a):
            raise SceneError(f"bounds of {n}: the upper must exceed the lower, got ({a:g}, {z:g})")
        if not a <= baseline[n] <= z:
            raise SceneError(f"bounds of {n}: the baseline {baseline[n]:g} lies outside ({a:g}, {z:g})")
    meta = {"frequency": float(frequency), "velocity": float(velocity), "seeds": ",".join(map(str, seeds)),
            "spinup": spinup, "discard": discard, "average": average, "objective": objective,
            "rel_step": rel_step, **scene_options(first, scene_kw)}
    problem = problem_of(names, lo, hi, learning_rate=learning_rate, decay=decay, meta=meta)
    lock = StoreLock(store).acquire() if store is not None else None
    try:
        _resume(store, problem)  # a store of another problem is refused before the spin-up
        starts = spun_up(frequency, velocity, seeds, spinup, **scene_kw)
        estimator = objective_estimator(starts, names, objective, discard=discard, average=average,
                                        rel_step=rel_step)
        rows = optimise(estimator, names, lo, hi, [baseline[n] for n in names], iterations=iterations,
                        learning_rate=learning_rate, decay=decay, store=store, meta=meta)
        out = _finish(rows, problem, baseline, store, confirm_seeds, scene_kw)
    finally:
        if lock is not None:
            lock.release()
    return dict(out, seeds=seeds, wall_seconds=_time.perf_counter() - t0)


def scene_options(scene, scene_kw) -> dict:
    """The scene options of a design as stored with it: the grains, the dtype and every other
    option given (plain JSON values)."""
    options = {k: (v if isinstance(v, (int, float, str, bool)) or v is None else repr(v))
               for k, v in sorted(scene_kw.items())}
    options.update(n_grains=int(scene.n_grains), dtype=str(scene.config.dtype))
    return options


def _finish(rows, problem, baseline, store, confirm_seeds, scene_kw) -> dict:
    """The design's result: the best iterate confirmed against the baseline on fresh seeds."""
    names, lo, hi = problem["params"], problem["lower"], problem["upper"]
    frequency, velocity, objective = problem["frequency"], problem["velocity"], problem["objective"]
    spinup, discard, average = problem["spinup"], problem["discard"], problem["average"]
    best = max(rows, key=lambda r: r["objective"])
    optimum = dict(zip(names, np.asarray(best["theta"]).tolist()))
    fresh = confirm_seeds if not isinstance(confirm_seeds, int) else [10_000 + k for k in range(confirm_seeds)]
    confirmation = confirm(frequency, velocity, baseline, optimum, fresh, spinup=spinup, discard=discard,
                           average=average, objective=objective, **scene_kw)
    if store is not None:
        annotate_design(store, confirmation=confirmation)
    path = [{"theta": dict(zip(names, np.asarray(r["theta"]).tolist())), "objective": float(r["objective"]),
             "objective_stderr": float(r["objective_stderr"]), "damping": float(r["damping"]),
             "damping_stderr": float(r["damping_stderr"]),
             "gradient": dict(zip(names, np.asarray(r["gradient"]).tolist())),
             "gradient_stderr": dict(zip(names, np.asarray(r["gradient_stderr"]).tolist()))} for r in rows]
    return {"frequency": frequency, "velocity": velocity, "params": list(names), "objective": objective,
            "bounds": {n: [lo[k], hi[k]] for k, n in enumerate(names)},
            "cycles": {"spinup": spinup, "discard": discard, "average": average},
            "learning_rate": problem["learning_rate"], "decay": problem["decay"], "path": path,
            "confirmation": confirmation, "store": store}


def confirm(frequency, velocity, baseline: dict, optimum: dict, seeds, *, spinup: int = 5,
            discard: int = DEFAULT_DISCARD, average: int = 4, objective: str = "damping", **scene_kw) -> dict:
    """b of the baseline and of the optimum by independent forward runs on fresh seeds: each
    design's bed made afresh at its own parameters (the seed's fluidized start mapped onto
    it), run ``spinup + discard`` cycles and averaged over ``average``, both designs of a
    seed as one batch. Their means, standard errors, the gain optimum / baseline of the
    objective and its standard error (delta method with the paired covariance). With
    ``damping_per_mass`` the gain is that of b / M (M exact)."""
    starts = [paper_scene(frequency, velocity, seed=int(s), **scene_kw) for s in seeds]
    settle = spinup + discard
    pairs = []
    for s in starts:
        br = run_scenes(at_design([s], baseline) + at_design([s], optimum), cycles=settle + average)
        if all(f is None for f in br.failures):
            pairs.append([damping(r, discard_cycles=settle, cycles=average)["damping"] for r in br.results])
    b = np.asarray(pairs)
    if len(b) < 2:
        raise SceneError("fewer than 2 fresh seeds ran through: no confirmation")
    k = len(b)
    m0, m1 = b.mean(0)
    cov = np.cov(b.T, ddof=1) / k
    mass = [1.0, 1.0]
    if objective == "damping_per_mass":  # the gain of b / M (M exact)
        mass = [grain_mass(at_design(starts[:1], d)[0]) for d in (baseline, optimum)]
    if m0 > 0 and m1 > 0:
        gain = (m1 / mass[1]) / (m0 / mass[0])
        gain_var = gain**2 * (cov[1, 1] / m1**2 + cov[0, 0] / m0**2 - 2 * cov[0, 1] / (m0 * m1))
    else:  # no dissipation in a design over the window (grains that never touch): no ratio
        gain = gain_var = float("nan")
    return {"baseline": baseline, "optimum": optimum, "baseline_damping": float(m0),
            "baseline_stderr": float(math.sqrt(cov[0, 0])), "optimum_damping": float(m1),
            "optimum_stderr": float(math.sqrt(cov[1, 1])), "gain": float(gain),
            "gain_stderr": float(math.sqrt(max(gain_var, 0.0))) if gain == gain else gain, "objective": objective,
            "baseline_objective": float(m0 / mass[0]),
            "baseline_objective_stderr": float(math.sqrt(cov[0, 0]) / mass[0]),
            "optimum_objective": float(m1 / mass[1]),
            "optimum_objective_stderr": float(math.sqrt(cov[1, 1]) / mass[1]),
            "seeds": [int(x) for x in seeds],
            "per_seed": b.tolist()}
