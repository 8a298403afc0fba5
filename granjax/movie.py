"""Pictures of the bed: a movie of a run's snapshots, and one state as a PNG (matplotlib, imported lazily).

The grains are drawn to scale (an :class:`matplotlib.collections.EllipseCollection` in data
units), coloured by a quantity (:data:`QUANTITIES`: speed by default), with the container's
wall disks and its outline; by default in the *lab* frame, where the container moves as
x(t) = A sin(omega t) (computed from the snapshot times and the drive, see
:class:`granjax.export.Snapshots`), or in the container frame (``frame="container"``), where it
stands still. Every frame shows the time, the drive cycle and the drive phase omega t.

A movie is written with matplotlib's writers: MP4 through :class:`~matplotlib.animation.FFMpegWriter`
with the ffmpeg :func:`ffmpeg_executable` finds (matplotlib's: on PATH or
``rcParams["animation.ffmpeg_path"]``; else the binary the optional ``imageio-ffmpeg`` package
ships, ``pip install "granjax[video]"``), otherwise GIF through
:class:`~matplotlib.animation.PillowWriter` (a ``.mp4`` asked for without any ffmpeg becomes a
``.gif`` beside it, with a warning), under a
temporary name in the same folder and renamed when whole (:func:`granjax.files.atomic_file`). Figures are
built on ``FigureCanvasAgg``, never pyplot, so a notebook's or GUI's backend is left alone.
"""
from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Any, Optional

import numpy as np

from .constants import MOVIE_QUANTITIES as QUANTITIES  # what a frame can be coloured by
from .export import Snapshots, as_snapshots
from .files import atomic_binary, atomic_file, check_target
from .scene import SceneError

MOVIE_FORMATS = (".mp4", ".gif")


@dataclasses.dataclass
class Movie:
    """What :func:`movie` wrote: the path (a .gif where .mp4 was asked without ffmpeg), the
    number of frames, the frame size in pixels (width, height) and the writer used."""

    path: str
    frames: int
    size: tuple
    writer: str


@dataclasses.dataclass(frozen=True)
class Look:
    """How the bed is drawn, in a movie (:func:`movie`) or a picture (:func:`bed`).

    Args:
        quantity: the grains' colour, a key of :data:`QUANTITIES` (checked when made).
        frame: ``"lab"`` (the container moves as x(t) = A sin(omega t)) or ``"container"``
            (checked when made).
        width: the frame's width in pixels (at least 16; rounded up to even).
        height: the frame's height in pixels (the same).
        dpi: the figure's dots per inch.
        vmin: the colour scale's low end (None: from the values; see :func:`colour_norm`).
        vmax: its high end (None: from the values).
        cmap: a matplotlib colour map (None: coolwarm for a signed quantity, else viridis).
        title: the line above the bed (None: the drive).
    """

    quantity: str = "speed"
    frame: str = "lab"
    width: int = 720
    height: int = 600
    dpi: int = 100
    vmin: Optional[float] = None
    vmax: Optional[float] = None
    cmap: Any = None
    title: Optional[str] = None

    def __post_init__(self):
        _check_quantity(self.quantity)
        if self.frame not in ("lab", "container"):
            raise SceneError(f"frame must be 'lab' or 'container', got {self.frame!r}")


def _check_quantity(quantity):
    if quantity not in QUANTITIES:
        raise SceneError(f"unknown quantity {quantity!r}: choose one of {', '.join(QUANTITIES)}")


def quantity_values(snaps: Snapshots, quantity: str) -> np.ndarray:
    """(S, N) values of ``quantity`` (a key of :data:`QUANTITIES`) per snapshot and grain.

    Args:
      snaps: the run's :class:`granjax.export.Snapshots`.
      quantity: speed, vx (cm/s, container frame; ``_lab``: lab frame), vy (cm/s), spin (rad/s)
        or radius (cm).

    Returns:
      (S, N) float64 array, in the quantity's unit.
    """
    _check_quantity(quantity)
    v = snaps.lab_velocity() if quantity.endswith("_lab") else snaps.velocity
    v = np.asarray(v, np.float64)
    if quantity.startswith("speed"):
        return np.hypot(v[..., 0], v[..., 1])
    if quantity.startswith("vx"):
        return v[..., 0]
    if quantity == "vy":
        return v[..., 1]
    if quantity == "spin":
        return np.asarray(snaps.spin, np.float64)
    return np.broadcast_to(np.asarray(snaps.radius, np.float64), snaps.spin.shape)


def colour_norm(values, quantity: str, vmin=None, vmax=None):
    """A fixed colour scale for every frame: [0, 99th percentile] for a magnitude, symmetric
    about 0 for a signed quantity, unless ``vmin`` / ``vmax`` are given.

    Args:
      values: every frame's values (:func:`quantity_values`).
      quantity: their key of :data:`QUANTITIES`.
      vmin, vmax: the scale's ends, in the quantity's unit (None: from the values).

    Returns:
      a matplotlib ``Normalize``.
    """
    from matplotlib.colors import Normalize

    signed = QUANTITIES[quantity][1]
    finite = np.asarray(values)[np.isfinite(values)]
    top = float(np.percentile(np.abs(finite), 99)) if finite.size else 1.0
    top = top if top > 0 else 1.0
    lo = vmin if vmin is not None else (-top if signed else (0.0 if quantity != "radius" else float(finite.min())))
    hi = vmax if vmax is not None else top
    if not hi > lo:
        hi = lo + 1.0
    return Normalize(lo, hi)


def _figure(width: int, height: int, dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


class BedArtists:
    """The artists of one bed picture, created once and moved frame by frame (:meth:`show`)."""

    def __init__(self, fig, snaps: Snapshots, values, norm, *, quantity="speed", frame="lab", cmap=None,
                 title=None):
        from matplotlib.collections import EllipseCollection
        from matplotlib.patches import Rectangle

        if frame not in ("lab", "container"):
            raise SceneError(f"frame must be 'lab' or 'container', got {frame!r}")
        self.snaps, self.values, self.frame = snaps, values, frame
        L, A, rw = snaps.box_side, snaps.amplitude if frame == "lab" else 0.0, snaps.wall_radius
        pad = rw + 0.02 * L
        ax = fig.add_axes((0.08, 0.08, 0.74, 0.80))
        ax.set_xlim(-A - pad, L + A + pad)
        ax.set_ylim(-pad, L + pad)
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm, lab frame)" if frame == "lab" else "x (cm, container frame)")
        ax.set_ylabel("y (cm)")
        d = 2.0 * np.asarray(snaps.radius, np.float64)
        cmap = cmap or ("coolwarm" if QUANTITIES[quantity][1] else "viridis")
        self.grains = EllipseCollection(d, d, np.zeros_like(d), units="xy", offsets=snaps.position[0],
                                        offset_transform=ax.transData, cmap=cmap, norm=norm,
                                        edgecolors="k", linewidths=0.2)
        ax.add_collection(self.grains)
        dw = np.full(len(snaps.walls), 2.0 * rw)
        self.walls = EllipseCollection(dw, dw, np.zeros_like(dw), units="xy", offsets=snaps.walls,
                                       offset_transform=ax.transData, facecolors="0.6", edgecolors="0.3",
                                       linewidths=0.2)
        ax.add_collection(self.walls)
        self.box = Rectangle((0.0, 0.0), L, L, fill=False, edgecolor="0.2", linewidth=0.8)
        ax.add_patch(self.box)
        cax = fig.add_axes((0.85, 0.08, 0.03, 0.80))
        fig.colorbar(self.grains, cax=cax, label=QUANTITIES[quantity][0])
        head = title or (f"f = {snaps.frequency:g} Hz, A = {snaps.amplitude:.3g} cm, "
                         f"A omega = {snaps.amplitude * snaps.omega:.4g} cm/s")
        fig.text(0.08, 0.955, head, fontsize=10)
        self.clock = fig.text(0.08, 0.915, "", fontsize=9)
        self.ax = ax

    def show(self, s: int):
        """Move the artists to snapshot ``s``."""
        sn = self.snaps
        x0 = float(sn.container_x()[s]) if self.frame == "lab" else 0.0
        shift = np.array([x0, 0.0])
        self.grains.set_offsets(np.asarray(sn.position[s], np.float64) + shift)
        self.grains.set_array(np.asarray(self.values[s]))
        self.walls.set_offsets(np.asarray(sn.walls, np.float64) + shift)
        self.box.set_x(x0)
        t = float(sn.time[s])
        cycle = t * sn.omega / (2.0 * np.pi)
        phase = round(float(np.degrees(sn.phase()[s]))) % 360
        x = round(float(sn.container_x()[s]), 2) + 0.0  # no "-0.00"
        self.clock.set_text(f"t = {t:.4f} s   cycle {cycle:.2f}   phase omega t = {phase:d} deg   x(t) = {x:+.2f} cm")


def _even(n) -> int:
    n = int(n)
    if n < 16:
        raise SceneError(f"a frame needs at least 16 pixels a side, got {n}")
    return n + (n % 2)  # H.264 wants even sizes


def ffmpeg_executable():
    """The ffmpeg an MP4 is written with: matplotlib's (``ffmpeg`` on PATH, or
    ``rcParams["animation.ffmpeg_path"]``), else the binary of the ``imageio-ffmpeg`` package
    where it is installed, else None."""
    import matplotlib
    from matplotlib.animation import FFMpegWriter

    if FFMpegWriter.isAvailable():
        return FFMpegWriter.bin_path()
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):  # not installed, or no binary for this platform
        return None
    with matplotlib.rc_context({"animation.ffmpeg_path": exe}):  # matplotlib's own check, on that binary
        return exe if FFMpegWriter.isAvailable() else None


def movie_path(out) -> str:
    """Where :func:`movie` writes ``out``: ``out`` itself, or for a ``.mp4`` without any ffmpeg
    (:func:`ffmpeg_executable`) the ``.gif`` beside it; any suffix but .mp4 and .gif is refused."""
    out = os.fspath(out)
    suffix = os.path.splitext(out)[1].lower()
    if suffix not in MOVIE_FORMATS:
        raise SceneError(f"unknown movie format {suffix or out!r}: the output must end in .mp4 or .gif")
    if suffix == ".mp4" and ffmpeg_executable() is None:
        return os.path.splitext(out)[0] + ".gif"
    return out


def _mp4_writer(fps, exe: str):
    """matplotlib's FFMpegWriter running ``exe`` (H.264, yuv420p, MP4 whatever the file's name),
    with granjax in the MP4's comment; matplotlib's settings are left as they are."""
    from matplotlib.animation import FFMpegWriter

    class Mp4Writer(FFMpegWriter):
        @classmethod
        def bin_path(cls):
            return exe

    return Mp4Writer(fps=fps, codec="h264", metadata={"comment": "granjax"},
                     extra_args=["-pix_fmt", "yuv420p", "-f", "mp4"])


def _gif_writer(fps):
    """matplotlib's PillowWriter, saving as GIF whatever the file's name (the movie is written
    under a temporary name first), with granjax named in the GIF's comment."""
    from matplotlib.animation import PillowWriter

    class GifWriter(PillowWriter):
        def finish(self):
            self._frames[0].save(self.outfile, format="GIF", save_all=True, append_images=self._frames[1:],
                                 duration=int(1000 / self.fps), loop=0, comment=b"granjax")

    return GifWriter(fps=fps)


def movie_writer(out, fps: float):
    """(path, writer, name) for ``out``: FFMpegWriter for .mp4 where an ffmpeg is found (else a
    .gif beside it, with a warning), PillowWriter for .gif; any other suffix is refused. The
    writers are told their format, so they may write to any name (:func:`granjax.files.atomic_file`).

    Args:
      out: the movie's path (.mp4 or .gif).
      fps: frames per second, > 0.

    Returns:
      (the path written, the matplotlib writer, "ffmpeg" or "pillow"); a bad suffix, fps or
      folder: SceneError.
    """
    path = movie_path(out)
    if not (fps > 0):
        raise SceneError(f"fps must be positive, got {fps!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SceneError(f"no such folder for the movie: {folder}")
    if path.lower().endswith(".mp4"):
        return path, _mp4_writer(fps, ffmpeg_executable()), "ffmpeg"
    if os.fspath(out) != path:
        warnings.warn(f"no ffmpeg (none on PATH; pip install \"granjax[video]\" brings one): writing a GIF "
                      f"({path}) instead of {os.fspath(out)}", stacklevel=3)
    return path, _gif_writer(fps), "pillow"


def movie(source, out, look: Optional[Look] = None, *, fps: float = 10.0, stride: int = 1,
          progress: bool = True) -> Movie:
    """A movie of a run's snapshots, one frame per snapshot (every ``stride``-th).

    Args:
        source: a run file written by :func:`granjax.io.write_run` with snapshots, a
            :class:`granjax.RunResult` run with ``record=granjax.Record(snapshots=True)``, or a
            :class:`granjax.export.Snapshots`.
        out: the movie's path, ``.mp4`` or ``.gif``.
        look: how the bed is drawn (:class:`Look`; None: ``Look()``); its colour scale is one
            for the whole movie.
        fps: frames a second.
        stride: draw every ``stride``-th snapshot.
        progress: show a progress bar of the frames.

    Returns:
        The :class:`Movie` written.
    """
    look = look or Look()
    snaps = as_snapshots(source)
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise SceneError(f"stride must be a whole number >= 1, got {stride!r}")
    path, writer, name = movie_writer(out, fps)
    width, height = _even(look.width), _even(look.height)
    values = quantity_values(snaps, look.quantity)
    norm = colour_norm(values, look.quantity, look.vmin, look.vmax)
    fig = _figure(width, height, look.dpi)
    art = BedArtists(fig, snaps, values, norm, quantity=look.quantity, frame=look.frame, cmap=look.cmap,
                     title=look.title)
    frames = range(0, len(snaps), int(stride))
    from tqdm.auto import tqdm

    def write(name):
        with writer.saving(fig, name, look.dpi):
            for s in tqdm(frames, desc="granjax movie", unit="frame", disable=not progress):
                art.show(s)
                writer.grab_frame()

    atomic_file(path, write)  # under a temporary name, renamed when whole
    return Movie(path, len(frames), (width, height), name)


def bed_figure(source, snapshot=-1, look: Optional[Look] = None, *, which="snapshots"):
    """One state of a run as a :class:`matplotlib.figure.Figure`.

    Args:
        source: as for :func:`movie` (a run file, a RunResult, a Snapshots).
        snapshot: an index into the snapshots (-1: the last); not read for ``"final"`` and
            ``"initial"``.
        look: how the bed is drawn (:class:`Look`; None: ``Look()``); the colour scale is that
            snapshot's own unless ``look.vmin`` / ``look.vmax`` are given.
        which: ``"snapshots"``, or ``"final"`` / ``"initial"``: that state of the run file (no
            snapshots needed).

    Returns:
        The figure.
    """
    look = look or Look()
    snaps = as_snapshots(source, which=which)
    s = int(snapshot) if which == "snapshots" else 0
    if not -len(snaps) <= s < len(snaps):
        raise SceneError(f"snapshot {snapshot} out of range: the run holds {len(snaps)} snapshots")
    s %= len(snaps)
    values = quantity_values(snaps, look.quantity)
    norm = colour_norm(values[s], look.quantity, look.vmin, look.vmax)
    fig = _figure(_even(look.width), _even(look.height), look.dpi)
    art = BedArtists(fig, snaps, values, norm, quantity=look.quantity, frame=look.frame, cmap=look.cmap,
                     title=look.title)
    art.show(s)
    return fig


def bed(source, out, snapshot=-1, look: Optional[Look] = None, *, which="snapshots"):
    """:func:`bed_figure` saved as a PNG.

    Args:
        source: as for :func:`movie`.
        out: the picture's path (``.png``).
        snapshot: as for :func:`bed_figure`.
        look: how the bed is drawn (:class:`Look`; None: ``Look()``).
        which: as for :func:`bed_figure`.

    Returns:
        The figure.
    """
    out = os.fspath(out)
    if not out.lower().endswith(".png"):
        raise SceneError(f"unknown picture format for {out!r}: the output must end in .png")
    check_target(out)  # the folder exists and takes a file
    fig = bed_figure(source, snapshot, look, which=which)

    atomic_binary(out, lambda fh: fig.savefig(fh, format="png", dpi=fig.dpi))
    return fig
