"""Observables computed from a run's time series and state.

Run averages here are over the whole run; the paper's cycle-averaged damping
and velocity fields build on the same records.
"""
from __future__ import annotations

import math

import numpy as np

from .constants import gamma, scaled_units  # noqa: F401  (one formula each; re-exported: granjax.gamma)

# The four parts of the contact dissipation in the ledger (estimate (ii)).
DISSIPATION_PARTS = ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw")


def _dissipated(initial: dict, final: dict) -> float:
    return sum(final[k] - initial[k] for k in DISSIPATION_PARTS)


def balance_error(initial: dict, final: dict) -> float:
    """Relative residual of  E_lab(t) - E_lab(0) = W_walls - D  over a run.

    Scaled by the largest of |W_walls|, D and |Delta E| (the terms of the
    balance), so it reads as "fraction of the energy that flowed".

    Args:
      initial, final: rows of :func:`granjax.simulate.observe` (``total_lab``, ``wall_work``
        and the dissipation parts) at the start and the end.

    Returns:
      |Delta E - (W_walls - D)| / that scale.
    """
    d_energy = final["total_lab"] - initial["total_lab"]
    w = final["wall_work"] - initial["wall_work"]
    dissipated = _dissipated(initial, final)
    scale = max(abs(w), abs(dissipated), abs(d_energy), 1e-300)
    return abs(d_energy - (w - dissipated)) / scale


def run_summary(result) -> dict:
    """Averages over the whole run: the numbers ``granjax run --json`` prints.

    Args:
      result: a :class:`granjax.RunResult`.

    Returns:
      a dict: the drive (``frequency``, ``amplitude``, ``velocity``, ``gamma``), ``dt``,
      ``steps``, ``simulated_time``, ``n_grains``, the mean kinetic energies (erg), the wall
      and dissipation powers (erg/s; ``dissipation_parts`` by kind), ``balance_error``,
      ``max_overlap``, the run's wall time and throughput, ``neighbor_reallocations``.
    """
    scene = result.scene
    p = scene.params
    rec = result.records
    init = result.initial
    final = {k: float(v[-1]) for k, v in rec.items() if np.ndim(v) == 1}
    duration = final["time"] - init["time"]
    amplitude = float(scene.amplitude)
    omega = 2 * math.pi * float(scene.frequency)
    g = float(p.g)
    dissipated = _dissipated(init, final)
    parts = {k: (final[k] - init[k]) / duration for k in DISSIPATION_PARTS}
    return {
        "frequency": omega / (2 * math.pi),
        "amplitude": amplitude,
        "velocity": amplitude * omega,
        "gamma": gamma(amplitude, omega, g) if g > 0 else float("inf"),
        "dt": float(p.dt),
        "steps": int(result.steps),
        "simulated_time": duration,
        "n_grains": scene.n_grains,
        "kinetic_energy": float(np.mean(rec["kinetic_lab"])),
        "kinetic_energy_container_frame": float(np.mean(rec["kinetic"])),
        "wall_power": (final["wall_work"] - init["wall_work"]) / duration,
        "dissipation_power": dissipated / duration,
        "dissipation_parts": parts,
        "balance_error": balance_error(init, final),
        "max_overlap": final["max_overlap"],
        "wall_seconds": result.wall_seconds,
        "particle_steps_per_second": scene.n_grains * result.steps / max(result.wall_seconds, 1e-12),
        "neighbor_reallocations": result.reallocations,
    }


# --- the paper's observables ---------------------------------------------------


def _rows(result):
    """Records with the initial state prepended, so row k is the state after k records."""
    rec, ini = result.records, result.initial
    return {k: np.concatenate([[ini[k]], rec[k]]) for k in rec if k in ini}


def cycle_window(result, discard_cycles: float = 0.0, cycles=None):
    """Row indices (start, end) of whole drive cycles after ``discard_cycles``.

    Args:
      result: a :class:`granjax.RunResult` of a driven scene, records on cycle boundaries.
      discard_cycles: cycles to skip at the start.
      cycles: cycles to take (None: every whole cycle left).

    Returns:
      (start, end) into the records with the initial row prepended (row k: after k records).

    Raises:
      ValueError: an undriven scene, records off the cycle boundaries, or too few cycles.
    """
    spc = result.scene.steps_per_cycle
    if not spc:
        raise ValueError("cycle averages need a driven scene with a whole number of steps per cycle")
    per_cycle = spc // result.record_every
    if per_cycle * result.record_every != spc:
        raise ValueError("records do not fall on cycle boundaries")
    total = len(result.records["time"])
    start = int(round(discard_cycles * per_cycle))
    end = total if cycles is None else start + int(round(cycles * per_cycle))
    n_whole = (end - start) // per_cycle
    if n_whole < 1 or end > total:
        raise ValueError(f"the run holds {total / per_cycle:g} cycles: cannot discard {discard_cycles} "
                         f"and average {cycles if cycles is not None else 'the rest'}")
    return start, start + n_whole * per_cycle


def damping(result, *, discard_cycles: float = 0.0, cycles=None, frame: str = "container") -> dict:
    """Effective damping b, eq. (4), and the two dissipation estimates, over whole cycles.

    b = <P_diss> / (2 sum_n m_n <v_n^2>), <.> the time average over the window: the
    reading of eq. (4) under which b is the inverse amplitude relaxation time of a
    linear oscillator. ``frame`` picks the velocities in the denominator:
    "container" (default: the motion relative to the damper) or "lab".
    P_diss is the dissipated work in contacts per time (estimate (ii)); the power
    the walls transmit (estimate (i)) is reported beside it, and
    ``power_mismatch`` = |P_walls - P_diss| / P_diss.

    Args:
      result: a :class:`granjax.RunResult` of a driven scene.
      discard_cycles, cycles: the window (:func:`cycle_window`).
      frame: "container" or "lab", the velocities of the denominator.

    Returns:
      a dict: ``damping`` (b, 1/s), ``frame``, ``dissipation_power``, ``wall_power`` (erg/s),
      ``power_mismatch``, ``mean_sum_mv2``, ``window`` (start and end time, s),
      ``cycles_averaged``.
    """
    if frame not in ("container", "lab"):
        raise ValueError(f"frame must be 'container' or 'lab', got {frame!r}")
    rows = _rows(result)
    a, b = cycle_window(result, discard_cycles, cycles)
    duration = rows["time"][b] - rows["time"][a]
    dissipated = sum(rows[k][b] - rows[k][a] for k in DISSIPATION_PARTS)
    wall = rows["wall_work"][b] - rows["wall_work"][a]
    key = "mv2_time" if frame == "container" else "mv2_time_lab"
    mv2 = (rows[key][b] - rows[key][a]) / duration
    p_diss = dissipated / duration
    p_wall = wall / duration
    return {
        "damping": p_diss / (2.0 * mv2),
        "frame": frame,
        "dissipation_power": p_diss,
        "wall_power": p_wall,
        "power_mismatch": abs(p_wall - p_diss) / p_diss if p_diss > 0 else float("nan"),
        "mean_sum_mv2": mv2,
        "window": (float(rows["time"][a]), float(rows["time"][b])),
        "cycles_averaged": (b - a) / (result.scene.steps_per_cycle // result.record_every),
    }


def _cell_sums(mid, u, m, L, cells):
    """(grains, mass, momentum x, momentum y) in each cell of a cells x cells grid over [0, L]^2,
    of the grains at positions ``mid`` with velocities ``u`` and masses ``m``."""
    ix = np.clip((mid[..., 0] / L * cells).astype(int), 0, cells - 1)
    iy = np.clip((mid[..., 1] / L * cells).astype(int), 0, cells - 1)
    flat = (iy * cells + ix).ravel()
    count = np.bincount(flat, minlength=cells * cells).reshape(cells, cells)
    mass = np.bincount(flat, m.ravel(), cells * cells).reshape(cells, cells)
    px = np.bincount(flat, (m * u[..., 0]).ravel(), cells * cells).reshape(cells, cells)
    py = np.bincount(flat, (m * u[..., 1]).ravel(), cells * cells).reshape(cells, cells)
    return count, mass, px, py


def velocity_field(result, *, discard_cycles: float = 0.0, cycles=None, cells: int = 20,
                   min_occupancy: float = 0.5):
    """Cycle-averaged velocity field (Fig. 1), container frame, on a cells x cells grid.

    Each grain's velocity averaged over one drive cycle is its displacement over
    that cycle divided by the period, (r(t + T) - r(t)) / T: exact, and free of
    the oscillation at the drive frequency that dominates sampled velocities. It
    is binned at the grain's mid-cycle position (r(t) + r(t + T)) / 2, weighted by
    mass, over the cycles of the window. Needs a run with ``Record(snapshots=True)``
    and one cycle per chunk (the default for driven scenes).

    Args:
      result: a :class:`granjax.RunResult` with one snapshot per drive cycle.
      discard_cycles, cycles: the cycles to skip, and to average over (None: the rest).
      cells: the grid's cells along each side.
      min_occupancy: grains per cycle, on average, below which a cell's velocity is NaN.

    Returns:
      a dict with ``vx``, ``vy`` (cm/s; cells x cells, row index y, column index x; NaN in
      cells visited less than ``min_occupancy``), ``occupancy``, ``x``, ``y`` (cell centres,
      cm) and ``max_collective_velocity``: V, the longest arrow (Fig. 2).
    """
    snaps = result.snapshots
    spc = result.scene.steps_per_cycle
    if not snaps or not spc:
        raise ValueError("run a driven scene with record=Record(snapshots=True) to get velocity fields")
    t = np.asarray(snaps["step"])
    period = spc * float(result.scene.params.dt)
    if len(t) > 1 and not np.all(np.diff(t) == spc):
        raise ValueError("velocity fields need one snapshot per drive cycle (chunks of one cycle)")
    start = int(round(discard_cycles))
    stop = len(t) - 1 if cycles is None else start + int(round(cycles))
    if stop <= start or stop > len(t) - 1:
        raise ValueError(f"the run holds {len(t) - 1} cycles: cannot discard {discard_cycles} "
                         f"and average {cycles if cycles is not None else 'the rest'}")
    pos = np.asarray(snaps["position"], np.float64)[start:stop + 1]
    u = (pos[1:] - pos[:-1]) / period  # (cycles, N, 2)
    mid = 0.5 * (pos[1:] + pos[:-1])
    m = np.broadcast_to(np.asarray(result.scene.params.mass, np.float64), u.shape[:2])
    L = float(result.scene.params.box_side)
    count, mass, px, py = _cell_sums(mid, u, m, L, cells)
    occupancy = count / (stop - start)
    keep = occupancy >= min_occupancy
    with np.errstate(invalid="ignore", divide="ignore"):
        vx = np.where(keep, px / mass, np.nan)
        vy = np.where(keep, py / mass, np.nan)
    centres = (np.arange(cells) + 0.5) * L / cells
    speed = np.hypot(vx, vy)
    return {
        "vx": vx, "vy": vy, "occupancy": occupancy, "x": centres, "y": centres,
        "max_collective_velocity": float(np.nanmax(speed)) if np.any(keep) else float("nan"),
    }
