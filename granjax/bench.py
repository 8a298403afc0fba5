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
from typing import Optional

import jax
import numpy as np

from .batch import member
from .engine import Driver
from .build import paper_scene
from .scene import Scene


def _timed(driver: Driver, steps: int, repeats: int):
    """(first call's seconds, the median of ``repeats`` clean timed calls): a call in which a
    list was regrown (and so compiled again) is not counted, and the same steps are timed again
    from its start with the grown list."""
    t0 = time.perf_counter()
    driver.rollout(steps)
    first = time.perf_counter() - t0
    times = []
    while len(times) < repeats:
        seconds, clean = driver.rollout(steps, rewind_after_regrowth=True)
        if driver.failures[0] is not None or not driver.active.any():
            raise RuntimeError("a benchmark scene went unstable: " + driver.failures[0].message)
        if clean:
            times.append(seconds)
    return first, float(np.median(times)), len(times)


class ChunkTimer:
    """One scene on one device, advanced and timed in chunks of ``steps`` full steps (the
    measurement of :func:`benchmark`, for comparing scenes chunk by chunk).

    Made compiled and warmed up: one untimed chunk is run first. A chunk whose neighbour lists
    were regrown compiles again: it is redone, untimed, from where it ended (the trajectory
    goes on). A scene that faults (a grain leaves the box) stops; :meth:`restart` starts it
    again from the warmed-up state. ``faults`` counts the restarts.
    """

    def __init__(self, scene: Scene, steps: int):
        self.scene, self.steps, self.faults = scene, int(steps), 0
        self._driver = Driver([scene], devices=jax.local_devices()[:1])
        self.time_chunk()
        self._warm = member(self._driver.state, 0)

    def time_chunk(self) -> Optional[float]:
        """The seconds of one clean chunk, or None when the scene faulted."""
        while True:
            seconds, clean = self._driver.rollout(self.steps)
            if not self._driver.active.any():
                return None
            if clean:
                return seconds

    def restart(self):
        """The scene again from its warmed-up state (after a fault)."""
        self.faults += 1
        self._driver = Driver([self.scene], states=[self._warm], devices=jax.local_devices()[:1])


def benchmark(dtype: str = "float32", *, steps: int = 2000, repeats: int = 3, n_grains: int = 500,
              seed: int = 0, **scene_kwargs) -> dict:
    """Particle-steps per second of one paper scene, the median of ``repeats`` timed chunks.

    Args:
      dtype: "float32" or "float64".
      steps, repeats: the steps of a timed chunk and the timed chunks (after the compiling call).
      n_grains, seed: the paper scene's grains and seed.
      scene_kwargs: further :func:`granjax.paper_scene` options.

    Returns:
      {"dtype", "particle_steps_per_second", "seconds_per_step", "steps", "repeats",
      "first_call_seconds", "n_grains"}, times in s.
    """
    scene = paper_scene(dtype=dtype, n_grains=n_grains, seed=seed, **scene_kwargs)
    driver = Driver([scene], devices=jax.local_devices()[:1])
    first, med, n = _timed(driver, steps, repeats)
    return {
        "dtype": dtype,
        "particle_steps_per_second": n_grains * steps / med,
        "seconds_per_step": med / steps,
        "steps": steps,
        "repeats": n,
        "first_call_seconds": first,
        "n_grains": n_grains,
    }


def benchmark_batch(sizes=(1, 4, 16, 64, 256), dtype: str = "float32", *, steps: int = 500, repeats: int = 3,
                    n_grains: int = 500, velocities=None, devices=None, progress=None) -> dict:
    """Total particle-steps per second of batches of B paper scenes, against B.

    Member b of a batch is the paper scene at f = 20 Hz with seed b. The single-scene figure of
    :func:`benchmark` is measured in the same call, for the ratio.

    Args:
      sizes, dtype: the batch sizes B; "float32" or "float64".
      steps, repeats, n_grains: :func:`benchmark`'s.
      velocities: A omega (cm/s, cycled over the members) mixes drives (None: 600 cm/s for all).
      devices: the devices the batch is sharded over (default: all local devices; on a CPU the
        command line makes one host device per core).
      progress: ``progress(row)`` after every batch size.

    Returns:
      {"dtype", "single" (particle-steps/s), "batches": a row per size, "n_grains", "steps", "repeats"}.
    """
    single = benchmark(dtype, steps=steps, repeats=repeats, n_grains=n_grains)
    rows = []
    for size in sizes:
        vel = [600.0] if velocities is None else list(velocities)
        scenes = [paper_scene(frequency=20.0, velocity=vel[b % len(vel)], dtype=dtype, n_grains=n_grains, seed=b)
                  for b in range(size)]
        driver = Driver(scenes, devices=devices)
        first, med, _ = _timed(driver, steps, repeats)
        rows.append({"batch": size, "particle_steps_per_second": size * n_grains * steps / med,
                     "seconds_per_batch_step": med / steps, "first_call_seconds": first,
                     "devices": 1 if driver.mesh is None else len(driver.mesh.devices.ravel())})
        if progress is not None:
            progress(rows[-1])
    return {"dtype": dtype, "single": single["particle_steps_per_second"], "batches": rows,
            "n_grains": n_grains, "steps": steps, "repeats": repeats}
