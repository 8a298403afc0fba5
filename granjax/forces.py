"""The contact forces of one instant: eqs. (1)-(3) between grains and with the wall disks,
the flat backstop behind the walls, gravity and the inertial force of the shaken container
frame, turned into the accelerations of Newton's equations (:func:`contact_forces`), with
the rates the energy ledger integrates (:mod:`granjax.simulate`).
"""
from __future__ import annotations

import functools

import jax.numpy as jnp
from jax import lax

from . import neighbors as nb
from .contact import Material, disk_contact, plane_contact
from .scene import Config, Params
from .walls import backstop_compression, container_acceleration, wall_positions


def drive(params: Params, dtype):
    """(A, omega) of the container's motion in the run's dtype (stored as float64, as asked).

    Args:
      params: the scene's parameters.
      dtype: the run's dtype.

    Returns:
      (amplitude A in cm, angular frequency omega in rad/s), () arrays of ``dtype``.
    """
    return params.amplitude.astype(dtype), params.omega.astype(dtype)


def material(params: Params) -> Material:
    """The contact law's constants (Y*, gamma_n, gamma_S, mu) of a scene's parameters."""
    return Material(params.modulus, params.gamma_n, params.gamma_s, params.mu)


# Columns of the particle table that the pair kernel gathers from (one row per particle).
X, Y, VX, VY, SPIN, RADIUS, INV_MASS = range(7)


def _particle_table(config: Config, params: Params, position, velocity, spin, inv_mass):
    """(N + n_wall + 1, 7): x, y, vx, vy, Omega, R, 1/m of every grain, then of every wall
    disk (fixed, infinite mass, no spin), then a padding row that empty pair slots point to
    (far away; 1/m = 1 so that m_eff stays finite there).

    Two row gathers (i and j of every pair) then fetch all a pair needs: on a CPU each
    gather is a separate operation, and a gather per column would be 14 of them.
    """
    f = position.dtype
    grains = jnp.stack([position[:, 0], position[:, 1], velocity[:, 0], velocity[:, 1], spin,
                        params.radius, inv_mass], -1)
    rows = [grains]
    if config.walls:
        w = wall_positions(params.box_side, config.wall_per_side).astype(f)
        zeros = jnp.zeros((config.n_wall,), f)
        rows.append(jnp.stack([w[:, 0], w[:, 1], zeros, zeros, zeros,
                               jnp.broadcast_to(params.wall_radius.astype(f), zeros.shape), zeros], -1))
    rows.append(jnp.asarray([[-1e6, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]], f))
    return jnp.concatenate(rows, 0)


def contact_forces(config: Config, params: Params, position, velocity, spin, t, nbrs, prefix=None):
    """Accelerations of all grains and the energy-bookkeeping rates at one instant.

    Written for few, large operations (each small one costs ~0.3 us on a CPU): one
    table, two gathers, the pair kernel, one scatter of forces and torques, one sum
    of every ledger rate. The pair kernel runs over the shortest prefix of the pair list
    that holds every pair (:func:`granjax.neighbors.pair_prefixes`, a ``lax.switch``);
    ``prefix`` overrides that choice with an index into the prefixes (a batch passes the
    one that serves all its members, so that the switch stays a switch under vmap).

    Args:
      config, params: the scene's.
      position, velocity: (N, 2) of the grains, cm and cm/s, container frame.
      spin: (N,) rad/s.
      t: the time (s), for the container's inertial force.
      nbrs: a :class:`granjax.neighbors.Neighbors` (only its pair list is read).
      prefix: an index into the pair list's prefixes (None: the shortest that holds every pair).

    Returns:
      (accel (N, 2) cm/s^2, spin_accel (N,) rad/s^2, aux): ``aux`` a dict of the wall force
      on the grains (2,), the dissipation rates ``normal_gg``, ``tangential_gg``,
      ``normal_gw``, ``tangential_gw`` (erg/s), the ``elastic`` energy (erg) and the deepest
      ``overlap`` xi / (R_i + R_j).
    """
    mat = material(params)
    inv_mass = 1.0 / params.mass
    table = _particle_table(config, params, position, velocity, spin, inv_mass)
    summed, by_kind, overlap = _contact_sums(config, mat, table, nbrs, prefix)
    force, torque = summed[:, :2], summed[:, 2]
    wall_force = by_kind[:2, 0]
    normal_gg, tangential_gg = by_kind[2, 1], by_kind[3, 1]
    normal_gw, tangential_gw = by_kind[2, 0], by_kind[3, 0]
    elastic = by_kind[4, 0] + by_kind[4, 1]
    if config.backstop:
        f_back, back, wall_overlap = _backstop_forces(config, params, mat, position, velocity)
        # Smooth walls are the container: their contacts count in the deepest overlap. A rough
        # wall's backstop (100 times stiffer, behind the wall disks) does not: reading it cost
        # 15 % of the paper scene's step.
        if not config.walls:
            overlap = jnp.maximum(overlap, wall_overlap)
        force = force + f_back
        wall_force = wall_force + back[:2]
        sides = (back.shape[0] - 2) // 2
        normal_gw = normal_gw + jnp.sum(back[2:2 + sides])
        elastic = elastic + jnp.sum(back[2 + sides:])
    accel, spin_accel = _accelerations(config, params, force, torque, inv_mass, spin, t, position.dtype)
    aux = dict(wall_force=wall_force, normal_gg=normal_gg, tangential_gg=tangential_gg, normal_gw=normal_gw,
               tangential_gw=tangential_gw, elastic=elastic, overlap=overlap)
    return accel, spin_accel, aux


def _contact_sums(config: Config, mat: Material, table, nbrs, prefix=None):
    """The contact forces of eqs. (1)-(3) over the pair list: :func:`_pair_sums` over the
    shortest prefix of the list that holds every pair (``prefix``: see :func:`contact_forces`)."""
    sizes = nb.pair_prefixes(config, nbrs.i.shape[0])
    if len(sizes) == 1:
        return _pair_sums(config, mat, table, nbrs.i, nbrs.j)
    index = nb.prefix_index(config, nbrs.j) if prefix is None else prefix
    branches = [functools.partial(_pair_sums_prefix, config, mat, size) for size in sizes]
    return lax.switch(index, branches, table, nbrs.i, nbrs.j)


def _backstop_forces(config: Config, params: Params, mat: Material, position, velocity):
    """The flat walls: the stiff backstop behind the wall disks, or the smooth walls themselves
    (no wall disks, Config.backstop_stiffness 1); frictionless; no top one without a lid.
    Returns the force on every grain (N, 2), the sums over the grains (the force x, y; the
    dissipation and the elastic energy at each backstop: 4 of each, 3 without a lid) and the
    deepest compression xi / R (a flat wall acts as a mirror disk: contact distance 2 R,
    compression 2 xi)."""
    xi_b = backstop_compression(position, params.radius, params.box_side, params.box_height, config.lid)
    vx_g, vy_g = velocity[:, 0], velocity[:, 1]
    moving_out = [-vx_g, vx_g, -vy_g, vy_g] if config.lid else [-vx_g, vx_g, -vy_g]
    xi_dot_b = jnp.stack(moving_out, -1)  # moving outward compresses
    stiff = config.backstop_stiffness
    backstop_material = Material(stiff * mat.modulus, stiff * mat.gamma_n, mat.gamma_s, mat.mu)
    f_b, e_b, d_b = plane_contact(
        xi_b, xi_dot_b, jnp.broadcast_to(params.radius[:, None], xi_b.shape), backstop_material,
        config.attractive,
    )
    # pushes inward: +x from the left backstop, -x from the right, and so on
    f_up = f_b[:, 2] - f_b[:, 3] if config.lid else f_b[:, 2]
    f_back = jnp.stack([f_b[:, 0] - f_b[:, 1], f_up], -1)
    # one product for the sums over grains, none over a short trailing axis
    deepest = jnp.max(xi_b / params.radius[:, None], initial=0.0)
    return f_back, row_sums(jnp.concatenate([f_back.T, d_b.T, e_b.T])), deepest


def _accelerations(config: Config, params: Params, force, torque, inv_mass, spin, t, dtype):
    """Newton's equations in the shaken container's frame: the contact forces over the mass,
    the inertial force -x''(t) along the drive axis and gravity; the torques over the moment
    of inertia (no spin without friction). ``dtype``: the run's (the drive's, see :func:`drive`)."""
    accel = force * inv_mass[:, None]
    drive_accel = -container_acceleration(t, *drive(params, dtype))
    accel = accel + drive_accel * params.drive_axis
    if config.gravity:
        accel = accel + jnp.stack([jnp.zeros_like(params.g), -params.g])
    spin_accel = torque / params.inertia if config.friction else jnp.zeros_like(spin)
    return accel, spin_accel


def _pair_sums(config: Config, mat: Material, table, i, j):
    """The pair kernel over the pairs (i, j): the forces and torques summed per grain (N, 3),
    the ledger rates summed by kind (5, 2), and the deepest contact."""
    n = config.n_grains
    f = table.dtype
    a, b = table[i], table[j]
    valid = j < config.n_total
    r_i, r_j = a[:, RADIUS], b[:, RADIUS]
    c = disk_contact(
        a[:, X] - b[:, X], a[:, Y] - b[:, Y], a[:, VX] - b[:, VX], a[:, VY] - b[:, VY], a[:, SPIN], b[:, SPIN],
        r_i, r_j,
        # m_eff enters only the shear force, eq. (2); without it gamma_S is in g/s
        1.0 / (a[:, INV_MASS] + b[:, INV_MASS]) if config.shear_mass else jnp.ones_like(r_i), valid, mat,
        friction=config.friction, attractive=config.attractive,
    )
    # Newton's third law: +F on i, -F on j; torques -R F_S on both. Wall disks
    # and empty slots scatter out of range and are dropped.
    j_grain = jnp.where(j < n, j, n + 1)
    per_pair = jnp.concatenate([
        jnp.stack([c.fx, c.fy, -r_i * c.shear_force], -1),
        jnp.stack([-c.fx, -c.fy, -r_j * c.shear_force], -1),
    ])
    summed = jnp.zeros((n, 3), f).at[jnp.concatenate([i, j_grain])].add(per_pair, mode="drop")
    # Ledger rates, summed at once as one product of (values x pairs) and (pairs x kind):
    # the force of the walls on the grains (x, y), normal and tangential dissipation and
    # elastic energy, each split into grain-wall and grain-grain pairs.
    is_wall = (valid & (j >= n)).astype(f)
    by_kind = jnp.stack([c.fx, c.fy, c.normal_dissipation, c.tangential_dissipation, c.elastic_energy]) @ \
        jnp.stack([is_wall, 1.0 - is_wall], 1)  # (5, 2): [wall, grain] per value
    # Depth of the deepest contact as a fraction of its contact distance R_i + R_j:
    # 0 = touching, 0.5 = the centre of one of two equal disks on the other's rim,
    # 1 = coincident centres.
    overlap = jnp.max(c.compression / (r_i + r_j), initial=0.0)
    return summed, by_kind, overlap


def _pair_sums_prefix(config: Config, mat: Material, size: int, table, i, j):
    """:func:`_pair_sums` over the first ``size`` slots (the rest are empty)."""
    return _pair_sums(config, mat, table, i[:size], j[:size])


def row_sums(rows):
    """Sums along the last axis of a stack of rows, as one matrix-vector product.

    On a CPU, XLA splits each reduction into two passes (a windowed one, then the rest):
    a product with a vector of ones is one fast operation for all rows at once.
    """
    return rows @ jnp.ones((rows.shape[-1],), rows.dtype)

