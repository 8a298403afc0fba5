"""Damper design on the engineer's scene: choose a cavity, a fill and grains for the most
damping per added mass, at one drive or over a band of drives.

The design is a set of keyword arguments of :func:`granjax.cavity_scene` (``base``) of which
some continuous ones are the design parameters (:data:`PARAMETERS`). Each estimate makes every
member afresh from its seed's recipe at its own parameters (a particle damper's bed is dense,
so mapping one bed onto another cavity, as :mod:`granjax.sensitivity` does for the paper's
dilute one, would press grains into each other), lets it settle ``Ensemble.settle`` cycles
and averages over ``Ensemble.average`` cycles. Gradients are central differences, seed by
seed (both sides of a difference start from the same seed), with their standard errors over
the seeds: the loop (:func:`granjax.optimise.optimise`) holds a parameter whose gradient is
within its noise and stops on an optimum. :func:`scan` is the brute-force reference.

Objectives (:data:`OBJECTIVES`), from :class:`granjax.ContainerResponse`:
``specific_damping`` c_eff / M (1/s: the viscous damping coefficient per gram of grains),
``loss_factor`` eta, ``power`` the mean dissipated power (erg/s), and ``damping`` the paper's
b (1/s).
"""
from __future__ import annotations

import dataclasses
import inspect
import math
from typing import Callable, Optional, Sequence

import numpy as np

from .cavity import cavity_scene
from .damper import container_response
from .engine import run_scenes
from .ensemble import Ensemble
from .errors import SceneError
from .files import StoreLock
from .observables import damping
from .optimise import LoopOptions, band_estimator, optimise

OBJECTIVES = ("specific_damping", "loss_factor", "power", "damping")
# Continuous keyword arguments of cavity_scene a design may change, and the relative step of
# their central differences. grain_radius is the mean radius (the radius range scaled with it);
# a fill fraction or mass ratio is rounded to whole grains (a step of at least one grain).
PARAMETERS = ("length", "width", "fill_fraction", "mass_ratio", "grain_radius")
# A cavity's bed from its seeded start: 4 seeds, settled 4 cycles, averaged over 8.
DEFAULT_ENSEMBLE = Ensemble((0, 1, 2, 3), settle=4, average=8)
DEFAULT_REL_STEP = {"length": 0.1, "width": 0.1, "fill_fraction": 0.15, "mass_ratio": 0.15, "grain_radius": 0.1}


def member_options(base: dict, values: dict) -> dict:
    """cavity_scene's keyword arguments of the design ``values`` on ``base``.

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments of the base design.
      values: {design parameter (:data:`PARAMETERS`): value} (cm for lengths and radii).

    Returns:
      the keyword arguments, ``base`` updated (an unknown parameter: SceneError).
    """
    options = dict(base)
    for name, value in values.items():
        if name not in PARAMETERS:
            raise SceneError(f"unknown design parameter {name!r}: one of {', '.join(PARAMETERS)}", field="params")
        if name == "grain_radius":
            lo, hi = options.get("radius_range", inspect.signature(cavity_scene).parameters["radius_range"].default)
            scale = value / (0.5 * (lo + hi))
            options["radius_range"] = (lo * scale, hi * scale)
        elif name in ("fill_fraction", "mass_ratio"):
            for other in ("n_grains", "fill_fraction", "mass_ratio"):
                options.pop(other, None)
            options[name] = value
        else:
            options[name] = value
    return options


def parameter_value(base: dict, name: str) -> float:
    """The value of design parameter ``name`` in ``base`` (cavity_scene's defaults where unset).

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments.
      name: one of :data:`PARAMETERS` (grain_radius: the radius range's midpoint).

    Returns:
      the value (cm for lengths and radii); SceneError where neither base nor a default sets it.
    """
    defaults = {k: p.default for k, p in inspect.signature(cavity_scene).parameters.items()
                if p.default is not inspect.Parameter.empty}
    if name == "grain_radius":
        lo, hi = base.get("radius_range", defaults["radius_range"])
        return 0.5 * (lo + hi)
    value = base.get(name, defaults.get(name))
    if value is None:
        raise SceneError(f"the design starts from no {name}: give it in the base options", field=name)
    return float(value)


def objective_of(result, objective: str, ensemble: Ensemble) -> float:
    """The objective of one member's run over its averaging window.

    Args:
      result: the member's :class:`granjax.RunResult`.
      objective: one of :data:`OBJECTIVES`.
      ensemble: its :class:`granjax.Ensemble` (the window: ``settle`` then ``average`` cycles).

    Returns:
      the objective: damping b (1/s), c_eff / M (1/s), the loss factor or the power (erg/s).
    """
    window = dict(discard_cycles=ensemble.settle, cycles=ensemble.average)
    if objective == "damping":
        return float(damping(result, **window)["damping"])
    r = container_response(result, **window)
    return {"specific_damping": r.c_eff_per_mass, "loss_factor": r.loss_factor, "power": r.power}[objective]


class Runner:
    """Runs members in batches of one static configuration and counts the particle-steps
    spent (``particle_steps``): the cost a design is compared by."""

    def __init__(self):
        self.particle_steps = 0

    def values(self, scenes: Sequence, objective: str, ensemble: Ensemble) -> np.ndarray:
        """The objective of every scene (NaN where a member went unstable), in order."""
        out = np.full(len(scenes), np.nan)
        groups: dict = {}
        for k, s in enumerate(scenes):
            key = (dataclasses.replace(s.config, cutoff=0.0), s.steps_per_cycle)
            groups.setdefault(key, []).append(k)
        for members in groups.values():
            batch = run_scenes([scenes[k] for k in members], cycles=ensemble.cycles)
            for k, result, failure in zip(members, batch.results, batch.failures):
                self.particle_steps += scenes[k].n_grains * scenes[k].steps_per_cycle * ensemble.cycles
                if failure is None:
                    out[k] = objective_of(result, objective, ensemble)
        return out


def _mean_and_stderr(per_seed: np.ndarray) -> tuple:
    ok = per_seed[np.isfinite(per_seed)]
    if len(ok) < 2:
        raise SceneError("fewer than 2 seeds gave a value (members went unstable or grains never met the walls)")
    return float(ok.mean()), float(ok.std(ddof=1) / math.sqrt(len(ok)))


def cavity_estimator(base: dict, names, objective: str, ensemble: Ensemble, *, rel_step=None,
                     runner: Optional[Runner] = None) -> Callable:
    """The estimator :func:`granjax.optimise.optimise` climbs: the objective and its gradient
    by central differences at a design, all members of all seeds as batches.

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments of the base design.
      names: the design parameters varied (:data:`PARAMETERS`).
      objective: one of :data:`OBJECTIVES`.
      ensemble: the seeds and cycles of every estimate.
      rel_step: {name: relative difference step} (default :data:`DEFAULT_REL_STEP`).
      runner: the :class:`Runner` that runs the members (None: a new one).

    Returns:
      estimator(values) -> {"objective", "objective_stderr", "gradient", "gradient_stderr"}, the
      gradient per unit of each parameter; its ``runner`` attribute is the runner.
    """
    steps = {n: (rel_step or {}).get(n, DEFAULT_REL_STEP[n]) for n in names}
    runner = runner or Runner()

    def estimator(values):
        designs = [dict(values)]
        for n in names:
            h = steps[n] * abs(values[n])
            designs += [{**values, n: values[n] + h}, {**values, n: values[n] - h}]
        scenes = [cavity_scene(**member_options(base, d), seed=s) for d in designs for s in ensemble.seeds]
        f = runner.values(scenes, objective, ensemble).reshape(len(designs), len(ensemble.seeds))
        objective_mean, objective_err = _mean_and_stderr(f[0])
        grads, errs = [], []
        for k, n in enumerate(names):
            h = steps[n] * abs(values[n])
            g, e = _mean_and_stderr((f[1 + 2 * k] - f[2 + 2 * k]) / (2 * h))
            grads.append(g)
            errs.append(e)
        return {"objective": objective_mean, "objective_stderr": objective_err, "gradient": grads,
                "gradient_stderr": errs}

    estimator.runner = runner
    return estimator


def scan(base: dict, name: str, values: Sequence[float], objective: str, ensemble: Ensemble,
         runner: Optional[Runner] = None) -> list:
    """The brute-force reference: the objective at each value of one parameter (the rest as in
    ``base``), mean and standard error over the ensemble's seeds, every member one batch.

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments of the base design.
      name, values: the design parameter and its values (its unit: cm for lengths).
      objective: one of :data:`OBJECTIVES`.
      ensemble: the seeds and cycles of every point.
      runner: the :class:`Runner` (None: a new one).

    Returns:
        [{name: value, "objective": mean, "stderr": standard error, "per_seed": [...]}, ...]
    """
    runner = runner or Runner()
    scenes = [cavity_scene(**member_options(base, {name: v}), seed=s) for v in values for s in ensemble.seeds]
    f = runner.values(scenes, objective, ensemble).reshape(len(values), len(ensemble.seeds))
    rows = []
    for v, per_seed in zip(values, f):
        mean, err = _mean_and_stderr(per_seed)
        rows.append({name: float(v), "objective": mean, "stderr": err, "per_seed": per_seed.tolist()})
    return rows


def band_of(base: dict, band: Optional[Sequence]) -> tuple:
    """(base options per drive point, weights): ``band`` lists drive points as dicts of
    cavity_scene's drive options (frequency and one of velocity, amplitude, gamma) with a
    ``weight``; None: the base's drive alone.

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments of the base design.
      band: the drive points (Hz; cm/s, cm or Gamma), each with an optional ``weight`` (1).

    Returns:
      (list of keyword arguments, list of weights); an empty band: SceneError.
    """
    if band is None:
        return [base], [1.0]
    if not band:
        raise SceneError("a band needs at least one drive point", field="band")
    points, weights = [], []
    for point in band:
        point = dict(point)
        weights.append(point.pop("weight", 1.0))
        drive = {k: base[k] for k in base if k not in ("frequency", "velocity", "amplitude", "gamma")}
        points.append({**drive, **point})
    return points, weights


def design_cavity(base: dict, params: Sequence[str], bounds: dict, *, objective: str = "specific_damping",
                  ensemble: Ensemble = DEFAULT_ENSEMBLE, band: Optional[Sequence] = None, start: Optional[dict] = None,
                  rel_step=None, store: Optional[str] = None, lock: bool = True,
                  loop: LoopOptions = LoopOptions()) -> dict:
    """Maximise ``objective`` over ``params`` within ``bounds`` ({name: (lo, hi)}), from
    ``start`` (default: the base's values), at the base's drive or averaged over ``band``.

    Args:
        base: keyword arguments of :func:`granjax.cavity_scene` (the design's fixed options).
        params, bounds, start: the design parameters (:data:`PARAMETERS`), their bounds, the first iterate.
        objective: one of :data:`OBJECTIVES`.
        ensemble: the seeds and cycles of every estimate.
        band: drive points with weights (:func:`band_of`); the objective is their weighted mean.
        rel_step: relative central-difference steps by name (default :data:`DEFAULT_REL_STEP`).
        store: a design store, written after every iteration and resumed from; its writer lock
            (:class:`granjax.files.StoreLock`) is held from before it is read to the end
            (``lock=False``: the caller holds it).
        loop: the loop's options (:class:`granjax.optimise.LoopOptions`).

    Returns:
        the loop's result with ``particle_steps`` (the cost) and ``problem`` (what defines it).
    """
    names = tuple(params)
    if ensemble.spinup:
        raise SceneError("a cavity's members are each made afresh from their seed: its ensemble takes no spinup "
                         f"(settle is each fresh bed's), got spinup={ensemble.spinup}", field="spinup")
    if objective not in OBJECTIVES:
        raise SceneError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}", field="objective")
    start = {n: parameter_value(base, n) for n in names} if start is None else dict(start)
    lo, hi = checked_bounds(names, bounds, start)
    points, weights = band_of(base, band)
    runner = Runner()
    estimators = [cavity_estimator(p, names, objective, ensemble, rel_step=rel_step, runner=runner) for p in points]
    check_corners(points, names, lo, hi, ensemble, rel_step)
    estimator = estimators[0] if band is None else band_estimator(estimators, weights)
    meta = {"base": {k: v if isinstance(v, (int, float, str, bool, type(None))) else list(v) for k, v in base.items()},
            "objective": objective, "seeds": list(ensemble.seeds), "settle": ensemble.settle,
            "average": ensemble.average, "band": band and [dict(b) for b in band], "rel_step": rel_step}
    held = StoreLock(store).acquire() if store is not None and lock else None
    try:
        out = optimise(estimator, names, lo, hi, [start[n] for n in names], loop=loop, store=store, meta=meta)
    finally:
        if held is not None:
            held.release()
    return dict(out, particle_steps=runner.particle_steps, problem=meta)


def widened_corners(names, lo, hi, rel_step=None) -> list:
    """Every corner of the bounds' box widened by the central differences' steps (a member at a
    bound lies a step beyond it), as {name: value} dicts: the extremes an estimate can reach.

    Args:
      names: the design parameters.
      lo, hi: their lower and upper bounds, in the parameters' units.
      rel_step: {name: relative difference step} (default :data:`DEFAULT_REL_STEP`).

    Returns:
      the 2^len(names) corners, each {name: value}.
    """
    import itertools

    steps = [(rel_step or {}).get(n, DEFAULT_REL_STEP[n]) for n in names]
    sides = [(a * (1 - h), z * (1 + h)) for a, z, h in zip(lo, hi, steps)]
    return [dict(zip(names, corner)) for corner in itertools.product(*sides)]


def check_corners(points, names, lo, hi, ensemble: Ensemble, rel_step=None) -> None:
    """Make every seed's scene at every widened corner (:func:`widened_corners`) at every drive
    point: a fill that cannot be placed there (or any other refusal) is refused before any
    compute rather than iterations into the design.

    Args:
      points: the drive points' keyword arguments (:func:`band_of`).
      names, lo, hi: the design parameters and their bounds.
      ensemble: the seeds.
      rel_step: {name: relative difference step} (default :data:`DEFAULT_REL_STEP`).

    Raises:
      SceneError: a scene that cannot be made, with the corner and seed.
    """
    for p in points:
        for corner in widened_corners(names, lo, hi, rel_step):
            for seed in ensemble.seeds:
                try:
                    cavity_scene(**member_options(p, corner), seed=seed)
                except SceneError as e:
                    where = ", ".join(f"{n} = {v:.4g}" for n, v in corner.items())
                    raise SceneError(f"at the bounds' corner {where} (widened by the difference steps), seed {seed}: "
                                     f"{e}", field="bounds") from None


def checked_bounds(names, bounds: dict, start: dict) -> tuple:
    """(lower, upper) lists, the start inside them, else a SceneError before any compute.

    Args:
      names: the design parameters.
      bounds: {name: (lo, hi)}, 0 < lo < hi, in the parameters' units.
      start: {name: value}, the start design.

    Returns:
      (lower bounds, upper bounds) in ``names``' order.
    """
    if set(bounds) != set(names):
        raise SceneError(f"give bounds (lo, hi) for each of {', '.join(names)}", field="bounds")
    lo, hi = [float(bounds[n][0]) for n in names], [float(bounds[n][1]) for n in names]
    for n, a, z in zip(names, lo, hi):
        if not (math.isfinite(a) and math.isfinite(z) and 0 < a < z):
            raise SceneError(f"bounds of {n}: need 0 < lower < upper, got ({a:g}, {z:g})", field="bounds")
        if not a <= start[n] <= z:
            raise SceneError(f"bounds of {n}: the start {start[n]:g} lies outside ({a:g}, {z:g})", field="bounds")
    return lo, hi


def confirm(base: dict, baseline: dict, optimum: dict, objective: str, ensemble: Ensemble) -> dict:
    """The optimum against the baseline by forward runs on the ensemble's (fresh) seeds, both
    designs of a seed in one batch: their means and standard errors, and the gain
    optimum / baseline with its standard error (delta method, the seeds' paired covariance).

    Args:
      base: :func:`granjax.cavity_scene`'s keyword arguments.
      baseline, optimum: the two designs, {name: value}.
      objective: one of :data:`OBJECTIVES`.
      ensemble: the fresh seeds and the cycles.

    Returns:
      {"baseline", "optimum", "baseline_objective", "baseline_stderr", "optimum_objective",
      "optimum_stderr", "gain", "gain_stderr", "seeds", "per_seed"}; fewer than 2 seeds that ran
      through both designs: SceneError.
    """
    scenes = [cavity_scene(**member_options(base, d), seed=s) for s in ensemble.seeds for d in (baseline, optimum)]
    f = Runner().values(scenes, objective, ensemble).reshape(len(ensemble.seeds), 2)
    f = f[np.all(np.isfinite(f), 1)]
    if len(f) < 2:
        raise SceneError("fewer than 2 fresh seeds ran through both designs: no confirmation")
    m0, m1 = f.mean(0)
    cov = np.cov(f.T, ddof=1) / len(f)
    gain = m1 / m0 if m0 != 0 else math.nan
    var = gain**2 * (cov[1, 1] / m1**2 + cov[0, 0] / m0**2 - 2 * cov[0, 1] / (m0 * m1)) if m0 and m1 else math.nan
    return {"baseline": dict(baseline), "optimum": dict(optimum), "baseline_objective": float(m0),
            "baseline_stderr": float(math.sqrt(cov[0, 0])), "optimum_objective": float(m1),
            "optimum_stderr": float(math.sqrt(cov[1, 1])), "gain": float(gain),
            "gain_stderr": float(math.sqrt(max(var, 0.0))) if var == var else math.nan,
            "seeds": list(ensemble.seeds), "per_seed": f.tolist()}
