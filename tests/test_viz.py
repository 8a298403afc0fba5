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
    result = granjax.run(scene, cycles=1, snapshot_every_chunk=True, snapshots_per_cycle=SNAPSHOTS_PER_CYCLE)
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
    m = movie.movie(run_file, tmp_path / "bed.gif", width=320, height=240, progress=False)
    assert m.path == os.fspath(tmp_path / "bed.gif") and m.frames == n and m.writer == "pillow"
    with Image.open(m.path) as im:
        assert im.n_frames == n
        assert im.size == (320, 240)
        first = np.asarray(im.convert("RGB"))
        im.seek(n - 1)
        last = np.asarray(im.convert("RGB"))
    assert np.any(first != last)  # the grains moved
    half = movie.movie(run_file, tmp_path / "half.gif", stride=2, width=200, height=160, progress=False)
    with Image.open(half.path) as im:
        assert im.n_frames == half.frames == (n + 1) // 2


def test_mp4_without_ffmpeg_falls_back_to_gif(run_file, tmp_path, monkeypatch):
    from matplotlib.animation import FFMpegWriter
    from PIL import Image

    monkeypatch.setattr(FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    with pytest.warns(UserWarning, match="ffmpeg"):
        m = movie.movie(run_file, tmp_path / "bed.mp4", width=200, height=160, progress=False)
    assert m.path == os.fspath(tmp_path / "bed.gif") and not (tmp_path / "bed.mp4").exists()
    with Image.open(m.path) as im:
        assert im.n_frames == m.frames


def test_bed_picture_of_a_snapshot_and_of_the_final_state(run_file, bare_file, tmp_path):
    from PIL import Image

    movie.bed(run_file, tmp_path / "snap.png", 2, quantity="spin", width=300, height=260)
    movie.bed(bare_file, tmp_path / "final.png", which="final", frame="container", width=300, height=260)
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

def _hdf_items(root):
    return [d for d in root.iter("DataItem") if d.get("Format") == "HDF"]


def _read_item(item, folder):
    """The array an XDMF DataItem stands for (HDF, XML or a HyperSlab of an HDF item)."""
    if item.get("ItemType") == "HyperSlab":
        sel, src = list(item)
        rank = len(src.get("Dimensions").split())
        start, stride, count = np.array(sel.text.split(), int).reshape(3, rank)
        data = _read_item(src, folder)
        index = tuple(slice(a, a + s * c, s) for a, s, c in zip(start, stride, count))
        return data[index]
    if item.get("Format") == "XML":
        return np.array(item.text.split(), float).reshape([int(n) for n in item.get("Dimensions").split()])
    name, dataset = item.text.strip().split(":")
    with h5py.File(os.path.join(folder, name), "r") as f:
        return f[dataset][()]


def test_xdmf_names_only_datasets_that_exist_with_their_shapes(run_file):
    out = export.export(run_file, "xdmf")
    assert out == os.path.splitext(os.fspath(run_file))[0] + ".xdmf"
    root = ET.parse(out).getroot()
    folder = os.path.dirname(out)
    items = _hdf_items(root)
    assert items
    with h5py.File(run_file, "r") as f:
        for item in items:
            name, dataset = item.text.strip().split(":")
            assert os.path.exists(os.path.join(folder, name))
            assert dataset.lstrip("/") in f, dataset
            ds = f[dataset]
            assert tuple(int(n) for n in item.get("Dimensions").split()) == ds.shape
            assert int(item.get("Precision")) == ds.dtype.itemsize
    for slab in root.iter("DataItem"):
        if slab.get("ItemType") == "HyperSlab":
            declared = [int(n) for n in slab.get("Dimensions").split()]
            assert list(_read_item(slab, folder).shape) == declared


def test_xdmf_time_steps_are_the_snapshots(run_file):
    snaps, attrs = _snapshots(run_file)
    out = export.write_xdmf(run_file)
    root = ET.parse(out).getroot()
    series = [g for g in root.iter("Grid") if g.get("CollectionType") == "Temporal"]
    assert len(series) == 1
    steps = [g for g in series[0] if g.tag == "Grid"]
    assert len(steps) == len(snaps["time"])
    times = [float(g.find("Time").get("Value")) for g in steps]
    np.testing.assert_array_equal(times, snaps["time"])
    folder = os.path.dirname(out)
    for s, grid in enumerate(steps):
        n = int(grid.find("Topology").get("NumberOfElements"))
        assert grid.find("Topology").get("TopologyType") == "Polyvertex" and n == attrs["n_grains"]
        xy = _read_item(grid.find("Geometry/DataItem"), folder).reshape(n, 2)
        np.testing.assert_array_equal(xy, snaps["position"][s])
        attr = {a.get("Name"): _read_item(a.find("DataItem"), folder) for a in grid.findall("Attribute")}
        assert set(attr) >= {"Radius", "Velocity", "Spin"}
        np.testing.assert_array_equal(attr["Velocity"].reshape(n, 2), snaps["velocity"][s])
        np.testing.assert_array_equal(attr["vy"].reshape(n), snaps["velocity"][s][:, 1])
        np.testing.assert_array_equal(attr["Spin"].reshape(n), snaps["spin"][s])
        x0 = attrs["amplitude"] * np.sin(attrs["omega"] * snaps["time"][s])
        assert float(attr["container_x"][0]) == pytest.approx(x0, abs=1e-12)
    walls = [g for g in root.iter("Grid") if g.get("Name") == "walls"]
    assert len(walls) == 1
    with h5py.File(run_file, "r") as f:
        n_walls = f["walls/position"].shape[0]
    assert int(walls[0].find("Topology").get("NumberOfElements")) == n_walls
    assert _read_item(walls[0].find("Attribute/DataItem"), folder).shape == (n_walls,)


def test_xdmf_elsewhere_names_the_run_file_relative_to_itself(run_file, tmp_path):
    (tmp_path / "sub").mkdir()
    out = export.write_xdmf(run_file, tmp_path / "sub" / "bed.xdmf")
    item = _hdf_items(ET.parse(out).getroot())[0]
    name = item.text.split(":")[0]
    assert os.path.samefile(os.path.join(tmp_path / "sub", name), run_file)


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
    out = export.write_extxyz(run_file, tmp_path / f"bed_{frame}.xyz", frame=frame)
    frames = _read_extxyz(out)
    assert len(frames) == len(snaps["time"])
    n = attrs["n_grains"]
    for s, (header, cols) in enumerate(frames):
        assert float(header["Time"]) == pytest.approx(snaps["time"][s], rel=1e-12, abs=1e-15)
        grains = cols["species"][:, 0] == "G"
        assert grains.sum() == n and (cols["species"][:, 0] == "W").sum() == len(cols["species"]) - n
        x0 = attrs["amplitude"] * np.sin(attrs["omega"] * snaps["time"][s]) if frame == "lab" else 0.0
        expected = snaps["position"][s] + np.array([x0, 0.0])
        np.testing.assert_allclose(cols["pos"][grains][:, :2], expected, rtol=1e-8, atol=1e-8)
        np.testing.assert_array_equal(cols["pos"][:, 2], 0.0)
        np.testing.assert_allclose(cols["spin"][grains][:, 0], snaps["spin"][s], rtol=1e-8, atol=1e-6)
        np.testing.assert_array_equal(cols["id"][:, 0], np.arange(1, len(cols["id"]) + 1))
        lattice = np.array(header["Lattice"].split(), float).reshape(3, 3)
        assert lattice[0, 0] == lattice[1, 1] == attrs["box_side"]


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
def test_snapshots_per_cycle_must_divide_records_per_cycle(per_cycle):
    scene = granjax.paper_scene(frequency=40, velocity=300, n_grains=40, box_side=25.0, dtype="float64")
    with pytest.raises(granjax.SceneError) as e:
        granjax.run(scene, cycles=1, snapshot_every_chunk=True, snapshots_per_cycle=per_cycle)
    _one_line(e, "snapshots_per_cycle", "records_per_cycle")


def test_unknown_formats_are_refused(run_file, tmp_path):
    cases = [(lambda: export.export(run_file, "vtk"), "unknown export format"),
             (lambda: movie.movie(run_file, tmp_path / "bed.avi", progress=False), "unknown movie format"),
             (lambda: movie.bed(run_file, tmp_path / "bed.jpg"), "unknown picture format"),
             (lambda: movie.bed(run_file, tmp_path / "b.png", quantity="colour"), "unknown quantity"),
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
    result = granjax.run(scene, cycles=1, snapshot_every_chunk=True, snapshots_per_cycle=4)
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
