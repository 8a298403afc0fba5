"""Damper design by gradient: maximise the damping b at an operating point over geometry and
material parameters within bounds.

Each iteration estimates b and d b / d theta by :func:`granjax.sensitivity.estimate` (central
differences, common random numbers) at the current design, from the same spun-up beds every
iteration (the seeds' start states mapped onto the design: common random numbers across
iterations too), and takes one optax Adam step (decreasing learning rate) on the parameters
scaled to [0, 1] within their bounds, projected back into them. The path (parameters, b, its
standard error, the gradient and its standard error, the optimiser's state) is written after
every iteration to an HDF5 store by :func:`granjax.io.atomic_h5`: a run that stops resumes from
the last iteration written. :func:`confirm` then compares the optimum with the baseline by
forward runs on fresh seeds (paired: both designs from each fresh seed's bed).
"""
from __future__ import annotations

import math
import os
import time as _time
from typing import Callable, Optional

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .engine import run_scenes
from .io import atomic_h5
from .observables import damping
from .scene import SceneError
from .sensitivity import check_names, estimate, parameter_value, spun_up, with_parameter

DESIGN_SCHEMA = "granjax-design-1"
PATH_KEYS = ("u", "theta", "damping", "damping_stderr", "gradient", "gradient_stderr", "u_next")


def at_design(starts, values: dict) -> list:
    """The starts (spun-up beds) with the design parameters set to ``values``."""
    out = []
    for s in starts:
        for name, v in values.items():
            s = with_parameter(s, name, v)
        out.append(s)
    return out


def _write(path, names, lo, hi, rows, opt_state, meta):
    def body(f):
        f.attrs["schema"] = DESIGN_SCHEMA
        for k, v in meta.items():
            f.attrs[k] = v
        f.attrs["names"] = ",".join(names)
        f["lower"], f["upper"] = lo, hi
        for key in PATH_KEYS:
            f[f"path/{key}"] = np.asarray([r[key] for r in rows], np.float64)
        for k, leaf in enumerate(opt_state):
            f[f"optimiser/{k}"] = np.asarray(leaf)

    atomic_h5(path, body)


def _resume(path, names, lo, hi):
    """(rows, optimiser leaves) from an existing store of the same design, else ([], None)."""
    if path is None or not os.path.exists(path):
        return [], None
    with h5py.File(path, "r") as f:
        if f.attrs.get("schema") != DESIGN_SCHEMA or f.attrs.get("names") != ",".join(names) or \
                not (np.allclose(f["lower"][()], lo) and np.allclose(f["upper"][()], hi)):
            raise SceneError(f"{path} holds another design: give a new store (or remove it)")
        keys = PATH_KEYS
        cols = {k: f[f"path/{k}"][()] for k in keys}
        rows = [{k: cols[k][i] for k in keys} for i in range(len(cols["u"]))]
        leaves = [f[f"optimiser/{k}"][()] for k in range(len(f["optimiser"]))]
    return rows, leaves


def optimise(estimator: Callable, names, lower, upper, start, *, iterations: int = 5, learning_rate: float = 0.15,
             decay: float = 0.7, store: Optional[str] = None, meta: Optional[dict] = None) -> list:
    """Projected Adam ascent of b. ``estimator(values) -> (b, b_stderr, grad, grad_stderr)``
    (grad by parameter, in theta's units). Parameters are scaled u = (theta - lo) / (hi - lo);
    the learning rate decays by ``decay`` every iteration. Returns the path (one row per
    iteration: u, theta, damping, damping_stderr, gradient, gradient_stderr); with ``store``,
    written after each iteration and resumed from."""
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if not np.all(hi > lo):
        raise SceneError("every upper bound must exceed its lower bound")
    u0 = (np.asarray(start, np.float64) - lo) / (hi - lo)
    if not np.all((u0 >= 0) & (u0 <= 1)):
        raise SceneError("the start lies outside the bounds")
    opt = optax.adam(optax.exponential_decay(learning_rate, 1, decay))
    rows, leaves = _resume(store, names, lo, hi)
    u = jnp.asarray(u0)
    state = opt.init(u)
    if rows:  # resume: the optimiser's state and the next iterate as written
        state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), [jnp.asarray(x) for x in leaves])
        u = jnp.asarray(rows[-1]["u_next"])
    for _ in range(len(rows), iterations):
        theta = lo + np.asarray(u) * (hi - lo)
        b, b_err, grad, grad_err = estimator(dict(zip(names, theta.tolist())))
        g_u = -np.asarray(grad) * (hi - lo)  # ascent: minimise -b
        updates, state = opt.update(jnp.asarray(g_u), state, u)
        u_next = jnp.clip(optax.apply_updates(u, updates), 0.0, 1.0)
        rows.append({"u": np.asarray(u), "theta": theta, "damping": b, "damping_stderr": b_err,
                     "gradient": np.asarray(grad), "gradient_stderr": np.asarray(grad_err),
                     "u_next": np.asarray(u_next)})
        if store is not None:
            _write(store, names, lo, hi, rows, jax.tree_util.tree_leaves(state), meta or {})
        u = u_next
    return rows


def design(frequency: float = 20.0, velocity: float = 300.0, params=("box_side", "wall_radius"), *,
           bounds: Optional[dict] = None, seeds=4, spinup: int = 5, discard: int = 2, average: int = 4,
           iterations: int = 5, learning_rate: float = 0.15, rel_step=None, store: Optional[str] = None,
           confirm_seeds=4, **scene_kw) -> dict:
    """Maximise b at (f, A omega) over ``params`` within ``bounds`` ({name: (lo, hi)}); confirm
    the optimum against the baseline on fresh seeds. Returns the path and ``confirmation``."""
    names = check_names(params)
    if bounds is None or set(bounds) != set(names):
        raise SceneError(f"give bounds (lo, hi) for each of {', '.join(names)}")
    seeds = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    t0 = _time.perf_counter()
    starts = spun_up(frequency, velocity, seeds, spinup, **scene_kw)
    baseline = {n: parameter_value(starts[0], n) for n in names}

    def estimator(values):
        out = estimate(at_design(starts, values), names, discard=discard, average=average, rel_step=rel_step)
        s = out["sensitivity"]
        return (out["damping"], out["damping_stderr"], [s[n]["value"] for n in names],
                [s[n]["stderr"] for n in names])

    lo = [float(bounds[n][0]) for n in names]
    hi = [float(bounds[n][1]) for n in names]
    meta = {"frequency": frequency, "velocity": velocity, "seeds": ",".join(map(str, seeds)), "spinup": spinup,
            "discard": discard, "average": average}
    rows = optimise(estimator, names, lo, hi, [baseline[n] for n in names], iterations=iterations,
                    learning_rate=learning_rate, store=store, meta=meta)
    best = max(rows, key=lambda r: r["damping"])
    optimum = dict(zip(names, np.asarray(best["theta"]).tolist()))
    fresh = confirm_seeds if not isinstance(confirm_seeds, int) else [10_000 + k for k in range(confirm_seeds)]
    confirmation = confirm(frequency, velocity, baseline, optimum, fresh, spinup=spinup, discard=discard,
                           average=average, **scene_kw)
    path = [{"theta": dict(zip(names, np.asarray(r["theta"]).tolist())), "damping": float(r["damping"]),
             "damping_stderr": float(r["damping_stderr"]),
             "gradient": dict(zip(names, np.asarray(r["gradient"]).tolist())),
             "gradient_stderr": dict(zip(names, np.asarray(r["gradient_stderr"]).tolist()))} for r in rows]
    return {"frequency": frequency, "velocity": velocity, "params": list(names), "bounds": {n: [lo[k], hi[k]]
            for k, n in enumerate(names)}, "seeds": seeds, "cycles": {"spinup": spinup, "discard": discard,
            "average": average}, "path": path, "confirmation": confirmation, "store": store,
            "wall_seconds": _time.perf_counter() - t0}


def confirm(frequency, velocity, baseline: dict, optimum: dict, seeds, *, spinup: int = 5, discard: int = 2,
            average: int = 4, **scene_kw) -> dict:
    """b of the baseline and of the optimum on fresh seeds (each seed's bed spun up at the
    baseline, mapped onto both designs, run as one batch): their means, standard errors, the
    gain optimum / baseline and its standard error (delta method with the paired covariance)."""
    starts = spun_up(frequency, velocity, seeds, spinup, **scene_kw)
    pairs = []
    for s in starts:
        br = run_scenes(at_design([s], baseline) + at_design([s], optimum), cycles=discard + average)
        if all(f is None for f in br.failures):
            pairs.append([damping(r, discard_cycles=discard, cycles=average)["damping"] for r in br.results])
    b = np.asarray(pairs)
    if len(b) < 2:
        raise SceneError("fewer than 2 fresh seeds ran through: no confirmation")
    k = len(b)
    m0, m1 = b.mean(0)
    cov = np.cov(b.T, ddof=1) / k
    gain = m1 / m0
    gain_var = gain**2 * (cov[1, 1] / m1**2 + cov[0, 0] / m0**2 - 2 * cov[0, 1] / (m0 * m1))
    return {"baseline": baseline, "optimum": optimum, "baseline_damping": float(m0),
            "baseline_stderr": float(math.sqrt(cov[0, 0])), "optimum_damping": float(m1),
            "optimum_stderr": float(math.sqrt(cov[1, 1])), "gain": float(gain),
            "gain_stderr": float(math.sqrt(max(gain_var, 0.0))), "seeds": [int(x) for x in seeds],
            "per_seed": b.tolist()}
