"""The ``granjax`` command: a thin layer over the library.

    granjax run      simulate the paper's scene for a few drive cycles, write HDF5
    granjax collide  a binary collision: restitution, contact time, compression
    granjax bench    particle-steps per second of the paper scene, float32 and float64
                     (--batch 1,4,16: total throughput of batches against B)
    granjax sweep    a batched, resumable sweep over the (A, omega) plane -> HDF5 store
    granjax plot     phase-diagram | damping | field, from a sweep store

Arguments are checked before any compute (and before JAX is imported); a user
mistake prints one line on stderr and exits with status 2; a simulation that
goes unstable exits with status 3. No traceback for either.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

EXIT_USAGE = 2
EXIT_UNSTABLE = 3


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _number(kind, *, positive=False, nonnegative=False, integer=False):
    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite {kind}, got {text!r}")
        if positive and value <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        if nonnegative and value < 0:
            raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
        return value

    return parse


def _float_list(text):
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def _int_list(text):
    values = _float_list(text)
    if not all(v == int(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected whole numbers, got {text!r}")
    return [int(v) for v in values]


def _grid(text):
    try:
        parts = [p.split(":") for p in text.split(",")]
        (a_lo, a_hi, na), (w_lo, w_hi, nw) = parts
        out = (float(a_lo), float(a_hi), int(na), float(w_lo), float(w_hi), int(nw))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A_LO:A_HI:NA,W_LO:W_HI:NW, got {text!r}") from None
    if not (0 < out[0] <= out[1] and out[2] >= 1 and 0 < out[3] <= out[4] and out[5] >= 1):
        raise argparse.ArgumentTypeError(f"expected 0 < LO <= HI and counts >= 1, got {text!r}")
    return out


def usable_cores() -> int:
    """The cores this process may run on (``taskset`` and cgroup CPU sets count), at least 1."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):  # no affinity interface (macOS, Windows)
        return os.cpu_count() or 1


def _host_devices(n):
    """On a CPU, split it into ``n`` (default: one per usable core) host devices for sharding.

    Must run before JAX starts its backend; an XLA_FLAGS setting of the user's wins.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = n or usable_cores()
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={n}").strip()


def _png_path(text):
    if not text.lower().endswith(".png"):
        raise argparse.ArgumentTypeError(f"output must end in .png, got {text!r}")
    folder = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(folder):
        raise argparse.ArgumentTypeError(f"no such folder for the output: {folder}")
    return text


def _out_path(text):
    folder = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(folder):
        raise argparse.ArgumentTypeError(f"folder {folder!r} does not exist")
    if not text.endswith((".h5", ".hdf5")):
        raise argparse.ArgumentTypeError(f"output must end in .h5 or .hdf5, got {text!r}")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="granjax", description="Vibrated granular materials: a 2D soft-disk DEM in JAX (CGS units).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    r = sub.add_parser("run", help="simulate the paper's scene", description=(
        "Simulate the scene of Saluena, Poeschel and Esipov (1999): 500 disks, radii U[0.6, 1.4] cm, "
        "box of side 100 cm with rough walls, shaken horizontally x(t) = A sin(2 pi f t)."))
    r.add_argument("--frequency", type=_number("a frequency in Hz", positive=True), default=20.0,
                   help="drive frequency f in Hz (default 20)")
    drive = r.add_mutually_exclusive_group()
    drive.add_argument("--velocity", type=_number("a velocity in cm/s", nonnegative=True),
                       help="velocity amplitude A omega in cm/s (default 600)")
    drive.add_argument("--amplitude", type=_number("an amplitude in cm", nonnegative=True),
                       help="amplitude A in cm")
    r.add_argument("--cycles", type=_number("a number of cycles", positive=True), default=5.0,
                   help="drive cycles to simulate without --protocol (default 5)")
    r.add_argument("--protocol", choices=("fast", "slow"),
                   help="the paper's cooling protocols: discard, then average over whole cycles; "
                        "reports the damping b and both dissipation estimates")
    r.add_argument("--discard", type=_number("a number of cycles", nonnegative=True), default=30.0,
                   help="with --protocol: cycles discarded at each point (default 30)")
    r.add_argument("--average", type=_number("a number of cycles", positive=True), default=30.0,
                   help="with --protocol: cycles averaged at each point (default 30)")
    r.add_argument("--start-velocity", type=_number("a velocity in cm/s", positive=True), default=1000.0,
                   help="with --protocol slow: A omega of the first point, divided by 1.2 down to "
                        "--velocity (default 1000; at 2000 cm/s and f <= 20 Hz the literal model "
                        "crushes grains through each other and stops, see the README)")
    r.add_argument("--seed", type=_number("an integer seed", integer=True, nonnegative=True), default=0)
    r.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    r.add_argument("--integrator", choices=("verlet", "gear", "euler"), default="verlet",
                   help="time-stepping scheme (README, 'Integrators and stability')")
    r.add_argument("--grains", type=_number("a number of grains", integer=True, positive=True), default=500,
                   help="number of grains (default 500, the paper's)")
    r.add_argument("--dt", type=_number("a time step in s", positive=True),
                   help="time step in s (default: automatic, t_c/50)")
    r.add_argument("--out", type=_out_path, default="granjax-run.h5", help="HDF5 output (default granjax-run.h5)")
    r.add_argument("--snapshots", action="store_true", help="store positions and velocities after every cycle")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    c = sub.add_parser("collide", help="a binary collision under the scene's force law")
    c.add_argument("--radius1", type=_number("a radius in cm", positive=True), default=1.0)
    c.add_argument("--radius2", type=_number("a radius in cm", positive=True), default=1.0)
    c.add_argument("--speed", type=_number("a speed in cm/s", positive=True), default=100.0,
                   help="relative impact speed in cm/s")
    c.add_argument("--angle", type=_number("an angle in degrees"), default=0.0,
                   help="angle between the relative velocity and the line of centres, degrees")
    c.add_argument("--no-damping", action="store_true", help="switch off the normal damping (gamma_n = 0)")
    c.add_argument("--json", action="store_true")

    b = sub.add_parser("bench", help="particle-steps per second of the paper scene")
    b.add_argument("--steps", type=_number("a number of steps", integer=True, positive=True), default=None,
                   help="steps per timed run (default 2000; 500 with --batch)")
    b.add_argument("--repeats", type=_number("a number of repeats", integer=True, positive=True), default=3)
    b.add_argument("--batch", type=_int_list, default=None,
                   help="comma-separated batch sizes, e.g. 1,4,16,64,256: total particle-steps/s against B")
    b.add_argument("--chart", type=_png_path, default="bench-batch.png",
                   help="with --batch: where to save the chart (default bench-batch.png)")
    b.add_argument("--devices", type=_number("a number of devices", integer=True, positive=True), default=None,
                   help="with --batch on a CPU: host devices to shard over (default: one per core)")
    b.add_argument("--json", action="store_true")

    w = sub.add_parser("sweep", help="a batched, resumable sweep over the (A, omega) plane", description=(
        "Every frequency with every velocity (fast cooling: every point from the standard fluidized "
        "start, batched), or one chain per frequency down the velocities (slow cooling: batched across "
        "frequencies). --grid gives the points in the paper's scaled units instead."))
    w.add_argument("--frequencies", type=_float_list, default=None, help="Hz, comma-separated")
    w.add_argument("--velocities", type=_float_list, default=None, help="A omega in cm/s, comma-separated")
    w.add_argument("--grid", type=_grid, default=None, metavar="A_LO:A_HI:NA,W_LO:W_HI:NW",
                   help="log-spaced scaled amplitudes A/L and scaled frequencies omega/sqrt(g/L) (fast only)")
    w.add_argument("--max-velocity", type=_number("a velocity in cm/s", positive=True), default=None,
                   help="with --grid: drop points with A omega above this (cm/s)")
    w.add_argument("--protocol", choices=("fast", "slow"), default="fast")
    w.add_argument("--cycles", type=_number("a number of cycles", integer=True, positive=True), default=None,
                   help="cycles averaged (default 30); as many again are discarded unless --discard")
    w.add_argument("--discard", type=_number("a number of cycles", integer=True, nonnegative=True), default=None)
    w.add_argument("--seed", type=_number("an integer seed", integer=True, nonnegative=True), default=0)
    w.add_argument("--grains", type=_number("a number of grains", integer=True, positive=True), default=500)
    w.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    w.add_argument("--variant", choices=("literal", "shear_without_meff", "smooth_walls", "fill_20"),
                   default="literal", help="a reading of the paper where it is ambiguous (README, 'Variants')")
    w.add_argument("--integrator", choices=("verlet", "gear", "euler"), default="verlet",
                   help="time-stepping scheme (default verlet; 'gear' with --steps-per-contact 20 is the "
                        "fast setting for b, README 'Speed against accuracy')")
    w.add_argument("--steps-per-contact", type=_number("a number of steps", positive=True), default=50.0,
                   help="dt = t_c / this (default 50)")
    w.add_argument("--batch-size", type=_number("a batch size", integer=True, positive=True), default=None,
                   help="points per batch (default: on a CPU one per host device, i.e. per core; 16 on an "
                        "accelerator)")
    w.add_argument("--devices", type=_number("a number of devices", integer=True, positive=True), default=None,
                   help="on a CPU: host devices to shard each batch over (default: one per core)")
    w.add_argument("--out", type=_out_path, default="sweep.h5")
    w.add_argument("--resume", action="store_true", help="continue the sweep stored in --out")
    w.add_argument("--json", action="store_true", help="print the counts and the store path as JSON")
    w.add_argument("--no-progress", action="store_true")

    pl = sub.add_parser("plot", help="figures from a sweep store")
    pl.add_argument("kind", choices=("phase-diagram", "damping", "field"))
    pl.add_argument("store", help="a sweep store written by granjax sweep")
    pl.add_argument("--out", type=_png_path, required=True, help="PNG file")
    pl.add_argument("--x", choices=("velocity", "gamma"), default="velocity", help="damping: the abscissa")
    pl.add_argument("--point", type=_number("a point index", integer=True, nonnegative=True), default=None,
                    help="field: which point (default: the one with the largest collective velocity)")
    return p


def _cmd_run(args):
    if args.protocol:
        return _cmd_protocol(args)
    from . import SimulationError, paper_scene, run, run_summary
    from .io import write_run

    velocity = args.velocity if args.velocity is not None else (None if args.amplitude is not None else 600.0)
    scene = paper_scene(frequency=args.frequency, velocity=velocity, amplitude=args.amplitude,
                        seed=args.seed, dtype=args.dtype, n_grains=args.grains, dt=args.dt,
                        integrator=args.integrator)
    if args.dt is not None and not scene.steps_per_cycle:
        steps = int(round(args.cycles * 2 * math.pi / float(scene.params.omega) / args.dt))
        kw = dict(steps=max(steps, 1))
    else:
        kw = dict(cycles=args.cycles)
    try:
        result = run(scene, progress=not args.no_progress, snapshot_every_chunk=args.snapshots, **kw)
    except SimulationError as e:
        print(f"granjax run: {e}", file=sys.stderr)
        return EXIT_UNSTABLE
    write_run(args.out, result)
    s = run_summary(result)
    s["out"] = args.out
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
    return 0


def _cmd_protocol(args):
    from . import SimulationError
    from .io import write_run
    from .protocols import fast_cooling, point_summary, slow_cooling, slow_cooling_amplitudes

    if args.dt is not None:
        raise _UsageError("granjax run: --protocol needs the automatic dt (whole cycles); drop --dt")
    omega = 2 * math.pi * args.frequency
    velocity = args.velocity if args.velocity is not None else (
        args.amplitude * omega if args.amplitude is not None else 600.0)
    common = dict(discard=args.discard, average=args.average, seed=args.seed, dtype=args.dtype,
                  n_grains=args.grains, progress=not args.no_progress, integrator=args.integrator)
    last = {}
    try:
        if args.protocol == "fast":
            summary, result = fast_cooling(args.frequency, velocity, **common)
            summary["protocol"] = "fast"
            points = [summary]
            last["result"] = result
        else:
            if args.start_velocity < velocity:
                raise _UsageError("granjax run: --start-velocity must be at least --velocity")
            amps = slow_cooling_amplitudes(args.start_velocity, velocity, args.frequency)

            def keep(summary, result):
                last["result"] = result

            points = slow_cooling(args.frequency, amps, on_point=keep, **common)
            summary = points[-1]
    except SimulationError as e:
        print(f"granjax run: {e}", file=sys.stderr)
        return EXIT_UNSTABLE
    write_run(args.out, last["result"], extra_attrs={"point": json.dumps(summary)})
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


def _cmd_collide(args):
    from .collide import collide

    r = collide(args.radius1, args.radius2, args.speed, args.angle, damping=not args.no_damping)
    if args.json:
        print(json.dumps(r))
    else:
        for k in ("restitution", "tangential_restitution", "contact_time", "max_compression"):
            print(f"{k:24s} {r[k]:.6g}")
    return 0


def _cmd_bench(args):
    if args.batch:
        return _cmd_bench_batch(args)
    from .bench import benchmark

    out = {}
    for dtype in ("float32", "float64"):
        r = benchmark(dtype, steps=args.steps or 2000, repeats=args.repeats)
        out[dtype] = r["particle_steps_per_second"]
        if not args.json:
            print(f"{dtype}: {r['particle_steps_per_second']:.3g} particle-steps/s "
                  f"({r['seconds_per_step'] * 1e6:.1f} us/step, 500 grains, median of {r['repeats']})")
    if args.json:
        print(json.dumps(out))
    return 0


def _cmd_bench_batch(args):
    _host_devices(args.devices)
    from .bench import benchmark_batch
    from .plot import batch_throughput

    def show(row):
        if not args.json:
            print(f"B = {row['batch']:4d}: {row['particle_steps_per_second']:.3g} particle-steps/s in total "
                  f"({row['devices']} device(s))", flush=True)

    r = benchmark_batch(args.batch, steps=args.steps or 500, repeats=args.repeats,
                        progress=show)
    batch_throughput(r, args.chart)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"single scene (same run): {r['single']:.3g} particle-steps/s; chart {args.chart}")
    return 0


def _sweep_spec(args):
    from .sweep import check_spec, grid_spec, scaled_grid

    average = args.cycles if args.cycles is not None else 30
    discard = args.discard if args.discard is not None else average
    common = dict(protocol=args.protocol, discard=discard, average=average, seed=args.seed,
                  n_grains=args.grains, dtype=args.dtype, variant=args.variant,
                  integrator=args.integrator, steps_per_contact=float(args.steps_per_contact))
    if args.grid is not None:
        if args.frequencies or args.velocities:
            raise _UsageError("granjax sweep: give either --grid or --frequencies and --velocities")
        if args.protocol != "fast":
            raise _UsageError("granjax sweep: --grid is for fast cooling")
        import numpy as np

        a_lo, a_hi, na, w_lo, w_hi, nw = args.grid
        spec = scaled_grid(np.geomspace(a_lo, a_hi, na), np.geomspace(w_lo, w_hi, nw),
                           max_velocity=args.max_velocity, **common)
    else:
        if not args.frequencies or not args.velocities:
            raise _UsageError("granjax sweep: give --frequencies and --velocities (or --grid)")
        spec = grid_spec(args.frequencies, args.velocities, **common)
    check_spec(spec)
    return spec


def _cmd_sweep(args):
    spec = _sweep_spec(args)
    from .sweep import SweepStore

    store = SweepStore.open(args.out, spec, resume=args.resume)  # refuses a foreign store before compute
    _host_devices(args.devices)
    from .sweep import run_sweep

    if args.batch_size is None:
        from .batch import default_batch_size

        args.batch_size = default_batch_size()
    try:
        run_sweep(store, batch_size=args.batch_size, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"granjax sweep: interrupted; {store.counts()['ok'] + store.counts()['failed']} points are "
              f"stored in {args.out}; rerun with --resume to continue", file=sys.stderr)
        return 130
    counts = store.counts()
    if args.json:
        print(json.dumps({"out": args.out, **counts}))
    else:
        print(f"granjax sweep: {counts['ok']} points done, {counts['failed']} failed; written {args.out}")
        for r in store.records:
            if r["status"] == "failed":
                print(f"  failed: f = {r['frequency']:g} Hz, A omega = {r['velocity']:.4g} cm/s: {r['message']}")
    return 0


def _cmd_plot(args):
    import numpy as np

    from . import plot
    from .sweep import columns, read_store

    if not os.path.exists(args.store):
        raise _UsageError(f"granjax plot: no such file {args.store}")
    store = read_store(args.store)
    cols = columns(store)
    ok = cols["status"] == "ok"
    if not ok.any():
        raise _UsageError(f"granjax plot: {args.store} holds no finished point yet")
    if args.kind == "phase-diagram":
        plot.phase_diagram(cols, args.out)
    elif args.kind == "damping":
        plot.damping(cols, args.out, x=args.x)
    else:
        if "field_vx" not in cols:
            raise _UsageError(f"granjax plot: {args.store} holds no velocity fields")
        k = args.point
        if k is None:
            v = np.where(ok, cols["max_collective_velocity"].astype(float), -np.inf)
            k = int(np.nanargmax(v))
        if k >= len(ok) or not ok[k]:
            raise _UsageError(f"granjax plot: point {k} is not a finished point of {args.store}")
        from .scene import PAPER_BOX as L
        cells = cols["field_vx"].shape[-1]
        centres = (np.arange(cells) + 0.5) * L / cells
        field = {"vx": cols["field_vx"][k], "vy": cols["field_vy"][k], "x": centres, "y": centres,
                 "occupancy": cols["field_occupancy"][k],
                 "max_collective_velocity": float(cols["max_collective_velocity"][k])}
        plot.velocity_field(field, args.out, title=f"f = {cols['frequency'][k]:g} Hz, "
                            f"A omega = {cols['velocity'][k]:.4g} cm/s")
    print(f"written {args.out}")
    return 0


def main(argv=None) -> int:
    import jax

    # the command's own setting (importing granjax changes none): float64 scenes and the
    # float64 energy ledger need JAX's 64-bit types
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        if args.command == "collide" and not (-90 < args.angle < 90):
            raise _UsageError("granjax collide: --angle must lie strictly between -90 and 90 degrees")
    except _UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_USAGE
    from .scene import SceneError

    try:
        return {"run": _cmd_run, "collide": _cmd_collide, "bench": _cmd_bench, "sweep": _cmd_sweep,
                "plot": _cmd_plot}[args.command](args)
    except SceneError as e:
        print(f"granjax {args.command}: {e}", file=sys.stderr)
        return EXIT_USAGE
    except _UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"granjax {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
