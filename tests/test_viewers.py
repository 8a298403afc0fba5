"""The exports opened by the programs users open them with: ASE and OVITO (extended XYZ), VTK's
XDMF reader (the one behind ParaView's "XDMF Reader"). ParaView itself (not on PyPI) is checked
by hand where it is installed: ``python experiments/paraview_check.py``.

Each reader is a real install (``pip install "granjax[viewers]"``: ase, vtk, ovito; the test
environment of the README, ``[dev]``, brings all three): a test whose reader is missing fails,
saying which to install, never skips. Every test compares what the reader shows with the run
file's HDF5 arrays: frame counts, particle counts, positions, velocities, spins, radii, times.
"""
import importlib
import os

import h5py
import numpy as np
import pytest


import granjax
from granjax import export
from granjax.io import write_run

SNAPSHOTS_PER_CYCLE = 4


def _require(module: str, what: str):
    """``module`` imported, or the test failed naming ``what`` to install ([dev] brings every
    reader, so a missing one is an environment the suite was not installed into)."""
    try:
        return importlib.import_module(module)
    except (ImportError, OSError) as e:  # OSError: a wheel whose system libraries are missing
        pytest.fail(f"{what} does not import ({type(e).__name__}: {e}); pip install -e \".[dev]\"")


@pytest.fixture(scope="module")  # before the run: a missing reader fails at once
def ase_io():
    return _require("ase.io", "ASE")


@pytest.fixture(scope="module")  # before the run: a missing reader fails at once
def ovito_io():
    return _require("ovito.io", "OVITO (the ovito package)")


@pytest.fixture(scope="module")  # before the run: a missing reader fails at once
def vtk_xdmf():
    return _require("vtkmodules.vtkIOXdmf2", "VTK (the vtk package)")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A small float32 run with snapshots, its arrays as stored, and its three exports."""
    scene = granjax.paper_scene(frequency=40, velocity=300, n_grains=40, box_side=25.0, dtype="float32")
    result = granjax.run(scene, cycles=1, record=granjax.Record(snapshots=True, per_cycle=SNAPSHOTS_PER_CYCLE))
    folder = tmp_path_factory.mktemp("viewers")
    path = folder / "run.h5"
    write_run(path, result)
    with h5py.File(path, "r") as f:
        h5 = {k: f["snapshots/" + k][()] for k in ("time", "position", "velocity", "spin", "container_position",
                                                    "container_velocity")}
        h5.update(radius=f["disks/radius"][()], mass=f["disks/mass"][()], walls=f["walls/position"][()],
                  wall_radius=float(f.attrs["wall_radius"]), box_side=float(f.attrs["box_side"]))
    files = {"h5": path, "xdmf": export.write_xdmf(path),
             "xyz": export.write_extxyz(path, folder / "container.xyz"),
             "lab": export.write_extxyz(path, folder / "lab.xyz", frame="lab")}
    return h5, files


def _assert_lab(xy, stored, shift):
    """Lab-frame ``xy`` (n, 2) read back: x the stored float32 plus ``shift`` (summed in float64),
    y the stored float32 itself."""
    np.testing.assert_allclose(xy[:, 0], stored[:, 0].astype(np.float64) + shift, rtol=1e-15, atol=1e-12)
    np.testing.assert_array_equal(xy[:, 1].astype(np.float32), stored[:, 1])


# ---------------------------------------------------------------- ASE

def test_ase_reads_the_trajectory_with_velocities_radii_spins_and_the_cell(ase_io, run):
    h5, files = run
    n, w = len(h5["radius"]), len(h5["walls"])
    frames = ase_io.read(files["xyz"], index=":")
    assert len(frames) == len(h5["time"])
    for s, atoms in enumerate(frames):
        assert len(atoms) == n + w
        assert atoms.get_chemical_symbols() == ["Si"] * n + ["Fe"] * w
        assert atoms.info["Time"] == h5["time"][s]
        np.testing.assert_array_equal(atoms.positions[:n, :2].astype(np.float32), h5["position"][s])
        np.testing.assert_array_equal(atoms.positions[n:, :2].astype(np.float32), h5["walls"])
        np.testing.assert_array_equal(atoms.positions[:, 2], 0.0)
        velocities = atoms.get_velocities()  # momenta / masses
        np.testing.assert_array_equal(velocities[:n, :2].astype(np.float32), h5["velocity"][s])
        np.testing.assert_array_equal(velocities[n:], 0.0)
        np.testing.assert_array_equal(atoms.get_masses()[:n].astype(np.float32), h5["mass"])
        np.testing.assert_array_equal(atoms.arrays["radius"][:n].astype(np.float32), h5["radius"])
        np.testing.assert_array_equal(atoms.arrays["radius"][n:], h5["wall_radius"])
        np.testing.assert_array_equal(atoms.arrays["spin"][:n].astype(np.float32), h5["spin"][s])
        assert atoms.cell.lengths()[:2] == pytest.approx([h5["box_side"]] * 2, rel=1e-15)
        assert not atoms.pbc.any()


def test_ase_reads_the_lab_frame_and_its_moving_cell(ase_io, run):
    h5, files = run
    n = len(h5["radius"])
    frames = ase_io.read(files["lab"], index=":")
    assert len(frames) == len(h5["time"])
    for s, atoms in enumerate(frames):
        _assert_lab(atoms.positions[:n, :2], h5["position"][s], h5["container_position"][s])
        _assert_lab(atoms.get_velocities()[:n, :2], h5["velocity"][s], h5["container_velocity"][s])
        np.testing.assert_allclose(atoms.get_velocities()[n:, 0], h5["container_velocity"][s], rtol=1e-12,
                                   atol=1e-9)  # the wall disks move with the container
        assert atoms.info["container_x"] == pytest.approx(h5["container_position"][s], abs=1e-12)
        atoms.set_celldisp(atoms.info["Origin"])  # ASE keeps a cell's corner as celldisp, not read from XYZ
        assert np.ravel(atoms.get_celldisp())[0] == pytest.approx(h5["container_position"][s], abs=1e-12)


# ---------------------------------------------------------------- OVITO

def _ovito_frames(ovito_io, path):
    pipeline = ovito_io.import_file(os.fspath(path))
    return [pipeline.compute(s) for s in range(pipeline.source.num_frames)]


def test_ovito_reads_the_trajectory_with_types_radii_velocities_and_ids(ovito_io, run):
    h5, files = run
    n, w = len(h5["radius"]), len(h5["walls"])
    frames = _ovito_frames(ovito_io, files["xyz"])
    assert len(frames) == len(h5["time"])
    for s, data in enumerate(frames):
        p = data.particles
        assert p.count == n + w
        assert {"Position", "Radius", "Velocity", "Spin", "Particle Identifier", "Particle Type"} <= set(p.keys())
        names = {t.id: t.name for t in p.particle_types.types}
        kinds = np.array([names[i] for i in p.particle_types[...]])
        assert (kinds[:n] == "Si").all() and (kinds[n:] == "Fe").all()
        np.testing.assert_array_equal(np.asarray(p.positions)[:n, :2].astype(np.float32), h5["position"][s])
        np.testing.assert_array_equal(np.asarray(p["Velocity"])[:n, :2].astype(np.float32), h5["velocity"][s])
        # OVITO keeps Radius in float32, parsed to within one unit in the last place
        np.testing.assert_array_max_ulp(np.asarray(p["Radius"])[:n].astype(np.float32), h5["radius"], maxulp=1)
        np.testing.assert_array_equal(np.asarray(p["Spin"])[:n].astype(np.float32), h5["spin"][s])
        np.testing.assert_array_equal(np.asarray(p["Particle Identifier"]), np.arange(1, n + w + 1))
        assert data.attributes["Time"] == h5["time"][s]
        cell = np.asarray(data.cell[...])
        assert cell[0, 0] == cell[1, 1] == h5["box_side"] and cell[0, 3] == 0.0


def test_ovito_lab_frame_cell_follows_the_container(ovito_io, run):
    h5, files = run
    n = len(h5["radius"])
    for s, data in enumerate(_ovito_frames(ovito_io, files["lab"])):
        _assert_lab(np.asarray(data.particles.positions)[:n, :2], h5["position"][s], h5["container_position"][s])
        _assert_lab(np.asarray(data.particles["Velocity"])[:n, :2], h5["velocity"][s], h5["container_velocity"][s])
        assert data.cell[0, 3] == pytest.approx(h5["container_position"][s], abs=1e-12)


# ---------------------------------------------------------------- VTK's XDMF reader

def _vtk_blocks(reader, time):
    """{block name: vtkDataSet} of the reader's output at ``time``."""
    reader.UpdateTimeStep(time)
    out = reader.GetOutputDataObject(0)
    it = out.NewIterator()
    it.InitTraversal()
    blocks = {}
    while not it.IsDoneWithTraversal():
        name = it.GetCurrentMetaData().Get(out.NAME())
        blocks[name.split("[")[0]] = it.GetCurrentDataObject()
        it.GoToNextItem()
    return blocks


def _vtk_arrays(block):
    from vtkmodules.util.numpy_support import vtk_to_numpy

    data = block.GetPointData()
    arrays = {data.GetArrayName(i): vtk_to_numpy(data.GetArray(i)) for i in range(data.GetNumberOfArrays())}
    return vtk_to_numpy(block.GetPoints().GetData()), arrays


def test_vtk_xdmf_reader_shows_every_snapshot_as_stored(vtk_xdmf, run):
    from vtkmodules.vtkCommonCore import vtkOutputWindow, vtkStringOutputWindow
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

    h5, files = run
    messages = vtkStringOutputWindow()
    vtkOutputWindow.SetInstance(messages)
    reader = vtk_xdmf.vtkXdmfReader()
    reader.SetFileName(os.fspath(files["xdmf"]))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    np.testing.assert_array_equal(times, h5["time"])
    for s, t in enumerate(times):
        blocks = _vtk_blocks(reader, t)
        assert set(blocks) == {"grains", "walls"}
        points, arrays = _vtk_arrays(blocks["grains"])
        np.testing.assert_array_equal(points[:, :2], h5["position"][s])
        np.testing.assert_array_equal(points[:, 2], 0.0)
        np.testing.assert_array_equal(arrays["Velocity"][:, :2], h5["velocity"][s])
        np.testing.assert_array_equal(arrays["Spin"], h5["spin"][s])
        np.testing.assert_array_equal(arrays["Radius"], h5["radius"])
        np.testing.assert_allclose(arrays["container_x"], h5["container_position"][s], rtol=0, atol=1e-12)
        points, arrays = _vtk_arrays(blocks["walls"])
        np.testing.assert_array_equal(points[:, :2], h5["walls"])
        np.testing.assert_array_equal(arrays["Radius"], h5["wall_radius"])
    assert messages.GetOutput() == "", messages.GetOutput()


def test_vtk_calculator_moves_grains_and_walls_to_the_lab_frame(vtk_xdmf, run):
    """The lab-frame recipe of docs/visualisation.md: Calculator, coords + container_x*iHat."""
    from vtkmodules.vtkFiltersCore import vtkArrayCalculator

    h5, files = run
    reader = vtk_xdmf.vtkXdmfReader()
    reader.SetFileName(os.fspath(files["xdmf"]))
    reader.UpdateInformation()
    s = 1  # a quarter cycle: the container at +A
    blocks = _vtk_blocks(reader, h5["time"][s])
    for name, stored in (("grains", h5["position"][s]), ("walls", h5["walls"])):
        calc = vtkArrayCalculator()
        calc.SetInputData(blocks[name])
        calc.AddCoordinateVectorVariable("coords")
        calc.AddScalarArrayName("container_x")
        calc.SetFunction("coords + container_x*iHat")
        calc.SetCoordinateResults(True)
        calc.Update()
        points, _ = _vtk_arrays(calc.GetOutput())
        expected = stored.astype(np.float64) + [h5["container_position"][s], 0.0]
        np.testing.assert_allclose(points[:, :2], expected, rtol=1e-6, atol=1e-5)  # VTK's float32 points
