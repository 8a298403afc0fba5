"""``granjax sensitivity``, ``calibrate`` and ``design``: derivatives of b, a material fit to a
restitution table, and the gradient design of a bed (granjax.sensitivity, .calibrate, .design)."""
from __future__ import annotations

import argparse
import json
import re
import sys

from .args import GRAINS, add_max_hours, number, out_path, png_path, seed_set
from .cavity import add_cavity_options, resolve_cavity
from .checks import check_design_output, check_grains, check_output, guard_cycles, guard_total
from .limits import (EXIT_UNSTABLE, MAX_FREQUENCY, MAX_SEEDS, MAX_SENS_CYCLES, MAX_STEPS_PER_CONTACT,
                     MAX_VELOCITY, RADIUS_RANGE, SETTLE_CYCLES)
from .messages import cli_terms, print_design_path, refuse


def param_list(text):
    from ..sensitivity import PARAMETERS

    names = [t.strip() for t in text.split(",")]
    bad = [n for n in names if n not in PARAMETERS]
    if bad or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct names among {','.join(PARAMETERS)}, got {text!r}")
    return names


def add_parsers(sub):
    whole = number("a number of cycles", lo=0, hi=MAX_SENS_CYCLES, integer=True)
    s = sub.add_parser("sensitivity", help="d b / d theta at a drive point, with standard errors over seeds")
    s.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True), default=20.0,
                   help="drive frequency f in Hz (default 20)")
    s.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True), default=600.0,
                   help="velocity amplitude A omega in cm/s (default 600)")
    s.add_argument("--params", type=param_list, default=["gamma_n", "amplitude", "box_side"],
                   help="comma-separated parameters (default gamma_n,amplitude,box_side)")
    s.add_argument("--seeds", type=seed_set, default=tuple(range(8)), metavar="N|S1,S2,...",
                   help="8: seeds 0-7 (the default); 3,5,9: those seeds; at least 2")
    s.add_argument("--spinup", type=whole, default=10, help="cycles at the base parameters, once per seed (default 10)")
    s.add_argument("--discard", type=whole, default=SETTLE_CYCLES,
                   help=f"cycles each perturbed copy settles (default {SETTLE_CYCLES}: the bed's relaxation, "
                        "docs/sensitivity.md)")
    s.add_argument("--average", type=number("a number of cycles", lo=1, hi=MAX_SENS_CYCLES, integer=True), default=4,
                   help="cycles averaged after --discard (default 4)")
    s.add_argument("--rel-step", type=number("a relative step", lo=0, hi=0.5, lo_open=True), default=None,
                   help="h / theta for every parameter (default: per parameter, docs/sensitivity.md)")
    s.add_argument("--grains", type=GRAINS, default=500, help="number of grains (default 500)")
    s.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="precision (default float32)")
    add_max_hours(s, "a request")
    s.add_argument("--json", action="store_true", help="print the result as one JSON object")
    c = sub.add_parser("calibrate", help="fit the material to a restitution table (CSV)")
    c.add_argument("table", help="CSV (UTF-8) with a header: speed,e_n[,contact_time][,angle,e_t]")
    c.add_argument("--fit", default=None, help="comma-separated among gamma_n,modulus,gamma_s,mu "
                   "(default gamma_n,modulus with contact times, else gamma_n)")
    c.add_argument("--radius", type=number("a radius in cm", lo=RADIUS_RANGE[0], hi=RADIUS_RANGE[1]), default=1.0,
                   help="the disks' radius in cm (default 1)")
    c.add_argument("--accept-unconverged", action="store_true",
                   help="exit 0 with a fit that did not converge or whose errors exceed its values (default: exit 3)")
    add_max_hours(c, "a table")
    c.add_argument("--json", action="store_true", help="print the fit as one JSON object")
    _design_parser(sub, whole)


def bounds(text):
    """argparse type: ``box_side=80:120,wall_radius=0.6:1.5`` -> {name: (lo, hi)}, each bound a
    value the parameter can take (:func:`granjax.sensitivity.check_value`: box_side > 0, ...)."""
    from ..scene import SceneError
    from ..sensitivity import PARAMETERS, check_value

    out = {}
    for item in text.split(","):
        m = re.fullmatch(r"\s*(\w+)\s*=\s*([^:]+):(.+)", item)
        if not m or m.group(1) not in PARAMETERS or m.group(1) in out:
            raise argparse.ArgumentTypeError(f"expected NAME=LO:HI,... with distinct names among "
                                             f"{','.join(PARAMETERS)}, got {text!r}")
        lo, hi = (number(f"a bound of {m.group(1)}")(v.strip()) for v in (m.group(2), m.group(3)))
        if not hi > lo:
            raise argparse.ArgumentTypeError(f"{m.group(1)}: the upper bound must exceed the lower, got {item!r}")
        try:
            check_value(m.group(1), lo)
        except SceneError as e:
            raise argparse.ArgumentTypeError(f"{item.strip()}: {e}") from None
        out[m.group(1)] = (lo, hi)
    return out


def _design_parser(sub, whole):
    d = sub.add_parser("design", help="maximise b at a drive point over geometry and material, by gradient "
                                      "(or, with --cavity, a damper cavity's damping per added mass)")
    d.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True), default=None,
                   help="drive frequency f in Hz (default 20)")
    drive = d.add_mutually_exclusive_group()
    drive.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True),
                       default=None, help="velocity amplitude A omega in cm/s (default 300 in the paper's box)")
    drive.add_argument("--amplitude", type=number("an amplitude in cm", lo=0, lo_open=True), default=None,
                       help="with --cavity: the amplitude A in cm (instead of --velocity)")
    drive.add_argument("--gamma", type=number("a peak acceleration in units of g", lo=0, lo_open=True), default=None,
                       help="with --cavity: the peak acceleration Gamma = A omega^2 / g (instead of --velocity)")
    d.add_argument("--params", default=None, metavar="NAMES",
                   help="comma-separated design parameters (default box_side,wall_radius; with --cavity "
                        "length,grain_radius, among length,width,fill_fraction,mass_ratio,grain_radius)")
    d.add_argument("--bounds", default=None, metavar="NAME=LO:HI,...",
                   help="bounds of every design parameter (default: its baseline value +- 20 %%)")
    d.add_argument("--start", default=None, metavar="NAME=VALUE,...",
                   help="with --cavity: the first iterate and baseline (default: the cavity options' values)")
    d.add_argument("--band", default=None, metavar="F:GAMMA:WEIGHT,...",
                   help="with --cavity: drive points (Hz, Gamma, weight >= 0) whose weighted mean is maximised, "
                        "instead of one drive")
    d.add_argument("--objective", default=None,
                   help="damping: b (the default), or damping_per_mass: b per gram of grains (they differ "
                        "where the grains' mass changes: radius_scale); with --cavity specific_damping "
                        "(c_eff / M, the default), loss_factor, power or damping")
    d.add_argument("--seeds", type=seed_set, default=tuple(range(4)), metavar="N|S1,S2,...",
                   help="seeds of the estimates (default 4: seeds 0-3; at least 2)")
    d.add_argument("--confirm-seeds", type=number("a number of seeds", lo=2, hi=MAX_SEEDS, integer=True),
                   default=None,
                   help="fresh seeds (10000, 10001, ...) of the confirmation (default: as many as --seeds)")
    d.add_argument("--spinup", type=whole, default=None,
                   help="cycles at the baseline, once per seed (default 5; the paper's box)")
    d.add_argument("--discard", "--settle", dest="discard", type=whole, default=None,
                   help=f"cycles each design settles (default {SETTLE_CYCLES}; with --cavity each fresh bed "
                        "from its seeded start, default 4)")
    d.add_argument("--average", type=number("a number of cycles", lo=1, hi=MAX_SENS_CYCLES, integer=True),
                   default=None, help="cycles averaged (default 4; with --cavity 8)")
    _loop_options(d)
    d.add_argument("--steps-per-contact", type=number("a number of steps", lo=0, hi=MAX_STEPS_PER_CONTACT,
                                                      lo_open=True), default=None,
                   help="with --cavity: dt = t_c / this (default 50)")
    d.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="precision (default float32)")
    d.add_argument("--out", type=out_path, default="granjax-design.h5",
                   help="the path store, written after every iteration (default granjax-design.h5)")
    d.add_argument("--resume", action="store_true", help="continue the design in --out")
    d.add_argument("--plot", type=png_path, default=None, help="draw the path and the confirmation (PNG; "
                                                               "the paper's box)")
    d.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_max_hours(d, "a design")
    add_cavity_options(d)


def _loop_options(d):
    d.add_argument("--max-iterations", "--iterations", dest="max_iterations",
                   type=number("a number of iterations", lo=1, hi=1000, integer=True), default=12,
                   help="the safety cap on estimates; the loop stops earlier on its test (default 12)")
    d.add_argument("--learning-rate", type=number("a learning rate", lo=0, hi=1, lo_open=True), default=0.15,
                   help="each parameter's first step, a fraction of its range (default 0.15; halved where its "
                        "gradient changes sign)")
    d.add_argument("--z-hold", type=number("a number of standard errors", lo=0, hi=100, lo_open=True), default=2.0,
                   help="a gradient within this many standard errors of zero holds its parameter (default 2)")
    d.add_argument("--u-tol", type=number("a fraction of the range", lo=0, hi=1, lo_open=True), default=0.01,
                   help="stop once every moving step is below this fraction of the range (default 0.01)")


# The design options only a cavity reads (besides granjax.cli.cavity.CAVITY_ONLY), and the
# paper's box's own.
DESIGN_CAVITY_ONLY = ("amplitude", "gamma", "start", "band", "steps_per_contact")
DESIGN_PAPER_ONLY = ("spinup", "plot")
PAPER_OBJECTIVES = ("damping", "damping_per_mass")


def parsed(option, kind, text):
    """``kind(text)`` (an argparse type), its refusal one line naming ``option``."""
    try:
        return kind(text)
    except argparse.ArgumentTypeError as e:
        refuse("design", f"argument {option}: {e}")


def _resolve_paper_design(args):
    """The paper's box's design options: the cavity's refused, the defaults set, --params,
    --bounds and --objective checked."""
    resolve_cavity(args, "design")
    for name in DESIGN_CAVITY_ONLY:
        if getattr(args, name) is not None:
            refuse("design", f"--{name.replace('_', '-')} is for a cavity: give --cavity LENGTH,WIDTH")
    args.frequency = 20.0 if args.frequency is None else args.frequency
    args.velocity = 300.0 if args.velocity is None else args.velocity
    args.spinup = 5 if args.spinup is None else args.spinup
    args.discard = SETTLE_CYCLES if args.discard is None else args.discard
    args.average = 4 if args.average is None else args.average
    args.objective = args.objective or "damping"
    if args.objective not in PAPER_OBJECTIVES:
        refuse("design", f"--objective: one of {', '.join(PAPER_OBJECTIVES)} for the paper's box, got "
                         f"{args.objective!r}")
    args.params = ["box_side", "wall_radius"] if args.params is None else parsed("--params", param_list, args.params)
    args.bounds = None if args.bounds is None else parsed("--bounds", bounds, args.bounds)


def _guard_design(args):
    """Refuse before any compute a design whose bounds reach a bed that cannot exist (the
    grains fill more of the smallest box, or at the largest radius_scale, than random placement
    reaches: :func:`granjax.build.check_fill`) or whose cost is past --max-hours."""
    from ..build import check_fill
    from ..scene import PAPER_BOX, PAPER_RADII, SceneError

    bounds = args.bounds or {n: (0.8 * v, 1.2 * v) for n, v in (("box_side", PAPER_BOX), ("radius_scale", 1.0))
                             if n in args.params}  # the default: the baseline +- 20 %
    box, scale = bounds.get("box_side", (PAPER_BOX,))[0], bounds.get("radius_scale", (1.0, 1.0))[1]
    try:
        check_fill(args.grains, (PAPER_RADII[0] * scale, PAPER_RADII[1] * scale), box)
    except SceneError as e:
        refuse("design", f"--bounds reach a bed that cannot exist (box_side {box:g}, radius_scale {scale:g}): {e}")
    seeds, members = len(args.seeds), 2 * len(args.params) + 1
    confirm = args.confirm_seeds or seeds
    runs = [(args.spinup, seeds), (args.discard + args.average, seeds * members * args.max_iterations),
            (args.spinup + args.discard + args.average, 2 * confirm)]
    guard_cycles("design", args, runs, ("cycles (--spinup, --discard, --average)",
                                         "--seeds, --params, --max-iterations, --confirm-seeds or cycles"))


def cmd_design(args):
    from .. import Ensemble, LoopOptions, SimulationError
    from ..design import design

    if args.cavity is not None:
        from .cavity_design import cmd_cavity_design

        return cmd_cavity_design(args)
    _resolve_paper_design(args)
    check_grains("design", args.grains)
    if len(args.seeds) < 2:
        refuse("design", "--seeds: at least 2 (a standard error over seeds)")
    if args.bounds is not None and set(args.bounds) != set(args.params):
        refuse("design", f"--bounds: give bounds for exactly the --params {','.join(args.params)}")
    _guard_design(args)
    check_design_output(args)
    if args.plot:
        check_output("design", args.plot, schema="png", overwrite=True, hint="")
    try:
        r = design(args.frequency, args.velocity, params=tuple(args.params), bounds=args.bounds,
                   objective=args.objective, ensemble=Ensemble(args.seeds, args.discard, args.average, args.spinup),
                   loop=LoopOptions(args.max_iterations, args.learning_rate, args.z_hold, args.u_tol),
                   store=args.out, confirm_seeds=args.confirm_seeds or len(args.seeds), n_grains=args.grains,
                   dtype=args.dtype).as_dict()
    except SimulationError as e:
        print(f"granjax design: {cli_terms(e)} (the path so far is in {args.out}; --resume continues it)",
              file=sys.stderr)
        return EXIT_UNSTABLE
    if args.plot:
        from .. import plot

        plot.design_path(r, args.plot)
    if args.json:
        print(json.dumps(r))
        return 0
    print_design_path(r)
    c = r["confirmation"]
    print(f"confirmed on {len(c['seeds'])} fresh seeds: b {c['baseline_damping']:.4g} +- {c['baseline_stderr']:.2g} "
          f"-> {c['optimum_damping']:.4g} +- {c['optimum_stderr']:.2g} 1/s, gain {c['gain']:.3f} +- "
          f"{c['gain_stderr']:.3f} ({r['wall_seconds']:.0f} s); written {args.out}"
          + (f" and {args.plot}" if args.plot else ""))
    return 0


def cmd_sensitivity(args):
    from .. import Ensemble, SimulationError
    from ..sensitivity import sensitivity

    check_grains("sensitivity", args.grains)
    if len(args.seeds) < 2:
        refuse("sensitivity", "--seeds: at least 2 (a standard error over seeds)")
    seeds, members = len(args.seeds), 2 * len(args.params) + 1  # a seed's batch: the base and theta +- h
    guard_cycles("sensitivity", args, [(args.spinup, seeds), (args.discard + args.average, seeds * members)],
                  ("cycles (--spinup, --discard, --average)", "--seeds, --params or cycles (--spinup, --discard, "
                                                              "--average)"))
    try:
        r = sensitivity(args.frequency, args.velocity, params=tuple(args.params),
                        ensemble=Ensemble(args.seeds, args.discard, args.average, args.spinup),
                        rel_step=args.rel_step, n_grains=args.grains, dtype=args.dtype).as_dict()
    except SimulationError as e:
        print(f"granjax sensitivity: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"b = {r['damping']:.4g} +- {r['damping_stderr']:.2g} 1/s over {len(r['seeds'])} seeds "
          f"({r['wall_seconds']:.0f} s)")
    for name, v in r["sensitivity"].items():
        print(f"  d b / d {name:12s} {v['value']:+.4g} +- {v['stderr']:.2g}   elasticity {v['elasticity']:+.3g}")
    return 0


def cmd_calibrate(args):
    from ..calibrate import ITERATIONS, MATERIAL, calibrate, doubts, read_table, rollout_steps

    table = read_table(args.table)  # checked: UTF-8 text, columns, rows, physical ranges
    if args.fit is None:
        fit = ("gamma_n", "modulus") if "contact_time" in table else ("gamma_n",)
    else:
        fit = tuple(t.strip() for t in args.fit.split(","))
        if not fit or any(f not in MATERIAL for f in fit):
            refuse("calibrate", f"--fit: names among {','.join(MATERIAL)}, got {args.fit!r}")
    # every impact is a two-disk rollout at each L-BFGS iteration (at least one evaluation each)
    per_impact = rollout_steps() * ITERATIONS
    guard_total("calibrate", per_impact, per_impact * table["speed"].size, 2, args.max_hours,
                 ("impacts", "impacts (rows of the table)"))
    r = calibrate(table, fit=fit, radius=args.radius)
    doubt = doubts(r)
    if args.json:
        print(json.dumps(r))
    else:
        for name in r["fit"]:
            print(f"{name:10s} {r['values'][name]:.6g} +- {r['stderr'][name]:.2g}")
        print(f"residual rms {r['residual_rms']:.3g} over {r['n_values']} values"
              + (f"; NOT TO BE TRUSTED: {'; '.join(doubt)}" if doubt else ""))
    if not doubt:
        return 0
    accepted = " (accepted: --accept-unconverged)" if args.accept_unconverged else \
        " (exit 3; --accept-unconverged takes it anyway)"
    print(f"granjax calibrate: the fit is not to be trusted: {'; '.join(doubt)}{accepted}", file=sys.stderr)
    return 0 if args.accept_unconverged else EXIT_UNSTABLE
