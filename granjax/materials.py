"""Grain materials an engineer names (steel, glass, nylon), mapped onto granjax's force law.

granjax's grains are the paper's disks; a particle damper's grains are spheres of radius R in
a one-layer (quasi-2D) cavity. A :class:`GrainMaterial` holds what a handbook gives: Young's
modulus E, Poisson's ratio nu, density rho (g/cm^3), Coulomb friction mu, and a coefficient of
restitution e measured at one impact speed. :func:`material_options` turns it into the
constants :func:`granjax.make_scene` and :func:`granjax.paper_scene` take (``modulus``,
``gamma_n``, ``gamma_s``, ``mu``); :func:`sphere_masses` gives the masses (``mass=``).

The mapping (docs/damper.md, "Materials"; CGS throughout):

- masses m = (4/3) pi rho R^3 (spheres); the moment of inertia stays the model's disk value
  m R^2 / 2 (a sphere's is 2/5 m R^2);
- normal force F_N = k (xi^{3/2} + c sqrt(xi) dxi/dt), k = (2/3) Y* sqrt(R_eff), the
  viscoelastic Hertz law of two spheres (Brilliantov et al. 1996) with Y* = E / (1 - nu^2)
  for two grains of one material (granjax's ``modulus``), c = (3/2) gamma_n / Y*;
- gamma_n chosen so that two grains of the reference radius meeting head-on at the
  reference speed v_ref rebound with the material's e: the clipped-force restitution depends
  only on D = c (k / m_eff)^{2/5} v^{1/5} (Ramirez et al. 1999), :func:`damping_for_restitution`
  inverts its Pade form (Mueller and Poeschel 2011), and gamma_n follows from D. e then
  varies with the impact speed as the model says (1 - e grows as v^{1/5}): it is matched at
  v_ref only;
- gamma_S = :data:`SHEAR_RATE_CONTACTS` / t_c, t_c the undamped Hertz contact time at v_ref: the
  contact-point slip relaxes at the rate 3 gamma_S, so 3 gamma_S t_c = 6 lets the Coulomb cap
  mu |F_N| govern an impact's friction (with the paper's gamma_S = 30 1/s and a stiff
  material's microsecond contacts the shear force would stay far below the cap).

``soften`` divides E by a factor and recomputes gamma_n and gamma_S, so that e at v_ref is
kept and the contacts last longer (a longer time step, deeper contacts).

JAX-free: only the standard library and numpy.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import Field, SceneError

HERTZ_TC = 3.218065  # t_c = HERTZ_TC (m_eff^2 / (k^2 v))^{1/5}, undamped Hertz
REFERENCE_SPEED = 100.0  # cm/s, the impact speed at which the presets' e is given
SHEAR_RATE_CONTACTS = 2.0  # gamma_S = this / t_c(v_ref): the slip of a viscous contact decays e^-6
# Below this e the Pade form is off the clipped-force restitution by more than 1e-3 (it is
# 5e-5 off at e = 0.89, 3e-4 at e = 0.80, 8e-4 at e = 0.70); no material under it is accepted.
MIN_RESTITUTION = 0.7
# Mueller and Poeschel (2011), Pade [1/4] of e(D) for the clipped force, in x = sqrt(D).
PADE_NUMERATOR = (1.0, 0.501086)
PADE_DENOMINATOR = (1.0, 0.501086, 1.15345, 0.577977, 0.532178)


def _number(name, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneError(Field(name), f" must be a number, got {value!r}", field=name)
    value = float(value)
    if not math.isfinite(value):
        raise SceneError(Field(name), f" must be finite, got {value}", field=name)
    return value


def _positive(name, value) -> float:
    value = _number(name, value)
    if not value > 0:
        raise SceneError(Field(name), f" must be positive, got {value:g}", field=name)
    return value


def _in_range(name, value, lo, hi, words, upper_open=False) -> float:
    value = _number(name, value)
    if not (lo <= value and (value < hi if upper_open else value <= hi)):
        raise SceneError(Field(name), f" must be {words}, got {value:g}", field=name)
    return value


@dataclasses.dataclass(frozen=True)
class GrainMaterial:
    """A grain material as a handbook gives it (CGS); checked when made.

    ``restitution`` is the coefficient of normal restitution of two grains of this material
    meeting head-on at ``restitution_speed`` (cm/s); ``mu`` the dry Coulomb friction
    between two grains.
    """

    name: str
    youngs_modulus: float  # E, dyn/cm^2 (1 GPa = 1e10 dyn/cm^2)
    poisson_ratio: float  # nu
    density: float  # rho, g/cm^3
    restitution: float  # e at restitution_speed
    mu: float
    restitution_speed: float = REFERENCE_SPEED  # cm/s
    source: str = ""

    def __post_init__(self):
        _positive("youngs_modulus", self.youngs_modulus)
        _positive("density", self.density)
        _positive("restitution_speed", self.restitution_speed)
        _in_range("poisson_ratio", self.poisson_ratio, 0.0, 0.5, "in [0, 0.5)", upper_open=True)
        _in_range("restitution", self.restitution, MIN_RESTITUTION, 1.0,
                  f"in [{MIN_RESTITUTION:g}, 1] (below {MIN_RESTITUTION:g} the Pade calibration is off by over 1e-3)")
        _in_range("mu", self.mu, 0.0, math.inf, "non-negative")

    @property
    def modulus(self) -> float:
        """Y* = E / (1 - nu^2), granjax's ``modulus`` for two grains of this material."""
        return self.youngs_modulus / (1.0 - self.poisson_ratio**2)

    def softened(self, factor: float) -> "GrainMaterial":
        """The same material with E divided by ``factor`` (e, mu and rho kept)."""
        factor = _positive("soften", factor)
        name = self.name if factor == 1.0 else f"{self.name}/{factor:g}"
        return dataclasses.replace(self, name=name, youngs_modulus=self.youngs_modulus / factor)

    def masses(self, radius) -> np.ndarray:
        """The masses of spheres of this material with radii ``radius`` (cm), g."""
        return sphere_masses(radius, self.density)


MATERIALS = {
    # E = 200 GPa, nu = 0.29: carbon / bearing steel (ASM Metals Handbook; AISI 52100
    # 190-210 GPa, 0.27-0.30, 7.81 g/cm^3); e about 0.9 for hardened steel balls near 1 m/s;
    # mu = 0.42, hard steel on hard steel, dry, kinetic (Marks' Standard Handbook).
    "steel": GrainMaterial("steel", 2.0e12, 0.29, 7.8, 0.90, 0.42, source=(
        "bearing steel: E 200 GPa, nu 0.29, rho 7.8 (ASM handbook); e ~0.9 at 1 m/s; mu 0.42 hard steel on "
        "hard steel, dry kinetic (Marks')")),
    # soda-lime glass: E = 63 GPa, nu = 0.23, rho = 2.5 (glass handbooks, 63-72 GPa, 0.21-0.23);
    # e = 0.97, mu = 0.092 measured on 3 mm glass spheres (Foerster, Louge, Chang, Allia,
    # Phys. Fluids 6, 1108 (1994)).
    "glass": GrainMaterial("glass", 6.3e11, 0.23, 2.5, 0.97, 0.092, source=(
        "soda-lime glass: E 63 GPa, nu 0.23, rho 2.5 (handbook); e 0.97, mu 0.092 for 3 mm glass spheres "
        "(Foerster et al., Phys. Fluids 6, 1108 (1994))")),
    # nylon 6/6: E = 3 GPa (2-4 GPa in polymer handbooks), nu = 0.39, rho = 1.14; e about 0.8
    # for nylon balls near 1 m/s (a polymer's e is the least certain of the three: measure it);
    # mu = 0.2, nylon on nylon, dry (handbook range 0.15-0.25).
    "nylon": GrainMaterial("nylon", 3.0e10, 0.39, 1.14, 0.80, 0.2, source=(
        "nylon 6/6: E 3 GPa, nu 0.39, rho 1.14 (polymer handbook); e ~0.8 at 1 m/s; mu 0.2 nylon on nylon, dry")),
}


def sphere_masses(radius, density) -> np.ndarray:
    """m = (4/3) pi rho R^3 for each radius (cm), ``density`` rho in g/cm^3: pass as
    ``granjax.make_scene(..., mass=sphere_masses(radius, rho))``.

    Args:
      radius: the radii, cm (positive, finite).
      density: rho, g/cm^3.

    Returns:
      the masses, g, a float64 array of the radii's shape.
    """
    density = _positive("density", density)
    radius = np.asarray(radius, dtype=np.float64)
    if not (radius.size and np.all(np.isfinite(radius)) and np.all(radius > 0)):
        raise SceneError(Field("radius"), " must be positive finite numbers", field="radius")
    return (4.0 / 3.0) * math.pi * density * radius**3


def pade_restitution(damping: float) -> float:
    """e(D) for the clipped force, Pade [1/4] in x = sqrt(D) (Mueller and Poeschel 2011)."""
    x = math.sqrt(damping)
    top = sum(c * x**k for k, c in enumerate(PADE_NUMERATOR))
    return top / sum(c * x**k for k, c in enumerate(PADE_DENOMINATOR))


def damping_for_restitution(restitution: float) -> float:
    """D with :func:`pade_restitution` (D) = ``restitution``: e(x) falls monotonically from 1
    at x = sqrt(D) = 0, so bisection on x (64 halvings: to the last bit)."""
    e = _in_range("restitution", restitution, MIN_RESTITUTION, 1.0, f"in [{MIN_RESTITUTION:g}, 1]")
    if e == 1.0:
        return 0.0
    lo, hi = 0.0, 1.0
    while pade_restitution(hi * hi) > e:
        hi *= 2.0
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pade_restitution(mid * mid) > e else (lo, mid)
    return (0.5 * (lo + hi)) ** 2


def pair_constants(material: GrainMaterial, radius: float) -> tuple:
    """(m_eff, R_eff, k) of two spheres of ``material`` and radius ``radius``:
    m_eff = m / 2, R_eff = R / 2, k = (2/3) Y* sqrt(R_eff).

    Args:
      material, radius: the :class:`GrainMaterial`; R, cm.

    Returns:
      (m_eff in g, R_eff in cm, k in dyn/cm^{3/2}).
    """
    radius = _positive("radius", radius)
    m = float(sphere_masses(radius, material.density))
    r_eff = 0.5 * radius
    return 0.5 * m, r_eff, (2.0 / 3.0) * material.modulus * math.sqrt(r_eff)


def max_compression(material: GrainMaterial, radius: float, speed: float) -> float:
    """The deepest compression xi_max = (5 m_eff v^2 / (4 k))^{2/5} of two such spheres meeting
    head-on at ``speed`` (undamped Hertz: an upper bound on the damped one), cm.

    Args:
      material, radius, speed: the :class:`GrainMaterial`; R, cm; v, cm/s.

    Returns:
      xi_max, cm.
    """
    m_eff, _, k = pair_constants(material, radius)
    return (5.0 * m_eff * _positive("speed", speed) ** 2 / (4.0 * k)) ** 0.4


def contact_time(material: GrainMaterial, radius: float, speed: float) -> float:
    """The undamped Hertz contact time 3.218065 (m_eff^2 / (k^2 v))^{1/5}, s.

    Args:
      material, radius, speed: the :class:`GrainMaterial`; R, cm; v, cm/s.

    Returns:
      t_c, s.
    """
    m_eff, _, k = pair_constants(material, radius)
    return HERTZ_TC * (m_eff**2 / (k**2 * _positive("speed", speed))) ** 0.2


def normal_damping(material: GrainMaterial, radius: float, speed: float) -> float:
    """gamma_n with which two spheres of ``radius`` meeting head-on at ``speed`` rebound with
    the material's e: D = c (k / m_eff)^{2/5} v^{1/5}, c = (3/2) gamma_n / Y*, solved for gamma_n.

    Args:
      material, radius, speed: the :class:`GrainMaterial`; R, cm; v, cm/s.

    Returns:
      gamma_n, in the units of :class:`granjax.Material`'s.
    """
    m_eff, _, k = pair_constants(material, radius)
    damping = damping_for_restitution(material.restitution)
    c = damping / ((k / m_eff) ** 0.4 * _positive("speed", speed) ** 0.2)
    return (2.0 / 3.0) * c * material.modulus


def material_by_name(name) -> GrainMaterial:
    """A preset of :data:`MATERIALS` by name (a :class:`GrainMaterial` is returned as it is)."""
    if isinstance(name, GrainMaterial):
        return name
    if not isinstance(name, str) or name not in MATERIALS:
        raise SceneError(Field("material"), f" must be one of {tuple(MATERIALS)} or a GrainMaterial, got {name!r}",
                         field="material")
    return MATERIALS[name]


def material_options(name, radius: float, *, soften: float = 1.0, v_ref=None) -> dict:
    """The material constants of granjax's model for grains of ``name`` (a preset's name or a
    :class:`GrainMaterial`) calibrated on two spheres of the reference radius ``radius`` (cm):
    ``{"modulus", "gamma_n", "gamma_s", "mu"}``, keyword arguments of
    :func:`granjax.make_scene` and :func:`granjax.paper_scene`.

    The masses are :func:`sphere_masses` (``mass=``).

    Args:
      name: a key of :data:`MATERIALS` or a :class:`GrainMaterial`.
      radius: the reference radius, cm.
      soften: E divided by this factor, gamma_n and gamma_S recomputed (e at ``v_ref`` kept).
      v_ref: the impact speed (cm/s) at which e is matched; default the material's
        ``restitution_speed``.

    Returns:
      {"modulus" (dyn/cm^2), "gamma_n" (as :class:`granjax.Material`'s), "gamma_s" (1/s), "mu"}.
    """
    material = material_by_name(name).softened(soften)
    speed = material.restitution_speed if v_ref is None else _positive("v_ref", v_ref)
    radius = _positive("radius", radius)
    return {
        "modulus": material.modulus,
        "gamma_n": normal_damping(material, radius, speed),
        "gamma_s": SHEAR_RATE_CONTACTS / contact_time(material, radius, speed),
        "mu": material.mu,
    }
