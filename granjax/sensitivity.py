"""Sensitivities of the damping b to the scene's parameters, with error bars that can be trusted.

Why not ``jax.grad`` through the run: the bed is chaotic. The tangent dx/dtheta grows about
23 e-folds per drive cycle at (20 Hz, 600 cm/s); forward-mode AD and finite differences
agree within 1 % only up to about 0.4 cycle, and over one cycle AD is 10 to 1e7 times any real
slope of the cycle-averaged b. A derivative over a short window is the partial derivative with
the bed's state frozen, not the steady-state d<b>/d theta (docs/sensitivity.md).

The estimator here (:func:`sensitivity`): for each seed, spin the bed up once at the base
parameters from the standard fluidized start, then run the base and the 2 P perturbed copies
(theta +- h for each of P parameters) from that same state as one batch
(:func:`granjax.run_scenes`: common random numbers), let each settle ``settle`` cycles and
average b (:func:`granjax.damping`) over ``average`` cycles (the seeds and cycles of a
:class:`granjax.Ensemble`; the result a :class:`SensitivityResult`). Central differences per seed;
mean and standard error over seeds; the curvature (b(+h) + b(-h) - 2 b(0)) / h^2 from the same
runs says how far the step reaches into the nonlinear range.

The guarded AD path is also here: :func:`window_damping` (pure, checkpointed), the measured
tangent growth (:func:`lyapunov_growth`) and :func:`check_ad_window`, which refuses an AD window
past the horizon where AD and finite differences agree.
"""
from __future__ import annotations

import dataclasses
import math
import time as _time
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .build import cavity_axis, check_value, paper_scene, with_parameter  # noqa: F401  (check_value: the CLI's bounds)
from .engine import run, run_scenes
from .ensemble import Ensemble, refuse_loose_keywords
from .observables import damping
from .scene import Scene, SceneError
from .simulate import SimulationError, init_state, step

# Parameters b can be differentiated by, and the relative step h / theta used by default: wide
# enough that the change of b stands out of the seed-to-seed noise, small enough for the
# curvature term to stay below it (both reported).
PARAMETERS = ("amplitude", "frequency", "gamma_n", "gamma_s", "mu", "modulus", "box_side", "wall_radius",
              "radius_scale", "length", "width")
DEFAULT_REL_STEP = {"amplitude": 0.15, "frequency": 0.15, "gamma_n": 0.3, "gamma_s": 0.3, "mu": 0.3,
                    "modulus": 0.3, "box_side": 0.1, "wall_radius": 0.3, "radius_scale": 0.05, "length": 0.1,
                    "width": 0.1}
MAX_REL_STEP = 0.5
# Cycles a perturbed copy settles before b is averaged: the bed's response to a parameter change
# takes 10-12 drive cycles at (20 Hz, 600 cm/s) (gamma_n's instantaneous effect decays, the
# amplitude's grows, to the steady state of a bed made afresh at the new value; measured by
# experiments/sensitivity_check.py, docs/sensitivity.md). Shorter settling gives the transient.
DEFAULT_DISCARD = 12
# Measured at (20 Hz, 600 cm/s), paper scene, float64: AD and central differences agree within
# 1 % up to about 0.4 cycle at a growth of about 23 e-folds a cycle, i.e. about 9 e-folds of the
# tangent. An AD window whose measured growth exceeds this is refused (check_ad_window).
AD_HORIZON_EFOLDS = 9.0
# The estimator's runs by default: 8 seeds spun up 10 cycles, each member settled
# DEFAULT_DISCARD cycles and averaged over 4.
DEFAULT_ENSEMBLE = Ensemble(seeds=8, settle=DEFAULT_DISCARD, average=4, spinup=10)


# --- parameters of a scene --------------------------------------------------------------


def parameter_value(scene: Scene, name: str) -> float:
    """The current value of parameter ``name`` in ``scene`` (radius_scale: 1).

    Args:
      scene, name: the scene; a parameter of :data:`PARAMETERS`.

    Returns:
      its value, in its unit (CGS)."""
    check_names([name])
    if name == "radius_scale":
        return 1.0
    if name in ("length", "width"):
        return float(getattr(scene.params, ("box_side", "box_height")[cavity_axis(scene, name)]))
    return float(getattr(scene.params, name))


def check_names(names) -> tuple:
    names = tuple(names)
    if not names:
        raise SceneError("name at least one parameter")
    for name in names:
        if name not in PARAMETERS:
            raise SceneError(f"unknown parameter {name!r}: one of {', '.join(PARAMETERS)}")
    if len(set(names)) != len(names):
        raise SceneError(f"a parameter is named twice in {', '.join(names)}")
    return names


def at_state(scene: Scene, state) -> Scene:
    """``scene`` starting from ``state``'s disks (a spun-up bed). A run from it starts at t = 0,
    which after whole drive cycles is the same drive phase.

    Args:
      scene, state: the scene; the :class:`granjax.State` whose disks it takes.

    Returns:
      the :class:`granjax.Scene`."""
    return scene.replace(position=np.asarray(state.position, np.float64),
                         velocity=np.asarray(state.velocity, np.float64),
                         spin=np.asarray(state.spin, np.float64))


def members(start: Scene, names: Sequence[str], steps: dict) -> list:
    """The 2 P + 1 scenes of one seed: the base, then theta + h and theta - h of each parameter
    (absolute steps ``steps[name]``), all from ``start``'s disks.

    Args:
      start, names, steps: the seed's bed; the P parameters; {name: h}, in their units.

    Returns:
      the list of scenes."""
    out = [start]
    for name in names:
        theta = parameter_value(start, name)
        out += [with_parameter(start, name, theta + steps[name]), with_parameter(start, name, theta - steps[name])]
    return out


# --- the estimator's result ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ParameterSensitivity:
    """d b / d theta of one parameter, from a central difference seed by seed (:func:`central_estimates`).

    Fields: ``value`` (the mean over seeds) and its ``stderr``; the ``elasticity``
    (theta / <b_0>) d b / d theta and its ``elasticity_stderr``; ``per_seed``, the seeds'
    differences; ``theta``, the base value; ``step``, the absolute step h; the ``curvature``
    (b(+h) + b(-h) - 2 b_0) / h^2 and its ``curvature_stderr``; ``b_plus``, ``b_minus``, the
    mean b at theta + h and theta - h.
    """

    value: float
    stderr: float
    elasticity: float
    elasticity_stderr: float
    per_seed: tuple
    theta: float
    step: float
    curvature: float
    curvature_stderr: float
    b_plus: float
    b_minus: float

    def as_dict(self) -> dict:
        return {**dataclasses.asdict(self), "per_seed": list(self.per_seed)}


@dataclasses.dataclass(frozen=True)
class SensitivityResult:
    """The damping's sensitivities at a drive point (:func:`sensitivity`, :func:`estimate`).

    Fields: ``damping`` <b_0> (1/s) over the seeds that ran and its ``damping_stderr``;
    ``parameters`` ({name: :class:`ParameterSensitivity`}); ``method`` (one sentence);
    ``seeds`` (those that ran through) and ``failed_seeds`` (left out: a member failed); the
    cycles ``settle``, ``average`` and ``spinup`` (:class:`granjax.Ensemble`'s);
    ``per_seed_damping`` (b_0 per seed); ``wall_seconds``; the drive ``frequency`` (Hz) and
    ``velocity`` (cm/s), None for an estimate from given starts.
    """

    damping: float
    damping_stderr: float
    parameters: dict
    method: str
    seeds: tuple
    failed_seeds: tuple
    settle: int
    average: int
    spinup: int
    per_seed_damping: tuple
    wall_seconds: float
    frequency: Optional[float] = None
    velocity: Optional[float] = None

    def as_dict(self) -> dict:
        """The result as plain JSON values: what ``granjax sensitivity --json`` prints (the
        cycles as ``cycles``: ``discard`` (the settle), ``average``, ``spinup``)."""
        out = {"damping": self.damping, "damping_stderr": self.damping_stderr,
               "sensitivity": {n: p.as_dict() for n, p in self.parameters.items()}, "method": self.method,
               "seeds": list(self.seeds), "failed_seeds": list(self.failed_seeds),
               "cycles": {"discard": self.settle, "average": self.average, "spinup": self.spinup},
               "per_seed_damping": list(self.per_seed_damping), "wall_seconds": self.wall_seconds}
        if self.frequency is not None:
            out.update(frequency=self.frequency, velocity=self.velocity)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "SensitivityResult":
        """The result of :meth:`as_dict`'s ``values`` (as read back from its JSON)."""
        cycles = values["cycles"]
        parameters = {n: ParameterSensitivity(**{**p, "per_seed": tuple(p["per_seed"])})
                      for n, p in values["sensitivity"].items()}
        return cls(damping=values["damping"], damping_stderr=values["damping_stderr"], parameters=parameters,
                   method=values["method"], seeds=tuple(values["seeds"]), failed_seeds=tuple(values["failed_seeds"]),
                   settle=cycles["discard"], average=cycles["average"], spinup=cycles["spinup"],
                   per_seed_damping=tuple(values["per_seed_damping"]), wall_seconds=values["wall_seconds"],
                   frequency=values.get("frequency"), velocity=values.get("velocity"))


# --- the estimator ------------------------------------------------------------------------


def central_estimates(b, steps: dict, names: Sequence[str], theta: dict) -> dict:
    """Sensitivities from a (K, 2 P + 1) table of b (rows seeds; columns base, +h, -h per parameter).

    Per seed (b(+h) - b(-h)) / (2 h); the mean over seeds and its standard error
    std(ddof=1) / sqrt(K); the elasticity theta / <b_0> d b / d theta; the curvature
    (b(+h) + b(-h) - 2 b_0) / h^2 with its standard error.

    Args:
      b: the table of damping rates, 1/s.
      steps, names, theta: {name: h}, the P parameters in the table's order, {name: base value}.

    Returns:
      {"damping", "damping_stderr", "sensitivity": {name: {"value", "stderr", "elasticity", ...}}}."""
    b = np.asarray(b, np.float64)
    k = b.shape[0]
    if b.ndim != 2 or b.shape[1] != 2 * len(names) + 1:
        raise SceneError(f"expected a (seeds, {2 * len(names) + 1}) table of b, got shape {b.shape}")
    if k < 2:
        raise SceneError("a standard error over seeds needs at least 2 seeds")
    base = b[:, 0]
    b0, b0_err = float(base.mean()), float(base.std(ddof=1) / math.sqrt(k))
    out = {}
    for n, name in enumerate(names):
        h = float(steps[name])
        plus, minus = b[:, 1 + 2 * n], b[:, 2 + 2 * n]
        per_seed = (plus - minus) / (2.0 * h)
        curv = (plus + minus - 2.0 * base) / h**2
        value = float(per_seed.mean())
        out[name] = {
            "value": value,
            "stderr": float(per_seed.std(ddof=1) / math.sqrt(k)),
            "elasticity": theta[name] / b0 * value,
            "elasticity_stderr": abs(theta[name] / b0) * float(per_seed.std(ddof=1) / math.sqrt(k)),
            "per_seed": per_seed.tolist(),
            "theta": theta[name],
            "step": h,
            "curvature": float(curv.mean()),
            "curvature_stderr": float(curv.std(ddof=1) / math.sqrt(k)),
            "b_plus": float(plus.mean()),
            "b_minus": float(minus.mean()),
        }
    return {"damping": b0, "damping_stderr": b0_err, "sensitivity": out}


def spun_up(frequency: float, velocity: float, seeds: Sequence[int], spinup: int, **scene_kw) -> list:
    """One scene per seed whose disks are the bed after ``spinup`` cycles at the base
    parameters from the standard fluidized start (``paper_scene(seed=s)``).

    Args:
      frequency, velocity: the drive, Hz and cm/s (A omega).
      seeds, spinup: the seeds; the cycles each bed runs (0: the fresh start).
      scene_kw: further :func:`granjax.paper_scene` options.

    Returns:
      the scenes, in ``seeds``' order."""
    starts = []
    for s in seeds:
        scene = paper_scene(frequency, velocity, seed=int(s), **scene_kw)
        starts.append(at_state(scene, run(scene, cycles=spinup).state) if spinup else scene)
    return starts


def steps_for(starts: Sequence[Scene], names, rel_step) -> dict:
    """Absolute steps h per parameter from relative ones (a number for all, or a dict).

    Args:
      starts, names, rel_step: the beds (the first gives theta); the parameters; h / theta (None: the defaults).

    Returns:
      {name: h}, in the parameters' units."""
    out = {}
    for name in names:
        rel = rel_step.get(name, DEFAULT_REL_STEP[name]) if isinstance(rel_step, dict) else (
            DEFAULT_REL_STEP[name] if rel_step is None else rel_step)
        if isinstance(rel, bool) or not (isinstance(rel, (int, float)) and 0 < rel <= MAX_REL_STEP):
            raise SceneError(f"relative step for {name} must lie in (0, {MAX_REL_STEP}], got {rel!r}")
        theta = parameter_value(starts[0], name)
        if theta == 0:
            raise SceneError(f"{name} is 0 at the base point: a relative step means nothing there")
        out[name] = rel * abs(theta)
    return out


def estimate(starts: Sequence[Scene], names, *, ensemble: Ensemble = DEFAULT_ENSEMBLE, rel_step=None,
             steps: Optional[dict] = None) -> SensitivityResult:
    """Central-difference sensitivities from prepared starts: per seed one batch of 2 P + 1
    members, b over ``ensemble.average`` cycles after ``ensemble.settle``.

    Args:
        starts: one scene per seed of ``ensemble``, in its order, its disks the bed after
            ``ensemble.spinup`` cycles (:func:`spun_up`).
        names: the parameters (:data:`PARAMETERS`).
        ensemble: the seeds and cycles (:class:`granjax.Ensemble`).
        rel_step: h / theta, a number for all or a dict by name (default :data:`DEFAULT_REL_STEP`).
        steps: absolute steps by name, instead of ``rel_step``.

    Returns:
        A :class:`SensitivityResult` without a drive; a seed with a failed member is left out
        (listed in ``failed_seeds``).
    """
    names = check_names(names)
    if [s.seed for s in starts] != list(ensemble.seeds):
        raise SceneError(f"the starts' seeds {[s.seed for s in starts]} are not the ensemble's "
                         f"{list(ensemble.seeds)}: make them with spun_up(..., ensemble.seeds, ensemble.spinup)",
                         field="seeds")
    steps = steps_for(starts, names, rel_step) if steps is None else steps
    theta = {name: parameter_value(starts[0], name) for name in names}
    table, failed, t0 = [], [], _time.perf_counter()
    for start in starts:
        br = run_scenes(members(start, names, steps), cycles=ensemble.cycles)
        if any(f is not None for f in br.failures):
            failed.append(start.seed)
            continue
        table.append([damping(r, discard_cycles=ensemble.settle, cycles=ensemble.average)["damping"]
                      for r in br.results])
    if len(table) < 2:
        raise SimulationError(f"members of {len(failed)} seeds failed: fewer than 2 seeds left", step=0, time=0.0,
                              state=None, fault_code=0)
    out = central_estimates(np.asarray(table), steps, names, theta)
    return SensitivityResult(
        damping=out["damping"], damping_stderr=out["damping_stderr"],
        parameters={n: ParameterSensitivity(**{**p, "per_seed": tuple(p["per_seed"])})
                    for n, p in out["sensitivity"].items()},
        method=("central differences, common random numbers: per seed the base and theta +- h of each "
                "parameter from the same spun-up state as one batch"),
        seeds=tuple(s.seed for s in starts if s.seed not in failed), failed_seeds=tuple(failed),
        settle=ensemble.settle, average=ensemble.average, spinup=ensemble.spinup,
        per_seed_damping=tuple(float(row[0]) for row in table), wall_seconds=_time.perf_counter() - t0)


def sensitivity(frequency: float = 20.0, velocity: float = 600.0, params=("gamma_n", "amplitude", "box_side"), *,
                ensemble: Ensemble = DEFAULT_ENSEMBLE, rel_step=None, **scene_kw) -> SensitivityResult:
    """d<b>/d theta of the effective damping at a drive point, with standard errors over seeds.

    Per seed of the ensemble, ``paper_scene(frequency, velocity, seed=s, **scene_kw)`` is spun
    up ``ensemble.spinup`` cycles at the base parameters; then one batch of the base and
    theta +- h of every parameter, settled ``ensemble.settle`` cycles and averaged over
    ``ensemble.average``.

    Args:
        frequency, velocity: the drive point (Hz, cm/s).
        params: the parameters (:data:`PARAMETERS`).
        ensemble: the seeds and cycles (:class:`granjax.Ensemble`; default
            :data:`DEFAULT_ENSEMBLE`: 8 seeds, spinup 10, settle 12, average 4).
        rel_step: h / theta, a number for all or a dict by name (default :data:`DEFAULT_REL_STEP`).
        **scene_kw: options of :func:`granjax.paper_scene`.

    Returns:
        A :class:`SensitivityResult` (``.as_dict()``: the JSON of ``granjax sensitivity --json``).
    """
    names = check_names(params)
    refuse_loose_keywords(scene_kw, "damping_sensitivity")
    t0 = _time.perf_counter()
    starts = spun_up(frequency, velocity, ensemble.seeds, ensemble.spinup, **scene_kw)
    steps_for(starts, names, rel_step)  # refuse a bad step before the batches
    out = estimate(starts, names, ensemble=ensemble, rel_step=rel_step)
    return dataclasses.replace(out, frequency=float(frequency), velocity=float(velocity),
                               wall_seconds=_time.perf_counter() - t0)


# --- the guarded AD path --------------------------------------------------------------------


def window_damping(config, params, state, n_steps: int, chunk: int = 150) -> dict:
    """b over a window of ``n_steps`` steps from ``state`` (pure; jit, jvp and grad apply).

    The run is ``jax.checkpoint``ed chunks of ``chunk`` steps (reverse mode stores one state a
    chunk, not one a step). Only short windows give a meaningful derivative: see
    :func:`check_ad_window`.

    Args:
      config, params, state: the scene's and the window's start state.
      n_steps, chunk: the window's and a checkpointed chunk's steps.

    Returns:
      ``damping`` (dissipated power / (2 <sum m v^2>), container frame, 1/s), ``overflow`` (a neighbour
      list overflowed: contacts were dropped, the value is wrong) and ``fault_code`` (the step's fault bits)."""
    n_chunks, rest = divmod(int(n_steps), int(chunk))

    def steps(s, n):
        return lax.scan(lambda c, _: (step(config, params, c), None), s, None, length=n)[0]

    body = jax.checkpoint(lambda s, _: (steps(s, chunk), None))
    end = lax.scan(body, state, None, length=n_chunks)[0] if n_chunks else state
    end = steps(end, rest) if rest else end
    w0, w1 = state.work, end.work
    dissipated = w1.dissipated - w0.dissipated
    mv2 = w1.mv2_time - w0.mv2_time
    return {"damping": dissipated / (2.0 * mv2), "overflow": end.nbrs.overflowed,
            "fault_code": end.fault_code}


def _tangent_params(params, name):
    zero = jax.tree_util.tree_map(jnp.zeros_like, params)
    return zero.replace(**{name: getattr(params, name)})  # d/d log theta: tangent theta


def lyapunov_growth(scene: Scene, state=None, *, param: str = "gamma_n", cycles: float = 0.25,
                    samples: int = 8) -> dict:
    """The growth rate of the tangent |d x / d log theta| along a rollout from ``state``.

    Forward mode (``jax.jvp``) through ``cycles`` drive cycles split into ``samples`` segments;
    the rate is the least-squares slope of log |tangent| against time over the second half of
    the samples (after the initial transient).

    Args:
      scene, state: a driven scene with the automatic dt; the start (None: its own).
      param: the scalar of Params theta (gamma_n, mu, amplitude, ...).
      cycles, samples: the rollout's drive cycles and its segments (>= 4).

    Returns:
      ``rate`` (1/s), ``efolds_per_cycle``, ``horizon_cycles`` (:data:`AD_HORIZON_EFOLDS` / e-folds a cycle),
      the times (s) and norms."""
    if param not in ("amplitude", "frequency", "gamma_n", "gamma_s", "mu", "modulus", "box_side", "wall_radius"):
        raise SceneError(f"lyapunov_growth: {param!r} is not a scalar of Params")
    if not scene.steps_per_cycle:
        raise SceneError("lyapunov_growth needs a driven scene with the automatic dt")
    if not (isinstance(samples, int) and samples >= 4):
        raise SceneError(f"samples must be a whole number >= 4, got {samples!r}")
    state = init_state(scene) if state is None else state
    seg = max(1, int(round(cycles * scene.steps_per_cycle / samples)))
    config = scene.config

    def positions(params):
        def body(s, _):
            s = lax.scan(lambda c, _: (step(config, params, c), None), s, None, length=seg)[0]
            return s, s.position

        return lax.scan(body, state, None, length=samples)[1]

    _, tangent = jax.jit(lambda p, t: jax.jvp(positions, (p,), (t,)))(scene.params,
                                                                      _tangent_params(scene.params, param))
    norms = np.linalg.norm(np.asarray(tangent, np.float64).reshape(samples, -1), axis=1)
    times = np.arange(1, samples + 1) * seg * float(scene.params.dt)
    late = slice(samples // 2, samples)
    rate = float(np.polyfit(times[late], np.log(np.maximum(norms[late], 1e-300)), 1)[0])
    per_cycle = rate / float(scene.frequency)
    return {"rate": rate, "efolds_per_cycle": per_cycle, "param": param,
            "horizon_cycles": AD_HORIZON_EFOLDS / per_cycle if per_cycle > 0 else math.inf,
            "times": times.tolist(), "norms": norms.tolist()}


def check_ad_window(scene: Scene, n_steps: int, rate: float, *, horizon_efolds: float = AD_HORIZON_EFOLDS) -> float:
    """Refuse (SceneError) an AD window of ``n_steps`` whose tangent would grow more than
    ``horizon_efolds`` e-folds at the measured ``rate`` (1/s, :func:`lyapunov_growth`), past
    which AD and finite differences part.

    Args:
      scene, n_steps: the scene (its dt) and the window's steps.
      rate, horizon_efolds: the tangent's growth (1/s) and the e-folds allowed.

    Returns:
      the window's e-folds."""
    efolds = float(n_steps) * float(scene.params.dt) * float(rate)
    if not math.isfinite(efolds) or efolds > horizon_efolds:
        cycles = n_steps / scene.steps_per_cycle if scene.steps_per_cycle else float("nan")
        raise SceneError(f"an AD window of {n_steps} steps ({cycles:.3g} cycles) grows the tangent {efolds:.3g} "
                         f"e-folds at the measured rate {rate:.4g} 1/s, past the {horizon_efolds:g} e-folds where AD "
                         f"and finite differences agree: AD there is not the damping's sensitivity "
                         f"(use granjax.damping_sensitivity)")
    return efolds


def ad_window_sensitivity(scene: Scene, state, n_steps: int, param: str = "gamma_n", *, rate=None) -> dict:
    """d b / d theta over a short window by forward-mode AD, refused past the AD horizon.

    The frozen-state partial derivative: what b over these ``n_steps`` steps does when theta
    changes and the bed's state at the start is held.

    Args:
      scene, state, n_steps: the scene, the window's start state and its steps.
      param: the scalar of Params theta.
      rate: the tangent growth (1/s), measured by :func:`lyapunov_growth` when not given.

    Returns:
      ``damping`` (1/s), ``value`` (d b / d theta), ``efolds``, ``rate``; an overflow or fault: SimulationError."""
    if rate is None:
        rate = lyapunov_growth(scene, state, param=param)["rate"]
    efolds = check_ad_window(scene, n_steps, rate)
    config = scene.config

    def b_of(value):
        return window_damping(config, scene.params.replace(**{param: value}), state, n_steps)

    value = getattr(scene.params, param)
    out, tangent = jax.jit(lambda v: jax.jvp(b_of, (v,), (jnp.ones_like(v),)))(value)
    if bool(out["overflow"]) or int(out["fault_code"]):
        raise SimulationError(f"the AD window overflowed its neighbour list or faulted (code {int(out['fault_code'])}): "
                              f"the value is not to be trusted", step=0, time=0.0, state=None,
                              fault_code=int(out["fault_code"]))
    return {"damping": float(out["damping"]), "value": float(tangent["damping"]), "efolds": efolds, "rate": rate}
