"""Rough walls and the container's motion.

Frame. granjax integrates the grains in the *container frame*: the walls are
fixed there, so the neighbour list's box never moves, however large the drive
amplitude A (A reaches L at low frequency). The price is the inertial force
-m x''(t) on every grain, with x(t) = A sin(omega t) the container position in
the lab. Lab velocities are v_lab = v + x'(t) e_x; the power the walls transmit
to the grains in the lab frame is F_walls_x * x'(t).

Rough wall (the paper: "disks of the same material fixed to the walls"). On each
of the four sides, ``per_side`` disks of radius ``wall_radius`` sit with their
centres on the side, spacing L / per_side (default: touching, spacing =
2 wall_radius, 50 per side and 200 in all for L = 100). Behind the disks a flat
*backstop* lies on the same line: a Hertz half-space, ``Config.backstop_stiffness``
(default 100) times stiffer than the grains, that a grain meets only after it is
pressed at least ~0.43 cm into two touching wall disks (smallest grain, R = 0.6).
It stands for the rigid container wall the disks are glued to. Why it is needed
and why so stiff: a grain of R = 0.6 shot at 4000 cm/s (2 A omega at the paper's
strongest drive) into the crevice between two wall disks carries 1.8e7 erg;
squeezing through the wall disks and a backstop of the grains' own stiffness
stores only ~1e7 erg, and it escapes (measured). At 100 times the stiffness a
grain at 6000 cm/s stops with its centre ~0.3 cm before the line, and the
backstop's contact stays inside Verlet's stability bound at the automatic dt
(omega dt < 0.6). Backstop contacts are rare events; their work is counted as
grain-wall work like any other.

Smooth walls (``make_scene(walls="smooth")``): no wall disks; the four flat
walls of the backstop machinery are the container itself, on the box sides
x = 0, L and y = 0, L, by default with the grains' own material (stiffness
factor 1, same gamma_n; ``wall_stiffness`` scales Y* and gamma_n alike), and no
friction. A grain touches one when its centre is within R of the side (a Hertz
half-space, R_eff = R, m_eff = m). Their work goes to the wall-power ledger and
their damping to the grain-wall dissipation, as the backstop's does. At the
paper's drives a wall of the grains' own stiffness lets small grains through
(their centre reaches the side: a fault); about 10 times stiffer holds there.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def wall_positions(box_side, per_side: int):
    """Centres of the 4*per_side wall disks, counter-clockwise from (0, 0).

    ``box_side`` may be traced (gradients w.r.t. the container size flow
    through the wall positions); ``per_side`` is static.

    Args:
      box_side: L, cm.
      per_side: disks on each side (a Python int).

    Returns:
      (4 per_side, 2): the centres, cm, bottom, right, top, then left side.
    """
    k = jnp.arange(per_side, dtype=jnp.result_type(box_side))
    s = k * (box_side / per_side)
    zero = jnp.zeros_like(s)
    full = jnp.full_like(s, box_side)
    bottom = jnp.stack([s, zero], -1)
    right = jnp.stack([full, s], -1)
    top = jnp.stack([box_side - s, full], -1)
    left = jnp.stack([zero, box_side - s], -1)
    return jnp.concatenate([bottom, right, top, left], 0)


def scene_walls(scene):
    """The wall-disk centres of a scene, on the host.

    Args:
      scene: a :class:`granjax.Scene`.

    Returns:
      (n_wall, 2) numpy array, cm ((0, 2) without rough walls).
    """
    if not scene.config.walls:
        return np.zeros((0, 2))
    return np.asarray(wall_positions(scene.params.box_side, scene.config.wall_per_side))


def container_position(t, amplitude, omega, xp=jnp):
    """x(t) = A sin(omega t), lab frame.

    Args:
      t: time, s.
      amplitude, omega: A (cm) and omega (rad/s).
      xp: the array module (``numpy`` for host arrays).

    Returns:
      x(t), cm.
    """
    return amplitude * xp.sin(omega * t)


def container_velocity(t, amplitude, omega, xp=jnp):
    """x'(t) = A omega cos(omega t), cm/s; the arguments as :func:`container_position`'s."""
    return amplitude * omega * xp.cos(omega * t)


def container_acceleration(t, amplitude, omega):
    """x''(t) = -A omega^2 sin(omega t); a grain feels -m x''(t) along the drive axis in the
    container frame.

    Args:
      t: time, s.
      amplitude, omega: A (cm) and omega (rad/s).

    Returns:
      x''(t), cm/s^2.
    """
    return -amplitude * omega**2 * jnp.sin(omega * t)


def backstop_compression(position, radius, box_side, box_height=None, lid: bool = True):
    """Compression of each grain against the flat backstops (or smooth walls), shape (N, 4),
    or (N, 3) without a lid.

    Order: left (x = 0), right (x = L), bottom (y = 0), top (y = H; H = L when
    ``box_height`` is None, the paper's square). Values are R - distance to the line, not
    clipped: positive means in contact.

    Args:
      position: (N, 2) grain centres, cm.
      radius: (N,) radii, cm.
      box_side, box_height: L and H, cm (H None: L).
      lid: whether there is a top wall.

    Returns:
      (N, 4), or (N, 3) without a lid: the compressions, cm.
    """
    x, y = position[:, 0], position[:, 1]
    height = box_side if box_height is None else box_height
    sides = [radius - x, radius - (box_side - x), radius - y]
    if lid:
        sides.append(radius - (height - y))
    return jnp.stack(sides, -1)
