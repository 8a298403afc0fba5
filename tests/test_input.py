"""Bad input is refused before any compute; a run that blows up stops with a clear error."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

import granjax as gj
from granjax import SceneError, SimulationError


def two_disks(**kw):
    pos = kw.pop("pos", [[10.0, 10.0], [20.0, 10.0]])
    rad = kw.pop("rad", [1.0, 1.0])
    return gj.make_scene(pos, rad, box_side=kw.pop("box_side", 30.0), **kw)


@pytest.mark.parametrize("kw,match", [
    (dict(rad=[1.0, -1.0]), "radii must be positive"),
    (dict(rad=[1.0, 0.0]), "radii must be positive"),
    (dict(mass=[1.0, 0.0]), "masses must be positive"),
    (dict(pos=[[10.0, 10.0], [11.0, 10.0]]), "overlap"),
    (dict(pos=[[10.0, 10.0], [29.5, 10.0]]), "outside the container"),
    (dict(pos=[[10.0, 10.0], [1.5, 10.0]]), "overlaps wall disk"),
    (dict(pos=[[10.0, np.nan], [20.0, 10.0]]), "NaN"),
    (dict(modulus=float("nan")), "finite"),
    (dict(modulus=-1.0), "positive"),
    (dict(gamma_n=-5.0), "non-negative"),
    (dict(mu=-0.1), "non-negative"),
    (dict(gamma_s=float("inf")), "finite"),
    (dict(dt=1e-2), "stability bound"),
    (dict(dtype="float16"), "dtype"),
    (dict(box_side=0.0), "positive"),
])
def test_bad_scene_input_is_refused(kw, match):
    with pytest.raises(SceneError, match=match):
        two_disks(**kw)


def test_fill_that_cannot_be_placed():
    # refused from the expected fill before any placement (or allocation: 10**9 grains is instant)
    for n in (5000, 10**9):
        with pytest.raises(SceneError, match="can be placed at random"):
            gj.paper_scene(n_grains=n)
    # a fill under the bound that random sequential addition still cannot place in its attempts
    from granjax.build import random_disks

    with pytest.raises(SceneError, match="cannot place"):
        random_disks(1500, (0.6, 1.4), 100.0, 1.05, 0, max_attempts=2000)


def test_paper_scene_input_checks():
    with pytest.raises(SceneError):
        gj.paper_scene(frequency=-1.0)
    with pytest.raises(SceneError):
        gj.paper_scene(velocity=float("nan"))
    with pytest.raises(SceneError):
        gj.paper_scene(n_grains=0)


def test_run_needs_steps_or_cycles():
    s = two_disks()
    with pytest.raises(SceneError):
        gj.run(s)
    with pytest.raises(SceneError, match="driven"):
        gj.run(s, cycles=2)


def test_forced_unstable_dt_stops_with_step_time_and_last_good_state():
    """dt far above the bound, forced: the run raises, naming step and time, and hands
    back the last good state (finite, one step before the fault)."""
    pos = [[10.0, 10.0], [12.2, 10.0]]
    vel = [[500.0, 0.0], [-500.0, 0.0]]
    s = gj.make_scene(pos, [1.0, 1.0], vel, box_side=30.0, walls=False, gravity=False, dt=3e-3,
                      allow_unstable_dt=True, dtype="float64")
    with pytest.raises(SimulationError) as info:
        gj.run(s, steps=200, record=gj.Record(every=1))
    e = info.value
    assert f"step {e.step}" in str(e) and "t = " in str(e)
    assert int(e.state.step) == e.step - 1
    assert np.all(np.isfinite(np.asarray(e.state.position)))
    assert e.time == pytest.approx(e.step * 3e-3)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_fault_bits_of_each_failure_from_the_one_pass_sums(dtype):
    """The step's fault checks (one pass of sums over the grains): each kind of failure
    sets its own bit, a healthy state none; a NaN or infinity anywhere is caught, and a
    centre past any of the four sides."""
    from granjax.simulate import FAULT_DEEP_OVERLAP, FAULT_NONFINITE, FAULT_OUTSIDE, faults, grain_sums

    s = gj.make_scene([[10.0, 10.0], [20.0, 10.0], [15.0, 20.0]], [1.0, 1.0, 1.0],
                      [[5.0, -3.0], [0.0, 2.0], [-1.0, 0.0]], box_side=30.0, walls=False, gravity=False,
                      dtype=dtype)
    cfg, params = s.config, s.params
    pos0 = np.asarray(s.position, dtype)
    vel0 = np.asarray(s.velocity, dtype)

    def code(pos=pos0, vel=vel0, overlap=0.1):
        sums = grain_sums(cfg, params, jnp.asarray(pos, dtype), jnp.asarray(vel, dtype))
        return int(faults(cfg, sums, jnp.asarray(overlap, dtype)))

    assert code() == 0
    for index, value in [((1, 0), np.nan), ((2, 1), np.inf), ((0, 1), -np.inf)]:
        bad = pos0.copy()
        bad[index] = value
        assert code(pos=bad) & FAULT_NONFINITE
        bad = vel0.copy()
        bad[index] = value
        assert code(vel=bad) == FAULT_NONFINITE
    for index, value in [((0, 0), -0.01), ((1, 0), 30.01), ((2, 1), -1e-3), ((2, 1), 31.0)]:
        bad = pos0.copy()
        bad[index] = value
        assert code(pos=bad) == FAULT_OUTSIDE
    assert code(overlap=cfg.fault_overlap) == FAULT_DEEP_OVERLAP
    assert code(overlap=0.99 * cfg.fault_overlap) == 0
