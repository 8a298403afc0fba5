"""The paper's two protocols: fast and slow cooling.

Fast cooling: every point starts from the same random fluidized state
(:func:`granjax.paper_scene`'s seeded recipe); discard ``discard`` cycles, average
over the next ``average`` (the paper: 30 and 30).

Slow cooling: one start per frequency; the end state of one amplitude starts the
next, the amplitude divided by at most 1.2 each time
(:func:`slow_cooling_amplitudes`). At the switch (a cycle boundary,
where x = 0 and the container moves at +A omega) the grains keep their positions
and their *lab-frame* velocities: only the container's motion changes. One
implementation, :func:`run_chains`, advances any number of such chains rung by
rung, in batches; :func:`slow_cooling` is one chain, and the sweep's slow protocol
(:mod:`granjax.sweep`) runs all its frequencies' chains through it.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Iterable, NamedTuple, Optional, Sequence

import numpy as np

from .constants import DAMPER_FIELDS
from .damper import ContainerResponse, container_response
from .observables import damping, gamma, scaled_units, velocity_field
from .scene import Scene, SceneError
from .build import paper_scene
from .engine import Record, run, run_scenes
from .observables import run_summary

DEFAULT_FIELD_CELLS = 20  # velocity-field grid: 5 cm cells in the paper's box (0: no field)
# A point's damper measures (granjax.constants.DAMPER_FIELDS) by the ContainerResponse field
# each is; the others keep their names.
DAMPER_SOURCES = {"damper_power": "power", "damper_power_mismatch": "power_mismatch"}


def damper_measures(result, *, discard: float = 0.0, average=None) -> Optional[ContainerResponse]:
    """What the container feels (:func:`granjax.container_response`) over the whole cycles
    after ``discard`` (``average`` of them; None: the rest), or None where a run has none to
    give: no whole cycle in the window (or records off the cycle boundaries), or no drive.

    Args:
      result: the member's :class:`granjax.RunResult`.
      discard, average: drive cycles dropped, then averaged over (None: the rest).

    Returns:
      the :class:`granjax.ContainerResponse`, or None.
    """
    if not result.scene.steps_per_cycle or not float(result.scene.amplitude) > 0:
        return None
    try:
        return container_response(result, discard_cycles=discard, cycles=average)
    except ValueError:  # observables.cycle_window: fewer than one whole cycle
        return None


def damper_columns(response: Optional[ContainerResponse]) -> dict:
    """The sweep record's damper columns of a response (NaN without one)."""
    if response is None:
        return {k: math.nan for k in DAMPER_FIELDS}
    return {k: float(getattr(response, DAMPER_SOURCES.get(k, k))) for k in DAMPER_FIELDS}


@dataclasses.dataclass(frozen=True)
class PointSummary:
    """The observables of one (A, omega) point, as the CLI and the sweeps report them.

    The drive (``frequency`` Hz, ``amplitude`` cm, ``velocity`` = A omega cm/s, ``gamma``,
    ``scaled``: :func:`granjax.scaled_units`), the run (``dt``, ``steps``, the
    ``discard_cycles`` and ``average_cycles`` of the window), the damping b and its two power
    estimates (:func:`granjax.damping`, container and lab frame), the largest cycle-averaged
    velocity ``max_collective_velocity`` (None: no velocity field was asked for), the damper
    measures (``damper_columns``: :data:`granjax.constants.DAMPER_FIELDS` -> value, NaN without
    a drive), the ledger's ``balance_error``, the deepest overlap and the run's wall time; and,
    once a protocol has set them, its ``protocol`` and ``status``.
    """

    frequency: float
    amplitude: float
    velocity: float
    gamma: float
    scaled: dict
    dt: float
    steps: int
    discard_cycles: float
    average_cycles: float
    damping: float
    wall_power: float
    dissipation_power: float
    power_mismatch: float
    mean_sum_mv2: float
    damping_lab_frame: float
    max_collective_velocity: Optional[float]
    damper_columns: dict
    balance_error: float
    max_overlap: float
    wall_seconds: float
    protocol: Optional[str] = None
    status: Optional[str] = None

    def as_dict(self) -> dict:
        """The summary as the files and the command line's JSON hold it: flat (the damper
        measures among the others), without the fields that are None."""
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "damper_columns":
                out.update(value)
            elif value is not None:
                out[field.name] = value
        return out


@dataclasses.dataclass(frozen=True)
class PointFailure:
    """A slow-cooling rung that went unstable: its drive, the step and time of the fault and
    the reason."""

    protocol: str
    frequency: float
    amplitude: float
    velocity: float
    error_step: int
    error_time: float
    message: str
    status: str = "failed"

    def as_dict(self) -> dict:
        """The failure as the command line's JSON holds it."""
        return {"status": self.status, **{k: v for k, v in dataclasses.asdict(self).items() if k != "status"}}


def point_summary(result, *, discard: float, average: float, field_cells: int) -> PointSummary:
    """The observables of one (A, omega) point, as the CLI and the sweeps report them.

    Args:
        result: the point's :class:`granjax.RunResult` (with snapshots where ``field_cells``).
        discard: drive cycles left out at the start of the window.
        average: drive cycles averaged over.
        field_cells: the velocity field's grid (0: no field, ``max_collective_velocity`` None).

    Returns:
        The :class:`PointSummary`.
    """
    scene = result.scene
    f, A = scene.frequency, scene.amplitude
    omega = 2 * math.pi * f
    d = damping(result, discard_cycles=discard, cycles=average)
    top = None
    if field_cells:
        top = velocity_field(result, discard_cycles=discard, cycles=average, cells=field_cells)["max_collective_velocity"]
    s = run_summary(result)
    return PointSummary(
        frequency=f, amplitude=A, velocity=A * omega, gamma=gamma(A, omega, float(scene.params.g)),
        scaled=scaled_units(A, omega, float(scene.params.box_side), float(scene.params.g)),
        dt=float(scene.params.dt), steps=result.steps, discard_cycles=discard, average_cycles=average,
        **{k: d[k] for k in ("damping", "wall_power", "dissipation_power", "power_mismatch", "mean_sum_mv2")},
        damping_lab_frame=damping(result, discard_cycles=discard, cycles=average, frame="lab")["damping"],
        max_collective_velocity=top,
        damper_columns=damper_columns(damper_measures(result, discard=discard, average=average)),
        balance_error=s["balance_error"], max_overlap=s["max_overlap"], wall_seconds=result.wall_seconds)


def fast_cooling(frequency: float, velocity: Optional[float] = None, amplitude: Optional[float] = None, *,
                 discard: float = 30, average: float = 30, seed: int = 0,
                 field_cells: int = DEFAULT_FIELD_CELLS, progress: bool = False, **scene_kwargs):
    """One point from the standard fluidized start.

    Args:
        frequency: the drive's frequency (Hz); ``velocity`` (A omega, cm/s) or ``amplitude``
            (cm) its strength.
        discard: drive cycles left out before the average.
        average: drive cycles averaged over.
        seed: the fluidized start's seed.
        field_cells: the velocity field's grid (0: none, and no snapshots kept).
        progress: show a progress bar.
        scene_kwargs: passed on to :func:`granjax.paper_scene`.

    Returns:
        (:class:`PointSummary`, :class:`granjax.RunResult`).
    """
    if not (discard >= 0 and average > 0):
        raise SceneError(f"need discard >= 0 and average > 0 cycles, got {discard}, {average}")
    scene = paper_scene(frequency=frequency, velocity=velocity, amplitude=amplitude, seed=seed, **scene_kwargs)
    result = run(scene, cycles=discard + average, record=Record(snapshots=bool(field_cells)), progress=progress)
    return point_summary(result, discard=discard, average=average, field_cells=field_cells), result


def continue_scene(scene: Scene, state, amplitude: float, **scene_kwargs) -> Scene:
    """The next slow-cooling scene: same disks and time step rule, new amplitude, started
    from ``state`` (which must sit on a cycle boundary) with lab velocities kept.

    Args:
      scene, state: the running rung's scene and its end state.
      amplitude: the new rung's A, cm.
      scene_kwargs: further :func:`granjax.paper_scene` options.

    Returns:
      the next rung's :class:`granjax.Scene`.
    """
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
                            factor: float = 1.2, *, end_on_stop: bool = True) -> list:
    """Amplitudes A of a slow-cooling ladder from A omega = ``start_velocity`` down to
    ``stop_velocity`` (cm/s) at ``frequency`` (Hz), largest first.

    Args:
      start_velocity, stop_velocity: the ladder's first and last A omega, cm/s.
      frequency: f, Hz.
      factor: the most A omega is divided by from one rung to the next (> 1).
      end_on_stop: True (default): the last rung is ``stop_velocity`` itself, the rungs evenly
        spaced in log, ceil(log(start / stop) / log(factor)) steps, so each divides A omega by at
        most ``factor``. False: A omega divided by exactly ``factor`` each time, down to the last
        rung at or above ``stop_velocity`` (the paper's grid, 2000 cm/s / 1.2^k).

    Returns:
      the amplitudes A, cm, largest first (start < stop or factor <= 1: SceneError).
    """
    if not (start_velocity > 0 and stop_velocity > 0 and start_velocity >= stop_velocity and factor > 1):
        raise SceneError("slow cooling needs start >= stop > 0 and factor > 1")
    omega = 2 * math.pi * frequency
    if end_on_stop:
        span = math.log(start_velocity / stop_velocity)
        steps = math.ceil(span / math.log(factor) - 1e-9)
        velocities = [start_velocity * math.exp(-span * k / steps) for k in range(steps)] + [stop_velocity]
        return [v / omega for v in velocities]
    out, v = [], start_velocity
    while v >= stop_velocity * (1 - 1e-9):
        out.append(v / omega)
        v /= factor
    return out


@dataclasses.dataclass
class Chain:
    """One slow-cooling chain: its frequency, the velocity amplitudes A omega of its rungs
    (largest first), the next rung to run, and the end state of the rung before it
    (positions, velocities, spins as host arrays; None: the next rung starts afresh)."""

    frequency: float
    velocities: Sequence[float]
    rung: int = 0
    state: Optional[object] = None


@dataclasses.dataclass
class HostState:
    """A chain's end state on the host (container frame, float64)."""

    position: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray

    @staticmethod
    def of(state):
        return HostState(*(np.asarray(x, np.float64) for x in (state.position, state.velocity, state.spin)))


class RungResult(NamedTuple):
    """One member of a slow-cooling batch, as :func:`run_chains` hands it to ``on_batch``: the
    chain's index, the rung, its scene, its :class:`granjax.RunResult` (None: it failed), its
    :class:`granjax.MemberFailure` (None: it ran to its end), and whether it started afresh."""

    chain: int
    rung: int
    scene: Scene
    result: Any
    failure: Any
    fresh: bool


def chain_scene(chain: Chain, make_scene: Callable, **scene_kwargs):
    """The scene of a chain's next rung and whether it starts afresh: from the previous rung's
    end state, or (the first rung, or the previous rung failed) the standard fluidized start.

    Args:
      chain: the :class:`Chain`.
      make_scene: ``make_scene(frequency, velocity)`` builds a fresh point (Hz, cm/s).
      scene_kwargs: the options :func:`continue_scene` passes on.

    Returns:
      (scene, fresh): the :class:`granjax.Scene` and whether it starts afresh.
    """
    velocity = chain.velocities[chain.rung]
    if chain.rung == 0 or chain.state is None:
        return make_scene(chain.frequency, velocity), True
    base = make_scene(chain.frequency, chain.velocities[chain.rung - 1])
    return continue_scene(base, chain.state, velocity / (2 * math.pi * chain.frequency), **scene_kwargs), False


def run_chains(chains: Sequence[Chain], make_scene: Callable, *, cycles: int, batch_size: int = 1,
               on_batch: Optional[Callable] = None, known=lambda scenes: (), scene_kwargs=None, **run_kw):
    """Advance every chain to its last rung, rung by rung, ``batch_size`` chains a batch.

    Chains of near frequencies share a batch (members run in lockstep by cycles). The batches
    depend only on which rungs are left, so a resumed run forms the ones an uninterrupted run
    would have. A failed rung leaves the chain to start afresh at its next rung.

    Args:
        chains: the chains (:class:`Chain`), advanced in place (``rung``, ``state``).
        make_scene: ``make_scene(frequency, velocity)`` builds a fresh point.
        cycles: whole drive cycles of every rung.
        batch_size: chains a batch.
        on_batch: ``on_batch(items, batch_result)`` after every batch, one :class:`RungResult`
            per member among ``items``.
        known: ``known(scenes)``: neighbour capacities the batch may reuse.
        scene_kwargs: the options :func:`continue_scene` passes on to a continued rung's scene.
        run_kw: passed on to :func:`granjax.run_scenes` (``progress``, ``devices``).

    Returns:
        None: the results go to ``on_batch``, the chains advance in place.
    """
    top = max((len(c.velocities) for c in chains), default=0)
    for rung in range(top):
        todo = sorted((k for k, c in enumerate(chains) if c.rung == rung and rung < len(c.velocities)),
                      key=lambda k: (chains[k].frequency, k))
        for start in range(0, len(todo), batch_size):
            ks = todo[start:start + batch_size]
            built = [chain_scene(chains[k], make_scene, **(scene_kwargs or {})) for k in ks]
            scenes = [b[0] for b in built]
            br = run_scenes(scenes, cycles=cycles, record=Record(snapshots=True), known_capacities=known(scenes),
                            desc=f"rung {rung + 1}/{top}", **run_kw)
            items = []
            for k, (scene, fresh), res, fail in zip(ks, built, br.results, br.failures):
                chains[k].state = None if res is None else HostState.of(res.state)
                chains[k].rung = rung + 1
                items.append(RungResult(k, rung, scene, res, fail, fresh))
            if on_batch is not None:
                on_batch(items, br)


def slow_cooling(frequency: float, amplitudes: Iterable[float], *, discard: float = 30, average: float = 30,
                 seed: int = 0, field_cells: int = DEFAULT_FIELD_CELLS, progress: bool = False,
                 on_point=None, **scene_kwargs) -> list:
    """Run the amplitudes in order (largest first), each from the end of the last.

    Args:
        frequency: the drive's frequency (Hz).
        amplitudes: the rungs' amplitudes A (cm), largest first.
        discard: drive cycles left out before the average, a rung.
        average: drive cycles averaged over, a rung (``discard + average`` whole).
        seed: the fluidized start's seed.
        field_cells: the velocity field's grid (0: none).
        progress: show a progress bar.
        on_point: ``on_point(summary, result)`` after each point that ran to its end (for
            storing as it goes).
        scene_kwargs: passed on to :func:`granjax.paper_scene`.

    Returns:
        One :class:`PointSummary` (``protocol`` "slow", ``status`` "ok") per rung, or a
        :class:`PointFailure` where the rung went unstable (the next rung then starts afresh).
    """
    amplitudes = list(amplitudes)
    if not amplitudes:
        raise SceneError("slow cooling needs at least one amplitude")
    if not (discard >= 0 and average > 0) or (discard + average) != int(discard + average):
        raise SceneError(f"need discard >= 0 and average > 0 cycles, a whole number together, got {discard}, {average}")
    omega = 2 * math.pi * frequency
    points = []

    def make(f, velocity):
        return paper_scene(frequency=f, amplitude=velocity / omega, seed=seed, **scene_kwargs)

    def collect(items, br):
        for item in items:
            scene, res, fail = item.scene, item.result, item.failure
            if res is None:
                points.append(PointFailure("slow", frequency, scene.amplitude, scene.amplitude * omega, fail.step,
                                           fail.time, fail.message))
                continue
            summary = point_summary(res, discard=discard, average=average, field_cells=field_cells)
            summary = dataclasses.replace(summary, protocol="slow", status="ok")
            points.append(summary)
            if on_point is not None:
                on_point(summary, res)

    run_chains([Chain(frequency, [a * omega for a in amplitudes])], make, cycles=int(discard + average),
               on_batch=collect, scene_kwargs=scene_kwargs, progress=progress)
    return points
