"""Seeing the bed: the movie and the bed picture (granjax.movie), the XDMF sidecar and the
extended-XYZ frames (granjax.export), and their errors, on one small run with snapshots."""
import os
import shutil
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

import granjax
from granjax import export, movie
from granjax.io import write_run

SNAPSHOTS_PER_CYCLE = 4


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    scene = granjax.paper_scene(frequency=40, velocity=300, n_grains=40, box_side=25.0, dtype="float64")
    result = granjax.run(scene, cycles=1, record=granjax.Record(snapshots=True, per_cycle=SNAPSHOTS_PER_CYCLE))
    path = tmp_path_factory.mktemp("viz") / "run.h5"
    write_run(path, result)
    return path


@pytest.fixture
def bare_file(run_file, tmp_path):
    """The same run file without its snapshots group."""
    path = tmp_path / "bare.h5"
    shutil.copy(run_file, path)
    with h5py.File(path, "a") as f:
        del f["snapshots"]
    granjax.files.seal(path)  # a deliberate edit
    return path


def _snapshots(path):
    with h5py.File(path, "r") as f:
        return {k: f["snapshots/" + k][()] for k in ("time", "position", "velocity", "spin")}, dict(f.attrs)


def test_run_keeps_the_asked_snapshots(run_file):
    snaps, attrs = _snapshots(run_file)
    assert len(snaps["time"]) == SNAPSHOTS_PER_CYCLE + 1  # the start and after every quarter cycle
    period = 2 * np.pi / attrs["omega"]
    np.testing.assert_allclose(np.diff(snaps["time"]), period / SNAPSHOTS_PER_CYCLE, rtol=1e-9)


# ---------------------------------------------------------------- movie and picture

def test_gif_movie_has_a_frame_per_snapshot_and_the_asked_size(run_file, tmp_path):
    from PIL import Image

    n = len(_snapshots(run_file)[0]["time"])
    m = movie.movie(run_file, tmp_path / "bed.gif", movie.Look(width=320, height=240), progress=False)
    assert m.path == os.fspath(tmp_path / "bed.gif") and m.frames == n and m.writer == "pillow"
    with Image.open(m.path) as im:
        assert im.n_frames == n
        assert im.size == (320, 240)
        first = np.asarray(im.convert("RGB"))
        im.seek(n - 1)
        last = np.asarray(im.convert("RGB"))
    assert np.any(first != last)  # the grains moved
    half = movie.movie(run_file, tmp_path / "half.gif", movie.Look(width=200, height=160), stride=2,
                       progress=False)
    with Image.open(half.path) as im:
        assert im.n_frames == half.frames == (n + 1) // 2


def test_mp4_without_ffmpeg_falls_back_to_gif(run_file, tmp_path, monkeypatch):
    from matplotlib.animation import FFMpegWriter
    from PIL import Image

    monkeypatch.setattr(FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    with pytest.warns(UserWarning, match="ffmpeg"):
        m = movie.movie(run_file, tmp_path / "bed.mp4", movie.Look(width=200, height=160), progress=False)
    assert m.path == os.fspath(tmp_path / "bed.gif") and not (tmp_path / "bed.mp4").exists()
    with Image.open(m.path) as im:
        assert im.n_frames == m.frames


def test_mp4_without_a_system_ffmpeg_uses_imageio_ffmpeg(run_file, tmp_path, monkeypatch):
    """With no ffmpeg on PATH, the binary of the optional imageio-ffmpeg package writes the MP4:
    H.264, one frame per snapshot, at the asked rate and size."""
    import imageio_ffmpeg  # [dev] brings it (the [video] extra): missing is a failure, not a skip
    monkeypatch.setenv("PATH", os.fspath(tmp_path))  # no ffmpeg here
    monkeypatch.delenv("IMAGEIO_FFMPEG_EXE", raising=False)
    assert shutil.which("ffmpeg") is None
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    assert movie.ffmpeg_executable() == exe
    n = len(_snapshots(run_file)[0]["time"])
    m = movie.movie(run_file, tmp_path / "bed.mp4", movie.Look(width=320, height=240), fps=5, progress=False)
    assert m.path == os.fspath(tmp_path / "bed.mp4") and m.writer == "ffmpeg" and m.frames == n
    assert (tmp_path / "bed.mp4").read_bytes()[4:8] == b"ftyp"
    frames = imageio_ffmpeg.read_frames(m.path)
    meta = next(frames)
    assert meta["codec"] == "h264" and meta["fps"] == 5 and tuple(meta["size"]) == (320, 240)
    assert sum(1 for _ in frames) == n
    import matplotlib

    assert matplotlib.rcParams["animation.ffmpeg_path"] == "ffmpeg"  # matplotlib's settings untouched


def test_bed_picture_of_a_snapshot_and_of_the_final_state(run_file, bare_file, tmp_path):
    from PIL import Image

    movie.bed(run_file, tmp_path / "snap.png", 2, movie.Look(quantity="spin", width=300, height=260))
    movie.bed(bare_file, tmp_path / "final.png", look=movie.Look(frame="container", width=300, height=260),
              which="final")
    for name in ("snap.png", "final.png"):
        with Image.open(tmp_path / name) as im:
            assert im.size == (300, 260)


def test_lab_frame_moves_the_container_by_the_drive(run_file):
    s = export.load_snapshots(run_file)
    fig = movie.bed_figure(s, 1)  # a quarter cycle: x = A
    art_box = [p for p in fig.axes[0].patches][0]
    assert art_box.get_x() == pytest.approx(s.amplitude, rel=1e-9)
    grains = fig.axes[0].collections[0]
    np.testing.assert_allclose(grains.get_offsets()[:, 0], s.position[1][:, 0] + s.amplitude, rtol=1e-9)


def test_quantities_are_what_they_say(run_file):
    s = export.load_snapshots(run_file)
    np.testing.assert_allclose(movie.quantity_values(s, "speed"), np.linalg.norm(s.velocity, axis=-1))
    lab = movie.quantity_values(s, "vx_lab")
    np.testing.assert_allclose(lab, s.velocity[..., 0] + (s.amplitude * s.omega * np.cos(s.omega * s.time))[:, None])


# ---------------------------------------------------------------- XDMF

def _read_item(item):
    """The array an XDMF DataItem (Format XML) holds, in its declared shape and type."""
    assert item.get("Format") == "XML", "the XDMF names no other file"
    kind = {"Float": "f", "Int": "i", "UInt": "u"}[item.get("NumberType")]
    dims = [int(n) for n in item.get("Dimensions").split()]
    values = np.array(item.text.split(), dtype=f"{kind}{item.get('Precision')}")
    assert values.size == np.prod(dims)
    return values.reshape(dims)


def _xdmf_steps(path):
    root = ET.parse(path).getroot()
    series = [g for g in root.iter("Grid") if g.get("CollectionType") == "Temporal"]
    assert len(series) == 1
    return [g for g in series[0] if g.tag == "Grid"]


def test_xdmf_is_self_contained_and_declares_every_shape(run_file):
    out = export.export(run_file, "xdmf")
    assert out == os.path.splitext(os.fspath(run_file))[0] + ".xdmf"
    root = ET.parse(out).getroot()
    assert root.get("Version") == "3.0"
    items = list(root.iter("DataItem"))
    assert items and all(i.get("Format") == "XML" and i.get("ItemType") is None for i in items)
    for item in items:
        _read_item(item)  # as many numbers as its Dimensions say


def test_xdmf_time_steps_hold_the_snapshots_exactly(run_file):
    snaps, attrs = _snapshots(run_file)
    with h5py.File(run_file, "r") as f:
        radius, walls = f["disks/radius"][()], f["walls/position"][()]
    steps = _xdmf_steps(export.write_xdmf(run_file))
    assert len(steps) == len(snaps["time"])
    np.testing.assert_array_equal([float(g.find("Time").get("Value")) for g in steps], snaps["time"])
    n = attrs["n_grains"]
    for s, step in enumerate(steps):
        assert step.get("CollectionType") == "Spatial"
        grids = {g.get("Name"): g for g in step if g.tag == "Grid"}
        assert set(grids) == {"grains", "walls"}
        x0 = attrs["amplitude"] * np.sin(attrs["omega"] * snaps["time"][s])
        for name, xy, r in (("grains", snaps["position"][s], radius), ("walls", walls, None)):
            grid = grids[name]
            topology = grid.find("Topology")
            assert topology.get("TopologyType") == "Polyvertex" and int(topology.get("NumberOfElements")) == len(xy)
            np.testing.assert_array_equal(_read_item(topology.find("DataItem")), np.arange(len(xy)))
            np.testing.assert_array_equal(_read_item(grid.find("Geometry/DataItem")), xy)
            attr = {a.get("Name"): _read_item(a.find("DataItem")) for a in grid.findall("Attribute")}
            assert all(a.get("Center") == "Node" for a in grid.findall("Attribute"))
            np.testing.assert_allclose(attr["container_x"], np.full(len(xy), x0), rtol=0, atol=1e-12)
            if r is not None:
                np.testing.assert_array_equal(attr["Radius"], r)
        attr = {a.get("Name"): _read_item(a.find("DataItem")) for a in grids["grains"].findall("Attribute")}
        assert set(attr) == {"Radius", "Velocity", "Spin", "container_x"} and len(attr["Radius"]) == n
        np.testing.assert_array_equal(attr["Velocity"], snaps["velocity"][s])
        np.testing.assert_array_equal(attr["Spin"], snaps["spin"][s])


# ---------------------------------------------------------------- extended XYZ

def _read_extxyz(path):
    """Frames of an extended-XYZ file: [(header dict, {column: array})], by its Properties."""
    frames, lines, k = [], open(path).read().splitlines(), 0
    while k < len(lines):
        n = int(lines[k])
        header = dict(_pairs(lines[k + 1]))
        spec = header["Properties"].split(":")
        rows = [line.split() for line in lines[k + 2:k + 2 + n]]
        cols, c = {}, 0
        for name, kind, width in zip(spec[::3], spec[1::3], spec[2::3]):
            block = [r[c:c + int(width)] for r in rows]
            cols[name] = np.array(block, dtype=str if kind == "S" else float)
            c += int(width)
        assert all(len(r) == c for r in rows)
        frames.append((header, cols))
        k += n + 2
    return frames


def _pairs(text):
    import shlex

    for token in shlex.split(text):
        key, _, value = token.partition("=")
        yield key, value


@pytest.mark.parametrize("frame", ["container", "lab"])
def test_extxyz_reads_back_with_the_snapshot_positions(run_file, tmp_path, frame):
    snaps, attrs = _snapshots(run_file)
    with h5py.File(run_file, "r") as f:
        mass = f["disks/mass"][()]
    out = export.write_extxyz(run_file, tmp_path / f"bed_{frame}.xyz", frame=frame)
    frames = _read_extxyz(out)
    assert len(frames) == len(snaps["time"])
    n = attrs["n_grains"]
    omega, amplitude = attrs["omega"], attrs["amplitude"]
    for s, (header, cols) in enumerate(frames):
        assert float(header["Time"]) == snaps["time"][s]
        species = cols["species"][:, 0]
        grains = species == export.SPECIES["grain"]
        assert grains[:n].all() and (species[n:] == export.SPECIES["wall"]).all() and len(species) > n
        lab = frame == "lab"
        x0 = amplitude * np.sin(omega * snaps["time"][s]) if lab else 0.0
        u0 = amplitude * omega * np.cos(omega * snaps["time"][s]) if lab else 0.0
        expected = snaps["position"][s].astype(np.float64) + np.array([x0, 0.0])
        np.testing.assert_allclose(cols["pos"][grains][:, :2], expected, rtol=1e-15, atol=1e-13)
        if not lab:  # the stored float32 numbers, exactly
            np.testing.assert_array_equal(cols["pos"][grains][:, :2].astype(snaps["position"].dtype),
                                          snaps["position"][s])
        np.testing.assert_array_equal(cols["pos"][:, 2], 0.0)
        np.testing.assert_array_equal(cols["spin"][grains][:, 0].astype(snaps["spin"].dtype), snaps["spin"][s])
        velocity = snaps["velocity"][s].astype(np.float64) + np.array([u0, 0.0])
        np.testing.assert_allclose(cols["velo"][grains][:, :2], velocity, rtol=1e-15, atol=1e-12)
        np.testing.assert_array_equal(cols["masses"][grains][:, 0].astype(mass.dtype), mass)
        np.testing.assert_allclose(cols["momenta"] / cols["masses"], cols["velo"], rtol=1e-14, atol=1e-12)
        np.testing.assert_array_equal(cols["id"][:, 0], np.arange(1, len(cols["id"]) + 1))
        lattice = np.array(header["Lattice"].split(), float).reshape(3, 3)
        assert lattice[0, 0] == lattice[1, 1] == attrs["box_side"]
        origin = np.array(header["Origin"].split(), float)
        assert origin[0] == pytest.approx(x0, abs=1e-12) and origin[2] == -lattice[2, 2] / 2


def test_extxyz_wall_disks_have_a_grain_like_mass_and_the_container_velocity(run_file, tmp_path):
    s = export.load_snapshots(run_file)
    cols = _read_extxyz(export.write_extxyz(run_file, tmp_path / "lab.xyz", frame="lab"))[1][1]
    walls = cols["species"][:, 0] == export.SPECIES["wall"]
    density = np.mean(s.mass / (np.pi * s.radius.astype(np.float64) ** 2))
    np.testing.assert_allclose(cols["masses"][walls], density * np.pi * s.wall_radius**2, rtol=1e-6)
    np.testing.assert_allclose(cols["velo"][walls][:, 0], s.container_vx()[1], rtol=1e-12)
    np.testing.assert_array_equal(cols["radius"][walls], s.wall_radius)
    bare = _read_extxyz(export.write_extxyz(run_file, tmp_path / "bare.xyz", walls=False))[0][1]
    assert (bare["species"][:, 0] == export.SPECIES["grain"]).all() and len(bare["species"]) == len(s.radius)


# ---------------------------------------------------------------- errors

def _one_line(excinfo, *words):
    message = str(excinfo.value)
    assert "\n" not in message
    for w in words:
        assert w in message


def test_a_run_file_without_snapshots_is_refused(bare_file, tmp_path):
    for call in (lambda: movie.movie(bare_file, tmp_path / "m.gif", progress=False),
                 lambda: export.write_xdmf(bare_file), lambda: export.write_extxyz(bare_file),
                 lambda: movie.bed(bare_file, tmp_path / "b.png")):
        with pytest.raises(granjax.SceneError) as e:
            call()
        _one_line(e, "no snapshots")
    assert not (tmp_path / "m.gif").exists()


@pytest.mark.parametrize("per_cycle", [3, 40])
def test_the_record_per_cycle_must_divide_records_per_cycle(per_cycle):
    scene = granjax.paper_scene(frequency=40, velocity=300, n_grains=40, box_side=25.0, dtype="float64")
    with pytest.raises(granjax.SceneError) as e:
        granjax.run(scene, cycles=1, record=granjax.Record(snapshots=True, per_cycle=per_cycle))
    _one_line(e, "per_cycle", "records_per_cycle")
    assert e.value.field == "per_cycle"


def test_unknown_formats_are_refused(run_file, tmp_path):
    cases = [(lambda: export.export(run_file, "vtk"), "unknown export format"),
             (lambda: movie.movie(run_file, tmp_path / "bed.avi", progress=False), "unknown movie format"),
             (lambda: movie.bed(run_file, tmp_path / "bed.jpg"), "unknown picture format"),
             (lambda: movie.bed(run_file, tmp_path / "b.png", movie.Look(quantity="colour")), "unknown quantity"),
             (lambda: movie.Look(frame="moon"), "frame must be"),
             (lambda: movie.bed(run_file, tmp_path / "b.png", 99), "out of range"),
             (lambda: export.write_extxyz(run_file, tmp_path / "b.xyz", frame="moon"), "frame"),
             (lambda: export.load_snapshots(tmp_path / "missing.h5"), "no such run file")]
    for call, words in cases:
        with pytest.raises(granjax.SceneError) as e:
            call()
        _one_line(e, words)
    assert not (tmp_path / "bed.avi").exists() and not (tmp_path / "bed.jpg").exists()


def test_the_run_file_stores_the_container_position_at_each_snapshot(tmp_path):
    """snapshots/container_position is x(t) = A sin(omega t) at snapshots/time, and the lab-frame
    positions the export computes are the stored ones plus it."""
    scene = granjax.paper_scene(frequency=40.0, velocity=300.0, n_grains=30, box_side=20.0, dtype="float64")
    result = granjax.run(scene, cycles=1, record=granjax.Record(snapshots=True, per_cycle=4))
    path = tmp_path / "run.h5"
    write_run(path, result)
    with h5py.File(path, "r") as f:
        t = f["snapshots/time"][()]
        x = f["snapshots/container_position"][()]
        u = f["snapshots/container_velocity"][()]
    omega = 2 * np.pi * 40.0
    np.testing.assert_allclose(x, scene.amplitude * np.sin(omega * t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u, scene.amplitude * omega * np.cos(omega * t), rtol=1e-12)
    assert abs(x[1]) == pytest.approx(scene.amplitude, rel=1e-9)  # a quarter cycle
