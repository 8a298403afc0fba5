"""Batching and differentiation of the step: vmap equals separate runs; grad equals finite differences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import granjax as gj
from granjax import simulate as sim
from granjax.build import random_disks

from conftest import TOL


def small_scene(amplitude=0.5, dt=None, n=60, box=25.0):
    pos, rad = random_disks(n, (0.6, 1.4), box, 1.05, 5)
    vel = np.random.default_rng(5).normal(0, 80.0, (n, 2))
    return gj.make_scene(pos, rad, vel, box_side=box, frequency=20.0, amplitude=amplitude,
                         dtype="float64", dt=dt)


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_vmap_over_amplitudes_equals_separate_runs():
    amplitudes = [0.0, 0.5, 2.0, 5.0]
    base = small_scene(amplitude=max(amplitudes))
    dt = float(base.params.dt)
    state0 = sim.init_state(base)
    cfg = base.config
    params = [base.params.replace(amplitude=jnp.asarray(a, jnp.float64)) for a in amplitudes]
    n_steps = 400
    run_one = jax.jit(sim.rollout, static_argnums=(0, 3))
    separate = [run_one(cfg, p, sim.init_state(small_scene(a, dt=dt)), n_steps) for a, p in
                zip(amplitudes, params)]
    batched = jax.jit(jax.vmap(lambda p, s: sim.rollout(cfg, p, s, n_steps)))(
        stack(params), stack([state0] * len(amplitudes)))
    for i, s in enumerate(separate):
        np.testing.assert_allclose(np.asarray(batched.position[i]), np.asarray(s.position),
                                   rtol=0, atol=TOL["float64"]["vmap"] * 25.0)
        np.testing.assert_allclose(float(batched.work.dissipated[i]), float(s.work.dissipated),
                                   rtol=TOL["float64"]["vmap_work"])
    # the amplitudes really differ in outcome
    assert abs(float(batched.work.wall_work[3]) - float(batched.work.wall_work[1])) > 0


@pytest.mark.parametrize("name", [pytest.param("amplitude", marks=pytest.mark.slow), "gamma_n"])
def test_grad_matches_central_differences(name):
    """d/dp of (dissipated work + final kinetic energy) over ~4 contact times."""
    scene = small_scene(amplitude=2.0)
    cfg = scene.config
    state0 = gj.run(scene, steps=200).state  # start with contacts already active
    n_steps = 300  # ~4 contact times at this dt

    def observable(value):
        p = scene.params.replace(**{name: value})
        s = sim.rollout(cfg, p, state0, n_steps)
        e = sim.energies(cfg, p, s)
        return s.work.dissipated + e["kinetic"]

    x0 = getattr(scene.params, name)
    grad = float(jax.jit(jax.grad(observable))(x0))
    h = 1e-5 * float(x0)
    f = jax.jit(observable)
    fd = (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)
    assert np.isfinite(grad)
    assert abs(grad - fd) <= TOL["float64"]["grad_fd"] * abs(fd), (grad, fd)
    assert abs(fd) > 0


def test_grad_finite_when_contacts_open_and_close():
    """Gradient through a head-on collision that starts and ends inside the horizon."""
    pos = np.array([[10.0, 10.0], [12.05, 10.0]])
    scene = gj.make_scene(pos, [1.0, 1.0], [[50.0, 0.0], [-50.0, 0.0]], box_side=30.0, walls=False,
                          gravity=False, dtype="float64")
    cfg = scene.config
    state0 = sim.init_state(scene)

    def final_speed(gamma_n, modulus):
        p = scene.params.replace(gamma_n=gamma_n, modulus=modulus)
        s = sim.rollout(cfg, p, state0, 1500)
        return s.velocity[0, 0]

    g = jax.grad(final_speed, argnums=(0, 1))(scene.params.gamma_n, scene.params.modulus)
    assert all(np.isfinite(float(x)) for x in g)
    assert float(g[0]) > 0  # more damping: disk 0 bounces back slower (its velocity is negative)
