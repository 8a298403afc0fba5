"""``granjax run``: the paper's scene (or a damper's cavity, :mod:`granjax.cli.cavity`) for a few
drive cycles, or a cooling protocol, to HDF5; the summary holds what the container feels
(``damper``: :func:`granjax.container_response` over the run's whole cycles)."""
from __future__ import annotations

import dataclasses
import json
import math
import sys

from .args import CYCLES, SEED, add_max_hours, number, out_path
from .cavity import add_cavity_options, cavity_of, resolve_cavity
from .checks import check_grains, check_output, given_without, guard_steps, hold
from .limits import (EXIT_UNSTABLE, MAX_CYCLES, MAX_DT, MAX_FREQUENCY, MAX_POINTS, MAX_SEED,
                     MAX_STEPS, MAX_VELOCITY, RECORDS_PER_CYCLE)
from ..constants import GRAVITY
from .messages import cli_terms, refuse


def add_parser(sub):
    r = sub.add_parser("run", help="simulate the paper's scene", description=(
        "Simulate the scene of Saluena, Poeschel and Esipov (1999): 500 disks, radii U[0.6, 1.4] cm, "
        "box of side 100 cm with rough walls, shaken horizontally x(t) = A sin(2 pi f t); or, with --cavity, "
        "a damper's rectangular cavity of steel, glass or nylon grains, shaken along x or y."))
    r.add_argument("--frequency", type=number("a frequency in Hz", lo=0, hi=MAX_FREQUENCY, lo_open=True),
                   default=20.0, help="drive frequency f in Hz (default 20)")
    drive = r.add_mutually_exclusive_group()
    drive.add_argument("--velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY),
                       help="velocity amplitude A omega in cm/s (default 600)")
    drive.add_argument("--amplitude", type=number("an amplitude in cm", lo=0),
                       help="amplitude A in cm (instead of --velocity)")
    drive.add_argument("--gamma", type=number("a peak acceleration in units of g", lo=0),
                       help="the drive's peak acceleration Gamma = A omega^2 / g (instead of --velocity)")
    r.add_argument("--cycles", type=CYCLES, default=None,
                   help="drive cycles to simulate without --protocol (default 5)")
    r.add_argument("--protocol", choices=("fast", "slow"),
                   help="the paper's cooling protocols: discard, then average over whole cycles; "
                        "reports the damping b and both dissipation estimates")
    r.add_argument("--discard", type=number("a number of cycles", lo=0, hi=MAX_CYCLES), default=None,
                   help="with --protocol: cycles discarded at each point (default 30)")
    r.add_argument("--average", type=CYCLES, default=None,
                   help="with --protocol: cycles averaged at each point (default 30)")
    r.add_argument("--start-velocity", type=number("a velocity in cm/s", lo=0, hi=MAX_VELOCITY, lo_open=True),
                   default=None,
                   help="with --protocol slow: A omega of the first point, divided by 1.2 down to "
                        "--velocity (default 1000; at 2000 cm/s and f <= 20 Hz the literal model "
                        "crushes grains through each other and stops: docs/model.md, 'deep overlaps are physics')")
    r.add_argument("--seed", type=SEED, default=0, help=f"seed of the fluidized start, 0 to {MAX_SEED} (default 0)")
    r.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="precision (default float32; docs/numerics.md, 'float32 and float64')")
    r.add_argument("--integrator", choices=("verlet", "gear", "euler"), default="verlet",
                   help="time-stepping scheme (default verlet; docs/numerics.md, 'Integrators and stability')")
    r.add_argument("--dt", type=number("a time step in s", lo=0, hi=MAX_DT, lo_open=True),
                   help="time step in s (default: automatic, t_c/50)")
    r.add_argument("--out", type=out_path, default="granjax-run.h5", help="HDF5 output (default granjax-run.h5)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out (only a granjax run file)")
    add_max_hours(r, "a run")
    r.add_argument("--snapshots", action="store_true",
                   help="store positions, velocities and spins at the start and after every cycle "
                        "(or --snapshots-per-cycle times a cycle)")
    r.add_argument("--snapshots-per-cycle", type=number("a number of snapshots a cycle", lo=1, hi=MAX_STEPS,
                                                        integer=True), default=None,
                   help="with --snapshots: snapshots a drive cycle (default 1; e.g. 25 for a movie; at most "
                        "the steps of a cycle); the time series then has lcm(20, K) rows a cycle")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_cavity_options(r)


def _resolve_run(args):
    resolve_cavity(args)
    if args.protocol is None:
        given_without("run", args, ("discard", "average", "start_velocity"), "--protocol")
        args.cycles = 5.0 if args.cycles is None else args.cycles
        _check_snapshot_rate(args)
    else:
        if args.cycles is not None:
            refuse("run", "--cycles does nothing with --protocol (it runs --discard + --average cycles)")
        if args.dt is not None:
            refuse("run", "--protocol needs the automatic time step (whole cycles); drop --dt")
        if args.snapshots or args.snapshots_per_cycle is not None:
            refuse("run", f"--snapshots{'' if args.snapshots else '-per-cycle'} does nothing with --protocol")
        if args.protocol == "fast":
            given_without("run", args, ("start_velocity",), "--protocol slow")
        args.discard = 30.0 if args.discard is None else args.discard
        args.average = 30.0 if args.average is None else args.average
        args.start_velocity = 1000.0 if args.start_velocity is None else args.start_velocity
    if args.cavity is None:
        check_grains("run", args.grains)
    _check_drive(args)
    from ..io import RUN_SCHEMA

    check_output("run", args.out, schema=RUN_SCHEMA, overwrite=args.overwrite,
                  hint="pass --overwrite to replace it (a granjax run file only), or choose another --out")
    hold(args.out)


def _check_drive(args):
    """A omega of --amplitude or --gamma at most MAX_VELOCITY; the paper's box takes --gamma as
    its amplitude A = Gamma g / omega^2 (a cavity takes Gamma itself: granjax.cavity_scene)."""
    omega = 2 * math.pi * args.frequency
    for name, amplitude in (("amplitude", args.amplitude),
                            ("gamma", None if args.gamma is None else args.gamma * GRAVITY / omega**2)):
        if amplitude is not None and amplitude * omega > MAX_VELOCITY:
            refuse("run", f"--{name} {getattr(args, name):g} at --frequency {args.frequency:g} is A omega = "
                           f"{amplitude * omega:.3g} cm/s, at most {MAX_VELOCITY:g}")
    if args.gamma is not None and args.cavity is None:
        args.amplitude, args.gamma = args.gamma * GRAVITY / omega**2, None


def _check_snapshot_rate(args):
    """--snapshots-per-cycle K: with --snapshots, K > 1 by whole drive cycles at the automatic dt."""
    k = args.snapshots_per_cycle
    if k is None:
        args.snapshots_per_cycle = 1
        return
    if not args.snapshots:
        refuse("run", "--snapshots-per-cycle does nothing without --snapshots")
    if k > 1 and args.dt is not None:
        refuse("run", "--snapshots-per-cycle above 1 needs the automatic time step (whole drive cycles); drop --dt")
    if k > 1 and args.cycles != int(args.cycles):
        refuse("run", f"--snapshots-per-cycle above 1 needs whole --cycles, got {args.cycles:g}")


def _run_scene(args, velocity):
    """The run's scene; with --snapshots-per-cycle K > 1 its time series has lcm(20, K) rows a
    cycle, and K may be at most the steps of a cycle at 20 rows (the default scene's)."""
    from .. import paper_scene

    options = dict(dtype=args.dtype, dt=args.dt, integrator=args.integrator)
    if args.cavity is None:
        kw = dict(frequency=args.frequency, velocity=velocity, amplitude=args.amplitude, seed=args.seed,
                  n_grains=args.grains, **options)

        def build(**more):
            return paper_scene(**kw, **more)
    else:
        drive = {k: v for k, v in (("velocity", velocity), ("amplitude", args.amplitude), ("gamma", args.gamma))
                 if v is not None}

        def build(**more):
            return cavity_of(args, drive, **options, **more)
    scene = build()
    k = args.snapshots_per_cycle
    if k > 1:
        if k > scene.steps_per_cycle:
            refuse("run", f"--snapshots-per-cycle {k} exceeds the {scene.steps_per_cycle} steps of a drive cycle "
                           f"of this run")
        rows = math.lcm(RECORDS_PER_CYCLE, k)
        if rows != RECORDS_PER_CYCLE:
            scene = build(records_per_cycle=rows)
    return scene


# --- the commands ------------------------------------------------------------------------------


def cmd_run(args):
    _resolve_run(args)
    if args.protocol:
        return _cmd_protocol(args)
    from .. import Record, SimulationError, run, run_summary
    from ..io import write_run

    given = args.amplitude is not None or args.gamma is not None
    velocity = args.velocity if args.velocity is not None else (None if given else 600.0)
    scene = _run_scene(args, velocity)
    if args.dt is not None and not scene.steps_per_cycle:
        steps = round(args.cycles * 2 * math.pi / float(scene.params.omega) / args.dt)
        kw = dict(steps=steps)
    else:
        steps = round(args.cycles * scene.steps_per_cycle)
        kw = dict(cycles=int(args.cycles) if args.snapshots_per_cycle > 1 else args.cycles)
    if steps < 1:
        refuse("run", f"--cycles {args.cycles:g} is less than one time step")
    guard_steps("run", [steps], scene.config.n_total, args.max_hours)
    try:
        result = run(scene, progress=not args.no_progress,
                     record=Record(snapshots=args.snapshots, per_cycle=args.snapshots_per_cycle), **kw)
    except SimulationError as e:
        print(f"granjax run: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    s = dict(run_summary(result), damper=damper_block(result, discard=0.0, average=None))
    write_run(args.out, result, summary=s, overwrite=args.overwrite)
    s = dict(s, out=args.out)
    if args.json:
        print(json.dumps(s))
    else:
        print(f"granjax run: f = {s['frequency']:g} Hz, A = {s['amplitude']:.4g} cm, "
              f"A omega = {s['velocity']:.4g} cm/s, Gamma = {s['gamma']:.3g}")
        print(f"  {s['steps']} steps of dt = {s['dt']:.3g} s ({s['simulated_time']:.4g} s simulated) "
              f"in {s['wall_seconds']:.1f} s ({s['particle_steps_per_second']:.3g} particle-steps/s, "
              f"compilation included)")
        print(f"  mean kinetic energy (lab) {s['kinetic_energy']:.4g} erg")
        print(f"  wall power {s['wall_power']:.4g} erg/s, dissipation {s['dissipation_power']:.4g} erg/s, "
              f"energy balance residual {s['balance_error']:.2e}")
        print(f"  deepest contact xi/(R_i+R_j) = {s['max_overlap']:.3f}; written {args.out}")
        _print_damper(s["damper"])
    return 0


def damper_block(result, *, discard, average):
    """The summary's ``damper`` object: :func:`granjax.container_response` over the whole
    cycles after ``discard`` (``average`` of them; None: the rest) as a dict, or None where the
    run has no whole cycle there (or no drive)."""
    from ..protocols import damper_measures

    response = damper_measures(result, discard=discard, average=average)
    return None if response is None else response.as_dict()


def _print_damper(d):
    if d is None:
        print("  container response: none (no whole drive cycle)")
        return
    print(f"  container response over {d['cycles']:g} cycles: |M*|/M = {d['mass_ratio']:.4g}, "
          f"M' = {d['mass_real']:.4g} g, M'' = {d['mass_loss']:.4g} g, eta = {d['loss_factor']:.4g}, "
          f"c_eff = {d['c_eff']:.4g} g/s, E_d = {d['dissipated_per_cycle']:.4g} erg/cycle")


def _protocol_plan(args, velocity):
    """The amplitudes a protocol run takes, checked (scene rules, step counter, ETA) before compute."""
    from .. import paper_scene
    from ..protocols import slow_cooling_amplitudes

    amps = [velocity / (2 * math.pi * args.frequency)]
    if args.protocol == "slow":
        if args.start_velocity < velocity:
            refuse("run", "--start-velocity must be at least --velocity")
        if velocity <= 0:
            refuse("run", "--protocol slow needs a positive --velocity (or --amplitude)")
        if math.log(args.start_velocity / velocity) / math.log(1.2) > MAX_POINTS:
            refuse("run", f"--start-velocity / --velocity gives over {MAX_POINTS} points")
        amps = slow_cooling_amplitudes(args.start_velocity, velocity, args.frequency)
    per_cycle = []
    for a in {max(amps), min(amps)}:  # the fastest drive has the shortest dt; both pass the scene rules
        scene = paper_scene(frequency=args.frequency, amplitude=a, seed=args.seed, dtype=args.dtype,
                            n_grains=args.grains, integrator=args.integrator)
        per_cycle.append(scene.steps_per_cycle)
    steps = round((args.discard + args.average) * max(per_cycle))
    guard_steps("run", [steps] * len(amps), scene.config.n_total, args.max_hours)
    return amps


def _cmd_protocol(args):
    from .. import SimulationError
    from ..io import write_run
    from ..protocols import fast_cooling, slow_cooling

    omega = 2 * math.pi * args.frequency
    velocity = args.velocity if args.velocity is not None else (
        args.amplitude * omega if args.amplitude is not None else 600.0)
    amps = _protocol_plan(args, velocity)
    common = dict(discard=args.discard, average=args.average, seed=args.seed, dtype=args.dtype,
                  n_grains=args.grains, progress=not args.no_progress, integrator=args.integrator)
    last = {}
    try:
        if args.protocol == "fast":
            summary, result = fast_cooling(args.frequency, velocity, **common)
            points = [dataclasses.replace(summary, protocol="fast")]
            last["result"] = result
        else:
            def keep(summary, result):
                last["result"] = result

            points = slow_cooling(args.frequency, amps, on_point=keep, **common)
    except SimulationError as e:
        print(f"granjax run: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    points = [p.as_dict() for p in points]  # as the run file and the JSON hold them
    summary = dict(points[-1], damper=damper_block(last["result"], discard=args.discard, average=args.average))
    write_run(args.out, last["result"], extra_attrs={"point": json.dumps(summary)}, overwrite=args.overwrite)
    summary = dict(summary, out=args.out)
    if args.protocol == "slow":
        summary["points"] = points
    if args.json:
        print(json.dumps(summary))
    else:
        for p in points:
            print(f"A omega = {p['velocity']:8.4g} cm/s  Gamma = {p['gamma']:8.3g}  b = {p['damping']:.4g} 1/s  "
                  f"P_walls = {p['wall_power']:.4g}  P_diss = {p['dissipation_power']:.4g} erg/s  "
                  f"mismatch {p['power_mismatch']:.2%}  V = {p.get('max_collective_velocity', float('nan')):.4g} cm/s")
        print(f"written {args.out}")
    return 0
