"""A noise-aware projected ascent that stops on a test: the design loop of :mod:`granjax.design`,
objective-agnostic (any ``estimator(values) -> dict`` of an objective and its gradient, each
with a standard error).

Why it works this way (docs/sensitivity.md, "The design loop", says the same for users):

- **Scaled parameters.** u = (theta - lo) / (hi - lo) puts every parameter on [0, 1], so one
  step size and one tolerance (``u_tol``, a fraction of the range) serve parameters of any unit.
- **Significance decides who moves.** z_k = g_k / s_k is the gradient in its own standard
  errors, the same in theta and in u. A parameter with ``|z_k| < z_hold`` is held: its gradient
  cannot be told from noise, so moving it would be a random walk. A parameter at a bound whose
  gradient points out of the box is held too (the bound is its optimum while that lasts).
- **The step grows with significance, never with noise.** A moving parameter steps
  ``sign(g_k) * delta_k * min(1, (|z_k| - z_hold) / z_hold)``: nothing at the threshold, the
  full step size ``delta_k`` from ``2 z_hold`` on. Given its step size, a less significant
  gradient never moves a parameter more than a more significant one would, and a gradient
  that crossed the threshold by chance (at z_hold = 2 one in 22 per parameter and iteration)
  mostly lies just above it and moves little. The gradient's magnitude in u is not used: its
  scale says nothing about how far the optimum is once the noise is accounted for, and a
  normalised direction (Adam's) moves a pure-noise component as far as a significant one.
- **Bisection on oscillation.** Every parameter starts with the step size ``learning_rate``
  (in u). When its significant gradient changes sign from the last iteration it moved, it has
  stepped over the zero of its gradient: its step size is halved (Rprop's rule without the
  growth, a bisection onto an interior optimum). Steps are projected into [0, 1].
- **A stopping test, not a count.** The loop stops at the first iterate where every parameter
  is held (interior: every gradient within ``z_hold`` standard errors of zero; at a bound:
  pointing out), or where every moving parameter's step size is below ``u_tol`` (its
  gradient's zero bracketed that closely), or after ``max_iterations`` iterates (a safety
  cap: not converged). The optimum is the iterate where the test held (the last one at the
  cap): not the best objective seen, which noise biases upwards.
- **Location uncertainty (1-D only).** Where the test held in the interior of a 1-D problem,
  the slope d g / d theta is fitted to the gradient over the whole path (weighted least
  squares: exact for a quadratic objective, an average curvature otherwise), and given only
  where it is negative beyond ``z_hold`` of its standard error. The optimum's uncertainty is
  sqrt(g^2 + s_g^2) / |slope|: the iterate's distance from the gradient's zero and that
  zero's standard error. Not the secant of the last two iterates: the stopping rule selects
  a significant gradient before a non-significant one, which steepens the secant and would
  understate the spread wherever the noise is comparable to the gradient's change over a
  step. Errors are taken as independent between iterates (common random numbers correlate
  them).
- **Resumable.** The store (:func:`granjax.io.write_design`) is rewritten after every
  iteration with the loop's state (held codes, step sizes, last signs, stop code); a run
  given the same store and the same problem continues from its last row bit for bit.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Callable, Optional

import numpy as np

from .errors import Field, SceneError
from .io import read_design, write_design

# Why a parameter was held in an iteration (the store's path/hold), and what the stopping test
# found (path/stop).
MOVING, NOISE, LOWER, UPPER = 0, 1, 2, 3
GOING, ALL_HELD, SMALL_STEP, LIMIT = 0, 1, 2, 3
AT_BOUND = 1e-12  # u within this of 0 or 1 is at the bound (the projection puts it there exactly)


def problem_of(names, lower, upper, *, meta, **options) -> dict:
    """Everything that defines a design's path, as plain JSON values: what a resumed store must
    match (the loop's ``options``; ``meta``: the operating point, seeds, cycles, objective,
    scene options, a band: whatever the caller's estimator depends on).

    Args:
      names, lower, upper: the parameters and their bounds, in their units.
      meta, options: as above, {name: value}.

    Returns:
      the problem, a dict of JSON values (tuples as lists).
    """
    problem = {"params": list(names), "lower": [float(x) for x in lower], "upper": [float(x) for x in upper],
               **{k: (float(v) if isinstance(v, float) else v) for k, v in options.items()}, **meta}
    return json.loads(json.dumps(problem))  # tuples as lists, as the store gives them back


def stored_rows(path, problem: dict) -> list:
    """The rows of an existing store of the same problem, else []. A store of another problem
    is refused naming every field that differs.

    Args:
      path, problem: the design store (None: none); :func:`problem_of`'s problem.

    Returns:
      the stored rows, a list of dicts (another problem: SceneError).
    """
    if path is None or not os.path.exists(path):
        return []
    d = read_design(path)
    text = d["attrs"].get("problem")
    stored = json.loads(text) if text else {}
    if not stored:
        raise SceneError(f"{path} holds another design (its problem was not stored with it): give a new store")
    differ = [k for k in sorted(set(stored) | set(problem)) if stored.get(k) != problem.get(k)]
    if differ:
        what = [piece for k in differ for piece in ("; ", Field(k), f" {_show(stored.get(k))} there, "
                                                                    f"{_show(problem.get(k))} here")][1:]
        raise SceneError(f"{path} holds another design (", *what, "): resume with the same options, or give a "
                         "new store", field=tuple(differ))
    return d["rows"]


def _show(value) -> str:
    if isinstance(value, list):
        return ",".join(_show(v) for v in value)
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def check_options(max_iterations, learning_rate, z_hold, u_tol) -> None:
    """Refuse (SceneError, one line) loop options out of their range.

    Args:
      max_iterations, learning_rate, z_hold, u_tol: :class:`LoopOptions`' fields.

    Raises:
      SceneError: one out of its range, naming it.
    """
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise SceneError(f"max_iterations must be a whole number >= 1, got {max_iterations!r}", field="max_iterations")
    for name, value, top in (("learning_rate", learning_rate, 1.0), ("u_tol", u_tol, 1.0),
                             ("z_hold", z_hold, math.inf)):
        if not (isinstance(value, (int, float)) and 0 < value <= top and math.isfinite(value)):
            raise SceneError(f"{name} must be in (0, {top:g}], got {value!r}", field=name)


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """The design loop's options (:func:`optimise`), checked when made (a SceneError naming the
    field). Fields:
        max_iterations: the safety cap on estimates; reaching it is reported as not converged.
        learning_rate: every parameter's first step size, in u (a fraction of its range), in (0, 1].
        z_hold: a gradient within this many standard errors of zero holds its parameter, > 0.
        u_tol: the loop stops once every moving parameter's step size is below this (in u), in (0, 1].
    """

    max_iterations: int = 12
    learning_rate: float = 0.15
    z_hold: float = 2.0
    u_tol: float = 0.01

    def __post_init__(self):
        check_options(self.max_iterations, self.learning_rate, self.z_hold, self.u_tol)
        object.__setattr__(self, "max_iterations", int(self.max_iterations))

    def as_dict(self) -> dict:
        """The options as plain JSON values, in the order a design's problem stores them."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "LoopOptions":
        """The options of :meth:`as_dict`'s ``values`` (checked as when made)."""
        return cls(**values)


def refuse_loose_options(options: dict, where: str) -> None:
    """Refuse (SceneError naming the keyword) a loose loop option among ``options`` (and
    ``iterations``): ``where`` takes ``loop=LoopOptions(...)`` instead.

    Args:
      options, where: the keyword arguments given; the function's name, for the message.

    Raises:
      SceneError: a loose loop option.
    """
    for name in options:
        if name in LOOP_KEYWORDS:
            raise SceneError(f"{where} takes the loop's options as loop=LoopOptions(...): give "
                             f"{LOOP_KEYWORDS[name]}= there, not ", Field(name), "=", field=name)


# The keywords a LoopOptions replaces (iterations: max_iterations, the loop's safety cap; it
# stops on its own test), and the field that holds each.
LOOP_KEYWORDS = {**{f.name: f.name for f in dataclasses.fields(LoopOptions)}, "iterations": "max_iterations"}


def significance(gradient, stderr) -> np.ndarray:
    """z = g / s per parameter; an exact gradient (s = 0) is infinitely significant unless 0.

    Args:
      gradient, stderr: g and its standard error s per parameter, in one unit.

    Returns:
      z, a float64 array.
    """
    g, s = np.asarray(gradient, np.float64), np.asarray(stderr, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, g / np.where(s > 0, s, 1.0), np.where(g == 0, 0.0, np.sign(g) * np.inf))


def hold_codes(u, z, z_hold) -> np.ndarray:
    """Per parameter: MOVING, or held for NOISE (|z| < z_hold), or at its LOWER / UPPER bound
    with a significant gradient pointing out of the box.

    Args:
      u, z, z_hold: the scaled parameters in [0, 1]; their significances; the threshold.

    Returns:
      the codes, an int array.
    """
    codes = np.full(len(z), MOVING)
    codes[(u <= AT_BOUND) & (z < 0)] = LOWER
    codes[(u >= 1 - AT_BOUND) & (z > 0)] = UPPER
    codes[np.abs(z) < z_hold] = NOISE
    return codes


def step_of(step_size, z, z_hold, codes) -> np.ndarray:
    """The move in u: sign(z) * step size * min(1, (|z| - z_hold) / z_hold) where moving.

    Args:
      step_size, z, z_hold, codes: per parameter the step size (in u), the significance; the
        threshold; :func:`hold_codes`.

    Returns:
      the move per parameter, in u (0 where held).
    """
    with np.errstate(invalid="ignore"):
        ramp = np.minimum(1.0, (np.abs(z) - z_hold) / z_hold)
    return np.where(codes == MOVING, np.sign(z) * step_size * ramp, 0.0)


def _advance(state, e, z_hold, u_tol, iteration, max_iterations) -> dict:
    """One iteration's row: the estimate ``e`` at ``state['u']``, who is held, the step sizes
    (halved where a significant gradient changed sign), the stopping test and the next iterate."""
    u = state["u"]
    z = significance(e["gradient"], e["gradient_stderr"])
    codes = hold_codes(u, z, z_hold)
    moving = codes == MOVING
    sign = np.where(moving, np.sign(z), state["sign"])
    flipped = moving & (state["sign"] != 0) & (sign != state["sign"])
    step_size = np.where(flipped, state["step_size"] / 2, state["step_size"])
    if not moving.any():
        stop = ALL_HELD
    elif np.all(step_size[moving] < u_tol):
        stop = SMALL_STEP
    else:
        stop = LIMIT if iteration + 1 >= max_iterations else GOING
    u_next = np.clip(u + step_of(step_size, z, z_hold, codes), 0.0, 1.0) if stop == GOING else u
    return {"u": u, "theta": state["theta"], "objective": float(e["objective"]),
            "objective_stderr": float(e["objective_stderr"]),
            "damping": float(e.get("damping", e["objective"])),
            "damping_stderr": float(e.get("damping_stderr", e["objective_stderr"])),
            "gradient": np.asarray(e["gradient"], np.float64),
            "gradient_stderr": np.asarray(e["gradient_stderr"], np.float64), "u_next": u_next,
            "hold": codes.astype(np.float64), "step_size": step_size, "sign": sign, "stop": float(stop)}


def _checked(e, n_params, iteration) -> dict:
    """The estimate, refused (SceneError) where it is not finite or not one value per parameter."""
    g, s = np.asarray(e["gradient"], np.float64), np.asarray(e["gradient_stderr"], np.float64)
    values = [e["objective"], e["objective_stderr"], *g.ravel(), *s.ravel()]
    if g.shape != (n_params,) or s.shape != (n_params,):
        raise SceneError(f"the estimate at iterate {iteration} has {g.size} gradient components for "
                         f"{n_params} parameters")
    if not all(math.isfinite(v) for v in values) or np.any(s < 0) or e["objective_stderr"] < 0:
        raise SceneError(f"the estimate at iterate {iteration} is not finite (or a standard error is "
                         "negative): the path so far is kept")
    return e


def optimise(estimator: Callable, names, lower, upper, start, *, loop: LoopOptions = LoopOptions(),
             store: Optional[str] = None, meta: Optional[dict] = None) -> dict:
    """Maximise an objective by noise-aware projected steps that stop on a test (module docstring).

    Args:
        estimator: ``estimator(values: {name: theta}) -> dict`` with ``objective``,
            ``objective_stderr``, ``gradient``, ``gradient_stderr`` (lists by parameter, theta
            units) and optionally ``damping``, ``damping_stderr`` (else the objective's).
        names, lower, upper, start: the parameters, their bounds and the first iterate.
        loop: the loop's options (:class:`LoopOptions`: max_iterations, learning_rate, z_hold, u_tol).
        store: a design store, rewritten after every iteration and resumed from.
        meta: what else defines the problem (stored with it; a resume must match).

    Returns:
        ``path`` (one row per iteration, :data:`granjax.io.DESIGN_PATH_KEYS` and
        :data:`granjax.io.DESIGN_LOOP_KEYS`, plus ``held``: {name: reason}), ``converged``,
        ``stopped_because`` (one sentence), ``optimum`` ({name: theta}), ``optimum_iteration``,
        ``optimum_objective``, ``optimum_stderr`` (the objective's there) and, for a 1-D problem
        where it can be given honestly, ``optimum_location_stderr`` ({name: theta units}).
    """
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if not np.all(hi > lo):
        raise SceneError("every upper bound must exceed its lower bound")
    u0 = (np.asarray(start, np.float64) - lo) / (hi - lo)
    if not np.all((u0 >= 0) & (u0 <= 1)):
        raise SceneError("the start lies outside the bounds")
    if not isinstance(loop, LoopOptions):
        raise SceneError(f"loop must be a granjax.optimise.LoopOptions, got {type(loop).__name__}", field="loop")
    z_hold, u_tol = loop.z_hold, loop.u_tol
    meta = dict(meta or {})
    meta.setdefault("objective", "damping")
    problem = problem_of(names, lo, hi, meta=meta, **loop.as_dict())
    rows = stored_rows(store, problem)
    state = {"u": u0, "step_size": np.full(len(lo), float(loop.learning_rate)), "sign": np.zeros(len(lo))}
    if rows:  # resume: the loop's state after the last row written
        last = rows[-1]
        state = {"u": np.asarray(last["u_next"]), "step_size": np.asarray(last["step_size"]),
                 "sign": np.asarray(last["sign"])}
    while not rows or rows[-1]["stop"] == GOING:
        state["theta"] = lo + state["u"] * (hi - lo)
        e = _checked(estimator(dict(zip(names, state["theta"].tolist()))), len(lo), len(rows))
        rows.append(_advance(state, e, z_hold, u_tol, len(rows), loop.max_iterations))
        state = {"u": rows[-1]["u_next"], "step_size": rows[-1]["step_size"], "sign": rows[-1]["sign"]}
        if store is not None:
            _write(store, names, lo, hi, rows, problem, meta, z_hold, u_tol)
    return result(rows, names, lo, hi, z_hold=z_hold, u_tol=u_tol)


def _write(store, names, lo, hi, rows, problem, meta, z_hold, u_tol) -> None:
    attrs = {k: v for k, v in meta.items() if isinstance(v, (int, float, str))}
    if rows[-1]["stop"] != GOING:
        attrs["stopped_because"] = stopped_because(rows[-1], names, z_hold, u_tol, len(rows))
    write_design(store, names=names, lower=lo, upper=hi, rows=rows, optimiser=[], overwrite=True,
                 attrs={**attrs, "problem": json.dumps(problem)})


def reasons(codes, z_hold) -> dict:
    """{index: why held} for one row's hold codes.

    Args:
      codes, z_hold: the row's hold codes; the threshold.

    Returns:
      {parameter index: a phrase}, the moving parameters left out.
    """
    words = {NOISE: f"gradient within {z_hold:g} standard errors of zero",
             LOWER: "at its lower bound, gradient pointing out", UPPER: "at its upper bound, gradient pointing out"}
    return {k: words[int(c)] for k, c in enumerate(codes) if int(c) != MOVING}


def stopped_because(row, names, z_hold, u_tol, n_rows) -> str:
    """One sentence: why the loop stopped at ``row`` (its last).

    Args:
      row, names: the last row; the parameters.
      z_hold, u_tol, n_rows: the threshold, the step tolerance (in u) and the rows run.

    Returns:
      the sentence.
    """
    stop, codes = int(row["stop"]), [int(c) for c in row["hold"]]
    if stop == SMALL_STEP:
        return f"step below {u_tol:g} of the range"
    if stop == LIMIT:
        return f"iteration limit {n_rows} reached before the stopping test held"
    if all(c == NOISE for c in codes):
        return f"every gradient within {z_hold:g} standard errors of zero"
    side = {LOWER: "lower", UPPER: "upper"}
    return "; ".join(f"{n}'s gradient within {z_hold:g} standard errors of zero" if c == NOISE
                     else f"{n} at its {side[c]} bound with the gradient pointing out" for n, c in zip(names, codes))


def result(rows, names, lo, hi, *, z_hold, u_tol) -> dict:
    """The loop's result from its rows (see :func:`optimise`).

    Args:
      rows, names: the path's rows; the parameters.
      lo, hi: their bounds.
      z_hold, u_tol: the threshold and the step tolerance (in u).

    Returns:
      {"path", "converged", "stopped_because", "optimum", "optimum_iteration",
      "optimum_objective", "optimum_stderr"} and, for a 1-D optimum, "optimum_location_stderr".
    """
    for r in rows:
        r["held"] = {names[k]: why for k, why in reasons(r["hold"], z_hold).items()}
    last = rows[-1]
    out = {"path": rows, "converged": int(last["stop"]) in (ALL_HELD, SMALL_STEP),
           "stopped_because": stopped_because(last, names, z_hold, u_tol, len(rows)),
           "optimum": dict(zip(names, np.asarray(last["theta"], np.float64).tolist())),
           "optimum_iteration": len(rows) - 1, "optimum_objective": float(last["objective"]),
           "optimum_stderr": float(last["objective_stderr"])}
    spread = location_stderr(rows, z_hold) if out["converged"] and len(names) == 1 else None
    if spread is not None:
        out["optimum_location_stderr"] = {names[0]: spread}
    return out


def location_stderr(rows, z_hold) -> Optional[float]:
    """For a 1-D optimum in the interior: sqrt(g^2 + s_g^2) / |d g / d theta| at the optimum
    (the distance |g| / |slope| from the iterate to the gradient's zero and that zero's standard
    error s_g / |slope|, in quadrature), the slope fitted to the gradient over the whole path
    (weighted least squares: exact for a quadratic objective); None where that slope is not
    negative beyond ``z_hold`` of its standard error.

    Args:
      rows, z_hold: the path's rows; the threshold.

    Returns:
      the standard error, in the parameter's unit, or None.
    """
    last = rows[-1]
    if int(last["hold"][0]) in (LOWER, UPPER):
        return None
    theta = np.asarray([float(r["theta"][0]) for r in rows])
    g = np.asarray([float(r["gradient"][0]) for r in rows])
    s = np.asarray([float(r["gradient_stderr"][0]) for r in rows])
    if len(set(theta.tolist())) < 2:
        return None
    w = 1.0 / s**2 if np.all(s > 0) else np.ones_like(s)  # exact gradients: an exact fit
    x = np.stack([np.ones_like(theta), theta - theta.mean()], 1)
    cov = np.linalg.inv(x.T @ (w[:, None] * x))
    slope = float((cov @ x.T @ (w * g))[1])
    slope_err = math.sqrt(cov[1, 1]) if np.all(s > 0) else 0.0
    if not (slope < 0 and -slope > z_hold * slope_err):
        return None
    return math.hypot(g[-1], s[-1]) / -slope


def band_estimator(estimators: list, weights: list) -> Callable:
    """An estimator of a band (a robust design): the weighted mean over drive points.

    Args:
        estimators: one estimator per drive point (the interface of :func:`optimise`).
        weights: one per estimator, finite, >= 0, not all zero; normalised to sum 1. A point
            of weight 0 is not evaluated.

    Returns:
        An estimator whose objective, gradient and damping are the weighted means of the
        points', their standard errors sqrt(sum w_i^2 s_i^2): the points taken as
        independent (their own seeds). Points run from the same seeds are positively
        correlated, and then these errors understate the true ones.
    """
    estimators = list(estimators)
    try:
        w = np.asarray(weights, np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"band weights must be numbers, got {weights!r}") from None
    if not estimators or w.shape != (len(estimators),):
        raise SceneError(f"a band needs one weight per estimator: {w.size} weights for {len(estimators)} estimators")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise SceneError(f"band weights must be finite, >= 0 and not all zero, got {w.tolist()}")
    w = w / w.sum()

    def estimator(values):
        points = [(wk, est(values)) for wk, est in zip(w, estimators) if wk > 0]
        out = {}
        for key, err in (("objective", "objective_stderr"), ("gradient", "gradient_stderr"),
                         ("damping", "damping_stderr")):
            mean = sum(wk * np.asarray(e.get(key, e.get("objective")), np.float64) for wk, e in points)
            var = sum((wk * np.asarray(e.get(err, e.get("objective_stderr")), np.float64)) ** 2 for wk, e in points)
            out[key], out[err] = mean.tolist(), np.sqrt(var).tolist()
        return out

    return estimator
