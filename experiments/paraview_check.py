"""ParaView opens granjax's XDMF export as stored: its XDMF Reader, Xdmf3 Reader (S) and (T)
each show every snapshot's positions, velocities, spins and radii as the run file holds them,
and its Calculator (``coords + container_x*iHat``) moves the bed to the lab frame.

ParaView is not on PyPI, so this is a check run by hand where it is installed (``pvbatch`` on
PATH), not a test: the test suite opens the same export with VTK's XDMF reader and calculator
(tests/test_viewers.py).

    python experiments/paraview_check.py     # a 40-grain run, one cycle; seconds

Exits 0 when every reader shows the run as stored, 1 with the first difference, 2 (one line)
when pvbatch is not found.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

SNAPSHOTS_PER_CYCLE = 4

PARAVIEW_SCRIPT = textwrap.dedent('''
    import json, sys
    import numpy as np
    from paraview import servermanager as sm
    from paraview import simple
    from vtkmodules.util.numpy_support import vtk_to_numpy

    path, out = sys.argv[1], sys.argv[2]
    readers = {"XDMFReader": lambda: simple.XDMFReader(FileNames=[path]),
               "Xdmf3ReaderS": lambda: simple.Xdmf3ReaderS(FileName=[path]),
               "Xdmf3ReaderT": lambda: simple.Xdmf3ReaderT(FileName=[path])}
    arrays, times = {}, {}
    for name, make in readers.items():
        reader = make()
        reader.UpdatePipelineInformation()
        times[name] = list(reader.TimestepValues)
        lab = simple.Calculator(Input=reader, Function="coords + container_x*iHat", CoordinateResults=1,
                                ResultArrayName="lab")
        for s, t in enumerate(times[name]):
            for tag, source in (("", reader), ("lab_", lab)):
                source.UpdatePipeline(t)
                data = sm.Fetch(source)
                it = data.NewIterator()
                it.InitTraversal()
                k = 0
                while not it.IsDoneWithTraversal():
                    block = it.GetCurrentDataObject()
                    key = f"{name}/{s}/{k}/"
                    arrays[key + tag + "points"] = vtk_to_numpy(block.GetPoints().GetData())
                    point_data = block.GetPointData()
                    for i in range(point_data.GetNumberOfArrays()):
                        arrays[key + tag + point_data.GetArrayName(i)] = vtk_to_numpy(point_data.GetArray(i))
                    k += 1
                    it.GoToNextItem()
    np.savez(out, **arrays)
    print(json.dumps(times))
''')


def stored_run(folder):
    """A small float32 run with snapshots written to ``folder``: its arrays as stored and its
    XDMF export."""
    import h5py

    import granjax
    from granjax import export
    from granjax.io import write_run

    scene = granjax.paper_scene(frequency=40, velocity=300, n_grains=40, box_side=25.0, dtype="float32")
    result = granjax.run(scene, cycles=1, record=granjax.Record(snapshots=True, per_cycle=SNAPSHOTS_PER_CYCLE))
    path = os.path.join(folder, "run.h5")
    write_run(path, result)
    with h5py.File(path, "r") as f:
        h5 = {k: f["snapshots/" + k][()] for k in ("time", "position", "velocity", "spin", "container_position")}
        h5.update(radius=f["disks/radius"][()], walls=f["walls/position"][()])
    return h5, {"xdmf": export.write_xdmf(path)}


def check(pvbatch, h5, files, tmp_path):
    """Every reader's arrays against the run file's (numpy's assertions)."""
    script, out = os.path.join(tmp_path, "read.py"), os.path.join(tmp_path, "arrays.npz")
    with open(script, "w") as f:
        f.write(PARAVIEW_SCRIPT)
    done = subprocess.run([pvbatch, "--force-offscreen-rendering", os.fspath(script),
                           os.path.abspath(files["xdmf"]), os.fspath(out)],
                          capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "ERR|" not in done.stderr, done.stderr[-2000:]
    times = json.loads(done.stdout.strip().splitlines()[-1])
    arrays = np.load(out)
    n = len(h5["radius"])
    for reader, steps in times.items():
        np.testing.assert_array_equal(steps, h5["time"], err_msg=reader)
        for s in range(len(steps)):
            grains, walls = (f"{reader}/{s}/{k}/" for k in (0, 1))
            np.testing.assert_array_equal(arrays[grains + "points"][:, :2], h5["position"][s], err_msg=reader)
            np.testing.assert_array_equal(arrays[grains + "Velocity"][:, :2], h5["velocity"][s], err_msg=reader)
            np.testing.assert_array_equal(arrays[grains + "Spin"], h5["spin"][s], err_msg=reader)
            np.testing.assert_array_equal(arrays[grains + "Radius"], h5["radius"], err_msg=reader)
            np.testing.assert_array_equal(arrays[walls + "points"][:, :2], h5["walls"], err_msg=reader)
            assert len(arrays[grains + "points"]) == n
            x0 = [h5["container_position"][s], 0.0]
            for key, stored in ((grains, h5["position"][s]), (walls, h5["walls"])):
                np.testing.assert_allclose(arrays[key + "lab_points"][:, :2], stored.astype(np.float64) + x0,
                                           rtol=1e-6, atol=1e-5, err_msg=reader)


def main() -> int:
    pvbatch = shutil.which("pvbatch")
    if pvbatch is None:
        print("paraview_check: ParaView is not installed here (no pvbatch on PATH)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as folder:
        h5, files = stored_run(folder)
        try:
            check(pvbatch, h5, files, folder)
        except AssertionError as e:
            print(f"paraview_check: {str(e).strip().splitlines()[0]}", file=sys.stderr)
            return 1
    print("paraview_check: XDMF Reader, Xdmf3 Reader (S) and (T) and the lab-frame Calculator show the run as stored")
    return 0


if __name__ == "__main__":
    sys.exit(main())
