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
        if overflowed(cfg, new.nbrs):  # grow the list and time this repeat again
            state = state.replace(nbrs=grown(
                cfg, params, new.nbrs, _all_particles(cfg, params, state.position), 1))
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
