"""Material calibration by gradient: fit gamma_n and the stiffness Y* = Y/(1-nu^2) (and gamma_S,
mu from oblique impacts) to measured binary collisions.

A binary collision is not chaotic, so AD through it is the true derivative. The model is the
scene's own step (:func:`granjax.step`) rolled out for two free disks, as :func:`granjax.collide_pair`
sets them up, but as a pure function of the material (:func:`collision_model`): every impact of
the table is one member of a ``jax.vmap``, its time step fixed from the starting guess, so the
outcome (restitution, tangential restitution, contact time, each read at the interpolated
moment the contact ends) is differentiable in (gamma_n, Y*, gamma_S, mu).

What a table can identify: the normal restitution depends on the material only through
D = (3/2) (gamma_n / Y*) (k / m)^(2/5) v^(1/5), i.e. through gamma_n Y*^(-3/5) (SPEC.md,
Ramirez et al. 1999). A table of restitution against speed alone fixes that combination, never
gamma_n and Y* apart: fitting both needs the contact times (t_c ~ Y*^(-2/5)), and
:func:`calibrate` refuses it without them. gamma_S and mu need oblique impacts (angle, e_t).

Fit: least squares of the residuals (restitutions absolute, contact times relative), by optax's
L-BFGS in log-parameters; uncertainties from the Gauss-Newton covariance s^2 (J^T J)^-1, J the
Jacobian of the residuals at the optimum and s^2 = RSS / (n - p) the residual variance.
"""
from __future__ import annotations

import functools
import math
import os
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .build import finite, hertz_contact_time, make_scene
from .scene import PAPER_DENSITY, PAPER_GAMMA_N, PAPER_GAMMA_S, PAPER_MODULUS, PAPER_MU, SceneError, require_x64
from .simulate import init_state, step

MATERIAL = ("gamma_n", "modulus", "gamma_s", "mu")
COLUMNS = ("speed", "e_n", "contact_time", "angle", "e_t")
STEPS_PER_CONTACT = 100.0  # at the starting guess: e_n to ~2e-5 (1 - e to 0.1 %), t_c to ~1e-5 (relative)
SPAN = 2.0  # the rollout covers this many starting-guess contact times (a fit 1.8 times softer still ends)
ITERATIONS = 100  # L-BFGS iterations at most


# --- the table --------------------------------------------------------------------------


# What a measured impact can be (refused outside, with the range): speeds from 10 um/s to
# 1 km/s (A omega of the command line goes to 1e5 cm/s; no elastic impact is faster), contact
# times from 1 ns to 1 s, restitutions in (0, 1] (normal) and [-1, 1] (tangential: energy
# bounds |e_t| by 1), angles strictly within (-90, 90) degrees.
SPEED_RANGE = (1e-3, 1e5)  # cm/s
CONTACT_TIME_RANGE = (1e-9, 1.0)  # s
MAX_ROWS = 10_000  # impacts of one table: each is one two-disk rollout of every evaluation
MAX_BYTES = 64 * 2**20  # a table file (10 000 rows of five numbers take under 1 MiB)


def read_table(path) -> dict:
    """A CSV with a header naming columns among speed, e_n, contact_time, angle, e_t (speed and
    e_n needed; angle in degrees, 0 head-on). Returns name -> float64 array.

    Read as UTF-8 text (a byte-order mark is allowed); a binary file, a column named twice and
    more than :data:`MAX_ROWS` rows are refused while reading, the values by
    :func:`checked_table`."""
    header, rows = _table_lines(path)
    unknown = [h for h in header if h not in COLUMNS]
    if unknown:
        raise SceneError(f"{path}: unknown column(s) {', '.join(repr(h[:24]) for h in unknown[:4])} "
                         f"(expected among {', '.join(COLUMNS)})")
    twice = sorted({h for h in header if header.count(h) > 1})
    if twice:
        raise SceneError(f"{path}: column(s) {', '.join(twice)} named more than once in the header")
    try:
        data = np.array([[float(x) for x in line.split(",")] for line in rows], np.float64)
    except ValueError:
        raise SceneError(f"{path}: every value must be a number") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise SceneError(f"{path}: every row needs {len(header)} values")
    return checked_table({h: data[:, k] for k, h in enumerate(header)})


def _table_lines(path) -> tuple:
    """(header names, data lines) of a CSV, at most MAX_ROWS data lines; SceneError for a file
    that cannot be read or is not UTF-8 text."""
    if os.path.isdir(path):
        raise SceneError(f"{path} is a folder, not a CSV table")
    rows = []
    try:
        if os.path.getsize(path) > MAX_BYTES:
            raise SceneError(f"{path} holds {os.path.getsize(path) / 2**20:.0f} MiB, more than a table of "
                             f"{MAX_ROWS} impacts (at most {MAX_BYTES // 2**20} MiB)")
        with open(path, encoding="utf-8-sig", newline="") as fh:
            first = fh.readline()
            if "\x00" in first:
                raise SceneError(f"{path} is not a CSV table: it holds NUL bytes (a binary file?)")
            header = [h.strip() for h in first.split(",")]
            for line in fh:
                if line.strip() and not line.lstrip().startswith("#"):
                    rows.append(line)
                    if len(rows) > MAX_ROWS:
                        raise SceneError(f"{path}: more than {MAX_ROWS} rows (impacts); at most {MAX_ROWS}")
    except OSError as e:
        raise SceneError(f"cannot read {path}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise SceneError(f"{path} is not a CSV table: not UTF-8 text (a binary file?)") from None
    return header, rows


def _within(what, values, lo, hi, unit, *, lo_open=False):
    """Refuse ``values`` outside [lo, hi] ((lo, hi] with ``lo_open``), naming the range."""
    outside = (values <= lo if lo_open else values < lo) | (values > hi)
    if np.any(outside):
        bad = float(values[np.argmax(outside)])
        raise SceneError(f"{what} must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}]{unit}, got {bad:g} "
                         f"(impact {int(np.argmax(outside)) + 1})")


def checked_table(table: dict) -> dict:
    """The table as float64 arrays, each value inside its physical range (refused otherwise)."""
    table = {k: np.asarray(v, np.float64).reshape(-1) for k, v in table.items()}
    for need in ("speed", "e_n"):
        if need not in table:
            raise SceneError(f"the table needs a {need!r} column")
    n = table["speed"].size
    if n < 2:
        raise SceneError("the table needs at least 2 impacts")
    if n > MAX_ROWS:
        raise SceneError(f"{n} impacts, at most {MAX_ROWS}")
    for k, v in table.items():
        if k not in COLUMNS:
            raise SceneError(f"unknown column {k!r}")
        if v.size != n or not np.all(np.isfinite(v)):
            raise SceneError(f"column {k!r} must hold {n} finite numbers")
    _within("speeds", table["speed"], *SPEED_RANGE, " cm/s")
    _within("restitutions e_n", table["e_n"], 0.0, 1.0, "", lo_open=True)
    if "contact_time" in table:
        _within("contact times", table["contact_time"], *CONTACT_TIME_RANGE, " s")
    if "angle" in table and np.any(np.abs(table["angle"]) >= 90):
        raise SceneError("angles must lie strictly between -90 and 90 degrees")
    if "e_t" in table:
        _within("tangential restitutions e_t", table["e_t"], -1.0, 1.0, "")
    if ("e_t" in table) != ("angle" in table):
        raise SceneError("oblique impacts need both an 'angle' and an 'e_t' column")
    return table


# --- the differentiable model ---------------------------------------------------------------


def impact_scenes(speeds, angles, *, radius: float = 1.0, density: float = PAPER_DENSITY,
                  modulus: float = PAPER_MODULUS, friction: bool = True):
    """(config, stacked params, stacked states, n_steps): two disks of ``radius`` per impact,
    as :func:`granjax.collide_pair` sets them up, dt = t_c / STEPS_PER_CONTACT at ``modulus``.

    Args:
      speeds, angles: the impacts' relative speeds (cm/s) and angles from head-on (degrees).
      radius, density: the disks' radius (cm) and areal density (g/cm^2).
      modulus: Y/(1-nu^2), dyn/cm^2, for the time steps.
      friction: whether the shear force acts.

    Returns:
      (Config, Params and State stacked over the impacts, the steps of the rollout).
    """
    require_x64("calibration")
    m = density * math.pi * radius**2
    m_eff, r_eff, contact = m / 2, radius / 2, 2 * radius
    scenes = []
    for v, a in zip(speeds, angles):
        th = math.radians(float(a))
        v_n = float(v) * math.cos(th)
        t_c = float(hertz_contact_time(m_eff, r_eff, v_n, modulus))
        g = np.array([v * math.cos(th), v * math.sin(th)])
        gap = min(1e-6 * contact, 0.1 * v_n * t_c / STEPS_PER_CONTACT)
        c = 10.0 * contact
        pos = np.array([[c - 0.5 * (contact + gap), c], [c + 0.5 * (contact + gap), c]])
        scenes.append(make_scene(pos, [radius, radius], np.stack([g / 2, -g / 2]), np.zeros(2), density=density,
                                 box_side=20.0 * contact, walls=False, gravity=False, friction=friction,
                                 modulus=modulus, dt=t_c / STEPS_PER_CONTACT, dtype="float64",
                                 neighbors="all_pairs"))
    stack = functools.partial(jax.tree_util.tree_map, lambda *xs: jnp.stack(xs))
    return scenes[0].config, stack(*[s.params for s in scenes]), stack(*[init_state(s) for s in scenes]), \
        rollout_steps()


def rollout_steps() -> int:
    """Steps of one impact's rollout: SPAN starting-guess contact times and a margin."""
    return int(math.ceil(SPAN * STEPS_PER_CONTACT)) + 10


def _outcome(config, params, state, n_steps):
    """e_n, e_t, contact time and whether the contact ended, of one two-disk rollout."""
    r1, r2 = params.radius[0], params.radius[1]

    def sep(s):
        d = s.position[1] - s.position[0]
        return d, r1 + r2 - jnp.linalg.norm(d)

    d0, xi0 = sep(state)
    g0 = state.velocity[0] - state.velocity[1]
    n0 = -d0 / jnp.linalg.norm(d0)
    t_0 = jnp.array([n0[1], -n0[0]])

    def body(carry, _):
        s, t_start, t_end, n_end, started, ended = carry
        d_a, xi_a = sep(s)
        s1 = step(config, params, s)
        d_b, xi_b = sep(s1)
        t = s.step.astype(params.dt.dtype) * params.dt
        frac = xi_a / (xi_a - xi_b)
        into = (~started) & (xi_a <= 0) & (xi_b > 0)
        out = started & (~ended) & (xi_a > 0) & (xi_b <= 0)
        d_c = d_a + frac * (d_b - d_a)
        t_start = jnp.where(into, t + frac * params.dt, t_start)
        t_end = jnp.where(out, t + frac * params.dt, t_end)
        n_end = jnp.where(out, -d_c / jnp.linalg.norm(d_c), n_end)
        return (s1, t_start, t_end, n_end, started | into, ended | out), None

    zero = jnp.zeros((), params.dt.dtype)
    carry = (state, zero, zero, n0, xi0 > 0, jnp.zeros((), bool))
    s, t_start, t_end, n_end, _, ended = lax.scan(body, carry, None, length=n_steps)[0]
    g1 = s.velocity[0] - s.velocity[1]
    t_1 = jnp.array([n_end[1], -n_end[0]])
    vt0 = g0 @ t_0
    vt1 = g1 @ t_1 + r1 * s.spin[0] + r2 * s.spin[1]
    safe = jnp.where(jnp.abs(vt0) > 0, vt0, 1.0)
    return {"e_n": -(g1 @ n_end) / (g0 @ n0), "e_t": jnp.where(jnp.abs(vt0) > 0, vt1 / safe, jnp.nan),
            "contact_time": t_end - t_start, "ended": ended}


def collision_model(speeds, angles=None, *, radius: float = 1.0, density: float = PAPER_DENSITY,
                    modulus: float = PAPER_MODULUS, friction: bool = True):
    """A pure jitted function ``model(material) -> outcome`` of the impacts at ``speeds``
    (cm/s) and ``angles`` (degrees, default head-on).

    Differentiable (jax.grad, jax.jacfwd) in the material; the time steps are fixed from
    ``modulus`` (the starting guess).

    Args:
      speeds, angles: the impacts' relative speeds (cm/s) and angles (degrees, None: head-on).
      radius, density, modulus, friction: the disks' (cm, g/cm^2, dyn/cm^2), as :func:`impact_scenes`.

    Returns:
      ``model``: a dict with gamma_n, modulus, gamma_s, mu (arrays or floats) -> arrays over
      impacts of ``e_n``, ``e_t`` (NaN head-on), ``contact_time`` (s) and ``ended``.
    """
    speeds = np.asarray(speeds, np.float64).reshape(-1)
    angles = np.zeros_like(speeds) if angles is None else np.asarray(angles, np.float64).reshape(-1)
    config, params_b, state_b, n_steps = impact_scenes(speeds, angles, radius=radius, density=density,
                                                       modulus=modulus, friction=friction)

    @jax.jit
    def model(material):
        changes = {k: jnp.broadcast_to(jnp.asarray(v, jnp.float64), params_b.gamma_n.shape)
                   for k, v in material.items()}
        p = params_b.replace(**changes)
        return jax.vmap(lambda pp, ss: _outcome(config, pp, ss, n_steps))(p, state_b)

    return model


# --- the fit -------------------------------------------------------------------------------


def _identifiable(table, fit):
    for name in fit:
        if name not in MATERIAL:
            raise SceneError(f"cannot fit {name!r}: one of {', '.join(MATERIAL)}")
    if len(set(fit)) != len(fit):
        raise SceneError("a parameter is named twice in fit")
    if "gamma_n" in fit and "modulus" in fit and "contact_time" not in table:
        raise SceneError("restitution against speed depends on gamma_n and Y* only through gamma_n Y*^(-3/5): "
                         "fitting both needs a 'contact_time' column (or fit one, the other fixed)")
    if ("gamma_s" in fit or "mu" in fit) and "e_t" not in table:
        raise SceneError("gamma_s and mu need oblique impacts: 'angle' and 'e_t' columns")
    if len(fit) >= sum(table[k].size for k in ("e_n", "contact_time", "e_t") if k in table):
        raise SceneError("fewer measured values than parameters to fit")


def calibrate(table, fit=("gamma_n", "modulus"), *, start: Optional[dict] = None, radius: float = 1.0,
              density: float = PAPER_DENSITY, iterations: int = ITERATIONS) -> dict:
    """Fit the material to measured impacts; returns values, standard errors, covariance.

    Args:
      table: a dict of arrays or a CSV path (:func:`read_table`): speed (cm/s), e_n,
        optional contact_time (s), angle (degrees) and e_t.
      fit: names among gamma_n, modulus, gamma_s, mu; the rest stay at ``start``.
      start: material constants to start from (default: the paper's material).
      radius, density: the disks' radius (cm) and areal density (g/cm^2).
      iterations: the minimiser's most iterations.

    Returns:
      ``values``, ``stderr``, ``covariance`` (in the order of ``fit``), ``residual_rms``,
      ``iterations``, ``converged`` (the minimiser stopped by its own criterion, every contact of
      the fit ended and the covariance is finite), and the fixed constants.
    """
    table = read_table(table) if isinstance(table, (str, bytes)) or hasattr(table, "__fspath__") else \
        checked_table(table)
    fit = tuple(fit)
    _identifiable(table, fit)
    base = starting_material(start, fit)
    angles = table.get("angle")
    model = collision_model(table["speed"], angles, radius=radius, density=density, modulus=base["modulus"],
                            friction="e_t" in table)
    target = {k: jnp.asarray(table[k]) for k in ("e_n", "contact_time", "e_t") if k in table}

    def residuals(z):
        material = dict(base, **{k: base[k] * jnp.exp(z[i]) for i, k in enumerate(fit)})
        out = model(material)
        parts = [out["e_n"] - target["e_n"]]
        if "contact_time" in target:
            parts.append(out["contact_time"] / target["contact_time"] - 1.0)
        if "e_t" in target:
            parts.append(out["e_t"] - target["e_t"])
        return jnp.concatenate(parts)

    z, steps, stopped = _minimise(residuals, len(fit), iterations)
    jac = np.asarray(jax.jacfwd(residuals)(z))
    r = np.asarray(residuals(z))
    dof = max(r.size - len(fit), 1)
    s2 = float(r @ r) / dof
    n = len(fit)
    cov_z = s2 * np.linalg.pinv(jac.T @ jac) if np.all(np.isfinite(jac)) and math.isfinite(s2) else \
        np.full((n, n), np.nan)
    values = {k: float(base[k] * math.exp(float(z[i]))) for i, k in enumerate(fit)}
    scale = np.array([values[k] for k in fit])
    cov = cov_z * np.outer(scale, scale)  # d x = x d z
    ended = bool(np.all(np.asarray(model(dict(base, **values))["ended"])))
    return {"fit": list(fit), "values": values, "stderr": {k: float(math.sqrt(max(cov[i, i], 0.0)))
                                                            for i, k in enumerate(fit)},
            "covariance": cov.tolist(), "fixed": {k: float(v) for k, v in base.items() if k not in fit},
            "residual_rms": math.sqrt(float(r @ r) / r.size), "n_values": int(r.size), "iterations": steps,
            "converged": ended and bool(np.all(np.isfinite(cov))) and stopped, "minimiser_stopped": stopped,
            "contacts_ended": ended, "radius": radius, "density": density}


def doubts(result: dict) -> list:
    """Why a fit of :func:`calibrate` is not to be trusted, in words (empty: none found): the
    minimiser ran out of iterations, a contact did not end within the rollout, the covariance
    is not finite, or a standard error exceeds its value."""
    out = []
    if not result.get("minimiser_stopped", True):
        out.append(f"the minimiser did not converge in {result['iterations']} iterations")
    if not result.get("contacts_ended", True):
        out.append("a contact of the fitted material did not end within the rollout")
    if not np.all(np.isfinite(np.asarray(result["covariance"], np.float64))):
        out.append("the covariance is not finite")
    loose = [k for k in result["fit"] if not result["stderr"][k] < abs(result["values"][k])]
    if loose:
        out.append(f"the standard error of {', '.join(loose)} exceeds its value")
    if not out and not result["converged"]:
        out.append("the fit did not converge")
    return out


def starting_material(start: Optional[dict], fit) -> dict:
    """The paper's material updated by ``start``, every value checked as a scene's material is
    (:func:`granjax.build.finite`); a fitted value must be positive (the fit is in log theta).

    Args:
      start, fit: {constant: value} (CGS) or None; the names fitted.

    Returns:
      {gamma_n, modulus, gamma_s, mu: value}.
    """
    base = {"gamma_n": PAPER_GAMMA_N, "modulus": PAPER_MODULUS, "gamma_s": PAPER_GAMMA_S, "mu": PAPER_MU}
    unknown = sorted(set(start or {}) - set(base))
    if unknown:
        raise SceneError(f"start: unknown material constant(s) {', '.join(unknown)} (among {', '.join(MATERIAL)})")
    base.update(start or {})
    return {k: finite(f"start {k}", v, positive=k == "modulus" or k in fit, nonnegative=True)
            for k, v in base.items()}


def _minimise(residuals, n: int, iterations: int):
    """optax L-BFGS on 0.5 |r(z)|^2 from z = 0; returns (z, iterations taken, whether it
    stopped by its own criterion before ``iterations``)."""
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise SceneError(f"iterations must be a whole number >= 1, got {iterations!r}")

    import optax  # here: importing granjax does not pull in optax

    def loss(z):
        r = residuals(z)
        return 0.5 * jnp.sum(r * r)

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    @jax.jit
    def one(z, state):
        value, grad = value_and_grad(z, state=state)
        updates, state = opt.update(grad, state, z, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(z, updates), state, jnp.max(jnp.abs(grad))

    z = jnp.zeros(n, jnp.float64)
    state = opt.init(z)
    for k in range(iterations):
        z_new, state, gmax = one(z, state)
        moved = float(jnp.max(jnp.abs(z_new - z)))
        z = z_new
        if not (float(gmax) > 1e-14 and moved > 1e-9):  # converged: steps of 1e-9 in log theta
            return z, k + 1, True
    return z, iterations, False
