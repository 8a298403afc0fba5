"""The force of one contact, eqs. (1)-(3) of Saluena, Poeschel and Esipov (1999).

Every function here is written for one contact and broadcasts over any shape
(the simulator calls it on the whole pair list at once). Vectors are passed as
separate x and y components.

Conventions (CGS: cm, g, s).
- ``n`` is the unit vector from disk j to disk i; compression
  xi = R_i + R_j - |r_i - r_j|, so d(xi)/dt = -(v_i - v_j) . n.
- ``t`` = (n_y, -n_x) is the shear direction n^S; with it the relative velocity
  of the contact point is eq. (3):
  v_rel = (v_i - v_j) . t + R_i Omega_i + R_j Omega_j.
- The force on i is F_N n - F_S t and on j its opposite; the torque on i is
  -R_i F_S and on j -R_j F_S: friction opposes slip at the contact point, for
  i and for j.

Normal force, eq. (1), viscoelastic Hertz (Brilliantov et al. 1996):
    F_N = sqrt(R_eff) * (Y* (2/3) xi^{3/2} + gamma_n sqrt(xi) dxi/dt),
with Y* = Y/(1-nu^2) and gamma_n = a Y*. By default F_N is clipped at 0 (the
disks part when the force would turn attractive); ``attractive=True`` keeps the
literal formula until xi = 0.
Shear force, eq. (2):  F_S = sgn(v_rel) min(gamma_S m_eff |v_rel|, mu |F_N|),
written as clip(gamma_S m_eff v_rel, -mu|F_N|, mu|F_N|), which is the same
function and has a gradient everywhere.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# Below this compression (cm) the derivative of sqrt(xi) is held at its value
# here, so gradients stay finite in the first instant of a contact; the force
# itself is exact. 1e-10 cm is far below any compression the dynamics resolve.
_SQRT_GRAD_FLOOR = 1e-10


@jax.custom_jvp
def safe_sqrt(x):
    """sqrt(x) for x >= 0 whose derivative is bounded near x = 0."""
    return jnp.sqrt(x)


@safe_sqrt.defjvp
def _safe_sqrt_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = jnp.sqrt(x)
    floor = jnp.asarray(_SQRT_GRAD_FLOOR, dtype=y.dtype)
    return y, dx * 0.5 / jnp.sqrt(jnp.maximum(x, floor))


class Material(NamedTuple):
    """The constants of eqs. (1)-(2); array leaves (traceable)."""

    modulus: jax.Array  # Y / (1 - nu^2), dyn/cm^2
    gamma_n: jax.Array  # a Y / (1 - nu^2), dyn s / cm^2
    gamma_s: jax.Array  # 1/s
    mu: jax.Array  # Coulomb friction coefficient


class ContactResult(NamedTuple):
    fx: jax.Array  # force on disk i, x component (disk j feels -F)
    fy: jax.Array
    shear_force: jax.Array  # F_S; the torque on i is -R_i F_S and on j is -R_j F_S
    normal_force: jax.Array  # F_N (after clipping)
    compression: jax.Array  # xi, zero where not touching
    elastic_energy: jax.Array  # (4/15) Y* sqrt(R_eff) xi^{5/2}
    normal_dissipation: jax.Array  # rate of work lost to normal damping, >= 0
    tangential_dissipation: jax.Array  # rate of work lost to shear friction, >= 0


def normal_force(xi, xi_dot, r_eff, material: Material, attractive: bool = False):
    """Eq. (1). Returns (F_N, elastic part F_el). ``xi`` must be >= 0."""
    sqrt_xi = safe_sqrt(xi)
    sqrt_r = jnp.sqrt(r_eff)
    f_el = sqrt_r * material.modulus * (2.0 / 3.0) * xi * sqrt_xi
    f_n = f_el + sqrt_r * material.gamma_n * sqrt_xi * xi_dot
    if not attractive:
        f_n = jnp.maximum(f_n, 0.0)
    return f_n, f_el


def shear_force(v_rel, f_n, m_eff, material: Material):
    """Eq. (2): viscous shear force capped by Coulomb, signed like v_rel."""
    cap = material.mu * jnp.abs(f_n)
    return jnp.clip(material.gamma_s * m_eff * v_rel, -cap, cap)


def elastic_energy(xi, r_eff, material: Material):
    """Potential of the Hertz force: integral of F_el d(xi)."""
    return (4.0 / 15.0) * material.modulus * jnp.sqrt(r_eff) * xi**2 * safe_sqrt(xi)


def disk_contact(
    dx,
    dy,
    dvx,
    dvy,
    spin_i,
    spin_j,
    radius_i,
    radius_j,
    m_eff,
    valid,
    material: Material,
    *,
    friction: bool = True,
    attractive: bool = False,
) -> ContactResult:
    """Force on disk i from disk j, with its energy bookkeeping.

    (dx, dy) = r_i - r_j and (dvx, dvy) = v_i - v_j, as separate component
    arrays (faster on CPUs than a trailing axis of 2); ``valid`` masks empty
    slots. Wall disks enter as disks of infinite mass (m_eff = m_i), no spin.
    """
    d2 = jnp.where(valid, dx * dx + dy * dy, 1.0)  # empty slots: no division by zero
    dist = jnp.sqrt(d2)
    nx, ny = dx / dist, dy / dist
    xi_raw = radius_i + radius_j - dist
    touching = valid & (xi_raw > 0)
    xi = jnp.where(touching, xi_raw, 0.0)
    xi_dot = -(dvx * nx + dvy * ny)
    r_eff = radius_i * radius_j / (radius_i + radius_j)

    f_n, f_el = normal_force(xi, xi_dot, r_eff, material, attractive)  # eq. (1)
    f_n = jnp.where(touching, f_n, 0.0)
    f_el = jnp.where(touching, f_el, 0.0)
    # Work bookkeeping: d(KE + U)/dt = -(F_N - F_el) xi_dot - F_S v_rel.
    normal_dissipation = (f_n - f_el) * xi_dot

    if friction:
        # shear direction t = (n_y, -n_x); eq. (3)
        v_rel = dvx * ny - dvy * nx + radius_i * spin_i + radius_j * spin_j
        f_s = jnp.where(touching, shear_force(v_rel, f_n, m_eff, material), 0.0)  # eq. (2)
        tangential_dissipation = f_s * v_rel
    else:
        f_s = jnp.zeros_like(f_n)
        tangential_dissipation = f_s

    return ContactResult(
        fx=f_n * nx - f_s * ny,  # F_N n - F_S t
        fy=f_n * ny + f_s * nx,
        shear_force=f_s,
        normal_force=f_n,
        compression=xi,
        elastic_energy=jnp.where(touching, elastic_energy(xi, r_eff, material), 0.0),
        normal_dissipation=normal_dissipation,
        tangential_dissipation=tangential_dissipation,
    )


def plane_contact(xi_raw, xi_dot, radius, material: Material, attractive: bool = False):
    """Normal Hertz force of a disk on a flat half-space (R_eff = R), eq. (1).

    Used for the backstop behind the rough wall and for smooth walls. Returns (F_N, elastic energy,
    dissipation rate); F_N pushes the disk away from the plane.
    """
    touching = xi_raw > 0
    xi = jnp.where(touching, xi_raw, 0.0)
    f_n, f_el = normal_force(xi, xi_dot, radius, material, attractive)
    f_n = jnp.where(touching, f_n, 0.0)
    f_el = jnp.where(touching, f_el, 0.0)
    energy = jnp.where(touching, elastic_energy(xi, radius, material), 0.0)
    return f_n, energy, (f_n - f_el) * xi_dot
