"""What the container feels: the grains' force on it, as particle-damper engineers measure it.

The step accumulates F(t), the force of the container on the grains along the drive axis
(granjax.ledger: ``force_sin``, ``force_cos``, ``force_impulse``), against the drive's
harmonics, so that whole-cycle integrals are exact to the step's O(dt^2). The container moves
as x(t) = A sin(omega t) and accelerates as a(t) = -A omega^2 sin(omega t). Over a window of
whole cycles of length T_w:

    F_s = (2 / T_w) int F sin(omega t) dt,   F_c = (2 / T_w) int F cos(omega t) dt,

so that the first harmonic of F is F_s sin(omega t) + F_c cos(omega t). The complex apparent
mass M* = M' - i M'' is the ratio of that harmonic to the acceleration's (a force gauge
between the shaker and the cavity reads M* a, the empty cavity's own inertia set aside):

    M' = -F_s / (A omega^2)   (in phase with the acceleration: the mass that moves with it)
    M'' = F_c / (A omega^2)   (in phase with the velocity: the loss)

A rigid mass M riding with the container gives M* = M. The mean power the container gives the
grains is <F x'> = F_c A omega / 2 = M'' A^2 omega^3 / 2, all of it dissipated at a steady
state; per cycle E_d = pi M'' A^2 omega^2. The effective viscous damping (the dashpot that
would take the same power at the same motion) c_eff = 2 <P> / (A omega)^2 = omega M''. The
loss factor eta = E_d / (2 pi E_s) is the energy dissipated per cycle over 2 pi times the
energy the added mass carries, E_s = M (A omega)^2 / 2, the peak kinetic energy of the grains
moving with the container: eta = M'' / M, so that c_eff / M = omega eta. (The complex-mass
ratios tan(phi) = M'' / M' and sin(phi) = M'' / |M*| follow from ``phase``; phi, the lag of the
force's harmonic behind the acceleration's, goes to pi / 2 at strong drives, where M' falls to
zero and turns negative: grains that strike the container against its acceleration.) |M*| / M
says how much of the grains' mass M the structure feels. docs/damper.md gives the sources and
the checks.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .constants import gamma
from .observables import DISSIPATION_PARTS, _rows, cycle_window


@dataclasses.dataclass(frozen=True)
class ContainerResponse:
    """The damper's response over a window of whole drive cycles (CGS units)."""

    frequency: float  # f, Hz
    amplitude: float  # A, cm
    gamma: float  # A omega^2 / g (inf without gravity)
    axis: str  # "x" or "y": the drive's direction
    grain_mass: float  # M, g
    force_sin: float  # F_s, dyn: the first harmonic's part in phase with x(t)
    force_cos: float  # F_c, dyn: in phase with x'(t)
    mean_force: float  # <F>, dyn (the grains' weight on a vertical drive at a steady state)
    mass_real: float  # M', g
    mass_loss: float  # M'', g
    apparent_mass: float  # |M*|, g
    phase: float  # phi = atan2(M'', M'), rad
    mass_ratio: float  # |M*| / M
    power: float  # <P> from the force's harmonic, erg/s
    dissipated_per_cycle: float  # E_d = <P> / f, erg
    dissipated_per_cycle_ledger: float  # the same from the contacts' dissipation (the energy ledger), erg
    power_mismatch: float  # |<P> - P_contacts| / P_contacts
    c_eff: float  # 2 <P> / (A omega)^2, g/s
    c_eff_per_mass: float  # c_eff / M, 1/s
    loss_factor: float  # eta = M'' / M = E_d / (2 pi M (A omega)^2 / 2)
    max_overlap: float  # the deepest contact of the run so far, xi / (R_i + R_j)
    cycles: float  # cycles averaged

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def container_response(result, *, discard_cycles: float = 0.0, cycles=None) -> ContainerResponse:
    """:class:`ContainerResponse` of a run (:func:`granjax.run`) over whole cycles after
    ``discard_cycles`` (``cycles``: how many; default the rest).

    Args:
      result: a RunResult of a driven scene (a whole number of steps per cycle).
      discard_cycles: cycles to skip (the bed's transient).
      cycles: cycles to average over (None: the rest of the run).

    Returns:
      the response; its ``power_mismatch`` compares the two estimates of the dissipated power
      (the force's quadrature part, the contacts' dissipation), as b's power balance does.
    """
    scene = result.scene
    p = scene.params
    rows = _rows(result)
    a, b = cycle_window(result, discard_cycles, cycles)
    duration = float(rows["time"][b] - rows["time"][a])
    f_s, f_c = (2.0 * float(rows[k][b] - rows[k][a]) / duration for k in ("force_sin", "force_cos"))
    amplitude, frequency = float(scene.amplitude), float(scene.frequency)
    mean_force = float(rows["force_impulse"][b] - rows["force_impulse"][a]) / duration
    return response_of(amplitude, frequency, float(p.g), _axis(p), float(np.sum(np.asarray(p.mass, np.float64))),
                       f_s, f_c, mean_force,
                       sum(float(rows[k][b] - rows[k][a]) for k in DISSIPATION_PARTS) / duration,
                       float(rows["max_overlap"][b]), (b - a) / (scene.steps_per_cycle // result.record_every))


def _axis(params) -> str:
    return "y" if float(np.asarray(params.drive_axis)[1]) > 0.5 else "x"


def response_of(amplitude, frequency, g, axis, grain_mass, f_s, f_c, mean_force, contact_power, max_overlap,
                cycles) -> ContainerResponse:
    """The measures from the force's first harmonic (F_s, F_c) and mean, the contacts'
    dissipated power and the run's deepest overlap (the formulas of this module's docstring).

    Args:
      amplitude, frequency, g, axis: the drive's A (cm), f (Hz), gravity (cm/s^2) and axis.
      grain_mass: M, the grains' total mass, g.
      f_s, f_c, mean_force: the force's harmonics and its mean over the window, dyn.
      contact_power: the contacts' mean dissipated power, erg/s.
      max_overlap: the deepest xi / (R_i + R_j) of the run.
      cycles: the window's length, cycles.

    Returns:
      the :class:`ContainerResponse`.
    """
    omega = 2.0 * math.pi * frequency
    accel = amplitude * omega**2
    m_real, m_loss = -f_s / accel, f_c / accel
    power = 0.5 * f_c * amplitude * omega
    modulus = math.hypot(m_real, m_loss)
    return ContainerResponse(
        frequency=frequency, amplitude=amplitude, gamma=gamma(amplitude, omega, g) if g > 0 else math.inf,
        axis=axis, grain_mass=grain_mass, force_sin=f_s, force_cos=f_c, mean_force=mean_force,
        mass_real=m_real, mass_loss=m_loss, apparent_mass=modulus, phase=math.atan2(m_loss, m_real),
        mass_ratio=modulus / grain_mass, power=power, dissipated_per_cycle=power / frequency,
        dissipated_per_cycle_ledger=contact_power / frequency,
        power_mismatch=abs(power - contact_power) / contact_power if contact_power > 0 else math.nan,
        c_eff=2.0 * power / (amplitude * omega) ** 2, c_eff_per_mass=2.0 * power / (amplitude * omega) ** 2 / grain_mass,
        loss_factor=m_loss / grain_mass, max_overlap=max_overlap, cycles=float(cycles))
