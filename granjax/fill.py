"""How many grains: a damper's fill given as an engineer gives it.

:func:`grains_for_fill` turns exactly one of a grain count, an area fill fraction or a mass
ratio (grain mass over the structure's mass) into a number of grains of radii uniform in a
range, for a cavity of inner ``length`` x ``height`` (cm; granjax's container is square:
length = height = the side its grains can occupy, ``granjax.constants.paper_box_inside``):

- fill fraction phi = N pi <R^2> / (length height), <R^2> = (lo^2 + lo hi + hi^2) / 3;
- mass ratio = N <m> / M_structure, <m> = (4/3) pi rho <R^3> (spheres of density rho,
  g/cm^3), <R^3> = (lo + hi)(lo^2 + hi^2) / 4 (:func:`mean_cube_radius`).

N is rounded to the nearest whole grain. A fill above what random sequential addition can
place (:data:`granjax.constants.MAX_FILL` of the area) is refused with the largest fill that
can be placed, in the terms the fill was given in. JAX-free: the standard library only.
"""
from __future__ import annotations

import math
import numbers

from .constants import MAX_FILL, mean_disk_area
from .errors import Field, SceneError

FILL_MODES = ("n_grains", "fill_fraction", "mass_ratio")


def _positive(name, value) -> float:
    """``value`` as a positive finite float, else a one-line SceneError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneError(Field(name), f" must be a positive number, got {value!r}", field=name)
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise SceneError(Field(name), f" must be a positive finite number, got {value:g}", field=name)
    return value


def _radius_range(radius_range) -> tuple:
    try:
        lo, hi = radius_range
    except (TypeError, ValueError):
        raise SceneError(Field("radius_range"), f" must be (min, max), got {radius_range!r}",
                         field="radius_range") from None
    lo, hi = _positive("radius_range", lo), _positive("radius_range", hi)
    if hi < lo:
        raise SceneError(Field("radius_range"), f" must be (min, max), got ({lo:g}, {hi:g})", field="radius_range")
    return lo, hi


def mean_cube_radius(radius_range) -> float:
    """<R^3> of radii uniform in ``radius_range`` = (lo, hi): (hi^4 - lo^4) / (4 (hi - lo)),
    written (lo + hi)(lo^2 + hi^2) / 4 so that lo = hi needs no special case; cm^3."""
    lo, hi = _radius_range(radius_range)
    return (lo + hi) * (lo * lo + hi * hi) / 4.0


def mean_sphere_mass(radius_range, density) -> float:
    """<m> = (4/3) pi rho <R^3> of spheres of density rho (g/cm^3), radii uniform in the range; g.

    Args:
      radius_range, density: (R_min, R_max) in cm; rho, g/cm^3.

    Returns:
      <m>, g.
    """
    return (4.0 / 3.0) * math.pi * _positive("density", density) * mean_cube_radius(radius_range)


def _one_mode(given: dict) -> str:
    chosen = [name for name in FILL_MODES if given[name] is not None]
    if len(chosen) != 1:
        what = "none" if not chosen else " and ".join(chosen)
        raise SceneError("give exactly one of ", Field("n_grains"), ", ", Field("fill_fraction"), " or ",
                         Field("mass_ratio"), f" (got {what})", field=FILL_MODES if not chosen else tuple(chosen))
    return chosen[0]


def _grain_count(n_grains) -> int:
    if isinstance(n_grains, bool) or not isinstance(n_grains, numbers.Integral) or n_grains < 1:
        raise SceneError(Field("n_grains"), f" must be a positive integer, got {n_grains!r}", field="n_grains")
    return int(n_grains)


def _nearest_count(mode, value, exact) -> int:
    n = int(math.floor(exact + 0.5))
    if n < 1:
        raise SceneError(Field(mode), f" = {value:g} is {exact:.3g} grains: less than one grain", field=mode)
    return n


def grains_for_fill(radius_range, length, height, *, n_grains=None, fill_fraction=None, mass_ratio=None,
                    structure_mass=None, density=None) -> int:
    """The number of grains of radii uniform in ``radius_range`` (cm) for a cavity of inner
    ``length`` x ``height`` (cm), from exactly one of ``n_grains``, ``fill_fraction`` and
    ``mass_ratio``.

    Args:
      radius_range: (R_min, R_max), cm.
      length, height: the cavity's inner extent, cm.
      n_grains: the count itself (checked against the densest fill).
      fill_fraction: the area fraction N pi <R^2> / (length height).
      mass_ratio: N <m> / ``structure_mass`` (g), <m> = (4/3) pi ``density`` <R^3>.
      structure_mass, density: the structure's mass (g) and the grains' density rho (g/cm^3),
        for ``mass_ratio``.

    Returns:
      the count N, an int.

    Raises:
      SceneError: (one line, ``field`` the option) for two or none of the three, a mass ratio
        without a structure mass or density, a number not positive and finite, or a fill above
        :data:`granjax.constants.MAX_FILL` of the area (the message gives the largest that can be
        placed, in the same terms).
    """
    mode = _one_mode({"n_grains": n_grains, "fill_fraction": fill_fraction, "mass_ratio": mass_ratio})
    radius_range = _radius_range(radius_range)
    area = _positive("length", length) * _positive("height", height)
    disk_area = mean_disk_area(radius_range)
    grain_share = None  # <m> / structure_mass: what one grain adds to the mass ratio
    if mode == "n_grains":
        n = _grain_count(n_grains)
    elif mode == "fill_fraction":
        value = _positive("fill_fraction", fill_fraction)
        n = _nearest_count(mode, value, value * area / disk_area)
    else:
        value = _positive("mass_ratio", mass_ratio)
        grain_share = _grain_share(radius_range, structure_mass, density)
        n = _nearest_count(mode, value, value / grain_share)
    _check_placeable(mode, n, radius_range, area, disk_area, grain_share)
    return n


def _grain_share(radius_range, structure_mass, density) -> float:
    """<m> / structure_mass, after the refusal of a mass ratio without either."""
    for name, value, unit in (("structure_mass", structure_mass, "g"), ("density", density, "the grains' rho, g/cm^3")):
        if value is None:
            raise SceneError(Field("mass_ratio"), " needs ", Field(name), f" ({unit})", field=name)
    return mean_sphere_mass(radius_range, density) / _positive("structure_mass", structure_mass)


def _check_placeable(mode, n, radius_range, area, disk_area, grain_share) -> None:
    """Refuse ``n`` grains that would fill more than MAX_FILL of ``area``; the message gives the
    largest fill that can be placed in the terms of ``mode``."""
    fill = n * disk_area / area
    if fill <= MAX_FILL:
        return
    most = int(MAX_FILL * area / disk_area)
    largest = {"n_grains": f"at most n_grains = {most}",
               "fill_fraction": f"at most fill_fraction = {MAX_FILL:g}",
               "mass_ratio": f"at most mass_ratio = {most * (grain_share or 0.0):.4g} ({most} grains)"}[mode]
    lo, hi = radius_range
    raise SceneError(Field(mode), f" asks for {n} grains of radii {lo:g}-{hi:g} cm, {fill:.1%} of the "
                     f"{area:g} cm^2 cavity: random placement fills at most {MAX_FILL:.0%}, {largest}", field=mode)
