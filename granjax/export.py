"""Snapshots of a run for the viewers DEM users already have: ParaView/VisIt (XDMF) and OVITO (extended XYZ).

A run file (:func:`granjax.io.write_run`) keeps its snapshots under ``snapshots/``:
``time`` (S,), ``step`` (S,), ``position`` (S, N, 2), ``velocity`` (S, N, 2), ``spin`` (S, N),
in the *container frame* (the frame the grains are integrated in, where the walls are fixed).
The container's lab position is not stored: it is x(t) = A sin(omega t), with A and omega the
file's ``amplitude`` and ``omega`` attributes, and :class:`Snapshots` computes it
(:meth:`Snapshots.container_x`, :meth:`Snapshots.lab_position`).

Two exports:

- :func:`write_xdmf`: an XDMF 2 sidecar (``run.xdmf`` next to ``run.h5``) that *copies no data*:
  every array it names is a dataset of the run file, sliced per snapshot with XDMF hyperslabs.
  A Temporal collection of Polyvertex grids, one per snapshot (grain centres in the container
  frame, attributes Radius, Velocity (2 components), Spin, Speed is left to the viewer), and a
  second, static grid ``walls`` (``walls/position``, the wall disks' Radius written inline).
  Each grain grid carries the container's lab offset as a grid attribute ``container_x``, so a
  Calculator (``coords + container_x*iHat``) moves the bed to the lab frame.
- :func:`write_extxyz`: extended XYZ frames in one file (OVITO reads a multi-frame file as a
  trajectory): species ``G`` (grain) and ``W`` (wall disk), ``pos`` (z = 0), ``radius``,
  ``velo`` (z = 0), ``spin``, ``id``; ``Lattice`` is the box; ``frame="lab"`` shifts x by the
  container position (and velocities by its velocity) and puts the box at ``Origin``.

Why no library (meshio, ASE, OVITO's Python module): the XDMF sidecar is a few dozen lines of
XML built with :mod:`xml.etree`, and a library would either copy the arrays into its own HDF5
(meshio's time-series writer does) or add a large dependency for one text format; writing both
formats here keeps granjax's dependencies as they are and leaves the run file the only copy.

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

    Raises :class:`granjax.SceneError` (one line) when the file has none.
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
            raise SceneError(f"{path} holds no snapshots: run with snapshots "
                             "(granjax.run(..., snapshot_every_chunk=True) or granjax run --snapshots)")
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
                     _attr(f, "omega"), _attr(f, "frequency"), which)


def output_path(run_path, fmt: str, out=None) -> str:
    """Where an export goes: ``out``, or the run file's name with the format's suffix."""
    if fmt not in FORMATS:
        raise SceneError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if out is not None:
        return os.fspath(out)
    return os.path.splitext(os.fspath(run_path))[0] + FORMATS[fmt]


def export(run_path, fmt: str = "xdmf", out=None, **kwargs) -> str:
    """Write ``fmt`` ("xdmf" or "extxyz") for a run file; return the path written."""
    out = output_path(run_path, fmt, out)
    writer = {"xdmf": write_xdmf, "extxyz": write_extxyz}[fmt]
    return writer(run_path, out, **kwargs)


def _number_type(dtype) -> dict:
    dtype = np.dtype(dtype)
    kind = {"f": "Float", "i": "Int", "u": "UInt"}.get(dtype.kind)
    if kind is None:
        raise SceneError(f"cannot describe a dataset of type {dtype} in XDMF")
    return {"NumberType": kind, "Precision": str(dtype.itemsize)}


def _dims(shape) -> str:
    return " ".join(str(int(n)) for n in shape)


def _hdf_item(parent, h5name: str, dataset: str, shape, dtype):
    """A DataItem naming ``dataset`` of the run file (``h5name`` relative to the XDMF file)."""
    item = ET.SubElement(parent, "DataItem", Dimensions=_dims(shape), Format="HDF", **_number_type(dtype))
    item.text = f"{h5name}:/{dataset}"
    return item


def _slab(parent, h5name: str, dataset: str, shape, dtype, index: int, component: Optional[int] = None):
    """Snapshot ``index`` of the (S, N[, 2]) ``dataset`` (one component of it if given), as a HyperSlab."""
    start = [index] + [0] * (len(shape) - 1)
    count = [1] + list(shape[1:])
    if component is not None:
        start[-1], count[-1] = component, 1
    slab = ET.SubElement(parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab", Dimensions=_dims(count))
    sel = ET.SubElement(slab, "DataItem", Dimensions=f"3 {len(shape)}", Format="XML")
    sel.text = " ".join(str(v) for v in (*start, *([1] * len(shape)), *count))
    _hdf_item(slab, h5name, dataset, shape, dtype)
    return slab


def _attribute(grid, name: str, kind: str = "Scalar", center: str = "Node"):
    return ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center=center)


def _grain_grid(parent, h5name: str, shapes: dict, s: int, time: float, container_x: float):
    """One snapshot's grains: Polyvertex grid with Radius, Velocity, vx, vy, Spin, container_x."""
    n = shapes["disks/radius"][0][0]
    grid = ET.SubElement(parent, "Grid", Name=f"grains_{s:05d}", GridType="Uniform")
    ET.SubElement(grid, "Time", Value=repr(float(time)))
    ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n), NodesPerElement="1")
    geometry = ET.SubElement(grid, "Geometry", GeometryType="XY")
    _slab(geometry, h5name, "snapshots/position", *shapes["snapshots/position"], s)
    _hdf_item(_attribute(grid, "Radius"), h5name, "disks/radius", *shapes["disks/radius"])
    _slab(_attribute(grid, "Velocity", "Vector"), h5name, "snapshots/velocity", *shapes["snapshots/velocity"], s)
    for c, name in enumerate(("vx", "vy")):
        _slab(_attribute(grid, name), h5name, "snapshots/velocity", *shapes["snapshots/velocity"], s, c)
    _slab(_attribute(grid, "Spin"), h5name, "snapshots/spin", *shapes["snapshots/spin"], s)
    offset = ET.SubElement(_attribute(grid, "container_x", center="Grid"), "DataItem", Dimensions="1",
                           Format="XML", NumberType="Float", Precision="8")
    offset.text = repr(float(container_x))
    return grid


def _wall_grid(parent, h5name: str, shapes: dict, wall_radius: float):
    """The wall disks (fixed in the container frame): a static Polyvertex grid with Radius."""
    n = shapes["walls/position"][0][0]
    grid = ET.SubElement(parent, "Grid", Name="walls", GridType="Uniform")
    ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n), NodesPerElement="1")
    _hdf_item(ET.SubElement(grid, "Geometry", GeometryType="XY"), h5name, "walls/position", *shapes["walls/position"])
    radius = ET.SubElement(_attribute(grid, "Radius"), "DataItem", Dimensions=str(n), Format="XML",
                           NumberType="Float", Precision="8")
    radius.text = " ".join([repr(float(wall_radius))] * n)
    return grid


_XDMF_DATASETS = ("snapshots/position", "snapshots/velocity", "snapshots/spin", "disks/radius", "walls/position")


def write_xdmf(run_path, out=None) -> str:
    """An XDMF sidecar for a run file's snapshots (no data copied); returns its path.

    ``out`` defaults to the run file with the suffix ``.xdmf``. The sidecar names the run file by
    its path relative to the sidecar's folder, so keep the two together when moving them.
    """
    run_path = os.fspath(run_path)
    out = output_path(run_path, "xdmf", out)
    snaps = load_snapshots(run_path)  # checks that there are snapshots
    with open_checked(run_path, RUN_SCHEMA) as f:
        shapes = {k: (f[k].shape, f[k].dtype) for k in _XDMF_DATASETS if k in f}
    h5name = os.path.relpath(os.path.abspath(run_path), os.path.dirname(os.path.abspath(out)))
    root = ET.Element("Xdmf", Version="2.0")
    domain = ET.SubElement(root, "Domain")
    ET.SubElement(domain, "Information", Name="generator", Value=GENERATOR)  # the output policy's mark
    series = ET.SubElement(domain, "Grid", Name="grains", GridType="Collection", CollectionType="Temporal")
    for s, (t, x0) in enumerate(zip(snaps.time, snaps.container_x())):
        _grain_grid(series, h5name, shapes, s, t, x0)
    if "walls/position" in shapes and shapes["walls/position"][0][0] > 0:
        _wall_grid(domain, h5name, shapes, snaps.wall_radius)
    ET.indent(root)
    tree = ET.ElementTree(root)
    def write(fh):
        fh.write(b'<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n')
        tree.write(fh, encoding="utf-8", xml_declaration=False)
        fh.write(b"\n")

    atomic_binary(out, write)  # under a temporary name, renamed when whole
    return out


EXTXYZ_PROPERTIES = "species:S:1:pos:R:3:radius:R:1:velo:R:3:spin:R:1:id:I:1"


def _extxyz_frame(snaps: Snapshots, s: int, frame: str, walls: bool) -> str:
    """One extended-XYZ frame: grains (G) then wall disks (W), positions and velocities in ``frame``."""
    dx = float(snaps.container_x()[s]) if frame == "lab" else 0.0
    du = float(snaps.container_vx()[s]) if frame == "lab" else 0.0
    pos, vel = snaps.position[s].astype(np.float64), snaps.velocity[s].astype(np.float64)
    n = len(pos)
    rows = [("G", pos[i, 0] + dx, pos[i, 1], snaps.radius[i], vel[i, 0] + du, vel[i, 1], snaps.spin[s, i], i + 1)
            for i in range(n)]
    if walls:
        rows += [("W", w[0] + dx, w[1], snaps.wall_radius, du, 0.0, 0.0, n + k + 1)
                 for k, w in enumerate(snaps.walls)]
    L, depth = snaps.box_side, 2.0 * float(max(np.max(snaps.radius), snaps.wall_radius))
    header = (f'Lattice="{L!r} 0.0 0.0 0.0 {L!r} 0.0 0.0 0.0 {depth!r}" Origin="{dx!r} 0.0 {-depth / 2!r}" '
              f'Properties={EXTXYZ_PROPERTIES} Time={float(snaps.time[s])!r} step={int(snaps.step[s])} '
              f'container_x={dx if frame == "lab" else float(snaps.container_x()[s])!r} frame={frame} '
              f'pbc="F F F" units=CGS generator={GENERATOR}')
    lines = [str(len(rows)), header]
    lines += [f"{sp} {x:.9g} {y:.9g} 0 {r:.9g} {vx:.9g} {vy:.9g} 0 {w:.9g} {i}" for sp, x, y, r, vx, vy, w, i in rows]
    return "\n".join(lines) + "\n"


def write_extxyz(run_path, out=None, *, frame: str = "container", walls: bool = True) -> str:
    """Every snapshot of a run file as an extended-XYZ frame, in one file OVITO reads as a
    trajectory; returns its path.

    ``frame``: "container" (as stored; the box fixed at [0, L]^2) or "lab" (x shifted by
    x(t) = A sin(omega t), x-velocities by x'(t), the box's ``Origin`` moving with it).
    ``walls``: also write the wall disks (species W, ids after the grains').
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
    as :class:`Snapshots`: radii, walls and drive from the scene."""
    p = scene.params
    return Snapshots(path, np.asarray(time, np.float64).reshape(-1), np.asarray(step).reshape(-1),
                     np.asarray(position), np.asarray(velocity), np.asarray(spin),
                     np.asarray(p.radius), np.asarray(scene_walls(scene)), float(p.wall_radius),
                     float(p.box_side), float(scene.amplitude), float(p.omega), float(scene.frequency), source)


def snapshots_of(result) -> Snapshots:
    """The snapshots of an in-memory :class:`granjax.RunResult` (run with ``snapshot_every_chunk``)."""
    sn, scene = result.snapshots, result.scene
    if not sn or len(sn.get("time", ())) == 0:
        raise SceneError("this run kept no snapshots: run it with snapshot_every_chunk=True")
    return scene_snapshots(scene, sn["time"], sn["step"], sn["position"], sn["velocity"], sn["spin"])


def as_snapshots(source, which="snapshots") -> Snapshots:
    """A :class:`Snapshots` from a run file's path, a :class:`granjax.RunResult` or a Snapshots."""
    if isinstance(source, Snapshots):
        return source
    if hasattr(source, "snapshots") and hasattr(source, "scene"):
        return snapshots_of(result=source)
    return load_snapshots(source, which=which)
