"""Making scenes: from explicit disks (:func:`make_scene`) or the paper's recipe
(:func:`paper_scene`), with every input checked before any compute, and the time-step rule.

A scene is described by small option objects, each a frozen dataclass of plain numbers:

- :class:`Material` the grains' material (eqs. 1-2): Y* = Y/(1-nu^2), gamma_n, gamma_S, mu,
  areal density;
- :class:`Container` the box: side L, its walls (rough, smooth or none), the wall disks;
- :class:`Drive` x(t) = A sin(2 pi f t): frequency f and amplitude A;
- :class:`Parts` which model parts a scene computes (gravity, friction, attraction, the
  shear force's m_eff): a scene without a part does not compute it;
- :class:`Numerics` how it is integrated: dtype, integrator, dt or its rule, records per
  cycle, the neighbour search and the fault limit.

``make_scene(..., material=Material(mu=0.3))`` and ``make_scene(..., mu=0.3)`` are the
same: a keyword that names a field of one of the objects sets that field (the objects'
field names are all distinct), so scripts can stay short.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax.numpy as jnp
import numpy as np

from .constants import (
    DEFAULT_INTEGRATOR,
    DEFAULT_STEPS_PER_CONTACT,
    DTYPES,
    GRAVITY,
    MAX_FILL,
    PAPER_BOX,
    PAPER_DENSITY,
    PAPER_GAMMA_N,
    PAPER_GAMMA_S,
    PAPER_MODULUS,
    PAPER_MU,
    PAPER_N_GRAINS,
    PAPER_RADII,
    fill_fraction,
)
from .errors import Field
from .integrators import SCHEMES, STABILITY_LIMIT
from .scene import (
    FLOAT32_MIN_SPACINGS,
    NEIGHBOR_MODES,
    WALL_KINDS,
    Config,
    Params,
    Scene,
    SceneError,
    require_x64,
    wide_dtype,
)
from .walls import wall_positions

INTEGRATORS = tuple(SCHEMES)  # granjax.constants.INTEGRATORS, see granjax.integrators
# Hertz: t_c = 3.218065 (m^2 / (k^2 v))^(1/5), k = (2/3) Y* sqrt(R_eff).
HERTZ_TC = 3.218065


@dataclasses.dataclass(frozen=True)
class Material:
    """The grains' material, eqs. (1)-(2); CGS."""

    modulus: float = PAPER_MODULUS  # Y* = Y/(1-nu^2), dyn/cm^2
    gamma_n: float = PAPER_GAMMA_N  # a Y/(1-nu^2): F_N damping term gamma_n sqrt(R_eff) sqrt(xi) dxi/dt
    gamma_s: float = PAPER_GAMMA_S  # 1/s (g/s with Parts.shear_mass False)
    mu: float = PAPER_MU  # Coulomb coefficient
    density: float = PAPER_DENSITY  # areal, g/cm^2: m = density pi R^2 unless masses are given


@dataclasses.dataclass(frozen=True)
class Container:
    """The square box [0, L]^2 and its walls.

    ``walls``: True or "rough" (the paper's): each side carries fixed disks of radius
    ``wall_radius`` spaced ``2 wall_radius + wall_gap`` apart (rounded so that a whole number
    fits a side), with a stiff flat ``backstop`` behind them; "smooth": flat frictionless Hertz
    walls, ``wall_stiffness`` times the grains' stiffness (Y* and gamma_n alike); False or
    "none": no container.
    """

    box_side: float = PAPER_BOX  # L, cm
    walls: object = True
    wall_radius: float = 1.0  # cm
    wall_gap: float = 0.0  # cm
    wall_stiffness: float = 1.0  # smooth walls only
    backstop: bool = True  # rough walls only


@dataclasses.dataclass(frozen=True)
class Drive:
    """The container's motion x(t) = A sin(2 pi f t)."""

    frequency: float = 0.0  # f, Hz
    amplitude: float = 0.0  # A, cm


@dataclasses.dataclass(frozen=True)
class Parts:
    """Which parts of the model a scene computes."""

    gravity: bool = True  # g downwards (-y)
    g: float = GRAVITY  # cm/s^2
    friction: bool = True  # the shear force, eq. (2), and rotation
    attractive: bool = False  # F_N < 0 allowed at the end of a contact (default: clipped at 0)
    shear_mass: bool = True  # F_S = gamma_S m_eff v_rel as eq. (2) writes it; False: gamma_S v_rel


@dataclasses.dataclass(frozen=True)
class Numerics:
    """How a scene is integrated.

    ``dt=None`` picks dt = t_c / ``steps_per_contact`` (:func:`time_step_rule`); with a drive
    it is then shortened so that a cycle is a whole number of steps, a multiple of
    ``records_per_cycle``. A dt above the integrator's stability bound is refused unless
    ``allow_unstable_dt``; a float32 scene whose container moves fewer than
    :data:`granjax.scene.FLOAT32_MIN_SPACINGS` float32 spacings a step is refused unless
    ``allow_coarse_float32``. ``fault_overlap``: the compression, as a fraction of
    R_i + R_j, at which a run stops (:class:`granjax.Config`).
    """

    dtype: str = "float32"
    integrator: str = DEFAULT_INTEGRATOR
    dt: Optional[float] = None
    steps_per_contact: float = DEFAULT_STEPS_PER_CONTACT
    allow_unstable_dt: bool = False
    allow_coarse_float32: bool = False
    records_per_cycle: int = 20
    neighbors: str = "list"  # "list" (jax-md cell list + pair list) or "all_pairs"
    skin: float = 0.6  # cm
    coarse_skin: float = 5.0  # cm
    fault_overlap: float = 0.9


OPTION_CLASSES = (Material, Container, Drive, Parts, Numerics)


def options(material=None, container=None, drive=None, parts=None, numerics=None, **fields) -> tuple:
    """(Material, Container, Drive, Parts, Numerics): the objects given (or the defaults),
    with ``fields`` set by name; an unknown name is a SceneError."""
    objects = [given if given is not None else cls() for given, cls in
               zip((material, container, drive, parts, numerics), OPTION_CLASSES)]
    for k, obj in enumerate(objects):
        names = {f.name for f in dataclasses.fields(obj)}
        mine = {key: fields.pop(key) for key in list(fields) if key in names}
        if mine:
            objects[k] = dataclasses.replace(obj, **mine)
    if fields:
        raise SceneError(f"unknown scene option(s): {', '.join(sorted(fields))}")
    return tuple(objects)


# --- time step ----------------------------------------------------------------


def hertz_contact_time(m_eff, r_eff, speed, modulus):
    """Duration of an undamped Hertz collision at normal speed ``speed``."""
    k = (2.0 / 3.0) * modulus * np.sqrt(r_eff)
    return HERTZ_TC * (m_eff**2 / (k**2 * speed)) ** 0.2


def hertz_max_compression(m_eff, r_eff, speed, modulus):
    k = (2.0 / 3.0) * modulus * np.sqrt(r_eff)
    return (5.0 * m_eff * speed**2 / (4.0 * k)) ** 0.4


def critical_pairs(radius, mass, wall_radius, walls):
    """(m_eff, r_eff) of the pairs with the shortest contact time.

    ``walls``: a bool (rough walls or none), one of :data:`WALL_KINDS`, or
    ("smooth", s) for smooth walls s times stiffer than the grains.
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


# --- input checks ---------------------------------------------------------------


def finite(name, value, *, positive=False, nonnegative=False):
    """``value`` as a finite float (positive or non-negative if asked), else a SceneError."""
    if isinstance(value, (bool, np.bool_)):
        raise SceneError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise SceneError(f"{name} must be finite, got {v}")
    if positive and v <= 0:
        raise SceneError(f"{name} must be positive, got {v}")
    if nonnegative and v < 0:
        raise SceneError(f"{name} must be non-negative, got {v}")
    return v


# What each value of a Params may be, as :func:`checked` and :func:`check_placement` check the
# options a scene is made from; the name a message gives it.
PARAMS_RULES = {"radius": ("radii", "positive"), "mass": ("masses", "positive"),
                "modulus": ("Y/(1-nu^2)", "positive"), "gamma_n": ("gamma_n", "nonnegative"),
                "gamma_s": ("gamma_s", "nonnegative"), "mu": ("mu", "nonnegative"),
                "g": ("gravity g", "nonnegative"), "amplitude": ("amplitude", "nonnegative"),
                "frequency": ("frequency", "nonnegative"), "box_side": ("box side", "positive"),
                "wall_radius": ("wall radius", "positive"), "dt": ("dt", "positive")}


def check_params(params: Params) -> None:
    """Refuse (SceneError), before any compute, parameters no scene could be made with: a NaN,
    an infinity, or a value below its range (Y* <= 0, a negative gamma_n, gamma_s, mu, ...).
    A scene's Params can be changed after :func:`make_scene` (``params.replace``); without
    this a bad material constant would first show as a run going unstable at the first contact."""
    for field, (name, rule) in PARAMS_RULES.items():
        v = np.asarray(getattr(params, field), np.float64).reshape(-1)
        bad = ~np.isfinite(v) | ((v <= 0) if rule == "positive" else (v < 0))
        if np.any(bad):
            value = float(v[np.argmax(bad)])
            what = "finite" if not math.isfinite(value) else rule.replace("nonneg", "non-neg")
            raise SceneError(f"the scene's {name} must be {what}, got {value:g}: a bad parameter, refused before "
                             f"the run")


def check_seed(seed) -> int:
    """A seed as a non-negative whole number (numpy's seed words), else a SceneError."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SceneError(f"seed must be a non-negative whole number, got {seed!r}")
    return int(seed)


def check_recipe_types(variant, n_grains, seed, radius_range) -> int:
    """Refuse (SceneError) arguments of :func:`paper_scene` of the wrong type: a variant not
    among :data:`VARIANTS`, a count of grains that is not a whole number (True included), a
    seed that is not a non-negative whole number, radii that are not a (min, max) pair.
    Returns the seed."""
    if not isinstance(variant, str) or variant not in VARIANTS:
        raise SceneError(f"variant must be one of {tuple(VARIANTS)}, got {variant!r}")
    if isinstance(n_grains, (bool, np.bool_)) or not isinstance(n_grains, (int, np.integer)):
        raise SceneError(Field("n_grains"), f" must be a positive integer, got {n_grains!r}", field="n_grains")
    if isinstance(radius_range, (str, bytes)) or not hasattr(radius_range, "__len__") or len(radius_range) != 2:
        raise SceneError(f"radius range must be (min, max), got {radius_range!r}")
    return check_seed(seed)


def check_placement(position, radius, mass, velocity, spin, box_side, wall_radius, wall_per_side):
    """Shapes, finite values, positive radii and masses, disks inside the container and not
    overlapping each other or the wall disks."""
    n = radius.shape[0]
    if position.shape != (n, 2):
        raise SceneError(f"positions must have shape ({n}, 2), got {position.shape}")
    if velocity.shape != (n, 2):
        raise SceneError(f"velocities must have shape ({n}, 2), got {velocity.shape}")
    if spin.shape != (n,):
        raise SceneError(f"spins must have shape ({n},), got {spin.shape}")
    if mass.shape != (n,):
        raise SceneError(f"masses must have shape ({n},), got {mass.shape}")
    for name, a in (("positions", position), ("radii", radius), ("masses", mass),
                    ("velocities", velocity), ("spins", spin)):
        if not np.all(np.isfinite(a)):
            raise SceneError(f"{name} contain NaN or infinite values")
    if np.any(radius <= 0):
        i = int(np.argmin(radius))
        raise SceneError(f"radii must be positive: disk {i} has radius {radius[i]}")
    if np.any(mass <= 0):
        i = int(np.argmin(mass))
        raise SceneError(f"masses must be positive: disk {i} has mass {mass[i]}")
    lo = position - radius[:, None]
    hi = position + radius[:, None]
    out = np.where(np.any(lo < 0, -1) | np.any(hi > box_side, -1))[0]
    if len(out):
        i = int(out[0])
        raise SceneError(
            f"disk {i} at {position[i].tolist()} (radius {radius[i]}) lies outside the "
            f"container [0, {box_side}]^2 ({len(out)} disks outside)"
        )
    # Grain-grain overlaps (O(N^2) in numpy; fine for the few thousand disks a scene holds).
    if n > 1:
        d = np.linalg.norm(position[:, None, :] - position[None, :, :], axis=-1)
        gap = d - (radius[:, None] + radius[None, :])
        np.fill_diagonal(gap, np.inf)
        i, j = np.unravel_index(np.argmin(gap), gap.shape)
        if gap[i, j] < 0:
            raise SceneError(
                f"initial disks {min(i, j)} and {max(i, j)} overlap by {-gap[i, j]:.3g} cm"
            )
    if wall_per_side:
        walls = np.asarray(wall_positions(box_side, wall_per_side))
        d = np.linalg.norm(position[:, None, :] - walls[None, :, :], axis=-1)
        gap = d - (radius[:, None] + wall_radius)
        i, j = np.unravel_index(np.argmin(gap), gap.shape)
        if gap[i, j] < 0:
            raise SceneError(
                f"initial disk {i} overlaps wall disk {j} by {-gap[i, j]:.3g} cm "
                f"(wall disks of radius {wall_radius} sit on the container sides)"
            )


def wall_kind(walls) -> str:
    """make_scene's ``walls`` argument as one of :data:`WALL_KINDS`."""
    if isinstance(walls, (bool, np.bool_)):
        return "rough" if walls else "none"
    if isinstance(walls, str) and walls in WALL_KINDS:
        return walls
    raise SceneError(f"walls must be True (rough), False (none) or one of {WALL_KINDS}, got {walls!r}")


def as_array(name, value):
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be numeric") from None


def round_up_2_digits(x: float) -> float:
    scale = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / scale - 1e-9) * scale


def contact_cutoff(radius, wall_radius: float, rough_walls: bool) -> float:
    """The contact cutoff: the largest R_i + R_j, a wall disk's radius included where the walls
    are rough, rounded up to two significant digits (:func:`make_config` says why)."""
    rmax = float(np.max(radius))
    reach = rmax + max(rmax, float(wall_radius)) if rough_walls else 2.0 * rmax
    return round_up_2_digits(reach)


# Parameters that may be 0 (no damping, no friction); every other one must be positive.
MAY_BE_ZERO = ("gamma_n", "gamma_s", "mu")


def check_value(name: str, value) -> float:
    """``value`` as a float if parameter ``name`` can take it (finite; positive, or >= 0 for
    :data:`MAY_BE_ZERO`), else a SceneError."""
    try:
        if isinstance(value, (bool, np.bool_)):
            raise TypeError
        value = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{name} = {value!r}: must be a number", field=name) from None
    if not (math.isfinite(value) and (value > 0 or (value == 0 and name in MAY_BE_ZERO))):
        rule = "non-negative" if name in MAY_BE_ZERO else "positive"
        raise SceneError(f"{name} = {value!r}: must be a finite {rule} number", field=name)
    return value


def with_parameter(scene: Scene, name: str, value: float) -> Scene:
    """``scene`` with parameter ``name`` set to ``value``, its disks (the start state) mapped.

    amplitude: A at fixed f. frequency: f at fixed A, dt rescaled so that a cycle keeps its
    number of steps. gamma_n, gamma_s, mu, modulus: the material constant. box_side: the
    wall-disk count fixed (their spacing stretches), grain positions scaled by L'/L.
    wall_radius: the wall disks' radius. radius_scale: every radius times s, masses times s^2
    (areal density), positions kept. The contact cutoff (:func:`contact_cutoff`) grows where
    radii do, and never shrinks (the scene keeps its neighbour list's shape).
    """
    p = scene.params
    value = check_value(name, value)
    if name in ("amplitude", "frequency"):
        changes = {name: jnp.asarray(value, p.amplitude.dtype)}
        if name == "frequency":
            if not scene.steps_per_cycle:
                raise SceneError("a frequency change needs a driven scene with the automatic dt")
            changes["dt"] = jnp.asarray(1.0 / (value * scene.steps_per_cycle), p.dt.dtype)
        return scene.replace(params=p.replace(**changes))
    if name in ("gamma_n", "gamma_s", "mu", "modulus"):
        return scene.replace(params=p.replace(**{name: jnp.asarray(value, getattr(p, name).dtype)}))
    if name == "box_side":
        ratio = value / float(p.box_side)
        return scene.replace(params=p.replace(box_side=jnp.asarray(value, p.box_side.dtype)),
                             position=np.asarray(scene.position) * ratio)
    if name == "wall_radius":
        config = _with_cutoff(scene, p.radius, value)
        return scene.replace(config=config, params=p.replace(wall_radius=jnp.asarray(value, p.wall_radius.dtype)))
    if name == "radius_scale":
        radius, mass = p.radius * value, p.mass * value**2
        config = _with_cutoff(scene, np.asarray(radius), float(p.wall_radius))
        return scene.replace(config=config, params=p.replace(radius=radius, mass=mass))
    raise SceneError(f"unknown parameter {name!r}")


def _with_cutoff(scene: Scene, radius, wall_radius) -> Config:
    """The scene's Config with the cutoff these radii need (kept where it is larger)."""
    cutoff = contact_cutoff(radius, wall_radius, scene.config.walls)
    return dataclasses.replace(scene.config, cutoff=max(scene.config.cutoff, cutoff))


def make_scene(position, radius, velocity=None, spin=None, mass=None, *, seed: Optional[int] = None,
               material: Optional[Material] = None, container: Optional[Container] = None,
               drive: Optional[Drive] = None, parts: Optional[Parts] = None, numerics: Optional[Numerics] = None,
               **fields) -> Scene:
    """A scene from explicit disks; every input is checked first.

    Positions and velocities are in the container frame (cm, cm/s), spins in rad/s. Masses
    default to ``density * pi * R^2``; moments of inertia are m R^2 / 2. The options are
    the objects of this module; ``fields`` set their fields by name (``mu=0.3``).
    """
    mat, box, drv, prt, num = checked(*options(material, container, drive, parts, numerics, **fields))
    disks = checked_disks(position, radius, velocity, spin, mass, mat, box)
    wall_per_side = walls_per_side(box)
    check_placement(*disks, box.box_side, box.wall_radius, wall_per_side)
    dt, steps_per_cycle = time_step(disks, box, drv, prt, num, mat.modulus)
    config = make_config(disks[1], box, prt, num, wall_per_side)
    return Scene(config=config, params=make_params(disks, mat, box, drv, prt, dt, config.jnp_dtype),
                 position=disks[0], velocity=disks[3], spin=disks[4], steps_per_cycle=steps_per_cycle,
                 seed=seed, records_per_cycle=num.records_per_cycle)


def checked(mat: Material, box: Container, drv: Drive, prt: Parts, num: Numerics) -> tuple:
    """The options with every number checked (finite, in range) and normalised."""
    if num.dtype not in DTYPES:
        raise SceneError(f"dtype must be one of {DTYPES}, got {num.dtype!r}")
    if num.dtype == "float64":
        require_x64("a float64 scene")
    if num.integrator not in INTEGRATORS:
        raise SceneError(f"integrator must be one of {INTEGRATORS}, got {num.integrator!r}")
    if num.neighbors not in NEIGHBOR_MODES:
        raise SceneError(f"neighbors must be one of {NEIGHBOR_MODES}, got {num.neighbors!r}")
    mat = Material(finite("Y/(1-nu^2)", mat.modulus, positive=True), finite("gamma_n", mat.gamma_n, nonnegative=True),
                   finite("gamma_s", mat.gamma_s, nonnegative=True), finite("mu", mat.mu, nonnegative=True),
                   finite("density", mat.density, positive=True))
    box = Container(finite("box side", box.box_side, positive=True), wall_kind(box.walls),
                    finite("wall radius", box.wall_radius, positive=True),
                    finite("wall gap", box.wall_gap, nonnegative=True),
                    finite("wall stiffness", box.wall_stiffness, positive=True), bool(box.backstop))
    drv = Drive(finite("frequency", drv.frequency, nonnegative=True),
                finite("amplitude", drv.amplitude, nonnegative=True))
    prt = Parts(bool(prt.gravity), finite("gravity g", prt.g, nonnegative=True), bool(prt.friction),
                bool(prt.attractive), bool(prt.shear_mass))
    skin = finite("skin", num.skin, positive=True)
    coarse_skin = finite("coarse skin", num.coarse_skin, positive=True)
    fault_overlap = finite("fault_overlap", num.fault_overlap, positive=True)
    if fault_overlap >= 1.0:
        raise SceneError(f"fault_overlap must be below 1 (coincident centres), got {fault_overlap}")
    if coarse_skin <= skin:
        raise SceneError(f"coarse_skin ({coarse_skin}) must exceed skin ({skin})")
    per_cycle = num.records_per_cycle
    if isinstance(per_cycle, bool) or not isinstance(per_cycle, (int, np.integer)) or per_cycle < 1:
        raise SceneError(f"records_per_cycle must be a whole number >= 1, got {per_cycle!r}")
    num = dataclasses.replace(num, steps_per_contact=finite("steps per contact", num.steps_per_contact, positive=True),
                              records_per_cycle=int(per_cycle), skin=skin, coarse_skin=coarse_skin,
                              fault_overlap=fault_overlap,
                              dt=None if num.dt is None else finite("dt", num.dt, positive=True))
    return mat, box, drv, prt, num


def checked_disks(position, radius, velocity, spin, mass, mat: Material, box: Container) -> tuple:
    """(position, radius, mass, velocity, spin) as float64 arrays of the right shapes."""
    radius = as_array("radii", radius).reshape(-1)
    n = radius.shape[0]
    if n < 1:
        raise SceneError("a scene needs at least one disk")
    position = as_array("positions", position)
    velocity = np.zeros((n, 2)) if velocity is None else as_array("velocities", velocity)
    spin = np.zeros(n) if spin is None else as_array("spins", spin).reshape(-1)
    mass = mat.density * np.pi * radius**2 if mass is None else as_array("masses", mass).reshape(-1)
    return position, radius, mass, velocity, spin


def walls_per_side(box: Container) -> int:
    """Wall disks a side: rounded to a whole number (wall disks never interact with each
    other, so a hair of overlap from the rounding is harmless); 0 without rough walls."""
    if box.walls != "rough":
        return 0
    return max(int(round(box.box_side / (2.0 * box.wall_radius + box.wall_gap))), 1)


def time_step(disks, box: Container, drv: Drive, prt: Parts, num: Numerics, modulus: float) -> tuple:
    """(dt, steps per drive cycle; 0 when a cycle is not a whole number of steps), checked
    against the integrator's stability bound and float32's resolution of the drive."""
    position, radius, mass, velocity, _ = disks
    omega = 2.0 * math.pi * drv.frequency
    impact = expected_impact_speed(drv.amplitude, omega, prt.gravity, prt.g, box.box_side, velocity)
    walls = ("smooth", box.wall_stiffness) if box.walls == "smooth" else box.walls
    dt_auto, dt_max, t_c = time_step_rule(radius, mass, modulus, box.wall_radius, walls,
                                          impact, num.steps_per_contact, num.integrator)
    steps_per_cycle, dt = 0, num.dt
    if dt is None:
        dt = dt_auto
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


def check_float32_resolution(drive_speed: float, dt: float, box_side: float, num: Numerics):
    """float32 positions are spaced 7.6e-6 cm near the far side of the paper's box: a float32
    scene whose container moves fewer than FLOAT32_MIN_SPACINGS of them a step at its peak
    speed A omega loses the dissipation of collisions at that speed (experiments/stability.py)."""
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


def make_config(radius, box: Container, prt: Parts, num: Numerics, wall_per_side: int) -> Config:
    """The static configuration. The contact cutoff (the largest R_i + R_j) is rounded up to
    two significant digits: it shapes the neighbour list, so scenes drawn with other seeds share
    one Config, one batch and one compiled program (a reach up to 10 % longer only adds
    candidate pairs, never drops one)."""
    # smooth walls are the backstop alone, by default with the grains' own stiffness
    flat = dict(backstop=True, backstop_stiffness=box.wall_stiffness) if box.walls == "smooth" else dict(
        backstop=bool(box.backstop and box.walls == "rough"))
    return Config(n_grains=radius.shape[0], wall_per_side=wall_per_side, gravity=prt.gravity, friction=prt.friction,
                  attractive=prt.attractive, dtype=num.dtype, integrator=num.integrator, neighbors=num.neighbors,
                  cutoff=contact_cutoff(radius, box.wall_radius, box.walls == "rough"), skin=num.skin, coarse_skin=num.coarse_skin,
                  fault_overlap=num.fault_overlap, shear_mass=prt.shear_mass, **flat)


def make_params(disks, mat: Material, box: Container, drv: Drive, prt: Parts, dt: float, dtype) -> Params:
    """The physical parameters as array leaves: the run's dtype, the drive float64 as asked."""
    _, radius, mass, _, _ = disks

    def arr(x):
        return jnp.asarray(x, dtype=dtype)

    return Params(radius=arr(radius), mass=arr(mass), modulus=arr(mat.modulus), gamma_n=arr(mat.gamma_n),
                  gamma_s=arr(mat.gamma_s), mu=arr(mat.mu), g=arr(prt.g),
                  amplitude=jnp.asarray(drv.amplitude, wide_dtype()),
                  frequency=jnp.asarray(drv.frequency, wide_dtype()),
                  box_side=arr(box.box_side), wall_radius=arr(box.wall_radius), dt=arr(dt))


def check_fill(n, radius_range, box_side):
    """Refuse, before any allocation, a fill that random sequential addition cannot place
    (more than :data:`granjax.constants.MAX_FILL` of the box)."""
    lo, hi = radius_range
    fill = fill_fraction(n, (lo, hi), box_side)
    if fill > MAX_FILL:
        raise SceneError(f"{n} disks of radii {lo:g}-{hi:g} cm would fill {fill:.0%} of a box of side "
                         f"{box_side:g} cm: at most {MAX_FILL:.0%} can be placed at random")


def random_disks(n, radius_range, box_side, margin, seed, *, gap=0.05, max_attempts=200_000):
    """Random non-overlapping disks in [margin, L - margin]^2 (random sequential addition).

    Radii are uniform in ``radius_range`` and placed largest first. Raises
    :class:`SceneError` when the fill cannot be placed.
    """
    rng = np.random.default_rng(seed)
    lo_r, hi_r = radius_range
    radius = rng.uniform(lo_r, hi_r, size=n)
    order = np.argsort(-radius)
    placed_pos = np.zeros((n, 2))
    placed_r = np.zeros(n)
    attempts = 0
    for count, i in enumerate(order):
        r = radius[i]
        lo, hi = margin + r, box_side - margin - r
        if hi <= lo:
            raise SceneError(f"a disk of radius {r:.3g} does not fit in the container")
        while True:
            attempts += 1
            if attempts > max_attempts:
                area = np.pi * np.sum(radius**2) / box_side**2
                raise SceneError(
                    f"cannot place {n} disks (area fraction {area:.1%}) in a box of side "
                    f"{box_side}: placed {count} after {max_attempts} attempts"
                )
            p = rng.uniform(lo, hi, size=2)
            if count == 0:
                break
            d = np.linalg.norm(placed_pos[:count] - p, axis=-1)
            if np.all(d >= placed_r[:count] + r + gap):
                break
        placed_pos[count] = p
        placed_r[count] = r
    inverse = np.empty(n, dtype=int)
    inverse[order] = np.arange(n)
    return placed_pos[inverse], radius


# Named readings of the paper where it is ambiguous (granjax.constants.VARIANT_NAMES, in that
# order); each is a set of scene options, never a constant tuned to match.
PAPER_FILL_GRAINS = 606  # 500 disks with R ~ U[0.6, 1.4] fill 16.5 % of the box; 606 fill 20 %
VARIANTS = {
    "literal": {},  # eqs. (1)-(3) as printed, rough walls of touching disks, 500 grains
    "shear_without_meff": {"shear_mass": False},  # F_S = gamma_S v_rel, gamma_S = 30 g/s
    "smooth_walls": {"walls": "smooth", "wall_stiffness": 10.0},  # flat walls, no wall disks
    "fill_20": {"n_grains": PAPER_FILL_GRAINS},  # the 20 % filling the paper quotes
    # a stiffer material: Y* = Y/(1 - nu^2) times 10 or 100, with gamma_n scaled alike (the
    # paper's a = gamma_n (1 - nu^2) / Y kept) or kept; dt follows the automatic rule
    "stiff_10": {"modulus": 10 * PAPER_MODULUS, "gamma_n": 10 * PAPER_GAMMA_N},
    "stiff_10_gamma_kept": {"modulus": 10 * PAPER_MODULUS},
    "stiff_100": {"modulus": 100 * PAPER_MODULUS, "gamma_n": 100 * PAPER_GAMMA_N},
}


def paper_scene(
    frequency: float = 20.0,
    velocity: Optional[float] = 600.0,
    amplitude: Optional[float] = None,
    *,
    n_grains: int = PAPER_N_GRAINS,
    radius_range=PAPER_RADII,
    box_side: float = PAPER_BOX,
    seed: int = 0,
    init_speed: float = 100.0,
    variant: str = "literal",
    **kwargs,
) -> Scene:
    """The scene of Saluena, Poeschel and Esipov (1999), in its "random fluidized" start.

    ``variant`` names a reading of the paper where it is ambiguous (:data:`VARIANTS`):
    "literal" (default), "shear_without_meff", "smooth_walls", "fill_20", "stiff_10",
    "stiff_10_gamma_kept", "stiff_100". A variant's
    options are defaults; keyword arguments given explicitly win.

    Give the drive by its velocity amplitude A omega (``velocity``, cm/s) or by
    its amplitude A (``amplitude``, cm), at ``frequency`` f (Hz).

    Initial state (the paper leaves it open; this is granjax's seeded recipe):
    radii uniform in ``radius_range``, centres placed by random sequential
    addition inside the wall disks (or the smooth walls) with a 0.05 cm gap, velocities Gaussian with
    standard deviation ``init_speed`` (cm/s) per component in the *lab* frame,
    no spin. (Lab frame: the drive then sweeps the grains near each wall, as when
    a shaker is switched on under a fluidized bed; drawn in the container frame
    the whole bed would slam into one wall at up to 2 A omega in the first half
    cycle.) Other keyword arguments go to :func:`make_scene`.
    """
    seed = check_recipe_types(variant, n_grains, seed, radius_range)
    chosen = dict(VARIANTS[variant])
    if "n_grains" in chosen and n_grains == PAPER_N_GRAINS:
        n_grains = chosen.pop("n_grains")
    chosen.pop("n_grains", None)
    kwargs = {**chosen, **kwargs}
    frequency = finite("frequency", frequency, nonnegative=True)
    omega = 2 * math.pi * frequency
    if amplitude is None:
        velocity = finite("velocity amplitude", velocity, nonnegative=True)
        if velocity > 0 and omega == 0:
            raise SceneError("a velocity amplitude needs a positive frequency")
        amplitude = velocity / omega if omega > 0 else 0.0
    amplitude = finite("amplitude", amplitude, nonnegative=True)
    if not isinstance(n_grains, (int, np.integer)) or n_grains < 1:
        raise SceneError(Field("n_grains"), f" must be a positive integer, got {n_grains!r}", field="n_grains")
    lo, hi = (finite("radius", r, positive=True) for r in radius_range)
    check_fill(n_grains, (lo, hi), finite("box side", box_side, positive=True))
    if hi < lo:
        raise SceneError(f"radius range must be (min, max), got {radius_range}")
    init_speed = finite("init_speed", init_speed, nonnegative=True)
    box_side = finite("box side", box_side, positive=True)
    kind = wall_kind(kwargs.get("walls", True))
    wall_radius = kwargs.get("wall_radius", 1.0)
    margin = {"rough": float(wall_radius) + 0.05, "smooth": 0.05, "none": 0.0}[kind]
    position, radius = random_disks(n_grains, (lo, hi), box_side, margin, seed)
    rng = np.random.default_rng([seed, 1])
    vel = rng.normal(0.0, init_speed, size=(n_grains, 2))
    # The random velocities are drawn in the lab frame; at t = 0 the container
    # moves at +A omega, so in the container frame every grain starts at -A omega.
    vel[:, 0] -= amplitude * omega
    return make_scene(
        position, radius, vel, np.zeros(n_grains), box_side=box_side,
        frequency=frequency, amplitude=amplitude, seed=seed, **kwargs,
    )
