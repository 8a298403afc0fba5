"""The scene a damper engineer draws: a rectangular cavity on a shaken structure.

:func:`cavity_scene` places grains in a cavity of ``length`` along the drive and ``width``
across it (for a horizontal drive the width is the cavity's height), with smooth flat walls
of the grains' material (``wall_stiffness`` times it), a lid or an open top, driven along x
(across gravity, the paper's direction) or along y (vertically, along gravity). The grains are
spheres of a named material (:mod:`granjax.materials`: their masses (4/3) pi rho R^3 and
the two-sphere Hertz law) or of an explicit :class:`granjax.build.Material` with areal
masses; the fill is a number of grains, an area fraction or a mass ratio to a stated
structure mass (:func:`granjax.materials.grains_for_fill`). The start is granjax's seeded
recipe (random sequential addition, Gaussian velocities in the lab frame), as for the paper's
scene; :func:`granjax.paper_scene` stays the paper's square.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .build import Material, checked, drive_amplitude, finite, make_scene
from .build import options as scene_options
from .timestep import time_step
from .constants import GRAVITY
from .errors import SceneError
from .fill import grains_for_fill
from .materials import material_by_name, material_options
from .placement import check_seed, lab_frame_velocities, random_disks

AXES = ("x", "y")


def cavity_drive(frequency, velocity=None, amplitude=None, gamma=None, g=GRAVITY) -> tuple:
    """(f, A) from exactly one of the velocity amplitude A omega, the amplitude A or Gamma =
    A omega^2 / g at frequency f.

    Args:
      frequency: f, Hz.
      velocity, amplitude, gamma: A omega (cm/s), A (cm) or Gamma (dimensionless); one of them.
      g: gravity, cm/s^2 (Gamma's).

    Returns:
      (f, A), Hz and cm, checked (SceneError: not exactly one of the three, or a bad number).
    """
    given = [k for k, v in (("velocity", velocity), ("amplitude", amplitude), ("gamma", gamma)) if v is not None]
    if len(given) != 1:
        raise SceneError(f"give the drive by exactly one of velocity, amplitude or gamma, got "
                         f"{', '.join(given) or 'none'}", field="velocity")
    if gamma is not None:
        frequency = finite("frequency", frequency, positive=True)
        amplitude = finite("gamma", gamma, nonnegative=True) * g / (2 * math.pi * frequency) ** 2
    return drive_amplitude(frequency, velocity, amplitude)


def open_top_headroom(amplitude, omega, width, g=GRAVITY) -> float:
    """The room an open top leaves, in units of the cavity's height: twice the height a grain
    thrown up at twice the container's peak speed reaches, and at least 3 heights.

    Args:
      amplitude, omega: the drive's A (cm) and angular frequency (rad/s).
      width: the cavity's height H, cm (the unit of the headroom).
      g: gravity, cm/s^2 (0: 3 heights).

    Returns:
      the headroom, in heights (>= 3).
    """
    top = width + 4.0 * (amplitude * omega) ** 2 / g if g > 0 else 3.0 * width
    return max(3.0, top / width)


def cavity_scene(frequency: float = 30.0, velocity: Optional[float] = None, amplitude: Optional[float] = None, *,
                 gamma: Optional[float] = None, length: float = 4.0, width: float = 2.0, axis: str = "x",
                 lid: bool = True, headroom: Optional[float] = None, n_grains: Optional[int] = None,
                 fill_fraction: Optional[float] = None, mass_ratio: Optional[float] = None,
                 structure_mass: Optional[float] = None, radius_range=(0.1, 0.15), material="steel",
                 soften: float = 1.0, seed: int = 0, init_speed: float = 0.0, **kwargs):
    """A rectangular cavity of ``length`` (cm, along the drive) by ``width`` (cm, across it),
    driven along ``axis`` at ``frequency`` (Hz) by one of ``velocity`` (A omega, cm/s),
    ``amplitude`` (A, cm) or ``gamma`` (A omega^2 / g).

    Args:
      lid: a closed cavity (False: an open top).
      headroom: an open top's room in cavity heights (default :func:`open_top_headroom`).
      n_grains, fill_fraction, mass_ratio, structure_mass: the fill, one of the three (the
        mass ratio needs the structure's mass in g).
      radius_range: grain radii, uniform (cm).
      material: a preset name of :data:`granjax.materials.MATERIALS` (spheres; its e matched at
        the reference speed for two grains of the mean radius, as a handbook's e is quoted for
        the grains at hand), or a :class:`granjax.build.Material` (disks of its areal density).
      soften: divide a preset's modulus by this (its restitution kept), for a longer time step.
      seed, init_speed: the seeded start: positions by random sequential addition, velocities
        Gaussian in the lab frame (cm/s per component; default 0, the grains at rest in the
        lab, so that the time step, set by the drive, is the same for every seed and a design's
        members share one batch).
      kwargs: further :func:`granjax.make_scene` options (dtype, integrator, wall_stiffness, ...).

    Returns:
      a :class:`granjax.Scene`.
    """
    if axis not in AXES:
        raise SceneError(f"the drive axis must be x or y, got {axis!r}", field="axis")
    length, width = finite("length", length, positive=True), finite("width", width, positive=True)
    seed = check_seed(seed)
    frequency, amplitude = cavity_drive(frequency, velocity, amplitude, gamma, kwargs.get("g", GRAVITY))
    side, height = (length, width) if axis == "x" else (width, length)
    if isinstance(radius_range, (str, bytes)) or len(radius_range) != 2 or radius_range[1] < radius_range[0]:
        raise SceneError(f"radius range must be (min, max), got {radius_range!r}", field="radius_range")
    grain = _grain_material(material, soften, radius_range)
    n = _fill(grain, radius_range, side, height, n_grains, fill_fraction, mass_ratio, structure_mass)
    if not lid and headroom is None:
        headroom = open_top_headroom(amplitude, 2 * math.pi * frequency, height, kwargs.get("g", GRAVITY))
    lo, hi = (finite("radius", r, positive=True) for r in radius_range)
    position, radius = random_disks(n, (lo, hi), side, 0.05 * hi, seed, gap=0.05 * hi, box_height=height)
    velocity_0 = lab_frame_velocities(n, finite("init_speed", init_speed, nonnegative=True), seed,
                                      amplitude * 2 * math.pi * frequency, axis)
    options = dict(grain["options"], walls="smooth", box_side=side, height=height, lid=lid, axis=axis,
                   frequency=frequency, amplitude=amplitude, **({} if headroom is None else {"headroom": headroom}))
    options.setdefault("wall_stiffness", 1.0)
    # the neighbour lists' skins in grain sizes as the paper's (0.6 and 5 cm for R up to 1.4 cm)
    options.setdefault("skin", 0.45 * hi)
    options.setdefault("coarse_skin", 3.5 * hi)
    mass = grain["masses"](radius)
    options = {**options, **kwargs}
    if options.get("dt") is None:  # the automatic step, the same for every seed
        options["dt"] = seed_free_dt((lo, hi), grain["masses"], options)
    return make_scene(position, radius, velocity_0, np.zeros(n), mass, seed=seed, **options)


def seed_free_dt(radius_range, masses, options: dict) -> float:
    """The automatic time step of a cavity from its radius range (the lightest pair two grains
    of the smallest radius, the heaviest the largest) rather than from the radii a seed drew:
    every seed and every design of one grain size gets the same dt, so their members share a
    batch and a compiled program.

    Args:
      radius_range: (R_min, R_max), cm.
      masses: the grains' masses (g) from their radii, a function of a radius array.
      options: :func:`granjax.make_scene`'s options of the cavity.

    Returns:
      dt, s.
    """
    radius = np.array([radius_range[0], radius_range[1]], np.float64)
    mat, box, drv, prt, num = checked(*scene_options(**options))
    disks = (np.zeros((2, 2)), radius, masses(radius), np.zeros((2, 2)), np.zeros(2))
    return time_step(disks, box, drv, prt, num, mat)[0]


def _grain_material(material, soften, radius_range) -> dict:
    """make_scene's material options, the grains' masses (a function of the radii) and their
    3D density (None for the areal disks of an explicit Material)."""
    if isinstance(material, Material):
        if soften != 1.0:
            raise SceneError("soften applies to a named material (granjax.materials)", field="soften")
        fields = {k: getattr(material, k) for k in ("modulus", "gamma_n", "gamma_s", "mu", "density")}
        return {"options": fields, "masses": lambda r: material.density * np.pi * r**2, "density": None}
    grain = material_by_name(material)
    reference = 0.5 * (radius_range[0] + radius_range[1])  # calibrated on two grains of the mean radius
    return {"options": material_options(grain, reference, soften=soften), "masses": grain.masses,
            "density": grain.density}


def _fill(grain, radius_range, side, height, n_grains, fill_fraction, mass_ratio, structure_mass) -> int:
    """The number of grains from the fill as given (:func:`granjax.fill.grains_for_fill`)."""
    if mass_ratio is not None and grain["density"] is None:
        raise SceneError("a mass ratio needs a named grain material (spheres of known density)", field="mass_ratio")
    return grains_for_fill(radius_range, side, height, n_grains=n_grains, fill_fraction=fill_fraction,
                           mass_ratio=mass_ratio, structure_mass=structure_mass, density=grain["density"])
