"""Snapshots of a run for the viewers DEM users already have: ParaView/VisIt (XDMF), OVITO and ASE (extended XYZ).

A run file (:func:`granjax.io.write_run`) keeps its snapshots under ``snapshots/``:
``time`` (S,), ``step`` (S,), ``position`` (S, N, 2), ``velocity`` (S, N, 2), ``spin`` (S, N),
in the *container frame* (the frame the grains are integrated in, where the walls are fixed).
The container's lab position is x(t) = A sin(omega t), with A and omega the file's
``amplitude`` and ``omega`` attributes; :class:`Snapshots` computes it
(:meth:`Snapshots.container_x`, :meth:`Snapshots.lab_position`).

Two exports:

- :func:`write_xdmf`: a self-contained XDMF 3 file (the arrays as XML text, each number the
  shortest decimal that reads back to the stored one) that ParaView's three XDMF readers
  (``XDMF Reader``, ``Xdmf3 Reader (S)`` and ``(T)``) and VTK's ``vtkXdmfReader`` open alike.
  A Temporal collection, one Spatial collection a snapshot (its ``Time``) of two Polyvertex
  grids: ``grains`` (point arrays Radius, Velocity (2 components), Spin, container_x) and
  ``walls`` (Radius, container_x). ``container_x`` = x(t) on every point, so ParaView's
  Calculator ``coords + container_x*iHat`` (coordinate results) moves both to the lab frame.
  Why not name slices of the run file (XDMF hyperslabs, no copy): the Xdmf3 readers cannot read
  a hyperslab (an attribute is skipped, a geometry crashes ParaView), nor a Function item.
- :func:`write_extxyz`: extended-XYZ frames in one file, which OVITO and ASE read as a
  trajectory: ``species`` (chemical symbols, :data:`SPECIES`: Si for grains, Fe for wall disks,
  labels only), ``pos`` and ``velo`` (z = 0; OVITO's Position and Velocity), ``radius``,
  ``spin``, ``id``, and ``masses`` and ``momenta``, from which ASE's ``get_velocities()``
  gives the velocities; ``Lattice`` is the box, ``Origin`` its corner; ``frame="lab"`` shifts
  x by the container position (and velocities by its velocity) and moves ``Origin`` with it.

Why no writer library (meshio, ASE, OVITO's Python module): both formats are text that a few
dozen lines build (:mod:`xml.etree` for the XDMF), and the libraries are large dependencies
for it; the tests read the files back with the real readers where installed (tests/test_viewers.py).

Both are written under a temporary name and renamed when whole (:mod:`granjax.files`), and both
name granjax as their generator (an XDMF ``Information`` element, an extended-XYZ header key),
by which the output policy (:func:`granjax.files.check_output`) knows granjax's own file.
"""
from __future__ import annotations

import dataclasses
import os
import xml.etree.ElementTree as ET
from typing import Optional

import numpy as np

from .constants import RUN_SCHEMA
from .files import GENERATOR, FileError, atomic_binary, atomic_text, open_checked
from .scene import SceneError
from .walls import scene_walls

FORMATS = {"xdmf": ".xdmf", "extxyz": ".xyz"}
_FIELDS = ("time", "step", "position", "velocity", "spin")


@dataclasses.dataclass
class Snapshots:
    """S states of a run: container-frame arrays, and what is needed to draw them (CGS)."""

    path: str
    time: np.ndarray  # (S,) s
    step: np.ndarray  # (S,)
    position: np.ndarray  # (S, N, 2) cm, container frame
    velocity: np.ndarray  # (S, N, 2) cm/s, container frame
    spin: np.ndarray  # (S, N) rad/s
    radius: np.ndarray  # (N,) cm
    walls: np.ndarray  # (W, 2) cm, container frame
    wall_radius: float
    box_side: float
    amplitude: float  # A, cm
    omega: float  # 2 pi f, rad/s
    frequency: float  # Hz
    source: str = "snapshots"  # "snapshots", "final" or "initial"
    mass: Optional[np.ndarray] = None  # (N,) g; None: unknown (pi r^2, a unit areal density, stands in)

    def __post_init__(self):
        if self.mass is None:
            self.mass = np.pi * np.asarray(self.radius, np.float64) ** 2

    def __len__(self):
        return len(self.time)

    def container_x(self) -> np.ndarray:
        """(S,) x(t) = A sin(omega t): the container's lab position."""
        return self.amplitude * np.sin(self.omega * self.time)

    def container_vx(self) -> np.ndarray:
        """(S,) x'(t) = A omega cos(omega t)."""
        return self.amplitude * self.omega * np.cos(self.omega * self.time)

    def phase(self) -> np.ndarray:
        """(S,) drive phase omega t mod 2 pi, rad."""
        return np.mod(self.omega * self.time, 2.0 * np.pi)

    def lab_position(self) -> np.ndarray:
        return self.position + np.stack([self.container_x(), np.zeros(len(self))], -1)[:, None, :]

    def lab_velocity(self) -> np.ndarray:
        return self.velocity + np.stack([self.container_vx(), np.zeros(len(self))], -1)[:, None, :]


def _attr(f, name):
    v = f.attrs[name]
    return float(v)


def load_snapshots(path, *, which="snapshots") -> Snapshots:
    """The snapshots of a run file, or its ``"final"`` or ``"initial"`` state as one snapshot.

    Args:
      path: the run file (granjax run --snapshots).
      which: "snapshots", "final" or "initial".

    Returns:
      the :class:`Snapshots`.

    Raises:
      SceneError: no such file, or a file without what ``which`` asks (one line).
      FileError: a damaged run file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SceneError(f"no such run file: {path}")
    if which not in ("snapshots", "final", "initial"):
        raise SceneError(f"which must be 'snapshots', 'final' or 'initial', got {which!r}")
    with open_checked(path, RUN_SCHEMA) as f:
        try:
            return _read_snapshots(f, path, which)
        except SceneError:
            raise
        except (KeyError, OSError, ValueError, TypeError) as e:  # a file without a seal, damaged
            raise FileError(f"{path} is a damaged run file ({type(e).__name__})", kind="damaged",
                            path=path) from None


def _read_snapshots(f, path, which) -> Snapshots:
    if "disks/radius" not in f or "amplitude" not in f.attrs:
        raise SceneError(f"{path} is not a granjax run file (no disks/radius or drive attributes)")
    if which == "snapshots":
        if "snapshots" not in f or "snapshots/time" not in f or len(f["snapshots/time"]) == 0:
            raise SceneError(f"{path} holds no snapshots:", field="snapshots", advice="snapshots")
        data = {k: f["snapshots/" + k][()] for k in _FIELDS}
    else:
        g = f[which]
        step = int(g.attrs.get("step", 0))
        t = float(g.attrs.get("time", step * _attr(f, "dt")))
        data = {"time": np.array([t]), "step": np.array([step]),
                **{k: g[k][()][None] for k in ("position", "velocity", "spin")}}
    walls = f["walls/position"][()] if "walls/position" in f else np.zeros((0, 2))
    return Snapshots(path, np.asarray(data["time"], np.float64), np.asarray(data["step"]), data["position"],
                     data["velocity"], data["spin"], f["disks/radius"][()], walls,
                     _attr(f, "wall_radius"), _attr(f, "box_side"), _attr(f, "amplitude"),
                     _attr(f, "omega"), _attr(f, "frequency"), which,
                     f["disks/mass"][()] if "disks/mass" in f else None)


def output_path(run_path, fmt: str, out=None) -> str:
    """Where an export goes: ``out``, or the run file's name with the format's suffix.

    Args:
      run_path, fmt, out: the run file; a key of :data:`FORMATS`; the path asked (None: beside it).

    Returns:
      the path, a str.
    """
    if fmt not in FORMATS:
        raise SceneError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if out is not None:
        return os.fspath(out)
    return os.path.splitext(os.fspath(run_path))[0] + FORMATS[fmt]


def export(run_path, fmt: str = "xdmf", out=None, **kwargs) -> str:
    """Write ``fmt`` ("xdmf" or "extxyz") for a run file; return the path written.

    Args:
      run_path, fmt, out: the run file; "xdmf" or "extxyz"; the output (None: beside the run file).
      kwargs: the writer's options (:func:`write_extxyz`'s ``frame``, ``walls``).

    Returns:
      the path written.
    """
    out = output_path(run_path, fmt, out)
    writer = {"xdmf": write_xdmf, "extxyz": write_extxyz}[fmt]
    return writer(run_path, out, **kwargs)


def _number_type(dtype) -> dict:
    dtype = np.dtype(dtype)
    kind = {"f": "Float", "i": "Int", "u": "UInt"}.get(dtype.kind)
    if kind is None:
        raise SceneError(f"cannot describe an array of type {dtype} in XDMF")
    return {"NumberType": kind, "Precision": str(dtype.itemsize)}


def _numbers(values) -> str:
    """The values as text, each the shortest decimal that reads back to the same number of its type."""
    return " ".join(map(str, np.asarray(values).ravel()))


def _xml_item(parent, values):
    """A DataItem holding ``values`` as XML text, with their shape and number type."""
    values = np.asarray(values)
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(n) for n in values.shape), Format="XML",
                         **_number_type(values.dtype))
    item.text = _numbers(values)
    return item


def _attribute(grid, name: str, values, kind: str = "Scalar"):
    _xml_item(ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node"), values)


def _disk_grid(parent, name: str, position, radius, container_x: float):
    """A Polyvertex grid of disks (one vertex each, connectivity written out for Xdmf3) with
    their Radius and the container's lab offset as a per-disk ``container_x``."""
    n = len(position)
    grid = ET.SubElement(parent, "Grid", Name=name, GridType="Uniform")
    topology = ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                             NodesPerElement="1")
    _xml_item(topology, np.arange(n, dtype=np.int32))
    _xml_item(ET.SubElement(grid, "Geometry", GeometryType="XY"), position)
    _attribute(grid, "Radius", radius)
    _attribute(grid, "container_x", np.full(n, container_x, np.float64))
    return grid


def _snapshot_grid(series, snaps: "Snapshots", s: int):
    """Snapshot ``s``: a spatial collection of the grains (Velocity, Spin) and the wall disks."""
    x0 = float(snaps.container_x()[s])
    step = ET.SubElement(series, "Grid", Name=f"snapshot_{s:05d}", GridType="Collection",
                         CollectionType="Spatial")
    ET.SubElement(step, "Time", Value=repr(float(snaps.time[s])))
    grains = _disk_grid(step, "grains", snaps.position[s], snaps.radius, x0)
    _attribute(grains, "Velocity", snaps.velocity[s], "Vector")
    _attribute(grains, "Spin", snaps.spin[s])
    if len(snaps.walls):
        wall_radius = np.full(len(snaps.walls), snaps.wall_radius, np.asarray(snaps.radius).dtype)
        _disk_grid(step, "walls", snaps.walls, wall_radius, x0)
    return step


def xdmf_tree(snaps: "Snapshots") -> ET.ElementTree:
    """The XDMF document of ``snaps``: a Temporal collection, one spatial collection a snapshot."""
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    ET.SubElement(domain, "Information", Name="generator", Value=GENERATOR)  # the output policy's mark
    series = ET.SubElement(domain, "Grid", Name="bed", GridType="Collection", CollectionType="Temporal")
    for s in range(len(snaps)):
        _snapshot_grid(series, snaps, s)
    ET.indent(root)
    return ET.ElementTree(root)


def write_xdmf(run_path, out=None) -> str:
    """An XDMF file of a run file's snapshots, self-contained (the arrays as XML text); returns its path.

    Every snapshot is a spatial collection of two Polyvertex grids, ``grains`` and ``walls``, at
    its ``Time``; the values are written as the shortest decimals that read back to the stored
    numbers.

    Args:
      run_path: the run file.
      out: where to write (None: the run file with the suffix ``.xdmf``).

    Returns:
      the path written.
    """
    run_path = os.fspath(run_path)
    out = output_path(run_path, "xdmf", out)
    tree = xdmf_tree(load_snapshots(run_path))  # checks that there are snapshots

    def write(fh):
        fh.write(b'<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n')
        tree.write(fh, encoding="utf-8", xml_declaration=False)
        fh.write(b"\n")

    atomic_binary(out, write)  # under a temporary name, renamed when whole
    return out


# Chemical symbols as ASE requires them, naming the two kinds of disk (OVITO shows them as two
# particle types); only labels: radii and masses are granjax's own columns.
SPECIES = {"grain": "Si", "wall": "Fe"}
EXTXYZ_PROPERTIES = ("species:S:1:pos:R:3:radius:R:1:velo:R:3:spin:R:1:id:I:1:"
                     "masses:R:1:momenta:R:3")


def _wall_mass(snaps: Snapshots) -> float:
    """The mass of a grain of the wall disks' radius (the grains' mean areal density); walls are
    fixed in the container, so it only lets ASE divide momenta by masses."""
    radius = np.asarray(snaps.radius, np.float64)
    density = np.mean(np.asarray(snaps.mass, np.float64) / (np.pi * radius**2))
    return float(density * np.pi * snaps.wall_radius**2)


def _extxyz_columns(snaps: Snapshots, s: int, frame: str, walls: bool) -> list:
    """Snapshot ``s``'s disks as the columns of :data:`EXTXYZ_PROPERTIES` (lists of strings):
    grains, then the wall disks, positions and velocities in ``frame``."""
    lab = frame == "lab"
    dx = float(snaps.container_x()[s]) if lab else 0.0
    du = float(snaps.container_vx()[s]) if lab else 0.0
    pos, vel = np.asarray(snaps.position[s]), np.asarray(snaps.velocity[s])
    kind = [SPECIES["grain"]] * len(pos)
    radius, mass, spin = np.asarray(snaps.radius), np.asarray(snaps.mass), np.asarray(snaps.spin[s])
    if walls and len(snaps.walls):
        w = len(snaps.walls)
        kind += [SPECIES["wall"]] * w
        pos = np.concatenate([pos, np.asarray(snaps.walls, pos.dtype)])
        vel = np.concatenate([vel, np.zeros((w, 2), vel.dtype)])
        radius = np.concatenate([radius, np.full(w, snaps.wall_radius, radius.dtype)])
        mass = np.concatenate([mass, np.full(w, _wall_mass(snaps), mass.dtype)])
        spin = np.concatenate([spin, np.zeros(w, spin.dtype)])
    x = pos[:, 0].astype(np.float64) + dx if lab else pos[:, 0]  # float64 where shifted: the sum unrounded
    vx = vel[:, 0].astype(np.float64) + du if lab else vel[:, 0]
    text = lambda a: list(map(str, a))  # numpy scalars: the shortest decimal that reads back
    masses = text(mass)
    # momenta by the masses as a reader parses them, so that momenta / masses gives back the velocities
    momenta = np.asarray(masses, np.float64)[:, None] * np.stack([vx, vel[:, 1]], -1).astype(np.float64)
    zero = ["0"] * len(kind)
    return [kind, text(x), text(pos[:, 1]), zero, text(radius), text(vx), text(vel[:, 1]), zero, text(spin),
            text(range(1, len(kind) + 1)), masses, text(momenta[:, 0]), text(momenta[:, 1]), zero]


def _extxyz_frame(snaps: Snapshots, s: int, frame: str, walls: bool) -> str:
    """One extended-XYZ frame: the count, the header (cell, time, drive offset), a line a disk."""
    columns = _extxyz_columns(snaps, s, frame, walls)
    dx = float(snaps.container_x()[s]) if frame == "lab" else 0.0
    L, depth = snaps.box_side, 2.0 * float(max(np.max(snaps.radius), snaps.wall_radius))
    header = (f'Lattice="{L!r} 0.0 0.0 0.0 {L!r} 0.0 0.0 0.0 {depth!r}" Origin="{dx!r} 0.0 {-depth / 2!r}" '
              f'Properties={EXTXYZ_PROPERTIES} Time={float(snaps.time[s])!r} step={int(snaps.step[s])} '
              f'container_x={float(snaps.container_x()[s])!r} frame={frame} '
              f'pbc="F F F" units=CGS generator={GENERATOR}')
    rows = [" ".join(row) for row in zip(*columns)]
    return "\n".join([str(len(rows)), header, *rows]) + "\n"


def write_extxyz(run_path, out=None, *, frame: str = "container", walls: bool = True) -> str:
    """Every snapshot of a run file as an extended-XYZ frame, in one file that OVITO and ASE read
    as a trajectory; returns its path.

    Args:
      run_path: the run file.
      out: where to write (None: the run file with the suffix ``.xyz``).
      frame: "container" (as stored; the box fixed at [0, L]^2) or "lab" (x shifted by
        x(t) = A sin(omega t), x-velocities by x'(t), the box's ``Origin`` moving with it).
      walls: also write the wall disks (species ``SPECIES["wall"]``, ids after the grains').

    Returns:
      the path written.
    """
    if frame not in ("container", "lab"):
        raise SceneError(f"frame must be 'container' or 'lab', got {frame!r}")
    out = output_path(run_path, "extxyz", out)
    snaps = load_snapshots(run_path)

    def write(fh):
        for s in range(len(snaps)):
            fh.write(_extxyz_frame(snaps, s, frame, walls))

    atomic_text(out, write)  # under a temporary name, renamed when whole
    return out


def scene_snapshots(scene, time, step, position, velocity, spin, *, path="<memory>",
                    source="snapshots") -> Snapshots:
    """S states (``time`` (S,), ``step`` (S,), ``position`` (S, N, 2), ...) of ``scene``'s disks
    as :class:`Snapshots`: radii, walls and drive from the scene.

    Args:
      scene: the run's scene.
      time, step: (S,) times (s) and step counts.
      position, velocity, spin: (S, N, 2) cm, (S, N, 2) cm/s, (S, N) rad/s, container frame.
      path, source: the names the snapshots carry (where from; which states).

    Returns:
      the :class:`Snapshots`.
    """
    p = scene.params
    return Snapshots(path, np.asarray(time, np.float64).reshape(-1), np.asarray(step).reshape(-1),
                     np.asarray(position), np.asarray(velocity), np.asarray(spin),
                     np.asarray(p.radius), np.asarray(scene_walls(scene)), float(p.wall_radius),
                     float(p.box_side), float(scene.amplitude), float(p.omega), float(scene.frequency), source,
                     np.asarray(p.mass))


def snapshots_of(result) -> Snapshots:
    """The snapshots of an in-memory :class:`granjax.RunResult` (run with ``Record(snapshots=True)``)."""
    sn, scene = result.snapshots, result.scene
    if not sn or len(sn.get("time", ())) == 0:
        raise SceneError("this run kept no snapshots: run it with record=granjax.Record(snapshots=True)")
    return scene_snapshots(scene, sn["time"], sn["step"], sn["position"], sn["velocity"], sn["spin"])


def as_snapshots(source, which="snapshots") -> Snapshots:
    """A :class:`Snapshots` from a run file's path, a :class:`granjax.RunResult` or a Snapshots.

    Args:
      source: the path, the result or the snapshots.
      which: for a path, :func:`load_snapshots`' ``which``.

    Returns:
      the :class:`Snapshots`.
    """
    if isinstance(source, Snapshots):
        return source
    if hasattr(source, "snapshots") and hasattr(source, "scene"):
        return snapshots_of(result=source)
    return load_snapshots(source, which=which)
