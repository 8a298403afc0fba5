"""Binary collisions under the scene's force law: restitution, contact time, compression.

Users calibrate a material by its coefficient of restitution; :func:`collide`
shoots two free disks at each other (no walls, no gravity) with the full
granjax step and measures the outcome. Impact geometry: relative speed
``speed`` at ``angle`` degrees from the line of centres (0 = head-on), in the
centre-of-mass frame, no initial spin.

Reported (all from the free-flight velocities just before and just after the
contact, so they do not depend on where inside a step the contact ends):
- ``restitution``: -(g' . n') / (g . n), g the relative velocity, n the unit
  vector between the centres at the start (n) and at the end (n') of contact
  (interpolated to the moment xi crosses 0: in an oblique impact the line of
  centres keeps turning after the disks part).
- ``tangential_restitution``: v_t' / v_t for the contact-point tangential
  velocity v_t = g . t + R_1 Omega_1 + R_2 Omega_2 (eq. 3); NaN when v_t = 0.
- ``contact_time``: time during which xi > 0, with the start and end located by
  linear interpolation of xi between steps.
- ``max_compression``: the largest xi (parabolic interpolation around the peak).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
from jax import lax

from .build import Material, Parts, hertz_contact_time, hertz_max_compression, make_scene
from .scene import Config, SceneError
from .simulate import FAULT_DEEP_OVERLAP, SimulationError, init_state, step

FAULT_OVERLAP = Config.fault_overlap  # a run's limit: compression over this fraction of R_1 + R_2
# An impact is resolved when float64 positions (in a box 20 (R_1 + R_2) wide) resolve its
# deepest compression to this many spacings, and when the tangential motion during the contact
# does not part the disks (curvature) by more than MAX_GRAZING compressions.
MIN_RESOLUTION = 1e6
MIN_CONTACT_STEPS = 10
# The curvature gap the tangential motion opens during a contact, (v_t t_c)^2 / (2 (R_1 + R_2)),
# may exceed the compression: the line of centres turns with the disks (at 70 degrees and
# 1000 cm/s it is 3 times the compression, and the outcome matches an independent ODE; at
# 89 degrees and 100 cm/s 18 times, e = 0.9995; at 89.9 degrees 290 times, e > 1: unresolved). Past
# this many times the disks part before the normal impact develops.
MAX_GRAZING = 100.0


def _pass_through(ratio, how, step_index, time):
    return SimulationError(
        f"the disks pass through each other: compression {ratio:.3g} of the contact distance ({how}), "
        f"beyond the fault limit {FAULT_OVERLAP:g}; no restitution to report (a slower impact, or "
        f"stiffer disks)", step=step_index, time=time, state=None, fault_code=FAULT_DEEP_OVERLAP)


def _check_impact(contact, m_eff, r_eff, v_n, v_t, modulus):
    """Refuse, before the run, an impact it cannot resolve; return the Hertz contact time.

    Undamped Hertz (an upper bound on the damped compression): compression beyond the fault
    limit is a pass-through (SimulationError); a compression under ``MIN_RESOLUTION``
    float64 spacings is too slow; a tangential sweep ``v_t t_c`` whose curvature gap
    ``(v_t t_c)^2 / (2 (R_1 + R_2))`` exceeds ``MAX_GRAZING`` compressions is too grazing (SceneError).
    """
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        xi = float(hertz_max_compression(m_eff, r_eff, np.float64(v_n), modulus))
        t_c = float(hertz_contact_time(m_eff, r_eff, np.float64(v_n), modulus))
    if not xi < FAULT_OVERLAP * contact:
        raise _pass_through(xi / contact if math.isfinite(xi) else math.inf, "Hertz estimate", 0, 0.0)
    resolved = MIN_RESOLUTION * float(np.spacing(20.0 * contact))
    if not xi >= resolved:
        raise SceneError(f"an impact this slow cannot be resolved: normal speed {v_n:.3g} cm/s compresses the "
                         f"disks by {xi:.3g} cm, under the {resolved:.3g} cm that float64 positions resolve here")
    if not (math.isfinite(t_c) and (v_t * t_c) ** 2 / (2.0 * contact) < MAX_GRAZING * xi):
        raise SceneError(f"an impact this grazing cannot be resolved: at normal speed {v_n:.3g} cm/s the "
                         f"tangential motion ({v_t:.3g} cm/s) parts the disks before the compression builds up")
    return t_c


def _trajectory(config, params, state, n_steps):
    def body(s, _):
        s = step(config, params, s)
        return s, (s.position, s.velocity, s.spin)

    return lax.scan(body, state, None, length=n_steps)[1]


_trajectory_jit = jax.jit(_trajectory, static_argnums=(0, 3))


def _checked_disks(radius1, radius2, speed, angle, density):
    """The radii and masses of the two disks, after the one-line refusals of what no impact
    can be made of (a radius or speed not a positive number, an angle not within 90 degrees
    of head-on, masses that overflow)."""
    for name, v in (("radius1", radius1), ("radius2", radius2), ("speed", speed)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise SceneError(f"{name} must be a positive number, got {v!r}")
    if not (isinstance(angle, (int, float)) and math.isfinite(angle) and -90.0 < angle < 90.0):
        raise SceneError(f"angle must lie strictly between -90 and 90 degrees, got {angle!r}")
    r1, r2 = float(radius1), float(radius2)
    with np.errstate(over="ignore", under="ignore"):
        m1, m2 = (float(density * np.pi * np.float64(r) ** 2) for r in (r1, r2))
    if not all(math.isfinite(x) and x > 0 for x in (m1, m2, m1 + m2, 20.0 * (r1 + r2))):
        raise SceneError(f"radii {r1:g} and {r2:g} cm give masses that are not finite positive numbers")
    return r1, r2, m1, m2


def _run_impact(scene, position, velocity, t_c):
    """The impact run, three Hertz contact times and ten steps: the positions, velocities and
    spins (float64, the start first) and the step dt."""
    dt = float(scene.params.dt)
    n_steps = int(math.ceil(3.0 * t_c / dt)) + 10
    xs, vs, ws = (np.asarray(a, np.float64) for a in _trajectory_jit(
        scene.config, scene.params, init_state(scene), n_steps))
    x0 = np.concatenate([position[None], xs])
    v0 = np.concatenate([velocity[None], vs])
    w0 = np.concatenate([np.zeros((1, 2)), ws])
    return (x0, v0, w0), dt


@dataclasses.dataclass(frozen=True)
class Collision:
    """The measured outcome of one binary collision (the module doc says how each is read); CGS."""

    radius1: float  # cm
    radius2: float  # cm
    speed: float  # relative impact speed, cm/s
    angle: float  # degrees from head-on
    damping: bool  # the normal damping on (gamma_n not 0)
    restitution: float  # normal coefficient of restitution e
    tangential_restitution: float  # v_t' / v_t of the contact point; NaN when v_t = 0
    contact_time: float  # s
    max_compression: float  # the deepest xi, cm
    steps_in_contact: int
    dt: float  # the step, s

    def as_dict(self) -> dict:
        """The fields by name, in order (what ``granjax collide --json`` prints)."""
        return dataclasses.asdict(self)


def _check_options(material, parts):
    """Refuse (SceneError) a material or parts that are not the scene's option objects."""
    if not isinstance(material, Material):
        raise SceneError(f"material must be a granjax.Material, got {material!r}")
    if not isinstance(parts, Parts):
        raise SceneError(f"parts must be a granjax.Parts, got {parts!r}")


def _impact_scene(r1, r2, m1, m2, speed, angle, material, parts, steps_per_contact, dtype):
    """The two disks just apart in a box 20 (R_1 + R_2) wide, no walls, no gravity, moving at
    each other in the centre-of-mass frame; after the refusals of :func:`_check_impact`.
    Returns the scene, its start positions and velocities, and the Hertz contact time."""
    theta = math.radians(angle)
    # Relative velocity g = v1 - v2 points from disk 1 towards disk 2 (+x) at angle theta.
    g = np.array([speed * math.cos(theta), speed * math.sin(theta)])
    velocity = np.stack([g * m2 / (m1 + m2), -g * m1 / (m1 + m2)])
    m_eff, r_eff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    v_n = speed * math.cos(theta)
    t_c = _check_impact(r1 + r2, m_eff, r_eff, v_n, speed * abs(math.sin(theta)), material.modulus)
    # the disks start just apart: 1e-6 of the contact distance, or less for a slow impact, so
    # that they touch within a fraction of a step (dt <= t_c / steps_per_contact)
    gap = min(1e-6 * (r1 + r2), 0.1 * v_n * t_c / steps_per_contact)
    size = 20.0 * (r1 + r2)
    centre = np.array([size / 2, size / 2])
    position = np.stack([centre - [0.5 * (r1 + r2 + gap), 0.0], centre + [0.5 * (r1 + r2 + gap), 0.0]])
    scene = make_scene(
        position, [r1, r2], velocity, np.zeros(2), material=material,
        parts=dataclasses.replace(parts, gravity=False), box_side=size, walls=False,
        steps_per_contact=steps_per_contact, dtype=dtype, neighbors="all_pairs",
    )
    return scene, position, velocity, t_c


def collide(
    radius1: float = 1.0,
    radius2: float = 1.0,
    speed: float = 100.0,
    angle: float = 0.0,
    *,
    material: Material = Material(),
    parts: Parts = Parts(),
    steps_per_contact: float = 400.0,
    dtype: str = "float64",
) -> Collision:
    """Collide two free disks and measure the outcome (see the module doc).

    Args:
      radius1, radius2: the disks' radii, cm.
      speed: their relative speed before the impact, cm/s.
      angle: the relative velocity's angle from the line of centres, degrees (0: head-on;
        strictly within (-90, 90)).
      material: the disks' :class:`granjax.Material` (its areal density gives their masses;
        ``gamma_n`` 0: no normal damping).
      parts: the model's :class:`granjax.Parts` (friction, attraction, the shear force's
        m_eff); gravity is off whatever it says (two free disks).
      steps_per_contact: dt = t_c / this (the Hertz contact time).
      dtype: "float64" or "float32".

    Returns:
      the :class:`Collision` (``.as_dict()``: its fields as a dict).

    Raises:
      SceneError: input it cannot resolve (an impact too slow or too grazing for float64
        positions and the step, see :func:`_check_impact`; options that are not the objects).
      SimulationError: the disks would pass through each other (the compression beyond
        :attr:`granjax.scene.Config.fault_overlap` of the contact distance, predicted before
        the run or measured in it): no restitution is reported then.
    """
    _check_options(material, parts)
    r1, r2, m1, m2 = _checked_disks(radius1, radius2, speed, angle, material.density)
    scene, position, velocity, t_c = _impact_scene(r1, r2, m1, m2, speed, angle, material, parts,
                                                   steps_per_contact, dtype)
    (x0, v0, w0), dt = _run_impact(scene, position, velocity, t_c)
    out = _measure(x0, v0, w0, r1, r2, dt, speed)
    return Collision(radius1=r1, radius2=r2, speed=float(speed), angle=float(angle),
                     damping=bool(material.gamma_n != 0), **out, dt=dt)


def _measure(x0, v0, w0, r1, r2, dt, speed):
    """The outcome from the trajectory (positions, velocities, spins; the start first)."""
    d = x0[:, 1] - x0[:, 0]
    dist = np.linalg.norm(d, axis=-1)
    xi = r1 + r2 - dist
    inside = np.where(xi > 0)[0]
    if len(inside) == 0:
        raise SceneError("the disks did not touch within the simulated time: an impact too slow or too "
                         "grazing to resolve at these settings")
    a, b = inside[0], inside[-1]
    if b == len(xi) - 1:
        raise SceneError("the collision did not end within the simulated time (three Hertz contact times)")
    if xi.max() > FAULT_OVERLAP * (r1 + r2):
        raise _pass_through(float(xi.max()) / (r1 + r2), "measured", int(np.argmax(xi)), float(np.argmax(xi) * dt))
    if b - a + 1 < MIN_CONTACT_STEPS:
        raise SceneError(f"the contact lasted {b - a + 1} steps, too few to measure (at least "
                         f"{MIN_CONTACT_STEPS}): an impact too grazing to resolve")
    t = np.arange(len(xi)) * dt
    t_start = t[a - 1] + dt * (-xi[a - 1]) / (xi[a] - xi[a - 1])
    t_end = t[b] + dt * xi[b] / (xi[b] - xi[b + 1])
    k = int(np.argmax(xi))
    peak = xi[k]
    if 0 < k < len(xi) - 1:
        y0, y1, y2 = xi[k - 1], xi[k], xi[k + 1]
        denom = y0 - 2 * y1 + y2
        if denom != 0:
            peak = y1 - 0.125 * (y0 - y2) ** 2 / denom

    def normal_and_tangent(i, frac):
        # n from disk 2 to disk 1 (as in granjax.contact) at the moment the contact
        # starts or ends, between steps i and i + 1; t = (n_y, -n_x).
        di = d[i] + frac * (d[i + 1] - d[i])
        n = -di / np.linalg.norm(di)
        return n, np.array([n[1], -n[0]])

    n_before, t_before = normal_and_tangent(a - 1, (t_start - t[a - 1]) / dt)
    n_after, t_after = normal_and_tangent(b, (t_end - t[b]) / dt)
    g_before, g_after = v0[a - 1, 0] - v0[a - 1, 1], v0[b + 1, 0] - v0[b + 1, 1]
    vt_before = g_before @ t_before + r1 * w0[a - 1, 0] + r2 * w0[a - 1, 1]
    vt_after = g_after @ t_after + r1 * w0[b + 1, 0] + r2 * w0[b + 1, 1]
    return {
        "restitution": float(-(g_after @ n_after) / (g_before @ n_before)),
        "tangential_restitution": float(vt_after / vt_before) if abs(vt_before) > 1e-12 * speed else float("nan"),
        "contact_time": float(t_end - t_start),
        "max_compression": float(peak),
        "steps_in_contact": int(b - a + 1),
    }
