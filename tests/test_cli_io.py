"""The command line and the HDF5 files: contract keys, exit codes, atomic writes."""
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from conftest import HANG_TIMEOUT
from granjax.files import atomic_h5
from granjax.io import SCHEMA, read_run


def granjax(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "granjax", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=HANG_TIMEOUT)


RUN_KEYS = {"frequency", "amplitude", "velocity", "gamma", "dt", "steps", "kinetic_energy", "wall_power",
            "dissipation_power", "balance_error", "wall_seconds"}


def test_run_json_and_hdf5(tmp_path):
    out = tmp_path / "r.h5"
    p = granjax("run", "--grains", "80", "--frequency", "40", "--velocity", "300", "--cycles", "2",
                "--json", "--no-progress", "--snapshots", "--out", str(out))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert RUN_KEYS <= set(s)
    assert s["frequency"] == 40.0 and s["velocity"] == pytest.approx(300.0)
    assert s["gamma"] == pytest.approx(300.0 * 2 * np.pi * 40 / 981.0)
    assert s["balance_error"] < 3e-3
    d = read_run(out)
    assert d["attrs"]["schema"] == SCHEMA and d["attrs"]["granjax_version"]
    assert d["final/position"].shape == (80, 2)
    assert d["snapshots/position"].shape[1:] == (80, 2) and d["snapshots/position"].shape[0] >= 2
    assert len(d["timeseries/time"]) == 40  # 20 records per cycle
    assert d["summary"]["steps"] == s["steps"]
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".partial")]


@pytest.mark.parametrize("args,needle", [
    (["run", "--bogus"], "unrecognized arguments"),
    (["run", "--frequency", "-3"], "must be positive"),
    (["run", "--frequency", "abc"], "expected"),
    (["run", "--velocity", "600", "--amplitude", "3"], "not allowed with"),
    (["run", "--dtype", "float16"], "invalid choice"),
    (["run", "--dt", "0.01", "--grains", "20"], "stability bound"),
    (["run", "--out", "/nonexistent/folder/x.h5"], "does not exist"),
    (["collide", "--angle", "95"], "between -90 and 90"),
    (["collide", "--radius1", "0"], "must be at least"),
])
def test_user_mistakes_give_one_line_and_exit_2(tmp_path, args, needle):
    p = granjax(*args, cwd=tmp_path)
    assert p.returncode == 2
    assert needle in p.stderr
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == []  # nothing written


def test_collide_json_keys():
    p = granjax("collide", "--radius1", "0.6", "--radius2", "1.4", "--speed", "300", "--angle", "20", "--json")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert list(r) == ["radius1", "radius2", "speed", "angle", "damping", "restitution", "tangential_restitution",
                       "contact_time", "max_compression", "steps_in_contact", "dt"]
    assert r["radius1"] == 0.6 and r["angle"] == 20.0 and r["damping"] is True
    assert 0.9 < r["restitution"] < 1.0 and 0 < r["tangential_restitution"] < 1.0


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_bench_json_keys():
    p = granjax("bench", "--json", "--steps", "100", "--repeats", "1")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert set(r) == {"float32", "float64"} and all(v > 0 for v in r.values())


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_bench_batch_json_and_chart(tmp_path):
    chart = tmp_path / "b.png"
    p = granjax("bench", "--batch", "1,2", "--steps", "20", "--repeats", "1", "--devices", "1",
                "--chart", str(chart), "--json")
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert [row["batch"] for row in r["batches"]] == [1, 2]
    assert all(row["particle_steps_per_second"] > 0 for row in r["batches"]) and r["single"] > 0
    assert chart.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_interrupted_write_leaves_no_file(tmp_path):
    target = tmp_path / "x.h5"

    def write(f):
        f["a"] = np.arange(3)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_h5(target, write)
    assert os.listdir(tmp_path) == []


def test_unstable_run_exits_3_without_output(tmp_path):
    """A forced dt past the bound (library only; the CLI refuses it): run() raises
    SimulationError and the CLI maps it to exit 3; here through main() directly."""
    from granjax import cli
    import granjax

    original = granjax.paper_scene

    def unstable_scene(**kw):
        kw["dt"] = 2e-3
        return original(allow_unstable_dt=True, **kw)

    granjax.paper_scene = unstable_scene
    try:
        code = cli.main(["run", "--grains", "30", "--cycles", "1", "--no-progress",
                         "--out", str(tmp_path / "u.h5")])
    finally:
        granjax.paper_scene = original
    assert code == 3
    assert os.listdir(tmp_path) == []


@pytest.mark.slow  # end to end or long: the full suite runs it
@pytest.mark.parametrize("protocol", ["fast", "slow"])
def test_run_protocol_json(tmp_path, protocol):
    out = tmp_path / "p.h5"
    start = ["--start-velocity", "360"] if protocol == "slow" else []  # refused with fast: it does nothing
    p = granjax("run", "--protocol", protocol, "--grains", "60", "--frequency", "40", "--velocity", "300",
                *start, "--discard", "1", "--average", "1", "--json", "--no-progress", "--out", str(out))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert {"damping", "wall_power", "dissipation_power", "power_mismatch", "max_collective_velocity"} <= set(s)
    assert s["velocity"] == pytest.approx(300.0) and s["damping"] > 0
    if protocol == "slow":
        assert [round(q["velocity"]) for q in s["points"]] == [360, 300]
    assert json.loads(read_run(out)["attrs"]["point"])["damping"] == pytest.approx(s["damping"])
