"""The energy ledger of a state (:class:`Ledger`): the cumulative works the step integrates
(the walls' work on the grains in the lab frame, the inertial force's in the container frame,
the dissipation in contacts by kind) and the time integrals of sum m v^2, or their rates."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ._pytree import pytree_dataclass
from .scene import wide_dtype


LEDGER_FIELDS = (
    "wall_work",  # work of the walls on the grains, lab frame (estimate (i))
    "inertial_work",  # work of the inertial force -m x'' e_x, container frame
    "normal_gg",  # dissipated by normal damping, grain-grain
    "tangential_gg",  # dissipated by shear friction, grain-grain
    "normal_gw",  # dissipated by normal damping, grain-wall (wall disks, backstop, smooth walls)
    "tangential_gw",  # dissipated by shear friction, grain-wall
    "mv2_time",  # integral of sum_n m_n v_n^2 dt, container frame (denominator of eq. 4)
    "mv2_time_lab",  # the same with lab-frame velocities
    # What the container feels (granjax.damper): F(t), the force of the container on the grains
    # along the drive axis (minus the force of the grains on the container), integrated against
    # the drive's harmonics: whole-cycle integrals give its first harmonic exactly to O(dt^2).
    "force_sin",  # integral of F(t) sin(omega t) dt (in phase with the drive's displacement)
    "force_cos",  # integral of F(t) cos(omega t) dt (in phase with its velocity: the loss)
    "force_impulse",  # integral of F(t) dt (its mean: the grains' weight on a vertical drive)
)


@pytree_dataclass
class Ledger:
    """Cumulative works (erg) and force integrals (dyn s), or their rates (erg/s, dyn), in
    :func:`granjax.scene.wide_dtype` (float64 when JAX's 64-bit types are on).

    Stored as one vector ``values`` (..., 11) in the order of :data:`LEDGER_FIELDS`, read by
    name (``ledger.wall_work``): the step updates all fields with one operation instead of
    one each (on a CPU each small operation of the step costs about as much as its arithmetic).
    """

    values: jax.Array  # (..., len(LEDGER_FIELDS)) float64 (wide_dtype)

    @staticmethod
    def of(**fields):
        """A ledger from its fields by name (every field of LEDGER_FIELDS)."""
        return Ledger(jnp.stack([jnp.asarray(fields[k], wide_dtype()) for k in LEDGER_FIELDS], -1))

    @property
    def dissipated(self):
        return self.normal_gg + self.tangential_gg + self.normal_gw + self.tangential_gw

    @staticmethod
    def zeros():
        return Ledger(jnp.zeros((len(LEDGER_FIELDS),), wide_dtype()))


def _ledger_field(index):
    return property(lambda self: self.values[..., index])


for _index, _name in enumerate(LEDGER_FIELDS):
    setattr(Ledger, _name, _ledger_field(_index))
del _index, _name
