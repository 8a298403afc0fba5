"""The time step: dt = t_c / steps_per_contact from the Hertz contact time t_c of the stiffest,
lightest pair at the fastest impact a scene expects, checked against the integrator's stability
bound and against float32's resolution of the drive.

:func:`time_step` takes the option objects of :mod:`granjax.build` (a Container, a Drive,
Parts and Numerics).
"""
from __future__ import annotations

import math

import numpy as np

from .constants import DEFAULT_INTEGRATOR
from .errors import SceneError
from .integrators import STABILITY_LIMIT
from .scene import FLOAT32_MIN_SPACINGS

# Hertz: t_c = 3.218065 (m^2 / (k^2 v))^(1/5), k = (2/3) Y* sqrt(R_eff).
HERTZ_TC = 3.218065


def hertz_contact_time(m_eff, r_eff, speed, modulus):
    """Duration of an undamped Hertz collision at normal speed ``speed``.

    Args:
      m_eff, r_eff: the pair's effective mass (g) and radius (cm).
      speed, modulus: the normal impact speed (cm/s); Y/(1-nu^2) (dyn/cm^2).

    Returns:
      t_c, s.
    """
    k = (2.0 / 3.0) * modulus * np.sqrt(r_eff)
    return HERTZ_TC * (m_eff**2 / (k**2 * speed)) ** 0.2


def hertz_max_compression(m_eff, r_eff, speed, modulus):
    """The deepest compression of an undamped Hertz collision, (5 m_eff v^2 / (4 k))^{2/5}.

    Args:
      m_eff, r_eff: the pair's effective mass (g) and radius (cm).
      speed, modulus: the normal impact speed (cm/s); Y/(1-nu^2) (dyn/cm^2).

    Returns:
      xi_max, cm.
    """
    k = (2.0 / 3.0) * modulus * np.sqrt(r_eff)
    return (5.0 * m_eff * speed**2 / (4.0 * k)) ** 0.4


def critical_pairs(radius, mass, wall_radius, walls):
    """(m_eff, r_eff) of the pairs with the shortest contact time.

    Args:
      radius, mass: the grains' radii (cm) and masses (g).
      wall_radius: the wall disks' radius, cm.
      walls: a bool (rough walls or none), one of :data:`WALL_KINDS`, or
        ("smooth", s) for smooth walls s times stiffer than the grains.

    Returns:
      a list of (m_eff in g, r_eff in cm): the lightest grain against itself and against the wall.
    """
    stiffness = 1.0
    if isinstance(walls, tuple):
        walls, stiffness = walls
    kind = walls if isinstance(walls, str) else ("rough" if walls else "none")
    i = int(np.argmin(mass))
    r, m = float(radius[i]), float(mass[i])
    pairs = [(m / 2.0, r / 2.0)]  # two copies of the lightest grain
    if kind == "smooth":
        # the lightest grain against a flat wall (a half-space, R_eff = R). A wall s
        # times stiffer (Y* s) has k = (2/3) s Y* sqrt(R): in Hertz's law (contact
        # time, peak stiffness) that is the grains' Y* with R_eff = s^2 R.
        pairs.append((m, stiffness**2 * r))
    elif kind == "rough":
        pairs.append((m, r * wall_radius / (r + wall_radius)))
    return pairs


def expected_impact_speed(amplitude, omega, gravity_on, g, box_side, velocity):
    """Largest normal impact speed the dt rule plans for (cm/s).

    2 A omega (a grain moving with the wall, met by the opposite wall) plus the
    free-fall speed over the box sqrt(2 g L), or twice the fastest initial
    disk, whichever is larger; at least 1 cm/s.

    Args:
      amplitude, omega: the drive's A (cm) and omega (rad/s).
      gravity_on, g: whether gravity acts; g (cm/s^2).
      box_side: the height of the free fall L, cm.
      velocity: (N, 2) initial velocities, cm/s.

    Returns:
      the speed, cm/s.
    """
    drive = 2.0 * amplitude * omega + (math.sqrt(2.0 * g * box_side) if gravity_on else 0.0)
    initial = 2.0 * float(np.max(np.linalg.norm(velocity, axis=-1))) if len(velocity) else 0.0
    return max(drive, initial, 1.0)


def time_step_rule(radius, mass, modulus, wall_radius, walls, impact_speed, steps_per_contact,
                   integrator=DEFAULT_INTEGRATOR):
    """dt = t_c / steps_per_contact, and the stability bound dt_max.

    t_c is the undamped Hertz contact time of the stiffest, lightest pair at
    the expected impact speed. dt_max = h / omega_max is the linear stability
    limit of ``integrator`` at the peak stiffness dF/dxi = Y* sqrt(R_eff xi_max)
    of that collision, omega_max = sqrt(dF/dxi / m_eff), with h =
    :data:`granjax.integrators.STABILITY_LIMIT` (2 for velocity Verlet and
    symplectic Euler, dt_max about t_c / 2; 0.75 for Gear, about t_c / 5.7).

    Args:
      radius, mass: the grains' radii (cm) and masses (g).
      modulus: Y* = Y/(1-nu^2), dyn/cm^2.
      wall_radius, walls: the wall disks' radius (cm); the walls (:func:`critical_pairs`).
      impact_speed: the normal impact speed planned for, cm/s.
      steps_per_contact, integrator: steps a contact lasts; a key of STABILITY_LIMIT.

    Returns:
      (dt, dt_max, t_c), s.
    """
    if integrator not in STABILITY_LIMIT:
        raise SceneError(f"integrator must be one of {tuple(STABILITY_LIMIT)}, got {integrator!r}")
    limit = STABILITY_LIMIT[integrator]
    tcs, bounds = [], []
    for m_eff, r_eff in critical_pairs(radius, mass, wall_radius, walls):
        tcs.append(hertz_contact_time(m_eff, r_eff, impact_speed, modulus))
        xi = hertz_max_compression(m_eff, r_eff, impact_speed, modulus)
        stiffness = modulus * math.sqrt(r_eff * xi)
        bounds.append(limit / math.sqrt(stiffness / m_eff))
    t_c = min(tcs)
    return t_c / steps_per_contact, min(bounds), t_c


def shear_step_bound(mat, prt, mass) -> float:
    """The longest dt at which the shear force's viscous branch, dv_t/dt = -3 gamma_S v_t (with
    m_eff; without it the rate is 3 gamma_S / m_eff), integrates accurately: 3 gamma_S dt at
    most :data:`SHEAR_STEP`. Infinite without friction or shear damping.

    Args:
      mat, prt: the scene's :class:`granjax.build.Material` and :class:`granjax.build.Parts`.
      mass: the grains' masses, g.

    Returns:
      the bound, s (math.inf where none).
    """
    if not prt.friction or mat.gamma_s <= 0:
        return math.inf
    rate = 3.0 * mat.gamma_s if prt.shear_mass else 3.0 * mat.gamma_s / (0.5 * float(np.min(mass)))
    return SHEAR_STEP / rate


def time_step(disks, box, drv, prt, num, mat) -> tuple:
    """(dt, steps per drive cycle; 0 when a cycle is not a whole number of steps), checked
    against the integrator's stability bound and float32's resolution of the drive. The
    automatic dt is t_c / steps_per_contact, shortened where the shear force's viscous branch
    needs it (:func:`shear_step_bound`).

    Args:
      disks: (position, radius, mass, velocity, spin), :func:`granjax.build.checked_disks`'.
      box, drv, prt, num: the checked Container, Drive, Parts and Numerics.
      mat: the grains' :class:`granjax.build.Material`.

    Returns:
      (dt in s, steps per cycle); a dt past the bound or below float32's resolution: SceneError.
    """
    modulus = mat.modulus
    position, radius, mass, velocity, _ = disks
    omega = 2.0 * math.pi * drv.frequency
    fall = box.box_side if box.height is None else box.height  # the free fall is along y
    impact = expected_impact_speed(drv.amplitude, omega, prt.gravity, prt.g, fall, velocity)
    walls = ("smooth", box.wall_stiffness) if box.walls == "smooth" else box.walls
    dt_auto, dt_max, t_c = time_step_rule(radius, mass, modulus, box.wall_radius, walls,
                                          impact, num.steps_per_contact, num.integrator)
    steps_per_cycle, dt = 0, num.dt
    if dt is None:
        dt = min(dt_auto, shear_step_bound(mat, prt, mass))
        if omega > 0:
            per = num.records_per_cycle
            steps_per_cycle = per * math.ceil((2 * math.pi / omega) / (dt * per))
            dt = (2 * math.pi / omega) / steps_per_cycle
    elif omega > 0:
        ratio = (2 * math.pi / omega) / dt
        if abs(ratio - round(ratio)) < 1e-6 * ratio:
            steps_per_cycle = int(round(ratio))
    if dt > dt_max and not num.allow_unstable_dt:
        raise SceneError(
            f"dt = {dt:.6g} s exceeds the stability bound {dt_max:.6g} s ({num.integrator}, peak Hertz "
            f"stiffness at impact speed {impact:.0f} cm/s; contact time {t_c:.3g} s).", field="dt", advice="smaller_dt")
    check_float32_resolution(drv.amplitude * omega, dt, box.box_side, num)
    return dt, steps_per_cycle


# 3 gamma_S dt at most this in the automatic dt: the paper's gamma_S = 30 1/s allows dt up to
# 5.6e-3 s (never binding); the stiff presets of granjax.materials set gamma_S = 2 / t_c.
SHEAR_STEP = 0.5


def check_float32_resolution(drive_speed: float, dt: float, box_side: float, num):
    """float32 positions are spaced 7.6e-6 cm near the far side of the paper's box: a float32
    scene whose container moves fewer than FLOAT32_MIN_SPACINGS of them a step at its peak
    speed A omega loses the dissipation of collisions at that speed (experiments/stability.py).

    Args:
      drive_speed, dt, box_side: A omega (cm/s), the step (s) and L (cm).
      num: the scene's :class:`granjax.build.Numerics` (dtype, allow_coarse_float32).

    Raises:
      SceneError: such a float32 scene, unless ``allow_coarse_float32``.
    """
    if num.dtype != "float32" or drive_speed <= 0 or num.allow_coarse_float32:
        return
    spacing = float(np.spacing(np.float32(box_side)))
    per_step = drive_speed * dt / spacing
    if per_step < FLOAT32_MIN_SPACINGS:
        raise SceneError(
            f"float32 cannot resolve this drive: at A omega = {drive_speed:.3g} cm/s the container "
            f"moves {drive_speed * dt:.2g} cm a step, {per_step:.0f} float32 spacings ({spacing:.2g} cm "
            f"at x = {box_side:g} cm; at least {FLOAT32_MIN_SPACINGS:.0f} needed): collisions at that "
            f"speed would lose their damping to rounding.", field="dtype", advice="float64")
