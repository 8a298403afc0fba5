"""Observables computed from a run's time series and state.

Run averages here are over the whole run; the paper's cycle-averaged damping
and velocity fields build on the same records.
"""
from __future__ import annotations

import math

import numpy as np




def balance_error(initial: dict, final: dict) -> float:
    """Relative residual of  E_lab(t) - E_lab(0) = W_walls - D  over a run.

    Scaled by the largest of |W_walls|, D and |Delta E| (the terms of the
    balance), so it reads as "fraction of the energy that flowed".
    """
    d_energy = final["total_lab"] - initial["total_lab"]
    w = final["wall_work"] - initial["wall_work"]
    dissipated = sum(final[k] - initial[k] for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw"))
    scale = max(abs(w), abs(dissipated), abs(d_energy), 1e-300)
    return abs(d_energy - (w - dissipated)) / scale


def run_summary(result) -> dict:
    """Averages over the whole run: the numbers ``granjax run --json`` prints."""
    scene = result.scene
    p = scene.params
    rec = result.records
    init = result.initial
    final = {k: float(v[-1]) for k, v in rec.items()}
    duration = final["time"] - init["time"]
    amplitude = float(scene.amplitude)
    omega = 2 * math.pi * float(scene.frequency)
    g = float(p.gravity)
    dissipated = sum(final[k] - init[k] for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw"))
    parts = {k: (final[k] - init[k]) / duration for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw")}
    return {
        "frequency": omega / (2 * math.pi),
        "amplitude": amplitude,
        "velocity": amplitude * omega,
        "gamma": amplitude * omega**2 / g if g > 0 else float("inf"),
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
