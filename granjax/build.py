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
    MAX_FILL,  # noqa: F401  (re-exported)
    PAPER_BOX,
    PAPER_DENSITY,
    PAPER_GAMMA_N,
    PAPER_GAMMA_S,
    PAPER_MODULUS,
    PAPER_MU,
    PAPER_N_GRAINS,
    PAPER_RADII,
)
from .checks import MAY_BE_ZERO, PARAMS_RULES, as_array, check_params, check_value, finite  # noqa: F401  (re-exported)
from .errors import Field
from .integrators import SCHEMES
from .placement import check_fill, check_placement, check_seed, random_disks  # noqa: F401  (re-exported)
from .placement import lab_frame_velocities, recipe_margin, wall_kind, walls_per_side
from .scene import NEIGHBOR_MODES, Config, Params, Scene, SceneError, require_x64, wide_dtype
# the time-step rule, re-exported
from .timestep import HERTZ_TC, critical_pairs, expected_impact_speed, hertz_contact_time  # noqa: F401
from .timestep import hertz_max_compression, time_step, time_step_rule  # noqa: F401

INTEGRATORS = tuple(SCHEMES)  # granjax.constants.INTEGRATORS, see granjax.integrators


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
    """The box [0, L] x [0, H] and its walls: the paper's square (``height`` None: H = L) or a
    rectangular cavity.

    ``walls``: True or "rough" (the paper's): each side carries fixed disks of radius
    ``wall_radius`` spaced ``2 wall_radius + wall_gap`` apart (rounded so that a whole number
    fits a side), with a stiff flat ``backstop`` behind them; "smooth": flat frictionless Hertz
    walls, ``wall_stiffness`` times the grains' stiffness (Y* and gamma_n alike); False or
    "none": no container. Rough walls are the paper's square's: a rectangle (``height`` not
    L) or an open top (``lid`` False) has smooth walls. ``headroom``: with an open top, how
    high (in units of H) a grain may fly before the run stops (the neighbour grid covers it).
    """

    box_side: float = PAPER_BOX  # L, cm: the extent along x
    walls: object = True
    wall_radius: float = 1.0  # cm
    wall_gap: float = 0.0  # cm
    wall_stiffness: float = 1.0  # smooth walls only
    backstop: bool = True  # rough walls only
    height: Optional[float] = None  # H, cm: the extent along y (None: L, a square)
    lid: bool = True  # False: no top wall
    headroom: float = 3.0  # open top only: a grain above headroom * H is outside (a fault)


@dataclasses.dataclass(frozen=True)
class Drive:
    """The container's motion x(t) = A sin(2 pi f t) along ``axis``: "x" (the paper's,
    across gravity) or "y" (vertical: along gravity)."""

    frequency: float = 0.0  # f, Hz
    amplitude: float = 0.0  # A, cm
    axis: str = "x"


DRIVE_AXES = {"x": (1.0, 0.0), "y": (0.0, 1.0)}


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
    with ``fields`` set by name; an unknown name is a SceneError.

    Args:
      material, container, drive, parts, numerics, fields: the objects (None: a default); fields by name.

    Returns:
      the five option objects, in that order.
    """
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


# --- input checks ---------------------------------------------------------------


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


def round_up_2_digits(x: float) -> float:
    scale = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / scale - 1e-9) * scale


def contact_cutoff(radius, wall_radius: float, rough_walls: bool) -> float:
    """The contact cutoff: the largest R_i + R_j, a wall disk's radius included where the walls
    are rough, rounded up to two significant digits (:func:`make_config` says why)."""
    rmax = float(np.max(radius))
    reach = rmax + max(rmax, float(wall_radius)) if rough_walls else 2.0 * rmax
    return round_up_2_digits(reach)


def with_parameter(scene: Scene, name: str, value: float) -> Scene:
    """``scene`` with parameter ``name`` set to ``value``, its disks (the start state) mapped.

    amplitude: A at fixed f. frequency: f at fixed A, dt rescaled so that a cycle keeps its
    number of steps. gamma_n, gamma_s, mu, modulus: the material constant. box_side: the
    wall-disk count fixed (their spacing stretches), grain positions scaled by L'/L.
    wall_radius: the wall disks' radius. radius_scale: every radius times s, masses times s^2
    (areal density), positions kept. length, width: a cavity's extent along the drive and
    across it (smooth walls only; positions along that direction scaled). The contact cutoff
    (:func:`contact_cutoff`) grows where radii do, and never shrinks (the scene keeps its
    neighbour list's shape).

    Args:
      scene, name, value: the scene; one of the names above; its new value (CGS: cm, Hz, ...).

    Returns:
      the changed :class:`granjax.Scene` (an unknown name or a bad value: SceneError).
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
        return scene.replace(params=p.replace(box_side=jnp.asarray(value, p.box_side.dtype),
                                              box_height=jnp.asarray(float(p.box_height) * ratio, p.box_height.dtype)),
                             position=np.asarray(scene.position) * ratio)
    if name in ("length", "width"):
        return _with_extent(scene, name, value)
    if name == "wall_radius":
        config = _with_cutoff(scene, p.radius, value)
        return scene.replace(config=config, params=p.replace(wall_radius=jnp.asarray(value, p.wall_radius.dtype)))
    if name == "radius_scale":
        radius, mass = p.radius * value, p.mass * value**2
        config = _with_cutoff(scene, np.asarray(radius), float(p.wall_radius))
        return scene.replace(config=config, params=p.replace(radius=radius, mass=mass))
    raise SceneError(f"unknown parameter {name!r}")


def cavity_axis(scene: Scene, name: str) -> int:
    """The coordinate (0: x, 1: y) a cavity's ``length`` (along the drive) or ``width``
    (across it) runs along."""
    along = int(float(np.asarray(scene.params.drive_axis)[1]) > 0.5)
    return along if name == "length" else 1 - along


def _with_extent(scene: Scene, name: str, value: float) -> Scene:
    """The cavity stretched to ``value`` along its length or width, the grains' coordinates
    along it scaled alike (rough walls are the paper's square's: refused)."""
    if scene.config.walls:
        raise SceneError(f"{name} changes a cavity with smooth walls; the rough-walled square changes by box_side",
                         field=name)
    p, k = scene.params, cavity_axis(scene, name)
    field = ("box_side", "box_height")[k]
    position = np.array(scene.position, np.float64)
    position[:, k] *= value / float(getattr(p, field))
    return scene.replace(params=p.replace(**{field: jnp.asarray(value, getattr(p, field).dtype)}), position=position)


def _with_cutoff(scene: Scene, radius, wall_radius) -> Config:
    """The scene's Config with the cutoff these radii need (kept where it is larger)."""
    cutoff = contact_cutoff(radius, wall_radius, scene.config.walls)
    return dataclasses.replace(scene.config, cutoff=max(scene.config.cutoff, cutoff))


def make_scene(position, radius, velocity=None, spin=None, mass=None, *, seed: Optional[int] = None,
               material: Optional[Material] = None, container: Optional[Container] = None,
               drive: Optional[Drive] = None, parts: Optional[Parts] = None, numerics: Optional[Numerics] = None,
               **fields) -> Scene:
    """A scene from explicit disks; every input is checked first (SceneError, one line).

    Args:
      position: (N, 2) centres, cm, container frame.
      radius: (N,) radii, cm.
      velocity, spin: (N, 2) cm/s, container frame, and (N,) rad/s (None: at rest).
      mass: (N,) g (None: ``density * pi * R^2``); moments of inertia are m R^2 / 2.
      seed: the seed the disks were drawn with, kept with the scene.
      material, container, drive, parts, numerics: the option objects of this module.
      fields: their fields by name (``mu=0.3``).

    Returns:
      the checked :class:`granjax.Scene`, its dt set (:class:`Numerics`).
    """
    mat, box, drv, prt, num = checked(*options(material, container, drive, parts, numerics, **fields))
    disks = checked_disks(position, radius, velocity, spin, mass, mat, box)
    wall_per_side = walls_per_side(box)
    check_placement(*disks, box.box_side, box.wall_radius, wall_per_side, box_height=box.height)
    dt, steps_per_cycle = time_step(disks, box, drv, prt, num, mat)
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
    box = checked_container(box)
    if drv.axis not in DRIVE_AXES:
        raise SceneError(f"the drive axis must be one of {', '.join(DRIVE_AXES)}, got {drv.axis!r}", field="axis")
    drv = Drive(finite("frequency", drv.frequency, nonnegative=True),
                finite("amplitude", drv.amplitude, nonnegative=True), drv.axis)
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


def checked_container(box: Container) -> Container:
    """The container's numbers checked; the height given (H = L for the square); rough walls
    only on a closed square."""
    side = finite("box side", box.box_side, positive=True)
    height = side if box.height is None else finite("box height", box.height, positive=True)
    walls = wall_kind(box.walls)
    if walls == "rough" and (height != side or not box.lid):
        raise SceneError(f"rough walls (wall disks) line the paper's closed square only; a {side:g} x {height:g} cm "
                         f"cavity{'' if box.lid else ' with an open top'} needs walls='smooth'", field="walls")
    headroom = finite("headroom", box.headroom, positive=True)
    if not box.lid and headroom <= 1.0:
        raise SceneError(f"headroom must exceed 1 (the cavity's height) with an open top, got {headroom:g}",
                         field="headroom")
    return Container(side, walls, finite("wall radius", box.wall_radius, positive=True),
                     finite("wall gap", box.wall_gap, nonnegative=True),
                     finite("wall stiffness", box.wall_stiffness, positive=True), bool(box.backstop), height,
                     bool(box.lid), headroom)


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
                  fault_overlap=num.fault_overlap, shear_mass=prt.shear_mass, lid=box.lid,
                  headroom=1.0 if box.lid else box.headroom, **flat)


def make_params(disks, mat: Material, box: Container, drv: Drive, prt: Parts, dt: float, dtype) -> Params:
    """The physical parameters as array leaves: the run's dtype, the drive float64 as asked."""
    _, radius, mass, _, _ = disks

    def arr(x):
        return jnp.asarray(x, dtype=dtype)

    return Params(radius=arr(radius), mass=arr(mass), modulus=arr(mat.modulus), gamma_n=arr(mat.gamma_n),
                  gamma_s=arr(mat.gamma_s), mu=arr(mat.mu), g=arr(prt.g),
                  amplitude=jnp.asarray(drv.amplitude, wide_dtype()),
                  frequency=jnp.asarray(drv.frequency, wide_dtype()),
                  box_side=arr(box.box_side), wall_radius=arr(box.wall_radius), dt=arr(dt),
                  box_height=arr(box.box_side if box.height is None else box.height),
                  drive_axis=arr(DRIVE_AXES[drv.axis]))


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

    Initial state (the paper leaves it open; this is granjax's seeded recipe):
    radii uniform in ``radius_range``, centres placed by random sequential
    addition inside the wall disks (or the smooth walls) with a 0.05 cm gap, velocities Gaussian with
    standard deviation ``init_speed`` (cm/s) per component in the *lab* frame,
    no spin. (Lab frame: the drive then sweeps the grains near each wall, as when
    a shaker is switched on under a fluidized bed; drawn in the container frame
    the whole bed would slam into one wall at up to 2 A omega in the first half
    cycle.)

    Args:
      frequency: the drive's f, Hz.
      velocity, amplitude: the drive by its velocity amplitude A omega (cm/s) or by A (cm).
      n_grains, radius_range, box_side: the count, (R_min, R_max) and L (cm).
      seed, init_speed: the recipe's seed and velocity spread (cm/s).
      variant: a reading of the paper where it is ambiguous (:data:`VARIANTS`): "literal"
        (default), "shear_without_meff", "smooth_walls", "fill_20", "stiff_10",
        "stiff_10_gamma_kept", "stiff_100"; its options are defaults, keywords given win.
      kwargs: further :func:`make_scene` options.

    Returns:
      the :class:`granjax.Scene`.
    """
    seed = check_recipe_types(variant, n_grains, seed, radius_range)
    n_grains, kwargs = variant_options(variant, n_grains, kwargs)
    frequency, amplitude = drive_amplitude(frequency, velocity, amplitude)
    radius_range, box_side, init_speed = checked_recipe(n_grains, radius_range, box_side, init_speed)
    margin = recipe_margin(wall_kind(kwargs.get("walls", True)), kwargs.get("wall_radius", 1.0))
    position, radius = random_disks(n_grains, radius_range, box_side, margin, seed)
    vel = lab_frame_velocities(n_grains, init_speed, seed, amplitude * (2 * math.pi * frequency),
                               kwargs.get("axis", "x"))
    return make_scene(
        position, radius, vel, np.zeros(n_grains), box_side=box_side,
        frequency=frequency, amplitude=amplitude, seed=seed, **kwargs,
    )


def variant_options(variant: str, n_grains: int, kwargs: dict) -> tuple:
    """(n_grains, make_scene's options): the variant's options, under those given explicitly
    (a variant's grain count replaces only the paper's default count)."""
    chosen = dict(VARIANTS[variant])
    if "n_grains" in chosen and n_grains == PAPER_N_GRAINS:
        n_grains = chosen.pop("n_grains")
    chosen.pop("n_grains", None)
    return n_grains, {**chosen, **kwargs}


def drive_amplitude(frequency, velocity, amplitude) -> tuple:
    """(f, A), checked: the drive given by its velocity amplitude A omega or by A."""
    frequency = finite("frequency", frequency, nonnegative=True)
    omega = 2 * math.pi * frequency
    if amplitude is None:
        velocity = finite("velocity amplitude", velocity, nonnegative=True)
        if velocity > 0 and omega == 0:
            raise SceneError("a velocity amplitude needs a positive frequency")
        amplitude = velocity / omega if omega > 0 else 0.0
    return frequency, finite("amplitude", amplitude, nonnegative=True)


def checked_recipe(n_grains, radius_range, box_side, init_speed) -> tuple:
    """((R_min, R_max), box side, init_speed) of :func:`paper_scene`, checked, the fill
    refused before any disk is drawn (:func:`granjax.placement.check_fill`)."""
    if not isinstance(n_grains, (int, np.integer)) or n_grains < 1:
        raise SceneError(Field("n_grains"), f" must be a positive integer, got {n_grains!r}", field="n_grains")
    lo, hi = (finite("radius", r, positive=True) for r in radius_range)
    check_fill(n_grains, (lo, hi), finite("box side", box_side, positive=True))
    if hi < lo:
        raise SceneError(f"radius range must be (min, max), got {radius_range}")
    init_speed = finite("init_speed", init_speed, nonnegative=True)
    return (lo, hi), finite("box side", box_side, positive=True), init_speed
