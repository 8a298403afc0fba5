"""``granjax design --cavity LENGTH,WIDTH``: the design of a damper's cavity
(:func:`granjax.cavity_design.design_cavity`) and its confirmation on fresh seeds.

Everything that can be refused is refused before any compute, in one line naming the option:
the objective, the parameters, their start and bounds, the band, and every cavity the design
can reach (the start, and each corner of the bounds' box widened by the central differences'
steps, at every drive point, is made as a scene, so that a fill that cannot be placed there is
refused by the library's own rule). A
store of another design on ``--resume`` is refused naming the options that differ.
"""
from __future__ import annotations

import json
import math
import os
import re
import sys
import time

from ..constants import GRAVITY
from .cavity import cavity_options, resolve_cavity
from .checks import check_design_output, guard_total, hold
from .limits import EXIT_UNSTABLE, EXIT_USAGE, MAX_FREQUENCY, MAX_VELOCITY
from .messages import FIELD_OPTIONS, cli_terms, print_design_path, refuse
from .signals import on_interrupt

DEFAULT_PARAMS = "length,grain_radius"
DEFAULT_SETTLE, DEFAULT_AVERAGE = 4, 8  # granjax.Ensemble's
FRESH_SEED = 10_000  # the confirmation's seeds: 10000, 10001, ...
# The options of granjax design that the paper's box alone reads.
PAPER_ONLY = ("spinup", "plot")
# A design store's problem fields (granjax.optimise.problem_of) and the options that set them.
PROBLEM_OPTIONS = {"seeds": "--seeds", "settle": "--settle", "average": "--average", "band": "--band",
                   "objective": "--objective", "params": "--params", "lower": "--bounds", "upper": "--bounds",
                   "max_iterations": "--max-iterations", "learning_rate": "--learning-rate", "z_hold": "--z-hold",
                   "u_tol": "--u-tol", "bounds": "--bounds", "start": "--start"}
# The cavity's options (the problem's ``base``) by their keyword in granjax.cavity_scene.
BASE_OPTIONS = {**FIELD_OPTIONS, "frequency": "--frequency", "velocity": "--velocity", "amplitude": "--amplitude",
                "lid": "--open-top (the lid)", "dtype": "--dtype", "steps_per_contact": "--steps-per-contact"}
UNITS = {"specific_damping": "1/s", "loss_factor": "", "power": "erg/s", "damping": "1/s"}


def _names(text) -> list:
    from ..cavity_design import PARAMETERS

    names = [t.strip() for t in text.split(",")]
    if any(n not in PARAMETERS for n in names) or len(set(names)) != len(names):
        refuse("design", f"--params: distinct names among {','.join(PARAMETERS)} for a cavity, got {text!r}")
    return names


def _value(option, name, text) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        refuse("design", f"{option}: {name} must be a finite number, got {text.strip()!r}")
    return value


def band_points(text) -> list:
    """``--band F:GAMMA:WEIGHT,...`` -> [{"frequency", "gamma", "weight"}, ...], each a drive the
    cavity can take (f in (0, MAX_FREQUENCY] Hz, Gamma > 0, A omega at most MAX_VELOCITY), each
    weight finite and >= 0, at least one positive."""
    points = []
    for item in text.split(","):
        parts = item.split(":")
        if len(parts) != 3:
            refuse("design", f"--band: expected F:GAMMA:WEIGHT,... (Hz, Gamma, weight), got {item.strip()!r}")
        f, gamma, weight = (_value("--band", what, p) for what, p in zip(("F", "GAMMA", "WEIGHT"), parts))
        if not 0 < f <= MAX_FREQUENCY or not gamma > 0:
            refuse("design", f"--band {item.strip()}: need 0 < F <= {MAX_FREQUENCY:g} Hz and GAMMA > 0")
        if gamma * GRAVITY / (2 * math.pi * f) > MAX_VELOCITY:
            refuse("design", f"--band {item.strip()}: A omega = {gamma * GRAVITY / (2 * math.pi * f):.3g} cm/s, "
                             f"at most {MAX_VELOCITY:g}")
        if weight < 0:
            refuse("design", f"--band {item.strip()}: a weight must be >= 0")
        points.append({"frequency": f, "gamma": gamma, "weight": weight})
    if not any(p["weight"] > 0 for p in points):
        refuse("design", f"--band: at least one weight must be positive, got {text!r}")
    return points


def _pairs(option, text, params, pattern, shape) -> dict:
    """``NAME=...`` items of ``option`` -> {name: match}, the names distinct and among ``params``;
    ``shape``: an item as the refusal shows it."""
    out = {}
    for item in text.split(","):
        m = re.fullmatch(r"\s*(\w+)\s*=" + pattern, item)
        if not m:
            refuse("design", f"{option}: expected {shape},... got {item.strip()!r}")
        if m.group(1) not in params or m.group(1) in out:
            refuse("design", f"{option}: {m.group(1)} is not one of the --params {','.join(params)} (or is given "
                             "twice)")
        out[m.group(1)] = m
    return out


def start_values(args, params) -> dict:
    """The first iterate: ``--start``, else the cavity options' values."""
    given = {} if args.start is None else {n: _value("--start", n, m.group(2))
                                           for n, m in _pairs("--start", args.start, params, r"(.+)", "NAME=VALUE").items()}
    defaults = {"length": args.cavity[0], "width": args.cavity[1], "grain_radius": 0.5 * sum(args.radii),
                "fill_fraction": args.fill_fraction, "mass_ratio": args.mass_ratio}
    start = {}
    for n in params:
        start[n] = given.get(n, defaults[n])
        if start[n] is None:
            refuse("design", f"--params {n}: give its start, --{n.replace('_', '-')} or --start {n}=VALUE")
        if not start[n] > 0:
            refuse("design", f"--start: {n} must be positive, got {start[n]:g}")
    return start


def design_bounds(text, params, start) -> dict:
    """``--bounds NAME=LO:HI,...`` for exactly the parameters, 0 < LO < HI, the start inside;
    without it the start +- 20 %."""
    if text is None:
        return {n: (0.8 * start[n], 1.2 * start[n]) for n in params}
    matched = _pairs("--bounds", text, params, r"([^:]+):(.+)", "NAME=LO:HI")
    if set(matched) != set(params):
        refuse("design", f"--bounds: give bounds for exactly the --params {','.join(params)}")
    out = {}
    for n in params:
        lo, hi = (_value("--bounds", n, matched[n].group(k)) for k in (2, 3))
        if not 0 < lo < hi:
            refuse("design", f"--bounds {n}={lo:g}:{hi:g}: need 0 < lower < upper")
        if not lo <= start[n] <= hi:
            refuse("design", f"--bounds {n}={lo:g}:{hi:g}: the start {start[n]:g} lies outside (--start, or the "
                             "cavity options)")
        out[n] = (lo, hi)
    return out


def base_drive(args, band) -> dict:
    """The one drive of a design without --band ({frequency, velocity | amplitude | gamma});
    with --band the points give theirs and these options are refused."""
    given = {k: getattr(args, k) for k in ("velocity", "amplitude", "gamma") if getattr(args, k) is not None}
    if band is not None:
        for name in ("frequency", *given):
            if getattr(args, name) is not None:
                refuse("design", f"--{name} does nothing with --band (each point gives its frequency and Gamma)")
        return {}
    if not given:
        refuse("design", "--cavity needs its drive: --gamma, --velocity or --amplitude (or --band)")
    frequency = 20.0 if args.frequency is None else args.frequency
    omega = 2 * math.pi * frequency
    (name, value), = given.items()
    speed = {"velocity": value, "amplitude": value * omega, "gamma": value * GRAVITY / omega}[name]
    if speed > MAX_VELOCITY:
        refuse("design", f"--{name} {value:g} at --frequency {frequency:g} is A omega = {speed:.3g} cm/s, at most "
                         f"{MAX_VELOCITY:g}")
    return {"frequency": frequency, name: value}


def resolve(args) -> dict:
    """Every check of a cavity's design before any compute; the request the run takes."""
    from ..cavity_design import OBJECTIVES, Ensemble

    for name in PAPER_ONLY:
        if getattr(args, name) is not None:
            refuse("design", f"--{name} is for the paper's box: drop it with --cavity")
    args.objective = args.objective or "specific_damping"
    if args.objective not in OBJECTIVES:
        refuse("design", f"--objective: one of {', '.join(OBJECTIVES)} for a cavity, got {args.objective!r}")
    params = _names(args.params or DEFAULT_PARAMS)
    resolve_cavity(args, "design", designed=params)
    if len(args.seeds) < 2:
        refuse("design", "--seeds: at least 2 (a standard error over seeds)")
    band = None if args.band is None else band_points(args.band)
    base = {**cavity_options(args), **base_drive(args, band), "dtype": args.dtype}
    if args.steps_per_contact is not None:
        base["steps_per_contact"] = float(args.steps_per_contact)
    start = start_values(args, params)
    bounds = design_bounds(args.bounds, params, start)
    ensemble = Ensemble(args.seeds, DEFAULT_SETTLE if args.discard is None else args.discard,
                        DEFAULT_AVERAGE if args.average is None else args.average)
    fresh = Ensemble([FRESH_SEED + k for k in range(args.confirm_seeds or len(args.seeds))], ensemble.settle,
                     ensemble.average)
    request = dict(base=base, params=params, bounds=bounds, start=start, band=band, ensemble=ensemble, fresh=fresh)
    guard_cost(args, request, reachable_scenes(request))
    return request


def reachable_scenes(request) -> list:
    """The scenes at the start and at every corner of the bounds widened by the central
    differences' steps (a member at a bound lies a step beyond it), at every drive point: a
    fill that cannot be placed, or a cavity too small, is one line here."""
    from ..cavity import cavity_scene
    from ..cavity_design import band_of, member_options, widened_corners
    from ..errors import SceneError

    params, bounds, start = request["params"], request["bounds"], request["start"]
    corners = widened_corners(params, [bounds[n][0] for n in params], [bounds[n][1] for n in params])
    scenes = []
    for point in band_of(request["base"], request["band"])[0]:
        for values in [start, *corners]:
            try:
                scenes.append(cavity_scene(**member_options(point, values), seed=request["ensemble"].seeds[0]))
            except SceneError as e:
                where = ", ".join(f"{n} {v:.4g}" for n, v in values.items())
                what = ("the start asks for" if values is start else
                        "--bounds, widened by the central differences' steps, reach")
                refuse("design", f"{what} a cavity that cannot be made ({where}): {cli_terms(e)}")
    return scenes


def guard_cost(args, request, scenes) -> None:
    """The ETA guard (--max-hours) and the step counter, at the longest cycle and the most
    grains any reachable design has: every iteration 2 P + 1 designs on every seed at every
    drive point of positive weight, then two designs on every fresh seed at each point."""
    ensemble, fresh = request["ensemble"], request["fresh"]
    points = 1 if request["band"] is None else sum(p["weight"] > 0 for p in request["band"])
    per_cycle = max(s.steps_per_cycle for s in scenes)
    runs = points * (len(ensemble.seeds) * (2 * len(request["params"]) + 1) * args.max_iterations
                     + 2 * len(fresh.seeds))
    run = ensemble.cycles * per_cycle
    guard_total("design", run, run * runs, max(s.config.n_total for s in scenes), args.max_hours,
                ("cycles (--settle, --average), or a smaller --steps-per-contact",
                 "--seeds, --params, --band points, --max-iterations, --confirm-seeds or cycles"))


def _shown(value) -> str:
    if isinstance(value, list):
        return ",".join(_shown(v) for v in value)
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def _band_shown(band) -> str:
    return "none" if not band else ",".join(f"{p['frequency']:g}:{p['gamma']:g}:{p['weight']:g}" for p in band)


def check_resume(path, base, band) -> None:
    """A store of another design is refused before compute: the paper's box's, or another
    cavity's or band's (naming the options that differ); the rest of the problem the library
    compares."""
    from ..io import read_design

    if not os.path.exists(path):
        return
    text = read_design(path)["attrs"].get("problem")
    stored = json.loads(text) if text else {}
    if stored and "base" not in stored:
        refuse("design", f"{path} holds a design of the paper's box, not of a cavity: give another --out")
    there, here = stored.get("base", {}), json.loads(json.dumps(base))
    differ = [f"{BASE_OPTIONS.get(k, k)} {_shown(there.get(k))} there, {_shown(here.get(k))} here"
              for k in sorted(set(there) | set(here)) if there.get(k) != here.get(k)]
    if stored and stored.get("band") != json.loads(json.dumps(band)):
        differ.append(f"--band {_band_shown(stored.get('band'))} there, {_band_shown(band)} here")
    if stored and differ:
        what = "; ".join(differ)
        refuse("design", f"{path} holds another design ({what}): resume with the same options, or give another "
                         "--out")


def cmd_cavity_design(args) -> int:
    request = resolve(args)
    check_design_output(args)
    if args.resume:
        check_resume(args.out, request["base"], request["band"])
    hold(args.out)  # the writer lock, to the end (the loop's and the confirmation's writes)
    on_interrupt(lambda: f"; the path so far is in {args.out}; --resume continues it" if os.path.exists(args.out)
                 else "; nothing written")
    out = run_design(args, request)
    return out if isinstance(out, int) else report(args, out)


def failure(args, error) -> int:
    """A refusal the library makes (a field named: exit 2), or a design cut off by members that
    went unstable (exit 3, the path so far kept)."""
    if getattr(error, "field", None) is not None:
        print(f"granjax design: {cli_terms(error, PROBLEM_OPTIONS)}", file=sys.stderr)
        return EXIT_USAGE
    kept = (f"the path so far is in {args.out}; --resume continues it" if os.path.exists(args.out)
            else "no iterate was stored")
    print(f"granjax design: {cli_terms(error)} ({kept})", file=sys.stderr)
    return EXIT_UNSTABLE


def run_design(args, request):
    """The design, then its confirmation on fresh seeds written into the store: the result
    (:func:`result_of`), or the exit status of a failure."""
    from .. import SimulationError
    from ..cavity_design import design_cavity
    from ..errors import SceneError
    from ..io import annotate_design
    from ..optimise import LoopOptions

    t0 = time.perf_counter()
    try:
        loop = LoopOptions(args.max_iterations, args.learning_rate, args.z_hold, args.u_tol)
        found = design_cavity(request["base"], request["params"], request["bounds"], objective=args.objective,
                              ensemble=request["ensemble"], band=request["band"], start=request["start"],
                              store=args.out, lock=False, loop=loop)
        confirmation = confirm_band(request, found["optimum"], args.objective)
    except (SceneError, SimulationError) as e:
        return failure(args, e)
    annotate_design(args.out, confirmation=confirmation)
    return result_of(args, request, found, confirmation, time.perf_counter() - t0)


def paired_gain(per_seed) -> dict:
    """Means and standard errors of (baseline, optimum) rows, one per seed, and the gain
    optimum / baseline with its standard error (delta method, the paired covariance), as
    :func:`granjax.cavity_design.confirm` gives them."""
    import numpy as np

    f = np.asarray(per_seed, np.float64)
    m0, m1 = f.mean(0)
    cov = np.cov(f.T, ddof=1) / len(f)
    gain = m1 / m0 if m0 != 0 else math.nan
    var = gain**2 * (cov[1, 1] / m1**2 + cov[0, 0] / m0**2 - 2 * cov[0, 1] / (m0 * m1)) if m0 and m1 else math.nan
    return {"baseline_objective": float(m0), "baseline_stderr": float(math.sqrt(cov[0, 0])),
            "optimum_objective": float(m1), "optimum_stderr": float(math.sqrt(cov[1, 1])), "gain": float(gain),
            "gain_stderr": float(math.sqrt(max(var, 0.0))) if var == var else math.nan, "per_seed": f.tolist()}


def confirm_band(request, optimum, objective) -> dict:
    """:func:`granjax.cavity_design.confirm` of the optimum against the start on the fresh seeds,
    at the one drive; over a band at each point of positive weight (``points``), and the gain
    of the weighted mean, seed by seed (NaN where a seed failed at some point)."""
    import numpy as np

    from ..cavity_design import band_of, confirm

    points, weights = band_of(request["base"], request["band"])
    kept = [(p, w) for p, w in zip(points, weights) if w > 0]
    each = [confirm(p, request["start"], optimum, objective, request["fresh"]) for p, _ in kept]
    if request["band"] is None:
        return each[0]
    seeds = list(request["fresh"].seeds)
    out = {"baseline": dict(request["start"]), "optimum": dict(optimum), "seeds": seeds,
           "points": [{"frequency": p["frequency"], "gamma": p["gamma"], "weight": w,
                       **{k: v for k, v in c.items() if k not in ("baseline", "optimum", "seeds")}}
                      for (p, w), c in zip(kept, each)]}
    rows = [np.asarray(c["per_seed"], np.float64) for c in each]
    total = sum(w for _, w in kept)
    if all(r.shape == (len(seeds), 2) for r in rows):
        return dict(out, **paired_gain(sum(w / total * r for (_, w), r in zip(kept, rows))))
    keys = ("baseline_objective", "baseline_stderr", "optimum_objective", "optimum_stderr", "gain", "gain_stderr")
    return dict(out, **dict.fromkeys(keys, math.nan), per_seed=[])


def result_of(args, request, found, confirmation, seconds) -> dict:
    """The design's result as plain JSON values: the problem, the path (by parameter name),
    how it stopped, the optimum, the confirmation and the cost."""
    import numpy as np

    names = request["params"]

    def by_name(values):
        return dict(zip(names, np.asarray(values, np.float64).tolist()))

    path = [{"theta": by_name(r["theta"]), "objective": float(r["objective"]),
             "objective_stderr": float(r["objective_stderr"]), "gradient": by_name(r["gradient"]),
             "gradient_stderr": by_name(r["gradient_stderr"]), "step_size": by_name(r["step_size"]),
             "held": r["held"]} for r in found["path"]]
    keys = ("converged", "stopped_because", "optimum", "optimum_iteration", "optimum_objective", "optimum_stderr",
            "optimum_location_stderr")
    ensemble = request["ensemble"]
    return {"cavity": json.loads(json.dumps(request["base"])), "objective": args.objective, "params": names,
            "bounds": {n: list(request["bounds"][n]) for n in names}, "start": request["start"],
            "band": request["band"], "seeds": list(ensemble.seeds), "settle": ensemble.settle,
            "average": ensemble.average, "max_iterations": args.max_iterations, "learning_rate": args.learning_rate,
            "z_hold": args.z_hold, "u_tol": args.u_tol, **{k: found[k] for k in keys if k in found}, "path": path,
            "confirmation": confirmation, "particle_steps": int(found["particle_steps"]), "wall_seconds": seconds,
            "store": args.out}


def report(args, r) -> int:
    """The result: one JSON object with --json, else the path, how it stopped, the optimum and
    the confirmation, a line each."""
    if args.json:
        print(json.dumps(r))
        return 0
    objective, unit = r["objective"], (" " + UNITS[r["objective"]]).rstrip()
    print_design_path(r)
    where = ", ".join(f"{n} = {v:.4g}" for n, v in r["optimum"].items())
    print(f"optimum (iterate {r['optimum_iteration']}): {where}: {objective} {r['optimum_objective']:.4g} +- "
          f"{r['optimum_stderr']:.2g}{unit}")
    c = r["confirmation"]
    for p in c.get("points", []):
        print(f"  at {p['frequency']:g} Hz, Gamma {p['gamma']:g} (weight {p['weight']:g}): "
              f"{p['baseline_objective']:.4g} -> {p['optimum_objective']:.4g}, gain {p['gain']:.3f} +- "
              f"{p['gain_stderr']:.3f}")
    print(f"confirmed on {len(c['seeds'])} fresh seeds: {objective} {c['baseline_objective']:.4g} +- "
          f"{c['baseline_stderr']:.2g} -> {c['optimum_objective']:.4g} +- {c['optimum_stderr']:.2g}{unit}, gain "
          f"{c['gain']:.3f} +- {c['gain_stderr']:.3f} ({r['wall_seconds']:.0f} s); written {args.out}")
    return 0
