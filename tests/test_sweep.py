"""Sweeps: the resumable store (a real SIGKILL), refusal of a foreign store, slow-cooling
chains, and the command line's handling of bad input."""
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import granjax as gj
from conftest import HANG_TIMEOUT
from granjax import sweep as sw

# 20 + 20 cycles: a point takes about a second after the first compile, so the kill below
# lands between points (with 1 + 1 cycles the last three points took under 0.2 s in all)
TINY = ["--frequencies", "40", "--velocities", "150,300,450,600", "--cycles", "20", "--grains", "30",
        "--batch-size", "1", "--no-progress", "--devices", "1"]


def _granjax(*args, **kw):
    return subprocess.run([sys.executable, "-m", "granjax", *args], capture_output=True, text=True,
                          timeout=HANG_TIMEOUT, **kw)


def _done(path):
    try:
        with h5py.File(path, "r") as f:
            return int(np.sum(f["points/status"][()].astype(str) == "ok"))
    except (OSError, KeyError):
        return 0


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_a_killed_sweep_resumes_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole.h5"
    r = _granjax("sweep", *TINY, "--out", str(whole))
    assert r.returncode == 0, r.stderr[-2000:]

    cut = tmp_path / "cut.h5"
    proc = subprocess.Popen([sys.executable, "-m", "granjax", "sweep", *TINY, "--out", str(cut)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    while _done(cut) < 1 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be killed; make it longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = _done(cut)
    assert 1 <= n_before < 4

    r = _granjax("sweep", *TINY, "--out", str(cut), "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = sw.read_store(whole), sw.read_store(cut)
    assert [x["status"] for x in b.records] == ["ok"] * 4
    for x, y in zip(a.records, b.records):
        for k in ("damping", "wall_power", "dissipation_power", "max_collective_velocity", "steps"):
            # same batches, same programs: the same numbers (V is NaN in both when no cell of
            # the sparse 30-grain field holds half a grain on average)
            assert x[k] == y[k] or (np.isnan(x[k]) and np.isnan(y[k])), k


def test_a_store_of_another_sweep_is_refused(tmp_path):
    path = tmp_path / "s.h5"
    spec = sw.grid_spec([40.0], [100.0, 200.0], discard=1, average=1, n_grains=20)
    sw.SweepStore.open(path, spec, resume=False).flush()
    with pytest.raises(gj.SceneError, match="exists"):
        sw.SweepStore.open(path, spec, resume=False)
    other = sw.grid_spec([40.0], [100.0, 300.0], discard=1, average=1, n_grains=20)
    with pytest.raises(gj.SceneError, match="another configuration"):
        sw.SweepStore.open(path, other, resume=True)
    assert sw.SweepStore.open(path, spec, resume=True).pending() == [0, 1]
    r = _granjax("sweep", "--frequencies", "40", "--velocities", "100,300", "--cycles", "1", "--discard", "1",
                 "--grains", "20", "--out", str(path), "--resume")
    assert r.returncode == 2 and "another configuration" in r.stderr and "Traceback" not in r.stderr


def test_slow_cooling_chains_continue_from_the_previous_point(tmp_path):
    spec = sw.grid_spec([40.0, 50.0], [400.0, 300.0], protocol="slow", discard=1, average=1, n_grains=30,
                        dtype="float64", field_cells=0)
    store = sw.run_sweep(sw.SweepStore.open(tmp_path / "slow.h5", spec, resume=False), batch_size=4,
                         progress=False)
    assert [r["status"] for r in store.records] == ["ok"] * 4
    # the same chain by the single-scene protocol
    amps = [v / (2 * np.pi * 50.0) for v in (400.0, 300.0)]
    ref = gj.slow_cooling(50.0, amps, discard=1, average=1, n_grains=30, dtype="float64", field_cells=0)
    mine = [r for r in store.records if r["frequency"] == 50.0]
    for x, y in zip(sorted(mine, key=lambda r: r["rung"]), ref):
        assert y.status == "ok" and y.protocol == "slow"
        assert x["velocity"] == pytest.approx(y.velocity)
        assert x["wall_power"] == pytest.approx(y.wall_power, rel=1e-4)
        assert x["damping"] == pytest.approx(y.damping, rel=1e-4)


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_a_sweep_task_takes_no_neighbour_capacity_from_another(tmp_path, monkeypatch):
    """A point's numbers must not depend on what ran before it in the same process (a list one
    rung larger sums in another order): no batch is offered capacities compiled for other
    points; the store still keeps the capacities its tasks ended with, for the record."""
    from granjax import protocols

    real, offered = protocols.run_scenes, []

    def spy(scenes, **kw):
        offered.append(kw.get("known_capacities", ()))
        return real(scenes, **kw)

    monkeypatch.setattr(protocols, "run_scenes", spy)
    spec = sw.grid_spec([40.0], [600.0, 400.0, 250.0], protocol="slow", discard=1, average=1,
                        n_grains=60, dtype="float64", field_cells=0)
    path = tmp_path / "slow.h5"
    store = sw.run_sweep(sw.SweepStore.open(path, spec, resume=False), batch_size=1, progress=False)
    assert [r["status"] for r in store.records] == ["ok"] * 3
    assert offered == [(), (), ()]
    assert 1 <= len(store.capacities) <= 3
    assert sw.read_store(path).capacities == store.capacities


@pytest.mark.parametrize("args, needle", [
    (["--frequencies", "20"], "--velocities"),
    (["--frequencies", "20,-5", "--velocities", "100"], "positive"),
    (["--grid", "0.01:0.1:3", "--out", "x.h5"], "A_LO"),
    (["--grid", "0.01:0.1:3,1:10:2", "--frequencies", "20"], "either"),
    (["--frequencies", "20", "--velocities", "100", "--out", "x.txt"], ".h5"),
])
def test_bad_sweep_input_is_one_line_and_exit_2(tmp_path, args, needle):
    r = _granjax("sweep", *args, cwd=tmp_path)
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_plot_commands_draw_from_a_store(tmp_path):
    path = tmp_path / "s.h5"
    spec = sw.grid_spec([40.0], [200.0, 400.0], discard=1, average=1, n_grains=30, field_cells=5)
    sw.run_sweep(sw.SweepStore.open(path, spec, resume=False), batch_size=2, progress=False)
    for kind in ("phase-diagram", "damping", "field"):
        out = tmp_path / f"{kind}.png"
        r = _granjax("plot", kind, str(path), "--out", str(out))
        assert r.returncode == 0, r.stderr[-1000:]
        assert out.stat().st_size > 1000
    r = _granjax("plot", "field", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_a_slow_chain_restarts_afresh_after_a_failed_point(tmp_path, monkeypatch):
    """Chain 400 -> 333 -> 278 cm/s with the 333 point failing: 400 ok, 333 failed, 278 run
    from the fluidized start (chain_start), equal to a fresh fast-cooling point there."""
    from granjax import protocols

    real = protocols.run_scenes

    def failing_333(scenes, **kw):
        br = real(scenes, **kw)
        for k, s in enumerate(scenes):
            if round(s.amplitude * 2 * np.pi * s.frequency) == 333:
                br.results[k] = None
                br.failures[k] = gj.MemberFailure(7, 7e-5, 2, "injected failure")
        return br

    monkeypatch.setattr(protocols, "run_scenes", failing_333)
    spec = sw.grid_spec([40.0], [400.0, 400.0 / 1.2, 400.0 / 1.44], protocol="slow", discard=0, average=1,
                        n_grains=20, dtype="float64", field_cells=0)
    store = sw.run_sweep(sw.SweepStore.open(tmp_path / "s.h5", spec, resume=False), progress=False)
    assert [r["status"] for r in store.records] == ["ok", "failed", "ok"]
    assert [r["chain_start"] for r in store.records] == [1, 0, 1]
    assert "injected failure" in store.records[1]["message"] and store.records[1]["error_step"] == 7
    # a failed point's cost is recorded as an ok one's: its batch's wall time, the steps it ran
    assert store.records[1]["steps"] == 7 and store.records[1]["wall_seconds"] > 0
    assert sw.read_store(tmp_path / "s.h5").records[1]["wall_seconds"] == store.records[1]["wall_seconds"]
    monkeypatch.setattr(protocols, "run_scenes", real)
    fresh = sw.run_sweep(sw.SweepStore.open(tmp_path / "f.h5", sw.grid_spec(
        [40.0], [400.0 / 1.44], discard=0, average=1, n_grains=20, dtype="float64", field_cells=0),
        resume=False), progress=False)
    assert store.records[2]["wall_power"] == pytest.approx(fresh.records[0]["wall_power"], rel=1e-9)


def test_a_sweep_the_scene_rules_refuse_stops_before_any_compute(tmp_path):
    """float32 cannot resolve a 5 cm/s drive in the paper's box: refused up front, no store."""
    path = tmp_path / "s.h5"
    r = _granjax("sweep", "--frequencies", "20", "--velocities", "600,5", "--protocol", "slow", "--cycles", "1",
                 "--grains", "20", "--dtype", "float32", "--out", str(path))
    assert r.returncode == 2 and "float32" in r.stderr and "Traceback" not in r.stderr
    assert not path.exists()


def test_columns_fill_what_failed_points_lack():
    spec = sw.grid_spec([40.0], [100.0, 200.0], discard=0, average=1, n_grains=20, field_cells=3)
    store = sw.SweepStore("unused.h5", spec, [
        dict(frequency=40.0, velocity=100.0, status="ok", damping=1.0, field_vx=np.ones((3, 3))),
        dict(frequency=40.0, velocity=200.0, status="failed", message="boom"),
    ], {})
    cols = sw.columns(store)
    assert cols["field_vx"].shape == (2, 3, 3) and np.isnan(cols["field_vx"][1]).all()
    assert cols["damping"][0] == 1.0 and np.isnan(cols["damping"][1])
    assert list(cols["status"]) == ["ok", "failed"]


def test_phase_diagram_draws_failed_and_unsteady_points(tmp_path):
    """A failed point (no observables) is drawn as a cross where its drive puts it; an unsteady
    one (power mismatch above 10 %) carries a dot; b is grey-scaled with white highest."""
    from granjax import plot

    cols = dict(frequency=np.array([20.0, 20.0, 40.0]), velocity=np.array([100.0, 600.0, 1900.0]),
                damping=np.array([1.0, 2.0, np.nan]), power_mismatch=np.array([0.02, 0.5, np.nan]),
                status=np.array(["ok", "ok", "failed"]))
    fig = plot.phase_diagram(cols, tmp_path / "fig4.png")
    assert (tmp_path / "fig4.png").stat().st_size > 0
    ax = fig.axes[0]
    labels = ax.get_legend_handles_labels()[1]
    offsets = {lab: h.get_offsets() for h, lab in zip(*ax.get_legend_handles_labels()) if hasattr(h, "get_offsets")}
    omega = 2 * np.pi * 40.0
    assert np.allclose(offsets["run stopped (failed)"], [[omega / np.sqrt(981.0 / 100.0), 1900.0 / omega / 100.0]])
    assert len(offsets[[lab for lab in labels if lab.startswith("not steady")][0]]) == 1
    squares = ax.collections[0]
    assert squares.get_cmap().name == "Greys_r" and len(squares.get_offsets()) == 2


def test_the_time_stepping_of_a_sweep_reaches_every_point_and_is_part_of_its_spec(tmp_path):
    """--integrator and --steps-per-contact reach each point's scene, slow chains' continued
    scenes too; a store of another stepping is refused; a spec at the defaults reads as the
    stores written before these fields existed, so those still resume."""
    base = dict(discard=0, average=1, n_grains=20, dtype="float64", field_cells=0)
    ref = sw.grid_spec([40.0], [200.0], **base)
    assert "integrator" not in ref.to_json() and "steps_per_contact" not in ref.to_json()
    fast = sw.grid_spec([40.0], [200.0], integrator="gear", steps_per_contact=20, **base)
    assert fast.steps_per_contact == 20.0 and fast == sw.grid_spec([40.0], [200.0], integrator="gear",
                                                                    steps_per_contact=20.0, **base)
    a, b = sw.point_scene(ref, 40.0, 200.0), sw.point_scene(fast, 40.0, 200.0)
    assert (a.config.integrator, b.config.integrator) == ("verlet", "gear")
    # dt = t_c / k, then shortened to a whole number of steps a cycle (a multiple of 20)
    assert float(b.params.dt) / float(a.params.dt) == pytest.approx(50 / 20, rel=0.02)
    path = tmp_path / "s.h5"
    sw.SweepStore.open(path, ref, resume=False).flush()
    with pytest.raises(gj.SceneError, match="another configuration"):
        sw.SweepStore.open(path, fast, resume=True)
    assert sw.read_store(path).spec == ref

    slow = sw.grid_spec([40.0], [300.0, 250.0], protocol="slow", integrator="gear", steps_per_contact=20, **base)
    store = sw.run_sweep(sw.SweepStore.open(tmp_path / "slow.h5", slow, resume=False), batch_size=1,
                         progress=False)
    assert [r["status"] for r in store.records] == ["ok", "ok"]
    for r in store.records:  # the second rung is a continued scene: the same rule gives its dt
        assert r["dt"] == pytest.approx(float(sw.point_scene(slow, 40.0, r["velocity"]).params.dt), rel=1e-12)
    assert sw.read_store(tmp_path / "slow.h5").spec == slow
    with pytest.raises(gj.SceneError, match="integrator"):
        sw.check_spec(sw.grid_spec([40.0], [200.0], integrator="rk4", **base))
    with pytest.raises(gj.SceneError, match="stability bound"):
        sw.check_scene(sw.grid_spec([40.0], [200.0], steps_per_contact=1.0, **base), 40.0, 200.0)


def test_the_box_side_of_a_sweep_reaches_its_scenes_and_is_part_of_its_spec(tmp_path):
    """SweepSpec.box_side: each point's scene has that box (the wall disks keep their spacing,
    so their number grows with L), a store of another box is refused, a spec at the paper's
    100 cm reads as the stores written before the field existed; scaled_grid's box reaches it."""
    base = dict(discard=0, average=1, n_grains=20, dtype="float64", field_cells=0)
    ref = sw.grid_spec([40.0], [200.0], **base)
    assert "box_side" not in ref.to_json()
    wide = sw.grid_spec([40.0], [200.0], box_side=200, **base)
    assert wide.box_side == 200.0 and "box_side" in wide.to_json()
    a, b = sw.point_scene(ref, 40.0, 200.0), sw.point_scene(wide, 40.0, 200.0)
    assert (float(a.params.box_side), float(b.params.box_side)) == (100.0, 200.0)
    n_a, n_b = a.config.n_wall, b.config.n_wall
    assert n_b == pytest.approx(2 * n_a, rel=0.05)  # wall disks at the same spacing on sides twice as long
    assert float(np.max(b.position)) > 100.0
    path = tmp_path / "s.h5"
    sw.SweepStore.open(path, ref, resume=False).flush()
    with pytest.raises(gj.SceneError, match="another configuration"):
        sw.SweepStore.open(path, wide, resume=True)
    with pytest.raises(gj.SceneError, match="box side"):
        sw.check_spec(sw.grid_spec([40.0], [200.0], box_side=-1.0, **base))
    scaled = sw.scaled_grid([0.01], [20.0], box_side=50.0, **base)
    assert scaled.box_side == 50.0
    assert scaled.velocities[0] == pytest.approx(0.01 * 50.0 * 20.0 * np.sqrt(981.0 / 50.0))


def test_the_tasks_payloads_are_named_and_pickle(tmp_path):
    """A sweep's tasks go to worker processes and Dask: their payloads are named records that
    come back from pickle equal, and say which store points they fill, in the order of their
    costs."""
    import pickle

    from granjax.sweep_run import ChainRun, FastBatch, PointTask, RungStored, TaskDone

    fast = sw.grid_spec([40.0], [300.0, 400.0], discard=1, average=1, n_grains=30, dtype="float64", field_cells=0)
    slow = sw.grid_spec([40.0], [400.0, 300.0], protocol="slow", discard=1, average=1, n_grains=30,
                        dtype="float64", field_cells=0)
    with sw.SweepStore.open(tmp_path / "f.h5", fast, resume=False) as fs, \
            sw.SweepStore.open(tmp_path / "s.h5", slow, resume=False) as ss:
        batch, = sw.fast_tasks(fs, 2)
        chain, = sw.chain_tasks(ss)
    assert isinstance(batch.payload, FastBatch) and isinstance(chain.payload, ChainRun)
    assert all(isinstance(p, PointTask) for p in batch.payload.points)
    assert [p.velocity for p in batch.payload.points] == [300.0, 400.0]
    assert sw.task_points(batch) == [p.index for p in batch.payload.points] == [0, 1]
    assert chain.payload.rung == 0 and sw.task_points(chain) == list(chain.payload.indices)
    assert len(chain.payload.costs) == len(sw.task_points(chain)) == 2 and chain.cost == sum(chain.payload.costs)
    for payload in (batch.payload, chain.payload):
        again = pickle.loads(pickle.dumps(payload))
        assert again == payload and type(again) is type(payload)
    message = RungStored(3, {"status": "ok"}, True, 1, None, None)
    assert pickle.loads(pickle.dumps(message)).index == 3 and TaskDone().points == ()
