"""The scheduler: tasks longest first in this process, on spawned worker processes (one dies:
only its task is run again) and on a Dask LocalCluster; seed ensembles in the store and their
mean and standard error; one worker, two workers and Dask giving the same records."""
import multiprocessing
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import HANG_TIMEOUT, as_written_by_0_1
from granjax import schedule
from granjax import sweep as sw

slow = pytest.mark.slow

# the contract command (float64, one point a batch)
CONTRACT = ["--frequencies", "40,80", "--velocities", "400,800", "--cycles", "2", "--grains", "120",
            "--dtype", "float64", "--batch-size", "1", "--no-progress"]
# b, both dissipation estimates, V, steps: what must agree to 1e-12
KEYS = ("damping", "damping_lab_frame", "wall_power", "dissipation_power", "max_collective_velocity", "steps")


def _granjax(*args, **kw):
    return subprocess.run([sys.executable, "-m", "granjax", *args], capture_output=True, text=True,
                          timeout=HANG_TIMEOUT, **kw)


def _same_records(a, b, tol=1e-12):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x["status"], x["frequency"], x["velocity"], x.get("seed")) == \
               (y["status"], y["frequency"], y["velocity"], y.get("seed"))
        for k in KEYS:
            if np.isnan(x[k]):
                assert np.isnan(y[k]), k
            else:
                assert abs(x[k] - y[k]) <= tol * max(abs(x[k]), 1e-300), (k, x[k], y[k])


# --- the scheduler alone (tasks that cost nothing to compile) ------------------------------


def double(payload, emit):
    emit(("half", payload["x"]))
    return 2 * payload["x"]


def die_once(payload, emit):
    """Kill this very process the first time (a marker file remembers), then answer."""
    marker = payload.get("marker")
    if marker and not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    if payload.get("always"):
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(payload.get("sleep", 0))
    return 2 * payload["x"]


def _collect():
    seen = {"emit": [], "done": [], "lost": []}
    h = schedule.Handlers(on_emit=lambda t, m: seen["emit"].append((t.key, m)),
                          on_done=lambda t, r: seen["done"].append((t.key, r)),
                          on_lost=lambda t, why: seen["lost"].append((t.key, why)))
    return seen, h


def test_tasks_run_longest_first_in_this_process():
    seen, h = _collect()
    tasks = [schedule.Task(k, double, {"x": k}, cost=c) for k, c in ((0, 1.0), (1, 5.0), (2, 3.0), (3, 5.0))]
    counts = schedule.run_tasks(tasks, h, workers=1)
    assert [k for k, _ in seen["done"]] == [1, 3, 2, 0]  # cost, then the order given
    assert seen["emit"] == [(k, ("half", k)) for k in (1, 3, 2, 0)] and dict(seen["done"])[3] == 6
    assert counts == {"done": 4, "resubmitted": 0, "lost": 0}


@slow  # five worker processes start in turn (each imports JAX): ~30 s on the loaded 2-core machine
def test_a_worker_that_dies_loses_only_its_task_which_runs_again(tmp_path):
    seen, h = _collect()
    tasks = [schedule.Task(k, die_once, {"x": k, "sleep": 0.5}, cost=1.0) for k in range(4)]
    tasks[2].payload["marker"] = str(tmp_path / "killed-once")
    tasks.append(schedule.Task("doomed", die_once, {"x": 0, "always": True}, cost=0.5))
    counts = schedule.run_tasks(tasks, h, workers=2, retries=2)
    assert sorted(k for k, _ in seen["done"]) == [0, 1, 2, 3]  # every task once, the killed one too
    assert dict(seen["done"])[2] == 4
    assert [k for k, _ in seen["lost"]] == ["doomed"] and "died" in seen["lost"][0][1]
    assert counts == {"done": 4, "resubmitted": 1 + 2, "lost": 1}  # once for task 2, twice for the doomed one
    assert not multiprocessing.active_children()  # the pool is closed


# --- sweeps ----------------------------------------------------------------------------------


def test_seed_ensembles_keep_every_record_and_columns_give_mean_and_stderr(tmp_path):
    spec = sw.grid_spec([40.0], [100.0, 200.0], discard=0, average=1, n_grains=20, field_cells=0, seeds=(3, 5, 9))
    assert [m[4] for m in spec.members()] == [3, 3, 5, 5, 9, 9]
    slow_spec = sw.grid_spec([40.0, 80.0], [200.0, 100.0], protocol="slow", discard=0, average=1, n_grains=20,
                             seeds=(0, 1))
    assert sorted({(m[2], m[4]) for m in slow_spec.members()}) == [(0, 0), (1, 0), (2, 1), (3, 1)]  # a chain a seed
    path = tmp_path / "s.h5"
    store = sw.SweepStore.open(path, spec, resume=False)
    b = {3: (1.0, 3.0), 5: (2.0, 3.0), 9: (3.0, None)}  # the 200 cm/s point failed at seed 9
    for r in store.records:
        value = b[r["seed"]][0 if r["velocity"] == 100.0 else 1]
        r.update(status="ok", damping=value, wall_power=10 * value) if value is not None else \
            r.update(status="failed", message="boom")
    store.flush()
    store.close()
    back = sw.read_store(path)
    assert [r["seed"] for r in back.records] == [3, 3, 5, 5, 9, 9]
    per = sw.columns(back, per_seed=True)
    assert per["damping"].shape == (6,)
    cols = sw.columns(back)
    assert list(cols["velocity"]) == [100.0, 200.0] and list(cols["n_seeds"]) == [3, 2]
    assert cols["damping"][0] == pytest.approx(2.0) and cols["wall_power"][0] == pytest.approx(20.0)
    assert cols["damping_stderr"][0] == pytest.approx(1.0 / np.sqrt(3))  # sd 1 over sqrt(3)
    assert cols["damping"][1] == pytest.approx(3.0) and cols["damping_stderr"][1] == 0.0
    assert list(cols["status"]) == ["ok", "ok"]
    from granjax import plot

    fig = plot.damping(cols, tmp_path / "b.png")  # the mean with its standard error as a bar
    assert len(fig.axes[0].containers) == 1 and (tmp_path / "b.png").stat().st_size > 0
    # a store written before seeds existed (no points/seed) reads with the spec's one seed
    one = sw.grid_spec([40.0], [100.0], discard=0, average=1, n_grains=20, field_cells=0, seed=7)
    assert "seeds" not in one.to_json()
    old = tmp_path / "old.h5"
    sw.SweepStore.open(old, one, resume=False).flush()
    with h5py.File(old, "a") as f:
        del f["points/seed"]
    as_written_by_0_1(old)
    r = sw.read_store(old)
    assert r.records[0]["seed"] == 7 and np.isnan(sw.columns(r)["damping_stderr"][0])
    with pytest.raises(Exception, match="distinct"):
        sw.check_spec(sw.grid_spec([40.0], [100.0], seeds=(1, 1)))


def test_seeds_on_the_command_line():
    from granjax.cli import build_parser

    p = build_parser()
    base = ["sweep", "--frequencies", "40", "--velocities", "100"]
    assert p.parse_args(base + ["--seeds", "8"]).seeds == tuple(range(8))
    assert p.parse_args(base + ["--seeds", "3,5,9"]).seeds == (3, 5, 9)
    for bad in ("0", "3,3", "a,b", "-1,2"):
        with pytest.raises(Exception, match="--seeds"):  # the command's one-line usage error
            p.parse_args(base + ["--seeds", bad])


def test_a_bad_workers_or_dask_option_is_one_line_and_exit_2(tmp_path):
    for args in (["--workers", "99999"], ["--dask", "nowhere"], ["--workers", "2", "--devices", "1"]):
        r = _granjax("sweep", "--frequencies", "40", "--velocities", "100", "--cycles", "1", "--grains", "20",
                     "--out", str(tmp_path / "x.h5"), *args)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, args
    assert not list(tmp_path.iterdir())


@slow
def test_two_workers_give_the_records_of_one_worker(tmp_path):
    """The contract command, --workers 1 (in this process) and 2 (spawned workers): the same
    records to 1e-12; and a seed ensemble of slow chains in both."""
    out = {}
    for n in (1, 2):
        out[n] = tmp_path / f"w{n}.h5"
        r = _granjax("sweep", *CONTRACT, "--workers", str(n), "--out", str(out[n]))
        assert r.returncode == 0, r.stderr[-2000:]
    _same_records(sw.read_store(out[1]).records, sw.read_store(out[2]).records)
    with h5py.File(out[2], "r") as f:  # the contract's datasets
        assert {"frequency", "velocity", "damping"} <= set(f["points"])
    spec = sw.grid_spec([40.0, 80.0], [400.0, 300.0], protocol="slow", discard=1, average=1, n_grains=30,
                        dtype="float64", field_cells=0, seeds=(0, 1))
    stores = [sw.run_sweep(sw.SweepStore.open(tmp_path / f"slow{n}.h5", spec, resume=False), progress=False,
                           workers=n) for n in (1, 2)]
    assert [r["status"] for r in stores[1].records] == ["ok"] * 8
    _same_records(stores[0].records, stores[1].records)
    assert stores[1].records[0]["damping"] != stores[1].records[4]["damping"]  # seed 1 is another start
    # a fast store and that slow store in one pass on 2 workers (run_sweeps, a figure's two
    # protocols): each store's records as when it ran alone
    fast = sw.grid_spec([40.0, 80.0], [400.0, 300.0], discard=1, average=1, n_grains=30, dtype="float64",
                        field_cells=0)
    alone = sw.run_sweep(sw.SweepStore.open(tmp_path / "fast1.h5", fast, resume=False), progress=False)
    both = sw.run_sweeps([sw.SweepStore.open(tmp_path / "fast2.h5", fast, resume=False),
                          sw.SweepStore.open(tmp_path / "slow3.h5", spec, resume=False)], progress=False, workers=2)
    _same_records(alone.records, both[0].records)
    _same_records(stores[0].records, both[1].records)
    assert both[0].schedule["done"] == 4 + 4 and sw.read_store(tmp_path / "slow3.h5").counts()["ok"] == 8


@slow
def test_workers_killed_during_a_sweep_still_give_every_point_once(tmp_path):
    spec = sw.grid_spec([40.0, 80.0], [400.0, 600.0, 800.0], discard=1, average=1, n_grains=30, dtype="float64",
                        field_cells=0)
    ref = sw.run_sweep(sw.SweepStore.open(tmp_path / "ref.h5", spec, resume=False), progress=False)
    killed = []

    def kill_workers(store):  # after the first finished task: every worker, busy or not
        if not killed:
            for p in multiprocessing.active_children():
                os.kill(p.pid, signal.SIGKILL)
                killed.append(p.pid)

    store = sw.run_sweep(sw.SweepStore.open(tmp_path / "cut.h5", spec, resume=False), progress=False,
                         workers=2, on_batch=kill_workers)
    assert killed and store.schedule["lost"] == 0 and store.schedule["done"] == 6
    # (that the busy worker's point runs again, and only it, the test above checks exactly)
    _same_records(ref.records, store.records)
    _same_records(ref.records, sw.read_store(tmp_path / "cut.h5").records)


@slow
def test_resume_after_killing_the_client_of_two_workers(tmp_path):
    tiny = ["--frequencies", "40", "--velocities", "150,300,450,600", "--cycles", "20", "--grains", "30",
            "--dtype", "float64", "--batch-size", "1", "--no-progress"]
    whole = tmp_path / "whole.h5"
    r = _granjax("sweep", *tiny, "--workers", "1", "--out", str(whole))
    assert r.returncode == 0, r.stderr[-2000:]
    cut = tmp_path / "cut.h5"
    proc = subprocess.Popen([sys.executable, "-m", "granjax", "sweep", *tiny, "--workers", "2", "--out", str(cut)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def done():
        try:
            with h5py.File(cut, "r") as f:
                return int(np.sum(f["points/status"][()].astype(str) == "ok"))
        except (OSError, KeyError):
            return 0

    deadline = time.time() + HANG_TIMEOUT
    while done() < 1 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be killed; make it longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 1 <= done() < 4
    r = _granjax("sweep", *tiny, "--workers", "2", "--out", str(cut), "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    _same_records(sw.read_store(whole).records, sw.read_store(cut).records)


@slow
def test_a_dask_local_cluster_gives_the_records_of_one_worker(tmp_path):
    import dask.distributed  # noqa: F401  ([dev] brings it: missing is a failure, not a skip)
    spec = sw.grid_spec([40.0, 80.0], [400.0, 800.0], discard=1, average=1, n_grains=30, dtype="float64",
                        field_cells=0)
    ref = sw.run_sweep(sw.SweepStore.open(tmp_path / "ref.h5", spec, resume=False), progress=False)
    mine = sw.run_sweep(sw.SweepStore.open(tmp_path / "dask.h5", spec, resume=False), progress=False,
                        dask="local:2")
    assert mine.schedule == {"done": 4, "resubmitted": 0, "lost": 0}
    _same_records(ref.records, mine.records)
    slow_spec = sw.grid_spec([40.0, 80.0], [400.0, 300.0], protocol="slow", discard=1, average=1, n_grains=30,
                             dtype="float64", field_cells=0)
    ref = sw.run_sweep(sw.SweepStore.open(tmp_path / "sref.h5", slow_spec, resume=False), progress=False)
    mine = sw.run_sweep(sw.SweepStore.open(tmp_path / "sdask.h5", slow_spec, resume=False), progress=False,
                        dask="local:2")
    _same_records(ref.records, mine.records)
    assert set(mine.chain_states) == {0, 1}


def test_the_progress_bar_weighs_points_by_cost_and_counts_every_store(tmp_path):
    """The bar's ETA follows the cost model (a 40 Hz point runs twice the steps of an 80 Hz one:
    steps per cycle go as 1 / f), not the count of points; the postfix counts the points done and
    failed over every store of the pass."""
    import io

    fast = sw.grid_spec([40.0, 80.0], [400.0], discard=1, average=1, n_grains=20)
    slow = sw.grid_spec([40.0], [400.0, 300.0], protocol="slow", discard=1, average=1, n_grains=20)
    stores = [sw.SweepStore.open(tmp_path / "f.h5", fast, resume=False),
              sw.SweepStore.open(tmp_path / "s.h5", slow, resume=False)]
    bar = sw.SweepProgress(stores)
    for k, tasks in enumerate((sw.fast_tasks(stores[0], 1), sw.chain_tasks(stores[1]))):
        for t in tasks:
            bar.add(k, t)
    out = io.StringIO()
    bar.start(file=out)
    share = dict(bar.share)
    frequencies = [r["frequency"] for r in stores[0].records]
    i40, i80 = frequencies.index(40.0), frequencies.index(80.0)
    ratio = share[(0, i40)] / share[(0, i80)]
    assert abs(ratio - 2.0) < 0.1, ratio  # the steps per cycle of a scene are whole numbers
    # a rung costs what the same point costs in fast cooling (the same scene), and the shares of a
    # task add up to the cost that orders the schedule
    assert share[(1, 0)] == share[(0, i40)]
    assert sum(share.values()) == sum(t.cost for t in sw.fast_tasks(stores[0], 1) + sw.chain_tasks(stores[1]))
    stores[1].records[0].update(status="failed")
    bar.point(1, 0)
    stores[0].records[i80].update(status="ok")
    bar.point(0, i80)
    assert bar.bar.n == share[(1, 0)] + share[(0, i80)]
    assert bar.text() == "2/4 points, 1 failed"
    bar.close()
    assert "points" in out.getvalue()


def test_a_lost_task_records_its_pending_points_failed_and_no_others(tmp_path):
    """A task given up (its worker died twice) marks failed the points it would have stored: a
    fast batch's points, a resumed chain's pending rungs (not the rungs already done)."""
    fast = sw.SweepStore.open(tmp_path / "f.h5", sw.grid_spec([40.0], [400.0, 300.0], discard=1, average=1,
                                                             n_grains=20), resume=False)
    slow = sw.SweepStore.open(tmp_path / "s.h5", sw.grid_spec([40.0], [400.0, 300.0, 200.0], protocol="slow",
                                                             discard=1, average=1, n_grains=20), resume=False)
    slow.records[0].update(status="ok")
    points = []
    for store in (fast, slow):
        (task,), handlers = sw._plan(store, 2, None, None, None)
        points.append(sorted(sw.task_points(task)))
        handlers.on_lost(task, "its worker process died")
    assert points == [[0, 1], [1, 2]]
    assert [r["status"] for r in fast.records] == ["failed", "failed"]
    assert [r["status"] for r in slow.records] == ["ok", "failed", "failed"]
