"""``granjax collide``, ``bench`` and ``export``: a binary collision, the throughput of the
paper scene, and a run file's snapshots for ParaView/VisIt or OVITO."""
from __future__ import annotations

import json
import sys

from .args import device_count, host_devices, int_list, number, png_path
from .checks import check_output, given_without, input_kind
from .limits import EXIT_UNSTABLE, MAX_BENCH_STEPS, MAX_REPEATS, MAX_SPEED, RADIUS_RANGE
from .messages import cli_terms, refuse


def add_export_parser(sub):
    ex = sub.add_parser("export", help="a run file's snapshots for ParaView/VisIt (xdmf) or OVITO and ASE (extxyz)")
    ex.add_argument("run_file", help="a run file written by granjax run --snapshots")
    ex.add_argument("--format", choices=("xdmf", "extxyz"), required=True,
                    help="xdmf: a self-contained XDMF 3 file (the snapshots as XML text), for ParaView and "
                         "VisIt; extxyz: extended-XYZ text frames, for OVITO and ASE")
    ex.add_argument("--out", default=None, help="output (default: the run file with .xdmf or .xyz); an "
                                                "existing file is replaced only if granjax wrote it")
    ex.add_argument("--frame", choices=("container", "lab"), default=None,
                    help="extxyz: the frame of positions and velocities (default container)")
    ex.add_argument("--no-walls", action="store_true", help="extxyz: leave the wall disks out")


def add_collide_and_bench_parsers(sub):
    c = sub.add_parser("collide", help="a binary collision under the scene's force law")
    radius = number("a radius in cm", lo=RADIUS_RANGE[0], hi=RADIUS_RANGE[1])
    c.add_argument("--radius1", type=radius, default=1.0, help="radius of the first disk in cm (default 1)")
    c.add_argument("--radius2", type=radius, default=1.0, help="radius of the second disk in cm (default 1)")
    c.add_argument("--speed", type=number("a speed in cm/s", lo=0, hi=MAX_SPEED, lo_open=True), default=100.0,
                   help="relative impact speed in cm/s (default 100)")
    c.add_argument("--angle", type=number("an angle in degrees"), default=0.0,
                   help="angle between the relative velocity and the line of centres, in degrees (default 0)")
    c.add_argument("--no-damping", action="store_true", help="switch off the normal damping (gamma_n = 0)")
    c.add_argument("--json", action="store_true", help="print the result as one JSON object")

    b = sub.add_parser("bench", help="particle-steps per second of the paper scene")
    b.add_argument("--steps", type=number("a number of steps", lo=1, hi=MAX_BENCH_STEPS, integer=True),
                   default=None, help="steps per timed run (default 2000; 500 with --batch)")
    b.add_argument("--repeats", type=number("a number of repeats", lo=1, hi=MAX_REPEATS, integer=True), default=3,
                   help="timed runs of each; the median is reported (default 3)")
    b.add_argument("--batch", type=int_list, default=None,
                   help="comma-separated batch sizes, e.g. 1,4,16,64,256: total particle-steps/s against B")
    b.add_argument("--chart", type=png_path, default=None,
                   help="with --batch: where to save the chart (default bench-batch.png)")
    b.add_argument("--devices", type=device_count, default=None,
                   help="with --batch on a CPU: host devices to shard over (default: one per core)")
    b.add_argument("--json", action="store_true", help="print the throughputs as one JSON object")


def cmd_collide(args):
    from .. import Material, SimulationError
    from ..collide import collide

    if not (-90 < args.angle < 90):
        refuse("collide", "--angle must lie strictly between -90 and 90 degrees")
    material = Material(gamma_n=0.0) if args.no_damping else Material()
    try:
        r = collide(args.radius1, args.radius2, args.speed, args.angle, material=material).as_dict()
    except SimulationError as e:
        print(f"granjax collide: {cli_terms(e)}", file=sys.stderr)
        return EXIT_UNSTABLE
    if args.json:
        print(json.dumps(r))
    else:
        for k in ("restitution", "tangential_restitution", "contact_time", "max_compression"):
            print(f"{k:24s} {r[k]:.6g}")
    return 0


def cmd_bench(args):
    if args.batch:
        return _cmd_bench_batch(args)
    given_without("bench", args, ("chart", "devices"), "--batch")
    from ..bench import benchmark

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
    args.chart = args.chart or "bench-batch.png"
    check_output("bench", args.chart, schema="png", overwrite=True, hint="")
    host_devices(args.devices)
    from ..bench import benchmark_batch
    from ..plot import batch_throughput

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


def cmd_export(args):
    from ..export import load_snapshots, output_path, write_extxyz, write_xdmf
    from ..io import RUN_SCHEMA

    if args.format == "xdmf":
        if args.frame is not None or args.no_walls:
            refuse("export", f"--{'frame' if args.frame is not None else 'no-walls'} is for --format extxyz "
                              "(the XDMF sidecar names the stored container-frame arrays)")
        suffixes = (".xdmf", ".xmf")
    else:
        suffixes = (".xyz", ".extxyz")
    if args.out is not None and not args.out.lower().endswith(suffixes):
        refuse("export", f"--out: --format {args.format} must end in {' or '.join(suffixes)}, got {args.out!r}")
    input_kind("export", args.run_file, (RUN_SCHEMA,))
    load_snapshots(args.run_file)  # one line if the run file holds none
    out = output_path(args.run_file, args.format, args.out)
    check_output("export", out, schema=args.format, overwrite=True, hint="")
    if args.format == "xdmf":
        write_xdmf(args.run_file, out)
    else:
        write_extxyz(args.run_file, out, frame=args.frame or "container", walls=not args.no_walls)
    print(f"written {out}")
    return 0
