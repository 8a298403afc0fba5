"""Seeing the bed from the command line: `granjax run --snapshots --snapshots-per-cycle K`,
`granjax plot movie|bed`, `granjax export`, and a sweep store's end states (points/final_*),
with the output policy and one-line errors (exit 2) of the other commands."""
import os
import shutil
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from granjax.cli import main
from conftest import as_written_by_0_1
from granjax.files import seal
from granjax.io import read_sweep

K = 8  # snapshots a cycle: the time series then has lcm(20, 8) = 40 rows a cycle
SMALL = ["--grains", "30", "--frequency", "40", "--velocity", "300", "--dtype", "float64", "--no-progress"]


def cli(capsys, *args):
    """(exit status, stdout, stderr) of ``granjax ARGS`` run in this process."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def refused(capsys, *args, words=()):
    code, out, err = cli(capsys, *args)
    assert code == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A run file with K snapshots a cycle (made by the CLI), the same without snapshots, and a
    one-point sweep store (made by the CLI)."""
    folder = tmp_path_factory.mktemp("vizcli")
    run = folder / "run.h5"
    assert main(["run", *SMALL, "--cycles", "1", "--snapshots", "--snapshots-per-cycle", str(K),
                 "--out", str(run)]) == 0
    bare = folder / "bare.h5"
    shutil.copy(run, bare)
    with h5py.File(bare, "a") as f:
        del f["snapshots"]
    seal(bare)  # a deliberate edit
    sweep = folder / "s.h5"
    assert main(["sweep", "--frequencies", "40", "--velocities", "300", "--cycles", "1", "--grains", "30",
                 "--dtype", "float64", "--no-progress", "--out", str(sweep)]) == 0
    return {"run": run, "bare": bare, "sweep": sweep}


def _snapshots(path):
    with h5py.File(path, "r") as f:
        return {k: f["snapshots/" + k][()] for k in ("time", "position", "velocity", "spin")}, dict(f.attrs), \
            len(f["timeseries/time"])


def test_run_keeps_k_snapshots_a_cycle(files):
    snaps, attrs, rows = _snapshots(files["run"])
    assert len(snaps["time"]) == K + 1  # the start, then every 1/K of the cycle
    assert rows == 40  # lcm(20, K) rows in one cycle
    np.testing.assert_allclose(np.diff(snaps["time"]), 2 * np.pi / attrs["omega"] / K, rtol=1e-9)


def test_gif_from_the_cli_has_a_frame_per_snapshot(files, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "bed.gif"
    code, stdout, _ = cli(capsys, "plot", "movie", files["run"], "--out", out, "--stride", "2", "--fps", "5",
                          "--quantity", "spin", "--no-progress")
    assert code == 0 and f"written {out}" in stdout
    with Image.open(out) as im:
        assert im.n_frames == (K + 2) // 2  # snapshots 0, 2, ..., K
    # rerunning replaces granjax's own movie
    assert cli(capsys, "plot", "movie", files["run"], "--out", out, "--no-progress")[0] == 0
    with Image.open(out) as im:
        assert im.n_frames == K + 1
    assert [p.name for p in tmp_path.iterdir()] == ["bed.gif"]  # no temporary file left


def test_mp4_without_ffmpeg_is_written_as_gif_and_said_so(files, tmp_path, capsys, monkeypatch):
    from matplotlib.animation import FFMpegWriter
    from PIL import Image

    monkeypatch.setattr(FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    code, _, err = cli(capsys, "plot", "movie", files["run"], "--out", tmp_path / "bed.mp4", "--no-progress")
    assert code == 0 and "ffmpeg is not on PATH" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bed.mp4").exists()
    with Image.open(tmp_path / "bed.gif") as im:
        assert im.n_frames == K + 1


def test_plot_bed_of_a_run_file(files, tmp_path, capsys):
    from PIL import Image

    for extra in ([], ["--snapshot", "-1", "--frame", "container"]):
        out = tmp_path / f"bed{len(extra)}.png"
        assert cli(capsys, "plot", "bed", files["run"], "--out", out, *extra)[0] == 0
        with Image.open(out) as im:
            assert im.format == "PNG" and im.size == (720, 600)
    assert cli(capsys, "plot", "bed", files["bare"], "--out", tmp_path / "final.png")[0] == 0  # no snapshots needed


def test_export_xdmf_and_extxyz_from_the_cli(files, tmp_path, capsys):
    snaps, attrs, _ = _snapshots(files["run"])
    run = tmp_path / "run.h5"
    shutil.copy(files["run"], run)
    for _ in range(2):  # the second time replaces granjax's own sidecar
        code, stdout, _ = cli(capsys, "export", run, "--format", "xdmf")
        assert code == 0 and f"written {tmp_path / 'run.xdmf'}" in stdout
    root = ET.parse(tmp_path / "run.xdmf").getroot()
    series = [g for g in root.iter("Grid") if g.get("CollectionType") == "Temporal"][0]
    steps = [g for g in series if g.tag == "Grid"]
    assert [float(g.find("Time").get("Value")) for g in steps] == list(snaps["time"])
    assert all(item.get("Format") == "XML" for item in root.iter("DataItem"))  # self-contained
    last = [g for g in steps[-1] if g.get("Name") == "grains"][0].find("Geometry/DataItem")
    np.testing.assert_array_equal(np.array(last.text.split(), float).reshape(-1, 2), snaps["position"][-1])

    out = tmp_path / "lab.xyz"
    assert cli(capsys, "export", run, "--format", "extxyz", "--out", out, "--frame", "lab", "--no-walls")[0] == 0
    lines = out.read_text().splitlines()
    n = attrs["n_grains"]
    assert len(lines) == (n + 2) * len(snaps["time"])  # no wall disks
    for s in range(len(snaps["time"])):
        block = lines[s * (n + 2):(s + 1) * (n + 2)]
        assert int(block[0]) == n and "frame=lab" in block[1]
        rows = np.array([line.split()[1:3] for line in block[2:]], float)
        assert {line.split()[0] for line in block[2:]} == {"Si"}  # grains only
        x0 = attrs["amplitude"] * np.sin(attrs["omega"] * snaps["time"][s])
        np.testing.assert_allclose(rows, snaps["position"][s] + [x0, 0.0], rtol=1e-8, atol=1e-8)


def test_plot_bed_of_a_sweep_point_and_its_stored_end_state(files, tmp_path, capsys):
    from PIL import Image

    from granjax.sweep import SweepStore, read_store

    cols = read_sweep(files["sweep"])["columns"]
    assert cols["final_position"].shape == (1, 30, 2) and cols["final_velocity"].shape == (1, 30, 2)
    assert cols["final_spin"].shape == (1, 30) and np.all(np.isfinite(cols["final_position"]))
    assert cols["final_time"][0] == pytest.approx(2 / 40.0, rel=1e-9)  # 1 + 1 cycles at 40 Hz
    out = tmp_path / "point.png"
    code, stdout, _ = cli(capsys, "plot", "bed", files["sweep"], "--point", "0", "--out", out)
    assert code == 0 and f"written {out}" in stdout
    with Image.open(out) as im:
        assert im.format == "PNG"
    # a resumed store writes the end states back as they were
    copy = tmp_path / "copy.h5"
    shutil.copy(files["sweep"], copy)
    with SweepStore.open(copy, read_store(copy).spec, resume=True) as store:
        store.flush()
    again = read_sweep(copy)["columns"]
    for k in ("final_position", "final_velocity", "final_spin", "final_time"):
        np.testing.assert_array_equal(again[k], cols[k])


# ---------------------------------------------------------------- one-line errors, exit 2


@pytest.mark.parametrize("args,words", [
    (["--snapshots-per-cycle", "5"], ["does nothing without --snapshots"]),
    (["--snapshots", "--snapshots-per-cycle", "5", "--dt", "1e-5"], ["automatic time step"]),
    (["--snapshots", "--snapshots-per-cycle", "0"], ["must be at least 1"]),
    (["--snapshots", "--snapshots-per-cycle", "2.5"], ["whole number"]),
    (["--snapshots", "--snapshots-per-cycle", "100000"], ["exceeds the", "steps of a drive cycle"]),
    (["--snapshots", "--snapshots-per-cycle", "5", "--cycles", "1.5"], ["whole --cycles"]),
    (["--protocol", "fast", "--snapshots-per-cycle", "4"], ["--snapshots-per-cycle does nothing with --protocol"]),
])
def test_bad_snapshot_rates_are_refused(tmp_path, capsys, args, words):
    refused(capsys, "run", *SMALL, "--out", tmp_path / "k.h5", *args, words=words)
    assert os.listdir(tmp_path) == []


def test_a_run_file_without_snapshots_is_refused(files, tmp_path, capsys):
    for args in (["plot", "movie", files["bare"], "--out", tmp_path / "m.gif"],
                 ["plot", "bed", files["bare"], "--out", tmp_path / "b.png", "--snapshot", "0"],
                 ["export", files["bare"], "--format", "xdmf", "--out", tmp_path / "b.xdmf"],
                 ["export", files["bare"], "--format", "extxyz", "--out", tmp_path / "b.xyz"]):
        refused(capsys, *args, words=["holds no snapshots", "granjax run --snapshots"])
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("name,args", [
    ("mine.gif", ["plot", "movie", "{run}", "--out", "{out}", "--no-progress"]),
    ("mine.png", ["plot", "bed", "{run}", "--out", "{out}"]),
    ("mine.xdmf", ["export", "{run}", "--format", "xdmf", "--out", "{out}"]),
    ("mine.xyz", ["export", "{run}", "--format", "extxyz", "--out", "{out}"]),
])
def test_an_output_granjax_did_not_make_is_kept(files, tmp_path, capsys, name, args):
    out = tmp_path / name
    out.write_text("a file of the user's\n")
    refused(capsys, *[a.format(run=files["run"], out=out) for a in args], words=["not a granjax file"])
    assert out.read_text() == "a file of the user's\n"
    assert os.listdir(tmp_path) == [name]


def test_bad_plot_and_export_options_are_refused(files, tmp_path, capsys):
    cases = [(["plot", "movie", files["run"], "--out", tmp_path / "m.avi"], "must end in .mp4 or .gif"),
             (["plot", "bed", files["run"], "--out", tmp_path / "b.jpg"], "must end in .png"),
             (["plot", "bed", files["run"], "--out", tmp_path / "b.png", "--snapshot", str(K + 1)], "out of range"),
             (["plot", "bed", files["run"], "--out", tmp_path / "b.png", "--point", "0"], "--point is for a sweep"),
             (["plot", "bed", files["run"], "--out", tmp_path / "b.png", "--fps", "3"], "--fps is for the movie"),
             (["plot", "field", files["run"], "--out", tmp_path / "b.png"], "not a granjax sweep store"),
             (["plot", "movie", tmp_path / "none.h5", "--out", tmp_path / "m.gif"], "no such file"),
             (["export", files["run"], "--format", "xdmf", "--frame", "lab"], "--frame is for --format extxyz"),
             (["export", files["run"], "--format", "extxyz", "--out", tmp_path / "b.txt"], "must end in .xyz")]
    for args, words in cases:
        refused(capsys, *args, words=[words])
    assert os.listdir(tmp_path) == []


def test_a_sweep_point_not_run_is_refused(files, tmp_path, capsys):
    from granjax.sweep import SweepStore, read_store

    pending = tmp_path / "pending.h5"
    with SweepStore.open(pending, read_store(files["sweep"]).spec, resume=False) as store:
        store.flush()  # every point pending
    out = tmp_path / "b.png"
    refused(capsys, "plot", "bed", pending, "--point", "0", "--out", out, words=["point 0", "not run", "pending"])
    refused(capsys, "plot", "bed", files["sweep"], "--point", "1", "--out", out, words=["point 1 is not in"])
    refused(capsys, "plot", "bed", files["sweep"], "--out", out, words=["needs --point"])
    older = tmp_path / "older.h5"  # a store written before sweep stores kept end states
    shutil.copy(files["sweep"], older)
    with h5py.File(older, "a") as f:
        for k in ("final_position", "final_velocity", "final_spin", "final_time"):
            del f["points/" + k]
    as_written_by_0_1(older)
    assert len(read_store(older).records) == 1  # still reads
    refused(capsys, "plot", "bed", older, "--point", "0", "--out", out, words=["keeps no end state"])
    assert sorted(os.listdir(tmp_path)) == ["older.h5", "pending.h5"]
