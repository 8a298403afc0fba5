"""The paper's two protocols: fast and slow cooling.

Fast cooling: every point starts from the same random fluidized state
(:func:`granjax.paper_scene`'s seeded recipe); discard ``discard`` cycles, average
over the next ``average`` (the paper: 30 and 30).

Slow cooling: one start per frequency; the end state of one amplitude starts the
next, the amplitude divided by 1.2 each time. At the switch (a cycle boundary,
where x = 0 and the container moves at +A omega) the grains keep their positions
and their *lab-frame* velocities: only the container's motion changes.
"""
from __future__ import annotations

import math
from typing import Iterable, Optional

import numpy as np

from .observables import damping, gamma, scaled_units, velocity_field
from .scene import Scene, SceneError, paper_scene
from .simulate import run

DEFAULT_FIELD_CELLS = 20  # velocity-field grid: 5 cm cells in the paper's box (0: no field)


def point_summary(result, *, discard: float, average: float, field_cells: int) -> dict:
    """The observables of one (A, omega) point, as the CLI and the sweeps report them."""
    scene = result.scene
    f, A = scene.frequency, scene.amplitude
    omega = 2 * math.pi * f
    L = float(scene.params.box_side)
    out = {
        "frequency": f,
        "amplitude": A,
        "velocity": A * omega,
        "gamma": gamma(A, omega, float(scene.params.gravity)),
        "scaled": scaled_units(A, omega, L, float(scene.params.gravity)),
        "dt": float(scene.params.dt),
        "steps": result.steps,
        "discard_cycles": discard,
        "average_cycles": average,
    }
    d = damping(result, discard_cycles=discard, cycles=average)
    out.update({k: d[k] for k in ("damping", "wall_power", "dissipation_power", "power_mismatch",
                                  "mean_sum_mv2")})
    out["damping_lab_frame"] = damping(result, discard_cycles=discard, cycles=average, frame="lab")["damping"]
    if field_cells:
        field = velocity_field(result, discard_cycles=discard, cycles=average, cells=field_cells)
        out["max_collective_velocity"] = field["max_collective_velocity"]
    s = result.summary()
    out["balance_error"] = s["balance_error"]
    out["max_overlap"] = s["max_overlap"]
    out["wall_seconds"] = result.wall_seconds
    return out


def fast_cooling(frequency: float, velocity: Optional[float] = None, amplitude: Optional[float] = None, *,
                 discard: float = 30, average: float = 30, seed: int = 0,
                 field_cells: int = DEFAULT_FIELD_CELLS, progress: bool = False, **scene_kwargs):
    """One point from the standard fluidized start. Returns (summary dict, RunResult)."""
    if not (discard >= 0 and average > 0):
        raise SceneError(f"need discard >= 0 and average > 0 cycles, got {discard}, {average}")
    scene = paper_scene(frequency=frequency, velocity=velocity, amplitude=amplitude, seed=seed, **scene_kwargs)
    result = run(scene, cycles=discard + average, snapshot_every_chunk=bool(field_cells), progress=progress)
    return point_summary(result, discard=discard, average=average, field_cells=field_cells), result


def continue_scene(scene: Scene, state, amplitude: float, **scene_kwargs) -> Scene:
    """The next slow-cooling scene: same disks and time step rule, new amplitude, started
    from ``state`` (which must sit on a cycle boundary) with lab velocities kept."""
    old_u = scene.amplitude * 2 * math.pi * scene.frequency
    kwargs = dict(n_grains=scene.n_grains, dtype=scene.config.dtype, box_side=float(scene.params.box_side),
                  seed=scene.seed if scene.seed is not None else 0)
    kwargs.update(scene_kwargs)
    fresh = paper_scene(frequency=scene.frequency, velocity=None, amplitude=amplitude, **kwargs)
    new_u = amplitude * 2 * math.pi * scene.frequency
    velocity = np.asarray(state.velocity, np.float64).copy()
    velocity[:, 0] += old_u - new_u  # v_lab = v + u e_x is kept across the switch
    # same disks as the running scene (the fresh scene drew the same radii from the seed)
    return fresh.replace(
        params=fresh.params.replace(radius=scene.params.radius, mass=scene.params.mass),
        position=np.asarray(state.position, np.float64),
        velocity=velocity,
        spin=np.asarray(state.spin, np.float64),
    )


def slow_cooling_amplitudes(start_velocity: float, stop_velocity: float, frequency: float,
                            factor: float = 1.2) -> list:
    """Amplitudes from A omega = start down to >= stop, divided by ``factor`` each time."""
    if not (start_velocity > 0 and stop_velocity > 0 and start_velocity >= stop_velocity and factor > 1):
        raise SceneError("slow cooling needs start >= stop > 0 and factor > 1")
    omega = 2 * math.pi * frequency
    out, v = [], start_velocity
    while v >= stop_velocity * (1 - 1e-9):
        out.append(v / omega)
        v /= factor
    return out


def slow_cooling(frequency: float, amplitudes: Iterable[float], *, discard: float = 30, average: float = 30,
                 seed: int = 0, field_cells: int = DEFAULT_FIELD_CELLS, progress: bool = False,
                 on_point=None, **scene_kwargs) -> list:
    """Run the amplitudes in order (largest first), each from the end of the last.

    Returns the list of point summaries; ``on_point(summary, result)`` is called
    after each point (for storing as the sweep goes).
    """
    amplitudes = list(amplitudes)
    if not amplitudes:
        raise SceneError("slow cooling needs at least one amplitude")
    points = []
    scene = paper_scene(frequency=frequency, amplitude=amplitudes[0], seed=seed, **scene_kwargs)
    state = None
    for k, amplitude in enumerate(amplitudes):
        if k:
            scene = continue_scene(scene, state, amplitude, **scene_kwargs)
        result = run(scene, cycles=discard + average, snapshot_every_chunk=bool(field_cells),
                     progress=progress)
        summary = point_summary(result, discard=discard, average=average, field_cells=field_cells)
        summary["protocol"] = "slow"
        points.append(summary)
        if on_point is not None:
            on_point(summary, result)
        state = result.state
    return points
