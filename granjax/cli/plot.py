"""``granjax plot``: figures of a sweep store (phase diagram, damping, velocity field), and a
movie or a picture of the bed of a run file or of a sweep point."""
from __future__ import annotations

import argparse
import os
import sys

from .args import number, png_path
from .checks import check_output, input_kind
from .limits import MAX_FPS, MAX_STEPS
from .messages import refuse


def add_parser(sub):
    from ..constants import MOVIE_QUANTITIES as QUANTITIES

    pl = sub.add_parser("plot", help="figures from a sweep store; a movie or a picture of the bed", description=(
        "phase-diagram, damping, damper, field: figures from a sweep store (PNG). movie: a run file's snapshots "
        "as .mp4 (ffmpeg) or .gif. bed: one state as a PNG, of a run file or of a sweep store's point."))
    pl.add_argument("kind", choices=("phase-diagram", "damping", "damper", "field", "movie", "bed"),
                    help="the figure: phase-diagram, damping, damper (eta and |M*|/M against Gamma), field "
                         "(of a sweep store); movie, bed")
    pl.add_argument("store", help="a sweep store written by granjax sweep (movie: a run file; bed: either)")
    pl.add_argument("--out", required=True,
                    help="PNG file (an existing PNG is replaced); movie: .mp4 (a .gif without ffmpeg) or .gif")
    pl.add_argument("--x", choices=("velocity", "gamma"), default=None, help="damping: the abscissa (default velocity)")
    pl.add_argument("--point", type=number("a point index", lo=0, integer=True), default=None,
                    help="field: which point (default: the one with the largest collective velocity); "
                         "bed of a sweep store: the point whose end state is drawn")
    pl.add_argument("--quantity", choices=tuple(QUANTITIES), default=None,
                    help="movie, bed: the grains' colour (default speed, container frame)")
    pl.add_argument("--frame", choices=("lab", "container"), default=None,
                    help="movie, bed: lab frame, where the container moves (default), or container frame")
    pl.add_argument("--fps", type=number("frames a second", lo=0, hi=MAX_FPS, lo_open=True), default=None,
                    help="movie: frames a second (default 10)")
    pl.add_argument("--stride", type=number("a stride", lo=1, hi=MAX_STEPS, integer=True), default=None,
                    help="movie: every n-th snapshot (default 1)")
    pl.add_argument("--snapshot", type=number("a snapshot index", lo=-MAX_STEPS, hi=MAX_STEPS, integer=True),
                    default=None, help="bed of a run file: which snapshot (-1 the last; default: the final state)")
    pl.add_argument("--no-progress", action="store_true", help="movie: no progress bar")


def _given_for(args, kinds):
    """Refuse the movie and bed options given to a plot kind they do nothing for."""
    for name, used in (("quantity", ("movie", "bed")), ("frame", ("movie", "bed")), ("fps", ("movie",)),
                       ("stride", ("movie",)), ("snapshot", ("bed",))):
        if getattr(args, name) is not None and args.kind not in used:
            refuse("plot", f"--{name} is for the {' and '.join(used)} plot{'s' if len(used) > 1 else ''}")
    if args.no_progress and args.kind != "movie":
        refuse("plot", "--no-progress is for the movie")
    if args.x is not None and args.kind != "damping":
        refuse("plot", "--x is for the damping plot")
    if args.point is not None and args.kind not in kinds:
        refuse("plot", "--point is for the field plot and the bed of a sweep store")


def _cmd_movie(args):
    import warnings

    from ..export import load_snapshots
    from ..io import RUN_SCHEMA
    from ..movie import Look, movie, movie_path

    if not args.out.lower().endswith((".mp4", ".gif")):
        refuse("plot", f"--out: a movie must end in .mp4 or .gif, got {args.out!r}")
    input_kind("plot", args.store, (RUN_SCHEMA,))
    snaps = load_snapshots(args.store)  # one line if the run file holds none
    path = movie_path(args.out)
    check_output("plot", path, schema=os.path.splitext(path)[1][1:].lower(), overwrite=True, hint="")
    if path != args.out:
        print(f"granjax plot: ffmpeg is not on PATH (pip install \"granjax[video]\" brings one): writing the GIF "
              f"{path} instead of {args.out}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the fallback to GIF, said above in the CLI's words
        m = movie(snaps, args.out, Look(quantity=args.quantity or "speed", frame=args.frame or "lab"),
                  fps=args.fps or 10.0, stride=args.stride or 1, progress=not args.no_progress)
    print(f"written {m.path} ({m.frames} frames of {m.size[0]} x {m.size[1]} pixels, {m.writer})")
    return 0


def _sweep_point_snapshots(args):
    """The end state of sweep point --point as a Snapshots (radii, walls and drive from its scene)."""
    import numpy as np

    from ..export import scene_snapshots
    from ..sweep import columns, point_scene, read_store

    store = read_store(args.store)
    if args.point is None:
        refuse("plot", "the bed of a sweep store needs --point K (the point whose end state is drawn)")
    cols, k = columns(store), args.point
    if k >= len(store.records):
        refuse("plot", f"point {k} is not in {args.store} (it has {len(store.records)} points, 0 to "
                        f"{len(store.records) - 1})")
    if cols["status"][k] != "ok":
        refuse("plot", f"point {k} of {args.store} was not run to the end (status {cols['status'][k]})")
    if "final_position" not in cols or not np.all(np.isfinite(cols["final_position"][k])):
        refuse("plot", f"{args.store} keeps no end state of point {k} (written before sweep stores kept them)")
    rec = store.records[k]
    scene = point_scene(store.spec, rec["frequency"], rec["velocity"])
    if scene.n_grains != cols["final_position"].shape[1]:
        refuse("plot", f"point {k}'s end state has {cols['final_position'].shape[1]} disks, its scene "
                        f"{scene.n_grains}")
    t = float(cols["final_time"][k])
    step = int(round(t / float(scene.params.dt)))
    return scene_snapshots(scene, [t], [step], cols["final_position"][k][None], cols["final_velocity"][k][None],
                           cols["final_spin"][k][None], path=args.store, source="final")


def _cmd_bed(args):
    from ..export import load_snapshots
    from ..io import RUN_SCHEMA, SWEEP_SCHEMA
    from ..movie import Look, bed

    _png_out(args.out)
    kind = input_kind("plot", args.store, (RUN_SCHEMA, SWEEP_SCHEMA))
    if kind == SWEEP_SCHEMA:
        if args.snapshot is not None:
            refuse("plot", "--snapshot is for a run file; a sweep store keeps each point's end state (--point)")
        snaps, index = _sweep_point_snapshots(args), 0
    else:
        if args.point is not None:
            refuse("plot", "--point is for a sweep store; for a run file's snapshots use --snapshot")
        which = "final" if args.snapshot is None else "snapshots"
        snaps, index = load_snapshots(args.store, which=which), args.snapshot or 0
        if not -len(snaps) <= index < len(snaps):
            refuse("plot", f"--snapshot {index} is out of range: {args.store} holds {len(snaps)} snapshots "
                            f"(0 to {len(snaps) - 1}, or -1 for the last)")
    check_output("plot", args.out, schema="png", overwrite=True, hint="")
    bed(snaps, args.out, index, Look(quantity=args.quantity or "speed", frame=args.frame or "lab"))
    print(f"written {args.out}")
    return 0


def _png_out(path):
    try:
        png_path(path)
    except argparse.ArgumentTypeError as e:
        refuse("plot", f"--out: {e}")


def _check_damper_columns(args, cols, ok):
    """Refuse a store none of whose finished points has a damper measure to draw (one written
    before sweep stores kept them reads them as NaN)."""
    import numpy as np

    drawn = [np.isfinite(cols[k][ok].astype(float)) & (cols[k][ok].astype(float) > 0)
             for k in ("loss_factor", "mass_ratio")]
    if not (drawn[0].any() or drawn[1].any()):
        refuse("plot", f"{args.store} holds no damper measures (loss_factor, mass_ratio) to draw (a store "
                        "written before sweep stores kept them reads them as NaN)")


def cmd_plot(args):
    import numpy as np

    from .. import plot
    from ..sweep import columns, read_store

    _given_for(args, ("field", "bed"))
    if args.kind == "movie":
        return _cmd_movie(args)
    if args.kind == "bed":
        return _cmd_bed(args)
    _png_out(args.out)
    store = read_store(args.store)  # checked on open: one line if it is not a sound sweep store
    check_output("plot", args.out, schema="png", overwrite=True, hint="")
    cols = columns(store)
    ok = cols["status"] == "ok"
    if not ok.any():
        refuse("plot", f"{args.store} holds no finished point yet")
    if args.kind == "phase-diagram":
        plot.phase_diagram(cols, args.out)
    elif args.kind == "damping":
        plot.damping(cols, args.out, x=args.x or "velocity")
    elif args.kind == "damper":
        _check_damper_columns(args, cols, ok)
        plot.damper(cols, args.out)
    else:
        if "field_vx" not in cols:
            refuse("plot", f"{args.store} holds no velocity fields")
        k = args.point
        if k is None:
            v = np.where(ok, cols["max_collective_velocity"].astype(float), -np.inf)
            k = int(np.nanargmax(v))
        if k >= len(ok) or not ok[k]:
            refuse("plot", f"point {k} is not a finished point of {args.store}")
        from ..scene import PAPER_BOX as L
        cells = cols["field_vx"].shape[-1]
        centres = (np.arange(cells) + 0.5) * L / cells
        field = {"vx": cols["field_vx"][k], "vy": cols["field_vy"][k], "x": centres, "y": centres,
                 "occupancy": cols["field_occupancy"][k],
                 "max_collective_velocity": float(cols["max_collective_velocity"][k])}
        plot.velocity_field(field, args.out, title=f"f = {cols['frequency'][k]:g} Hz, "
                            f"A omega = {cols['velocity'][k]:.4g} cm/s")
    print(f"written {args.out}")
    return 0
