"""Damper design by gradient: maximise the damping b (or b per gram of grains) at an operating
point over geometry and material parameters within bounds.

Each iteration estimates b and d b / d theta by :func:`granjax.sensitivity.estimate` (central
differences, common random numbers) at the current design, from the same spun-up beds every
iteration (the seeds' start states mapped onto the design: common random numbers across
iterations too). The loop (:func:`granjax.optimise.optimise`) moves only the parameters whose
gradient is significant, halves a parameter's step when its gradient changes sign, and stops
on a test: every gradient within ``z_hold`` standard errors of zero (or pointing out of the box
at a bound), the steps below ``u_tol`` of the range, or the ``max_iterations`` cap (not
converged). The path and the loop's state are written after every iteration to an HDF5 store
(:func:`granjax.io.write_design`, atomic): a run that stops resumes from the last iteration
written. :func:`confirm` then compares the optimum (the iterate where the test held) with the
baseline by forward runs on fresh seeds (paired: both designs from each fresh seed's bed).
"""
from __future__ import annotations

import dataclasses
import math
import time as _time
from typing import Callable, Optional

import numpy as np

from .build import paper_scene, with_parameter
from .engine import run_scenes
from .ensemble import Ensemble, refuse_loose_keywords
from .files import StoreLock
from .io import annotate_design
from .observables import damping
from .optimise import (LoopOptions, band_estimator, optimise, problem_of, refuse_loose_options,  # noqa: F401
                       stored_rows)  # (band_estimator, optimise: the design loop)
from .scene import SceneError
from .sensitivity import DEFAULT_DISCARD, check_names, estimate, parameter_value, spun_up, steps_for

# What a design maximises: the damping b itself (eq. 4, 1/s), or b per gram of grains (a
# lighter fill that damps as much wins; differs from b only where a parameter changes the
# grains' mass: radius_scale).
OBJECTIVES = ("damping", "damping_per_mass")
# A design's runs by default: 4 seeds spun up 5 cycles at the baseline, each estimate's members
# settled DEFAULT_DISCARD cycles and averaged over 4.
DEFAULT_ENSEMBLE = Ensemble(seeds=4, settle=DEFAULT_DISCARD, average=4, spinup=5)
FRESH_SEED = 10_000  # the confirmation's seeds, given as a count: 10000, 10001, ...


def at_design(starts, values: dict) -> list:
    """The starts (spun-up beds) with the design parameters set to ``values``.

    Args:
      starts: the beds' scenes.
      values: {parameter: value} (:func:`granjax.build.with_parameter`'s names and units).

    Returns:
      the changed scenes, in ``starts``' order.
    """
    out = []
    for s in starts:
        for name, v in values.items():
            s = with_parameter(s, name, v)
        out.append(s)
    return out


def grain_mass(scene) -> float:
    """The grains' total mass in g."""
    return float(np.sum(np.asarray(scene.params.mass, np.float64)))


def objective_estimator(starts, names, objective: str = "damping", *, ensemble: Ensemble = DEFAULT_ENSEMBLE,
                        rel_step=None) -> Callable:
    """The estimator :func:`optimise` climbs: b and d b / d theta at a design by
    :func:`granjax.sensitivity.estimate` from ``starts`` mapped onto it (common random
    numbers), turned into ``objective``. For b / M the mass M(theta) is exact (no noise): its
    slope is a central difference over the same steps (M is quadratic in radius_scale, so the
    difference is exact), and d(b/M) = d b / M - b dM / M^2; the standard errors are the
    estimator's divided by M (M carries none).

    Args:
        starts: one spun-up bed per seed of ``ensemble`` (:func:`granjax.sensitivity.spun_up`).
        names: the design parameters.
        objective: one of :data:`OBJECTIVES`.
        ensemble: the seeds and cycles of every estimate (:class:`granjax.Ensemble`).
        rel_step: the central differences' h / theta (:func:`granjax.sensitivity.estimate`).

    Returns:
        ``estimator(values) -> dict`` of ``objective``, ``gradient`` (each with its standard
        error), ``damping`` and ``damping_stderr``.
    """
    if objective not in OBJECTIVES:
        raise SceneError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")

    def estimator(values):
        at = at_design(starts, values)
        out = estimate(at, names, ensemble=ensemble, rel_step=rel_step)
        s = out.parameters
        # radius_scale is relative to the scene it changes (1 in every mapped start): d b / d s
        # of the design is the estimate over the design's s
        per = {n: 1.0 / values[n] if n == "radius_scale" else 1.0 for n in names}
        b, b_err = out.damping, out.damping_stderr
        grad = [s[n].value * per[n] for n in names]
        grad_err = [s[n].stderr * per[n] for n in names]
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
    """(1 - spread, 1 + spread) times each parameter's baseline value.

    Args:
      starts: the beds' scenes (the first gives the baseline).
      names: the design parameters.
      spread: the relative half-width.

    Returns:
      {name: (lo, hi)}, in the parameters' units.
    """
    return {n: ((1 - spread) * parameter_value(starts[0], n), (1 + spread) * parameter_value(starts[0], n))
            for n in names}


def design(frequency: float = 20.0, velocity: float = 300.0, params=("box_side", "wall_radius"), *,
           bounds: Optional[dict] = None, objective: str = "damping", ensemble: Ensemble = DEFAULT_ENSEMBLE,
           rel_step=None, loop: LoopOptions = LoopOptions(), store: Optional[str] = None, confirm_seeds=4,
           **scene_kw) -> "DesignResult":
    """Maximise ``objective`` at a drive point over ``params`` within ``bounds``, confirm the
    optimum against the baseline on fresh seeds.

    Args:
        frequency, velocity: the drive point (Hz, cm/s).
        params, bounds: the design parameters and {name: (lo, hi)} (default the baseline +- 20 %).
        objective: ``damping`` (b) or ``damping_per_mass`` (b per gram of grains).
        ensemble: the seeds and cycles of every estimate (:class:`granjax.Ensemble`; default
            :data:`DEFAULT_ENSEMBLE`: 4 seeds, spinup 5, settle 12, average 4).
        rel_step: the central differences' h / theta (:func:`objective_estimator`).
        loop: the loop's options (:class:`granjax.optimise.LoopOptions`).
        store: the design store, written after every iteration and resumed from.
        confirm_seeds: the confirmation's fresh seeds, a count (10000, 10001, ...) or the seeds;
            their beds run ``spinup + settle`` cycles before the average (:func:`confirm`).
        **scene_kw: options of :func:`granjax.build.paper_scene`.

    Returns:
        A :class:`DesignResult` (``.as_dict()``: the JSON of ``granjax design --json``).
    """
    names = check_names(params)
    refuse_loose_options(scene_kw, "design_damper")
    refuse_loose_keywords(scene_kw, "design_damper")
    if objective not in OBJECTIVES:
        raise SceneError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if bounds is not None and set(bounds) != set(names):
        raise SceneError(f"give bounds (lo, hi) for each of {', '.join(names)}")
    fresh = fresh_ensemble(ensemble, confirm_seeds)
    t0 = _time.perf_counter()
    # everything that can be refused is refused before the spin-up
    first = paper_scene(frequency, velocity, seed=ensemble.seeds[0], **scene_kw)
    baseline = {n: parameter_value(first, n) for n in names}
    lo, hi = _checked_bounds(names, baseline, default_bounds([first], names) if bounds is None else bounds)
    meta = {"frequency": float(frequency), "velocity": float(velocity), "seeds": ",".join(map(str, ensemble.seeds)),
            "spinup": ensemble.spinup, "discard": ensemble.settle, "average": ensemble.average,
            "objective": objective, "rel_step": rel_step, **scene_options(first, scene_kw)}
    problem = problem_of(names, lo, hi, meta=meta, **loop.as_dict())
    lock = StoreLock(store).acquire() if store is not None else None
    try:
        stored_rows(store, problem)  # a store of another problem is refused before the spin-up
        starts = spun_up(frequency, velocity, ensemble.seeds, ensemble.spinup, **scene_kw)
        estimator = objective_estimator(starts, names, objective, ensemble=ensemble, rel_step=rel_step)
        found = optimise(estimator, names, lo, hi, [baseline[n] for n in names], loop=loop, store=store, meta=meta)
        confirmation = confirm(frequency, velocity, baseline, found["optimum"], fresh, objective=objective,
                               **scene_kw)
        if store is not None:
            annotate_design(store, confirmation=confirmation)
    finally:
        if lock is not None:
            lock.release()
    return DesignResult.of(found, problem, ensemble, loop, confirmation, store, _time.perf_counter() - t0)


def fresh_ensemble(ensemble: Ensemble, confirm_seeds) -> Ensemble:
    """The confirmation's runs: ``confirm_seeds`` fresh seeds (a count: :data:`FRESH_SEED`,
    FRESH_SEED + 1, ...; or the seeds themselves) with ``ensemble``'s cycles.

    Args:
      ensemble: the design's :class:`granjax.Ensemble`.
      confirm_seeds: a count or the seeds.

    Returns:
      the :class:`granjax.Ensemble` (fewer than 2 distinct seeds: SceneError).
    """
    seeds = [FRESH_SEED + k for k in range(confirm_seeds)] if isinstance(confirm_seeds, int) else confirm_seeds
    try:
        return dataclasses.replace(ensemble, seeds=seeds)
    except SceneError:
        raise SceneError(f"confirm_seeds: at least 2 distinct non-negative fresh seeds (a count or the seeds), got "
                         f"{confirm_seeds!r}", field="confirm_seeds") from None


def _checked_bounds(names, baseline, bounds):
    """(lower, upper) lists of ``bounds``, refused where not finite, empty or off the baseline."""
    lo = [float(bounds[n][0]) for n in names]
    hi = [float(bounds[n][1]) for n in names]
    for n, a, z in zip(names, lo, hi):
        if not (math.isfinite(a) and math.isfinite(z) and z > a):
            raise SceneError(f"bounds of {n}: the upper must exceed the lower, got ({a:g}, {z:g})")
        if not a <= baseline[n] <= z:
            raise SceneError(f"bounds of {n}: the baseline {baseline[n]:g} lies outside ({a:g}, {z:g})")
    return lo, hi


def scene_options(scene, scene_kw) -> dict:
    """The scene options of a design as stored with it: the grains, the dtype and every other
    option given (plain JSON values).

    Args:
      scene: the base scene.
      scene_kw: the scene options given.

    Returns:
      {option: value}, values that are not plain numbers, strings or None as their repr.
    """
    options = {k: (v if isinstance(v, (int, float, str, bool)) or v is None else repr(v))
               for k, v in sorted(scene_kw.items())}
    options.update(n_grains=int(scene.n_grains), dtype=str(scene.config.dtype))
    return options


def confirm(frequency, velocity, baseline: dict, optimum: dict, ensemble: Ensemble, *, objective: str = "damping",
            **scene_kw) -> dict:
    """b of the baseline and of the optimum by independent forward runs on fresh seeds: each
    design's bed made afresh at its own parameters (the seed's fluidized start mapped onto
    it), both designs of a seed as one batch. With ``damping_per_mass`` the gain is that of
    b / M (M exact).

    Args:
        frequency, velocity: the drive point (Hz, cm/s).
        baseline, optimum: the two designs, {name: value}.
        ensemble: the fresh seeds; each bed runs ``spinup + settle`` cycles, then b is
            averaged over ``average``.
        objective: ``damping`` or ``damping_per_mass``.
        **scene_kw: options of :func:`granjax.build.paper_scene`.

    Returns:
        The designs' mean b and standard errors, their objectives, the gain optimum /
        baseline of the objective and its standard error (delta method with the paired
        covariance), the seeds and b per seed (baseline, optimum).
    """
    starts = [paper_scene(frequency, velocity, seed=int(s), **scene_kw) for s in ensemble.seeds]
    settle, average = ensemble.spinup + ensemble.settle, ensemble.average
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
            "seeds": [int(x) for x in ensemble.seeds],
            "per_seed": b.tolist()}


@dataclasses.dataclass(frozen=True)
class DesignResult:
    """A design of the paper's box (:func:`design`).

    Fields: the drive ``frequency`` (Hz) and ``velocity`` (cm/s); the design ``params``, the
    ``objective`` and the ``bounds`` ({name: (lo, hi)}); the ``ensemble`` and the ``loop``'s
    options it ran with; how the loop ended (``converged``, ``stopped_because``); the
    ``optimum`` ({name: value}, the iterate where the test held), its ``optimum_iteration``,
    ``optimum_objective`` and ``optimum_stderr``; the ``path`` (a dict per iteration: theta,
    objective, damping, gradient (each with its standard error), step_size by name and who was
    ``held``); the ``confirmation`` on fresh seeds (:func:`confirm`); the ``store``;
    ``wall_seconds``; and, for a 1-D interior optimum, ``optimum_location_stderr``.
    """

    frequency: float
    velocity: float
    params: tuple
    objective: str
    bounds: dict
    ensemble: Ensemble
    loop: LoopOptions
    converged: bool
    stopped_because: str
    optimum: dict
    optimum_iteration: int
    optimum_objective: float
    optimum_stderr: float
    path: tuple
    confirmation: dict
    store: Optional[str]
    wall_seconds: float
    optimum_location_stderr: Optional[dict] = None

    @classmethod
    def of(cls, found: dict, problem: dict, ensemble: Ensemble, loop: LoopOptions, confirmation: dict, store,
           wall_seconds: float) -> "DesignResult":
        """The result of the loop's ``found`` (:func:`granjax.optimise.optimise`) on ``problem``."""
        names = problem["params"]

        def by_name(values):
            return dict(zip(names, np.asarray(values, np.float64).tolist()))

        path = tuple({"theta": by_name(r["theta"]), "objective": float(r["objective"]),
                      "objective_stderr": float(r["objective_stderr"]), "damping": float(r["damping"]),
                      "damping_stderr": float(r["damping_stderr"]), "gradient": by_name(r["gradient"]),
                      "gradient_stderr": by_name(r["gradient_stderr"]), "step_size": by_name(r["step_size"]),
                      "held": r["held"]} for r in found["path"])
        return cls(frequency=problem["frequency"], velocity=problem["velocity"], params=tuple(names),
                   objective=problem["objective"],
                   bounds={n: (problem["lower"][k], problem["upper"][k]) for k, n in enumerate(names)},
                   ensemble=ensemble, loop=loop, path=path, confirmation=confirmation, store=store,
                   wall_seconds=wall_seconds, optimum_location_stderr=found.get("optimum_location_stderr"),
                   **{k: found[k] for k in ("converged", "stopped_because", "optimum", "optimum_iteration",
                                            "optimum_objective", "optimum_stderr")})

    def as_dict(self) -> dict:
        """The result as plain JSON values: what ``granjax design --json`` prints (the cycles as
        ``cycles``: ``spinup``, ``discard`` (the settle), ``average``; the loop's options and the
        seeds at the top)."""
        e = self.ensemble
        out = {"frequency": self.frequency, "velocity": self.velocity, "params": list(self.params),
               "objective": self.objective, "bounds": {n: list(b) for n, b in self.bounds.items()},
               "cycles": {"spinup": e.spinup, "discard": e.settle, "average": e.average}, **self.loop.as_dict(),
               **{k: getattr(self, k) for k in ("converged", "stopped_because", "optimum", "optimum_iteration",
                                                 "optimum_objective", "optimum_stderr")}}
        if self.optimum_location_stderr is not None:
            out["optimum_location_stderr"] = self.optimum_location_stderr
        out.update(path=list(self.path), confirmation=self.confirmation, store=self.store, seeds=list(e.seeds),
                   wall_seconds=self.wall_seconds)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "DesignResult":
        """The result of :meth:`as_dict`'s ``values`` (as read back from its JSON)."""
        v, cycles = dict(values), values["cycles"]
        ensemble = Ensemble(v.pop("seeds"), cycles["discard"], cycles["average"], cycles["spinup"])
        loop = LoopOptions(**{f.name: v.pop(f.name) for f in dataclasses.fields(LoopOptions)})
        del v["cycles"]
        return cls(**{**v, "params": tuple(v["params"]), "bounds": {n: tuple(b) for n, b in v["bounds"].items()},
                      "path": tuple(v["path"])}, ensemble=ensemble, loop=loop)
