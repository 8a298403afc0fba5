"""Throughput benchmark: particle-steps per second of the paper scene.

Counts mobile grains only (500 in the paper scene; the 200 fixed wall disks are
not counted). Each figure is the median of ``repeats`` timed runs of a jitted
``lax.scan`` over ``steps`` full steps (contact forces, walls, gravity, drive,
energy ledger, fault checks and jax-md neighbour-list updates with rebuilds),
after one untimed warm-up run that also compiles. The timed runs continue the
same trajectory from the paper's fluidized start at f = 20 Hz, A omega = 600 cm/s.
"""
from __future__ import annotations

import time

import jax
import numpy as np

from .scene import paper_scene
from ._pytree import batch_of_one, first_member
from .neighbors import grown, overflowed
from .simulate import _all_particles, init_state, rollout


def benchmark(dtype: str = "float32", *, steps: int = 2000, repeats: int = 3, n_grains: int = 500,
              seed: int = 0, **scene_kwargs) -> dict:
    scene = paper_scene(dtype=dtype, n_grains=n_grains, seed=seed, **scene_kwargs)
    cfg, params = scene.config, scene.params
    fn = jax.jit(rollout, static_argnums=(0, 3))
    state = init_state(scene)
    t0 = time.perf_counter()
    state = fn(cfg, params, state, steps)
    jax.block_until_ready(state.position)
    compile_and_first = time.perf_counter() - t0
    times = []
    while len(times) < repeats:
        t0 = time.perf_counter()
        new = fn(cfg, params, state, steps)
        jax.block_until_ready(new.position)
        elapsed = time.perf_counter() - t0
        if overflowed(cfg, batch_of_one(new.nbrs))[0]:  # grow the list and time this repeat again
            positions = _all_particles(cfg, params, state.position)[None]
            state = state.replace(nbrs=first_member(grown(cfg, batch_of_one(params), positions,
                                                          batch_of_one(new.nbrs), 1)))
            jax.block_until_ready(fn(cfg, params, state, steps).position)  # compile, untimed
            continue
        if int(new.fault_code):
            raise RuntimeError(f"benchmark scene went unstable (fault code {int(new.fault_code)})")
        times.append(elapsed)
        state = new
    med = float(np.median(times))
    return {
        "dtype": dtype,
        "particle_steps_per_second": n_grains * steps / med,
        "seconds_per_step": med / steps,
        "steps": steps,
        "repeats": len(times),
        "first_call_seconds": compile_and_first,
        "n_grains": n_grains,
    }


def benchmark_batch(sizes=(1, 4, 16, 64, 256), dtype: str = "float32", *, steps: int = 500, repeats: int = 3,
                    n_grains: int = 500, velocities=None, devices=None, progress=None) -> dict:
    """Total particle-steps per second of batches of B paper scenes, against B.

    Member b of a batch is the paper scene at f = 20 Hz with seed b (by default
    A omega = 600 cm/s for all; ``velocities`` (cm/s, cycled) mixes drives).
    The batch is sharded over ``devices`` (default: all local devices; on a CPU
    the command line makes one host device per core). The single-scene figure of
    :func:`benchmark` is measured in the same call, for the ratio.
    """
    import jax.numpy as jnp

    from .batch import _mesh, batch_config, batch_rollout_fn, init_batch

    single = benchmark(dtype, steps=steps, repeats=repeats, n_grains=n_grains)
    rows = []
    for size in sizes:
        vel = [600.0] if velocities is None else list(velocities)
        scenes = [paper_scene(frequency=20.0, velocity=vel[b % len(vel)], dtype=dtype, n_grains=n_grains, seed=b)
                  for b in range(size)]
        padded, mesh, sharding = _mesh(size, devices)
        scenes = scenes + [scenes[0]] * (padded - size)
        config = batch_config(scenes)
        params_b, state_b = init_batch(config, scenes)
        active = jnp.arange(padded) < size
        if sharding is not None:
            params_b, state_b = jax.device_put((params_b, state_b), sharding)
        fn = batch_rollout_fn(config, steps, mesh)
        t0 = time.perf_counter()
        state_b = fn(params_b, state_b, active)
        jax.block_until_ready(state_b.position)
        first = time.perf_counter() - t0
        times = []
        while len(times) < repeats:
            t0 = time.perf_counter()
            new = fn(params_b, state_b, active)
            jax.block_until_ready(new.position)
            elapsed = time.perf_counter() - t0
            if overflowed(config, new.nbrs).any():
                positions = jax.vmap(lambda p, x: _all_particles(config, p, x))(params_b, state_b.position)
                state_b = state_b.replace(nbrs=grown(config, params_b, positions, new.nbrs, 1))
                if sharding is not None:
                    state_b = jax.device_put(state_b, sharding)
                jax.block_until_ready(fn(params_b, state_b, active).position)  # compile, untimed
                continue
            if np.any(np.asarray(new.fault_code)[:size]):
                raise RuntimeError("a benchmark member went unstable")
            times.append(elapsed)
            state_b = new
        med = float(np.median(times))
        rows.append({"batch": size, "particle_steps_per_second": size * n_grains * steps / med,
                     "seconds_per_batch_step": med / steps, "first_call_seconds": first,
                     "devices": 1 if mesh is None else len(mesh.devices.ravel())})
        if progress is not None:
            progress(rows[-1])
    return {"dtype": dtype, "single": single["particle_steps_per_second"], "batches": rows,
            "n_grains": n_grains, "steps": steps, "repeats": repeats}
