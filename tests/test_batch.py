"""The batch engine: members equal their single runs, no contact lost, failures isolated,
overflow regrown, gradients through a batch, sharding equal to one device."""
import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import granjax as gj
from conftest import HANG_TIMEOUT
from granjax import batch as gb
from granjax import neighbors as nb

SMALL = dict(n_grains=40, box_side=20.0, dtype="float64")


def _scenes(neighbors="list"):
    # three members that differ in drive, seed and a material constant
    return [
        gj.paper_scene(frequency=40.0, velocity=150.0, seed=0, neighbors=neighbors, **SMALL),
        gj.paper_scene(frequency=40.0, velocity=400.0, seed=1, neighbors=neighbors, **SMALL),
        gj.paper_scene(frequency=50.0, velocity=300.0, seed=2, gamma_n=300.0, neighbors=neighbors, **SMALL),
    ]


@pytest.fixture(scope="module")
def batch_and_singles():
    scenes = _scenes()
    br = gj.run_scenes(scenes, cycles=1, record=gj.Record(snapshots=True))
    singles = [gj.run(s, cycles=1, record=gj.Record(snapshots=True)) for s in scenes]
    return scenes, br, singles


def test_members_equal_their_single_runs(batch_and_singles):
    scenes, br, singles = batch_and_singles
    assert all(f is None for f in br.failures)
    for s, rb, r in zip(scenes, br.results, singles):
        assert rb.steps == r.steps == s.steps_per_cycle
        # round-off only (rebuild timing differs, so pair order and sums do)
        np.testing.assert_allclose(np.asarray(rb.state.position), np.asarray(r.state.position), atol=1e-6)
        for k in ("wall_work", "normal_gg", "mv2_time", "total_lab"):
            np.testing.assert_allclose(rb.records[k], r.records[k], rtol=1e-6, atol=1e-6 * abs(r.records[k]).max())
        pb = gj.protocols.point_summary(rb, discard=0, average=1, field_cells=4)
        ps = gj.protocols.point_summary(r, discard=0, average=1, field_cells=4)
        assert pb.damping == pytest.approx(ps.damping, rel=1e-6)


def test_a_batch_of_one_runs_the_single_scene_step(batch_and_singles):
    """A batch of one (each device's block in a CPU sweep) takes the single-scene step, not
    the vmapped one: its run equals the single run up to round-off of the lists' allocation,
    and the batch step of one member equals `step` (to round-off: XLA fuses the two programs
    differently; measured a 1-ulp difference in one coordinate)."""
    scenes, _, singles = batch_and_singles
    one = gj.run_scenes(scenes[1:2], cycles=1)
    assert one.failures == [None]
    np.testing.assert_allclose(np.asarray(one.results[0].state.position), np.asarray(singles[1].state.position),
                               atol=1e-6)
    config = gb.batch_config(scenes[1:2])
    params_b, state_b = gb.init_batch(config, scenes[1:2])
    p, s = gb.member(params_b, 0), gb.member(state_b, 0)
    stepped = gb.batch_step(config, params_b, state_b, jnp.asarray([True]))
    ref = gj.step(config, p, s)
    np.testing.assert_allclose(np.asarray(stepped.position[0]), np.asarray(ref.position), rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(np.asarray(stepped.velocity[0]), np.asarray(ref.velocity), rtol=1e-12, atol=1e-11)
    frozen = gb.batch_step(config, params_b, state_b, jnp.asarray([False]))
    np.testing.assert_array_equal(np.asarray(frozen.position), np.asarray(state_b.position))


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_list_batch_equals_all_pairs_batch(batch_and_singles):
    scenes, br, _ = batch_and_singles
    ref = gj.run_scenes(_scenes("all_pairs"), cycles=1)
    for rb, ra in zip(br.results, ref.results):
        np.testing.assert_allclose(np.asarray(rb.state.position), np.asarray(ra.state.position), atol=1e-6)
        np.testing.assert_allclose(rb.records["normal_gg"], ra.records["normal_gg"], rtol=1e-6,
                                   atol=1e-6 * abs(ra.records["normal_gg"]).max())


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_overflow_grows_the_lists_and_redoes_the_chunk(monkeypatch, batch_and_singles):
    scenes, br, _ = batch_and_singles
    real = nb.allocate
    calls = []

    def tiny_first(config, params_b, positions_b, **kw):
        calls.append(kw)
        if len(calls) == 1:
            kw["pair_capacity"] = 8  # far too small: the first chunk must overflow
        return real(config, params_b, positions_b, **kw)

    monkeypatch.setattr(nb, "allocate", tiny_first)
    grown = gj.run_scenes(scenes, cycles=1)
    assert grown.reallocations >= 1
    for rg, rb in zip(grown.results, br.results):
        np.testing.assert_allclose(np.asarray(rg.state.position), np.asarray(rb.state.position), atol=1e-6)


def test_a_failing_member_is_reported_and_the_others_finish(batch_and_singles):
    scenes, br, _ = batch_and_singles
    period = 1.0 / 40.0
    # forced far past the stability bound: blows up within a few steps
    bad = gj.paper_scene(frequency=40.0, velocity=400.0, seed=1, dt=period / 40, allow_unstable_dt=True,
                         init_speed=1000.0, **SMALL)
    assert bad.steps_per_cycle == 40
    mixed = gj.run_scenes([scenes[0], bad, scenes[2]], cycles=1)
    assert mixed.results[1] is None and mixed.failures[1] is not None
    assert mixed.failures[1].message and 0 < mixed.failures[1].step <= 40
    for k in (0, 2):
        assert mixed.failures[k] is None
        np.testing.assert_allclose(np.asarray(mixed.results[k].state.position),
                                   np.asarray(br.results[k].state.position), atol=1e-6)


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_gradients_through_a_batch_equal_single_scene_gradients():
    scenes = _scenes()[:2]
    config = gb.batch_config(scenes)
    params_b, state_b = gb.init_batch(config, scenes)
    steps = 40

    def batch_energy(amplitudes):
        p = params_b.replace(amplitude=amplitudes)
        s = gb.batch_rollout(config, p, state_b, steps)
        return jnp.sum(jax.vmap(gj.energies, (None, 0, 0))(config, p, s)["kinetic"])

    g_batch = jax.jit(jax.grad(batch_energy))(params_b.amplitude)
    assert np.all(np.isfinite(np.asarray(g_batch)))
    for b, scene in enumerate(scenes):
        sc = dataclasses.replace(scene, config=config)
        st = gj.init_state(sc)

        def energy(a):
            p = sc.params.replace(amplitude=a)
            return gj.energies(config, p, gj.rollout(config, p, st, steps))["kinetic"]

        g = jax.grad(energy)(sc.params.amplitude)
        assert float(g_batch[b]) == pytest.approx(float(g), rel=1e-6)
        assert abs(float(g)) > 0


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_sharded_batch_equals_one_device(tmp_path):
    """Four host devices (a batch of 3 padded to 4) against one device, in a subprocess."""
    script = textwrap.dedent("""
        import json, numpy as np, jax, granjax as gj
        from granjax import batch as gb
        kw = dict(n_grains=30, box_side=20.0, dtype="float64")
        scenes = [gj.paper_scene(frequency=40.0, velocity=v, seed=k, **kw) for k, v in enumerate((150., 300., 450.))]
        assert len(jax.local_devices()) == 4
        many = gj.run_scenes(scenes, cycles=1)
        one = gj.run_scenes(scenes, cycles=1, devices=jax.local_devices()[:1])
        out = [float(np.max(np.abs(np.asarray(a.state.position) - np.asarray(b.state.position))))
               for a, b in zip(many.results, one.results)]
        work = [abs(a.records["wall_work"][-1] / b.records["wall_work"][-1] - 1) for a, b in zip(many.results, one.results)]
        print(json.dumps({"dpos": out, "dwork": work, "steps": [r.steps for r in many.results]}))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_ENABLE_X64="1")
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert max(r["dpos"]) < 1e-6 and max(r["dwork"]) < 1e-6
    assert min(r["steps"]) > 0


def test_batch_refuses_scenes_that_cannot_share_a_step():
    a = gj.paper_scene(frequency=40.0, velocity=150.0, **SMALL)
    b = gj.paper_scene(frequency=40.0, velocity=150.0, friction=False, **SMALL)
    with pytest.raises(gj.SceneError, match="friction"):
        gb.batch_config([a, b])


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_a_batch_grows_its_spare_room_with_the_retries_of_one_chunk_only(monkeypatch):
    """As run(): overflows in chunks 2, 4 and twice in chunk 6 grow with attempts 1, 1, 1, 2."""
    scenes = _scenes()[:2]
    calls, attempts = {"n": 0}, []
    real_over, real_grown = nb.overflowed, nb.grown

    def over(config, nbrs):
        calls["n"] += 1
        return real_over(config, nbrs) | (calls["n"] in (2, 5, 8, 9))

    def grown(config, params_b, positions_b, over_nbrs, attempt, known=()):
        attempts.append(attempt)
        return real_grown(config, params_b, positions_b, over_nbrs, attempt, known=known)

    monkeypatch.setattr(nb, "overflowed", over)
    monkeypatch.setattr(nb, "grown", grown)
    br = gj.run_scenes(scenes, cycles=7)
    assert attempts == [1, 1, 1, 2] and br.reallocations == 4
    assert all(f is None for f in br.failures)


def test_a_point_summary_is_named_and_flat_as_the_files_hold_it(batch_and_singles):
    """point_summary: a PointSummary read by name; as_dict() is the flat record of the run file's
    and the JSON's point (keys in this order, the damper measures among them), without the
    velocity field where none was asked for."""
    import dataclasses

    from granjax.constants import DAMPER_FIELDS

    result = batch_and_singles[2][0]
    ps = gj.protocols.point_summary(result, discard=0, average=1, field_cells=4)
    flat = ps.as_dict()
    assert list(flat) == ["frequency", "amplitude", "velocity", "gamma", "scaled", "dt", "steps", "discard_cycles",
                          "average_cycles", "damping", "wall_power", "dissipation_power", "power_mismatch",
                          "mean_sum_mv2", "damping_lab_frame", "max_collective_velocity", *DAMPER_FIELDS,
                          "balance_error", "max_overlap", "wall_seconds"]
    assert flat["damping"] == ps.damping == gj.damping(result, discard_cycles=0, cycles=1)["damping"]
    assert flat["steps"] == result.steps and flat["velocity"] == pytest.approx(150.0, rel=1e-12)
    bare = gj.protocols.point_summary(result, discard=0, average=1, field_cells=0)
    assert bare.max_collective_velocity is None and "max_collective_velocity" not in bare.as_dict()
    tagged = dataclasses.replace(ps, protocol="slow", status="ok").as_dict()
    assert list(tagged)[-2:] == ["protocol", "status"] and tagged["protocol"] == "slow"
