"""The one host driver (granjax.engine): a single run is a batch of one, records and snapshots
follow the scene's settings, bad step counts are refused before any compute."""
import numpy as np
import pytest

import granjax as gj
from conftest import TOL


def _scene(**kw):
    base = dict(n_grains=40, box_side=25.0, dtype="float64", seed=3)
    base.update(kw)
    return gj.paper_scene(frequency=40.0, velocity=300.0, **base)


def test_a_single_run_is_the_batch_of_one():
    """run() and run_scenes() of one scene: the same trajectory and records, bit for bit (the
    same chunks, the same single-scene step)."""
    scene = _scene()
    one = gj.run(scene, cycles=1)
    batch = gj.run_scenes([scene], cycles=1)
    member = batch.results[0]
    np.testing.assert_array_equal(np.asarray(one.state.position), np.asarray(member.state.position))
    for name in ("time", "kinetic", "wall_work", "normal_gg"):
        np.testing.assert_array_equal(one.records[name], member.records[name])
    assert one.steps == member.steps == scene.steps_per_cycle


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_a_member_of_a_batch_follows_its_own_run():
    """A batch of two differing drives against each run alone (vmapped kernels: equal to
    round-off over one cycle)."""
    scenes = [_scene(), gj.paper_scene(frequency=40.0, velocity=450.0, n_grains=40, box_side=25.0,
                                       dtype="float64", seed=4)]
    batch = gj.run_scenes(scenes, cycles=1, devices=None)
    for scene, res in zip(scenes, batch.results):
        alone = gj.run(scene, cycles=1)
        np.testing.assert_allclose(res.records["kinetic"], alone.records["kinetic"],
                                   rtol=TOL["float64"]["vmap_cycle"])


@pytest.mark.parametrize("per_cycle", [20, 40])
def test_records_per_cycle_is_honoured(per_cycle):
    scene = _scene(records_per_cycle=per_cycle)
    assert scene.steps_per_cycle % per_cycle == 0
    res = gj.run(scene, cycles=2)
    assert len(res.records["time"]) == 2 * per_cycle
    np.testing.assert_allclose(np.diff(res.records["time"]), float(scene.params.dt) * scene.steps_per_cycle / per_cycle,
                               rtol=TOL["float64"]["record_times"])


def test_snapshots_per_cycle_of_a_record():
    scene = _scene()
    res = gj.run(scene, cycles=2, record=gj.Record(snapshots=True, per_cycle=4))
    assert res.snapshots["position"].shape == (2 * 4 + 1, 40, 2)
    np.testing.assert_array_equal(np.diff(res.snapshots["step"]), scene.steps_per_cycle // 4)
    # a snapshot is taken at a record: the rate must divide the records per cycle
    with pytest.raises(gj.SceneError, match="per_cycle"):
        gj.run(scene, cycles=1, record=gj.Record(snapshots=True, per_cycle=3))


@pytest.mark.parametrize("kw", [dict(steps=2.7), dict(steps=0), dict(steps=True), dict(cycles=0),
                                dict(cycles=float("nan")), dict(steps=10, cycles=1), dict()])
def test_bad_step_counts_are_refused(kw):
    with pytest.raises(gj.SceneError):
        gj.run(_scene(), **kw)


@pytest.mark.parametrize("field, value", [("every", 0), ("every", 1.5), ("every", True), ("chunk_steps", 0),
                                          ("chunk_steps", "100"), ("per_cycle", 0), ("per_cycle", 2.5),
                                          ("per_cycle", None), ("snapshots", 1), ("snapshots", "yes")])
def test_a_bad_record_is_refused_when_made(field, value):
    """Record checks its fields when made: one line that names the field, before any run."""
    with pytest.raises(gj.SceneError) as e:
        gj.Record(**{field: value})
    assert e.value.field == field and field in str(e.value) and "\n" not in str(e.value)


def test_a_record_is_frozen_and_takes_whole_floats():
    """A whole float is taken as its int (as the step counts are); the fields cannot be changed
    after the check; run() refuses anything that is not a Record."""
    record = gj.Record(every=10.0, chunk_steps=200.0, per_cycle=4.0)
    assert (record.every, record.chunk_steps, record.per_cycle) == (10, 200, 4)
    assert type(record.every) is int and record == gj.Record(every=10, chunk_steps=200, per_cycle=4)
    with pytest.raises(AttributeError):
        record.every = 0
    with pytest.raises(gj.SceneError) as e:
        gj.run(_scene(), steps=10, record=dict(every=10))
    assert e.value.field == "record"


def test_record_every_and_chunk_steps_set_the_rows_and_chunks():
    """Record(every, chunk_steps) by steps: a row every ``every`` steps, a snapshot after every
    chunk of ``chunk_steps``."""
    res = gj.run(_scene(), steps=120, record=gj.Record(every=10, chunk_steps=40, snapshots=True))
    np.testing.assert_array_equal(np.diff(res.snapshots["step"]), 40)
    assert len(res.records["time"]) == 12 and res.record_every == 10
    assert res.snapshots["step"][0] == 0 and res.snapshots["step"][-1] == 120


def test_the_drive_follows_params_replace():
    """The drive is stored once: a Scene reads it from its params (nothing stale after replace)."""
    scene = _scene()
    moved = scene.replace(params=scene.params.replace(amplitude=scene.params.amplitude * 2))
    assert moved.amplitude == pytest.approx(2 * scene.amplitude, rel=1e-15)
    assert moved.frequency == scene.frequency == 40.0
    assert gj.run_summary(gj.run(moved, cycles=1))["velocity"] == pytest.approx(2 * 300.0, rel=1e-12)


def test_the_benchmark_retimes_the_steps_of_a_call_that_regrew(monkeypatch):
    """Driver.rollout(rewind_after_regrowth=True): a call whose lists overflowed is redone with
    grown lists and not counted; the state goes back to its start, so the next call times the
    same steps (as the benchmark's figures promise), compiled."""
    from granjax import neighbors as nb
    from granjax.engine import Driver

    driver = Driver([_scene()])
    real, calls = nb.overflowed, {"n": 0}

    def once(config, nbrs):
        calls["n"] += 1
        return real(config, nbrs) | (calls["n"] == 1)

    monkeypatch.setattr(nb, "overflowed", once)
    _, clean = driver.rollout(50, rewind_after_regrowth=True)
    assert not clean and driver.reallocations == 1
    assert int(driver.state.step[0]) == 0  # back at the start, lists grown
    _, clean = driver.rollout(50, rewind_after_regrowth=True)
    assert clean and int(driver.state.step[0]) == 50
