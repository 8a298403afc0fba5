"""Hostile and careless input: every probe is refused with one line (exit 2, or 3 for a physics
fault), no traceback, before any compute, and no file that existed before is changed. Two
writers of one sweep store: the second is refused naming the first, whose points all survive."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import HANG_TIMEOUT
from granjax import cli, files, io
from granjax import sweep as sw

SPEC = sw.grid_spec([40.0], [150.0, 300.0], discard=1, average=1, n_grains=30, field_cells=3)


def _store(path, overwrite=False, **change):
    """A finished two-point sweep store for SPEC, written without compute; ``change`` sets
    point 0's values (a damaged store)."""
    recs = [dict(frequency=40.0, velocity=v, amplitude=v / (2 * np.pi * 40.0), chain=-1, rung=-1, chain_start=0,
                 protocol="fast", status="ok", message="", damping=1.5, max_collective_velocity=3.0,
                 power_mismatch=0.01, gamma=1.0, field_vx=np.ones((3, 3)), field_vy=np.ones((3, 3)),
                 field_occupancy=np.ones((3, 3))) for v in SPEC.velocities]
    recs[0].update(change)
    io.write_sweep(path, spec_json=SPEC.to_json(), records=recs, chain_states={}, capacities=[],
                   field_cells=3, overwrite=overwrite)


@pytest.fixture
def workspace(tmp_path, monkeypatch):
    """Files a careless user has lying around, and every compute entry point made to fail."""
    monkeypatch.chdir(tmp_path)
    _store("store.h5")
    for name, change in (("huge.h5", dict(damping=1e300)), ("negative.h5", dict(damping=-5.0)),
                         ("nan.h5", dict(damping=np.nan))):
        _store(name, **change)
    _store("body.h5")
    with h5py.File("body.h5", "a") as f:  # header intact, a dataset gone, the seal removed (as written
        del f["points/status"]              # by a granjax before checksums): the structure is checked
        del f.attrs[files.CHECKSUM_ATTR]
        f.attrs["granjax_version"] = "0.1.0"
    _store("edited.h5")
    with h5py.File("edited.h5", "a") as f:  # a value changed after granjax wrote it: the seal breaks
        f["points/damping"][0] = 2.5
    _store("unsealed.h5")
    with h5py.File("unsealed.h5", "a") as f:  # a store of a sealing version without its seal
        del f.attrs[files.CHECKSUM_ATTR]
    data = open("store.h5", "rb").read()
    open("truncated.h5", "wb").write(data[: len(data) // 2])
    open("random.h5", "wb").write(np.random.default_rng(0).bytes(4096))
    open("empty.h5", "wb").close()
    open("text.h5", "w").write("not a store\n")
    open("notes.png", "w").write("my notes, not a figure\n")
    os.mkdir("folder.h5")
    with h5py.File("run.h5", "w") as f:
        f.attrs["schema"] = io.RUN_SCHEMA
    row = {k: np.zeros(1) for k in io.DESIGN_PATH_KEYS}
    io.write_design("design.h5", names=("gamma_n",), lower=[500.0], upper=[900.0], rows=[row], optimiser=[],
                    attrs={"objective": "damping"})
    import granjax
    from granjax import bench, collide, design, protocols
    from granjax import sensitivity as sens

    def no_compute(*a, **k):
        raise AssertionError("compute started")

    for module, name in ((granjax, "run"), (protocols, "fast_cooling"), (protocols, "slow_cooling"),
                         (sw, "run_sweep"), (collide, "_trajectory_jit"), (bench, "benchmark"),
                         (bench, "benchmark_batch"), (sens, "spun_up"), (design, "spun_up")):
        monkeypatch.setattr(module, name, no_compute)
    return tmp_path


SWEEP = ["sweep", "--frequencies", "40", "--velocities", "150,300", "--cycles", "1", "--discard", "1",
         "--grains", "30", "--no-progress"]
PROBES = [  # (argv, exit code, a word of the message)
    # data loss: an existing file, an output that cannot be written, a seed HDF5 cannot hold
    ("run --out store.h5", 2, "--overwrite"),
    ("run --out store.h5 --overwrite", 2, "sweep store"),
    ("run --out text.h5 --overwrite", 2, "not a granjax file"),
    ("run --out folder.h5", 2, "folder"),
    ("run --out text.h5/x.h5", 2, "not a folder"),
    ("run --out missing/x.h5", 2, "does not exist"),
    ("run --out /proc/granjax-probe.h5", 2, "cannot write"),
    ("run --seed 100000000000000000000000000000", 2, "--seed"),
    ("sweep --frequencies 40 --velocities 300 --seed 100000000000000000000000000000", 2, "--seed"),
    ("sweep --frequencies 40 --velocities 300 --out store.h5", 2, "--resume"),
    ("sweep --frequencies 40 --velocities 300 --out folder.h5", 2, "folder"),
    ("sweep --frequencies 40 --velocities 300 --out /proc/granjax-probe.h5", 2, "cannot write"),
    ("plot damping store.h5 --out /proc/x.png", 2, "cannot write"),
    ("plot damping store.h5 --out notes.png", 2, "PNG"),
    ("plot damping store.h5 --out folder.h5/", 2, ".png"),
    # files a command reads
    ("plot damping truncated.h5 --out a.png", 2, "HDF5"),
    ("plot damping random.h5 --out a.png", 2, "HDF5"),
    ("plot damping empty.h5 --out a.png", 2, "HDF5"),
    ("plot damping text.h5 --out a.png", 2, "HDF5"),
    ("plot damping folder.h5 --out a.png", 2, "folder"),
    ("plot damping run.h5 --out a.png", 2, "run file"),
    ("plot damping nothere.h5 --out a.png", 2, "no such file"),
    ("plot damping huge.h5 --out a.png", 2, "damping"),
    ("plot damping negative.h5 --out a.png", 2, "damping"),
    ("plot damping nan.h5 --out a.png", 2, "damping"),
    ("plot damping body.h5 --out a.png", 2, "status"),
    ("plot damping edited.h5 --out a.png", 2, "checksum"),
    ("plot damping unsealed.h5 --out a.png", 2, "no checksum"),
    (" ".join(SWEEP) + " --out edited.h5 --resume", 2, "checksum"),
    (" ".join(SWEEP) + " --out body.h5 --resume", 2, "damaged"),
    (" ".join(SWEEP) + " --out nan.h5 --resume", 2, "damping"),
    (" ".join(SWEEP) + " --out run.h5 --resume", 2, "run file"),
    ("sweep --frequencies 40 --velocities 150,200 --cycles 1 --discard 1 --grains 30 --out store.h5 --resume", 2,
     "another configuration"),
    ("design --out store.h5", 2, "--resume"),
    ("design --out run.h5 --resume", 2, "run file"),
    ("design --out design.h5 --resume", 2, "another design"),
    ("design --plot notes.png", 2, "PNG"),
    # sensitivity and design arguments
    ("design --bounds box_side=120:80", 2, "upper bound"),
    ("design --bounds box_side=80:120", 2, "--params"),
    ("design --bounds box_side=110:120,wall_radius=0.6:1.5", 2, "baseline"),
    ("design --bounds box_side=80:inf,wall_radius=0.6:1.5", 2, "finite"),
    ("design --params box_side,box_side", 2, "distinct"),
    ("design --objective mass", 2, "--objective"),
    ("design --seeds 1", 2, "at least 2"),
    ("sensitivity --seeds 1", 2, "at least 2"),
    ("sensitivity --seeds 3,3", 2, "distinct"),
    # values past what can be computed
    ("run --velocity 1e308", 2, "--velocity"),
    ("run --amplitude 1e308", 2, "--amplitude"),
    ("run --frequency 1e308", 2, "--frequency"),
    ("sweep --frequencies 40 --velocities 1e308", 2, "--velocities"),
    ("collide --radius1 1e308", 2, "--radius1"),
    ("collide --speed 1e-300", 2, "this slow"),
    ("run --dt 1e-12 --dtype float64", 2, "int32"),
    ("sweep --frequencies 40 --velocities 300 --steps-per-contact 1e9", 2, "--steps-per-contact"),
    ("sweep --frequencies 40 --velocities 300 --steps-per-contact 1e5 --cycles 1000 --grains 30 --dtype float64", 2,
     "int32"),
    ("sweep --frequencies 40 --velocities 300 --devices 100000", 2, "--devices"),
    ("run --grains 1000000000", 2, "--grains"),
    ("run --grains 111111111111111111111", 2, "--grains"),
    ("sweep --frequencies 40 --velocities 300 --grains 1000000000", 2, "--grains"),
    ("run --cycles 1000000000", 2, "--cycles"),
    ("run --cycles 100000 --grains 30 --max-hours 0.01", 2, "--max-hours"),
    ("sweep --frequencies 2.5 --velocities 300,400 --cycles 1000 --grains 30 --max-hours 0.01", 2, "--max-hours"),
    ("sweep --grid 0.01:inf:2,1:2:2", 2, "finite"),
    ("sweep --grid 0.01:0.1:1000,1:2:1000", 2, "grid points"),
    ("bench --batch 1000000000", 2, "--batch"),
    # collisions the step cannot resolve, or that pass through
    ("collide --speed 20000", 3, "pass through"),
    ("collide --speed 1000000", 3, "pass through"),
    ("collide --speed 1e7", 3, "pass through"),
    ("collide --angle 89.9999", 2, "grazing"),
    ("collide --angle 90", 2, "--angle"),
    # messages in the command line's terms
    ("run --dt 0.01 --grains 20", 2, "--dt"),
    ("run --dtype float32 --velocity 5 --grains 20", 2, "--dtype float64"),
    ("run --frequency abc", 2, "a number"),
    # options that would do nothing
    ("run --discard 3", 2, "--protocol"),
    ("run --average 3", 2, "--protocol"),
    ("run --start-velocity 900", 2, "--protocol"),
    ("run --protocol fast --cycles 3", 2, "--cycles"),
    ("run --protocol fast --start-velocity 900", 2, "--protocol slow"),
    ("run --protocol fast --dt 1e-5", 2, "--dt"),
    ("sweep --frequencies 20,,40 --velocities 300", 2, "empty item"),
    ("sweep --frequencies 20, --velocities 300", 2, "empty item"),
    ("sweep --frequencies 40 --velocities 300 --max-velocity 500", 2, "--grid"),
    ("bench --chart b.png", 2, "--batch"),
    ("plot field store.h5 --out a.png --x gamma", 2, "--x"),
    ("plot damping store.h5 --out a.png --point 1", 2, "--point"),
    # cost guards of sensitivity, design and calibrate; design bounds; files calibrate reads; Dask
    ("sensitivity --seeds 1000 --grains 1592 --spinup 10000", 2, "--max-hours"),
    ("sensitivity --grains 30 --max-hours 1e-9", 2, "--seeds, --params or cycles"),
    ("design --seeds 1000 --iterations 1000", 2, "--max-hours"),
    ("design --bounds box_side=-100:120,wall_radius=0.6:1.5", 2, "finite positive"),
    ("design --bounds box_side=0:120,wall_radius=0.6:1.5", 2, "finite positive"),
    ("design --bounds box_side=20:120,wall_radius=0.6:1.5", 2, "cannot exist"),
    ("design --params radius_scale --bounds radius_scale=0.9:3", 2, "cannot exist"),
    ("design --params gamma_n --bounds gamma_n=-5:900", 2, "non-negative"),
    ("calibrate random.h5", 2, "not a CSV table"),
    ("calibrate store.h5", 2, "not a CSV table"),
    ("calibrate folder.h5", 2, "folder"),
    ("calibrate nothere.csv", 2, "cannot read"),
    ("calibrate text.h5 --max-hours 0", 2, "--max-hours"),
    ("sweep --frequencies 40 --velocities 300 --dask tcp://127.0.0.1:1", 2, "--dask"),
]
PYTHON_SYNTAX = re.compile(r"\w=(None|True|False|'|\.\.\.)|\.state\b|\w\(\w+=")


def _files(root):
    out = {}
    for folder, _, names in os.walk(root):
        for n in names:
            p = os.path.join(folder, n)
            out[os.path.relpath(p, root)] = open(p, "rb").read()
    return out


@pytest.mark.parametrize("argv,code,needle", PROBES, ids=[p[0] for p in PROBES])
def test_each_probe_is_one_line_before_compute_and_changes_no_file(workspace, capsys, argv, code, needle):
    before = _files(workspace)
    assert cli.main(argv.split()) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err and "compute started" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert needle in err, err
    assert not PYTHON_SYNTAX.search(err), err
    assert _files(workspace) == before


@pytest.mark.parametrize("argv,code,needle", [
    ("run --out store.h5 --overwrite", 2, "sweep store"),
    ("plot damping truncated.h5 --out a.png", 2, "HDF5"),
    ("collide --speed 20000", 3, "pass through"),
])
def test_the_real_entry_point_refuses_the_same_way(tmp_path, argv, code, needle):
    _store(tmp_path / "store.h5")
    data = open(tmp_path / "store.h5", "rb").read()
    open(tmp_path / "truncated.h5", "wb").write(data[: len(data) // 2])
    before = _files(tmp_path)
    p = subprocess.run([sys.executable, "-m", "granjax", *argv.split()], capture_output=True, text=True,
                       cwd=tmp_path, timeout=HANG_TIMEOUT)
    assert p.returncode == code
    assert needle in p.stderr and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert _files(tmp_path) == before


def test_run_overwrites_its_own_file_only_when_asked(tmp_path):
    out = tmp_path / "r.h5"
    args = ["run", "--grains", "30", "--frequency", "40", "--velocity", "300", "--cycles", "0.2",
            "--no-progress", "--json", "--out", str(out)]
    assert cli.main(args) == 0
    first = out.read_bytes()
    assert cli.main(args) == 2 and out.read_bytes() == first
    assert cli.main(args + ["--overwrite"]) == 0
    assert io.read_run(out)["attrs"]["schema"] == io.RUN_SCHEMA


def test_leftover_partials_are_cleaned_but_a_live_writers_are_kept(tmp_path):
    import fcntl

    target = tmp_path / "x.h5"
    dead = tmp_path / ".x.h5.granjax-123-abcd1234.partial"
    live = tmp_path / ".x.h5.granjax-456-efgh5678.partial"
    dead.write_bytes(b"left by a killed run")
    live.write_bytes(b"being written")
    fd = os.open(live, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        files.check_output(target, schema=io.RUN_SCHEMA)
        assert not dead.exists() and live.exists()
    finally:
        os.close(fd)
    files.check_output(target, schema=io.RUN_SCHEMA)
    assert not live.exists()


@pytest.mark.parametrize("name", ["res.h5.mybackup.partial", "res.h5.1.partial", ".res.h5.granjax-1-x.partial",
                                  ".res.h5.granjax-abc-abcd1234.partial", "res.h5.granjax-1-abcd1234.partial"])
def test_a_users_partial_file_is_never_removed(tmp_path, name):
    """Only names of granjax's own form (.NAME.granjax-PID-XXXXXXXX.partial) are cleaned."""
    keep = tmp_path / name
    keep.write_bytes(b"precious")
    files.check_output(tmp_path / "res.h5", schema=io.RUN_SCHEMA)
    files.atomic_text(tmp_path / "res.h5", lambda fh: fh.write("x"))
    assert keep.read_bytes() == b"precious"


def test_the_library_writers_keep_the_output_policy(tmp_path):
    """write_run and every writer refuse a file they were not asked to replace, and replace
    only their own schema when asked."""
    _store(tmp_path / "store.h5")
    before = (tmp_path / "store.h5").read_bytes()
    row = {k: np.zeros(1) for k in io.DESIGN_PATH_KEYS}
    design = dict(names=("gamma_n",), lower=[500.0], upper=[900.0], rows=[row], optimiser=[], attrs={})
    with pytest.raises(files.FileError, match="exists"):
        io.write_design(tmp_path / "store.h5", **design)
    with pytest.raises(files.FileError, match="sweep store; granjax replaces only a granjax design store"):
        io.write_design(tmp_path / "store.h5", overwrite=True, **design)
    (tmp_path / "mine.txt").write_text("a user's file")
    with pytest.raises(files.FileError, match="not a granjax file"):
        io.write_experiment(tmp_path / "mine.txt", attrs={}, columns={}, text_columns=(), fields={},
                            overwrite=True)
    assert (tmp_path / "store.h5").read_bytes() == before
    assert (tmp_path / "mine.txt").read_text() == "a user's file"
    io.write_design(tmp_path / "d.h5", **design)
    io.write_design(tmp_path / "d.h5", overwrite=True, **design)  # its own kind, asked: replaced


def test_a_full_disk_keeps_the_old_file_and_rescues_the_new(tmp_path, monkeypatch):
    """A write that the folder cannot take (simulated ENOSPC at the write) leaves the old file
    byte-identical, no temporary file, and the new file whole in the rescue folder."""
    import errno

    rescue = tmp_path / "rescue"
    monkeypatch.setenv(files.RESCUE_ENV, str(rescue))
    target = tmp_path / "store.h5"
    _store(target)
    before = target.read_bytes()
    real = files._write_all

    def full(fd, data):
        if str(rescue) not in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    monkeypatch.setattr(files, "_write_all", full)
    with pytest.raises(files.WriteError, match=r"No space left on device\); the result is kept in") as e:
        _store(target, overwrite=True)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".partial")] == []
    assert io.read_sweep(e.value.rescued)["columns"]["damping"].tolist() == [1.5, 1.5]


def _small_tmpfs(path, size="200k") -> bool:
    """A real small tmpfs mounted at ``path`` (True), or False where mounting is not allowed."""
    os.makedirs(path, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


# Without a mount, the command runs in a child whose writes into DISK fail as a full disk's do
# (ENOSPC from the write itself): the same command line, the same exit and rescue path.
FULL_DISK_CHILD = (
    "import errno, os, sys\n"
    "from granjax import files\n"
    "disk, real = sys.argv[1], files._write_all\n"
    "def full(fd, data):\n"
    "    if os.readlink(f'/proc/self/fd/{fd}').startswith(disk):\n"
    "        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))\n"
    "    real(fd, data)\n"
    "files._write_all = full\n"
    "from granjax.cli import main\n"
    "sys.exit(main(sys.argv[2:]))\n")


def test_a_run_on_a_real_full_disk_ends_in_one_line_and_rescues_the_result(tmp_path):
    """A full disk holding an older file (a real small tmpfs where it can be mounted, else
    writes into the folder failing with ENOSPC): the run ends with exit 4 and one line, the
    older file intact, no partial file, and the run file whole in the rescue folder."""
    disk = tmp_path / "disk"
    mounted = _small_tmpfs(disk)
    try:
        (disk / "older.bin").write_bytes(b"o" * 190_000)
        env = dict(os.environ, GRANJAX_RESCUE_DIR=str(tmp_path / "rescue"))
        command = ["run", "--grains", "30", "--frequency", "40", "--velocity", "300", "--cycles", "0.3",
                   "--no-progress", "--out", str(disk / "r.h5")]
        launch = ["-m", "granjax"] if mounted else ["-c", FULL_DISK_CHILD, str(disk)]
        p = subprocess.run([sys.executable, *launch, *command], capture_output=True, text=True, env=env,
                           timeout=HANG_TIMEOUT)
        assert p.returncode == 4, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and "No space left" in p.stderr, p.stderr
        assert sorted(x.name for x in disk.iterdir()) == ["older.bin"]
        assert (disk / "older.bin").read_bytes() == b"o" * 190_000
        (kept,) = list((tmp_path / "rescue").iterdir())
        assert io.read_run(kept)["attrs"]["n_grains"] == 30
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], capture_output=True)


def test_two_designs_on_one_store_the_second_is_refused(tmp_path):
    from granjax import design
    store = tmp_path / "d.h5"
    with files.StoreLock(store):
        with pytest.raises(files.FileError, match="being written by another granjax process"):
            design.design(80.0, 300.0, params=("gamma_n",), ensemble=design.Ensemble(2, 12, 4, spinup=5),
                          n_grains=30, store=str(store))
    assert not store.exists()


def test_a_killed_writers_lock_is_free_again(tmp_path):
    path = tmp_path / "s.h5"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from granjax.files import StoreLock; lock = StoreLock(sys.argv[1]).acquire(); "
        "print('held', flush=True); time.sleep(600)"), str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(files.FileError, match=f"pid {holder.pid} on host"):
            files.StoreLock(path).acquire()
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert os.path.exists(str(path) + ".lock")  # stale, and free: the OS released it
    with files.StoreLock(path):
        pass
    assert not os.path.exists(str(path) + ".lock")


def test_a_second_writer_of_a_store_is_refused_and_the_first_keeps_all_its_points(tmp_path, capsys):
    out = tmp_path / "conc.h5"
    first = subprocess.Popen([sys.executable, "-m", "granjax", "sweep", "--frequencies", "40", "--velocities",
                              "150,300,450", "--cycles", "2", "--grains", "30", "--batch-size", "1", "--devices",
                              "1", "--no-progress", "--json", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 600
    while not os.path.exists(str(out) + ".lock") and first.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert first.poll() is None, first.communicate()
    code = cli.main(["sweep", "--frequencies", "20", "--velocities", "150,300,450", "--cycles", "2",
                     "--grains", "30", "--no-progress", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and f"pid {first.pid} on host" in err and len(err.strip().splitlines()) == 1
    code = cli.main(["sweep", "--frequencies", "40", "--velocities", "150,300,450", "--cycles", "2",
                     "--grains", "30", "--no-progress", "--out", str(out), "--resume"])
    assert code == 2 and f"pid {first.pid}" in capsys.readouterr().err  # resuming is writing too
    stdout, stderr = first.communicate(timeout=HANG_TIMEOUT)
    assert first.returncode == 0, stderr[-2000:]
    assert json.loads(stdout)["ok"] == 3
    store = sw.read_store(out)
    assert [r["status"] for r in store.records] == ["ok"] * 3
    assert {r["frequency"] for r in store.records} == {40.0}
    assert not os.path.exists(str(out) + ".lock")


def test_resume_without_a_store_starts_fresh_and_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sw, "run_sweep", lambda store, **kw: store)
    out = tmp_path / "new.h5"
    assert cli.main(SWEEP + ["--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    assert "no store" in err and "fresh" in err


@pytest.mark.parametrize("content,needle", [
    ("index,frequency,velocity,damping,status,protocol,power_mismatch,gamma\n0,20,300,1e300,ok,fast,0.01,1\n",
     "damping"),
    ("index,frequency,velocity,damping,status,protocol,power_mismatch,gamma\n0,20,300,nan,ok,fast,0.01,1\n",
     "damping"),
    ("\x00\x01garbage", "not a fig3 CSV"),
])
def test_fig3_table_refuses_a_csv_whose_ok_points_are_not_sound(tmp_path, content, needle):
    path = tmp_path / "fig3.csv"
    path.write_text(content)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, os.path.join(root, "experiments", "fig3_table.py"), str(path)],
                       capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
