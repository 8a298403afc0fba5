"""What a scene is: static configuration, physical parameters, initial disks.

Units are CGS throughout granjax: lengths in cm, masses in g, times in s,
forces in dyn, energies in erg.

Three kinds of data are kept apart (see STYLE.md):
- :class:`Config` is static and hashable (counts, capacities, integrator, which
  model parts are on); changing it recompiles.
- :class:`Params` holds the physical parameters as array leaves (material
  constants, drive amplitude and frequency, geometry scalars, per-disk radii and
  masses, the time step), so ``jax.grad`` and ``jax.vmap`` apply to them.
- the dynamic state lives in :mod:`granjax.simulate`.

:func:`paper_scene` builds the scene of Saluena, Poeschel and Esipov (1999);
:func:`make_scene` builds one from explicit disks. Both check their input and
raise :class:`SceneError` with a message before any compute.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass
from .integrators import SCHEMES, STABILITY_LIMIT
from .walls import wall_positions

# --- the paper's constants (eqs. 1-2 and note [3]) --------------------------
PAPER_YOUNGS = 7.5e7  # Y/(1-nu^2), dyn/cm^2
PAPER_GAMMA_N = 7.0e2  # a Y/(1-nu^2)
PAPER_GAMMA_S = 30.0  # 1/s
PAPER_MU = 0.5
GRAVITY = 981.0  # cm/s^2
PAPER_DENSITY = 2.0  # g/cm^2 (areal)
PAPER_N_GRAINS = 500
PAPER_RADII = (0.6, 1.4)  # cm, uniform
PAPER_BOX = 100.0  # cm

DTYPES = ("float32", "float64")
INTEGRATORS = tuple(SCHEMES)  # ("verlet", "gear", "euler"), see granjax.integrators
NEIGHBOR_MODES = ("list", "all_pairs")
# A float32 scene is refused when its container moves fewer float32 spacings of the
# box side than this in one step at peak speed A omega. Measured (experiments/stability.py,
# head-on R = 0.6 collisions with the paper's damping at the automatic dt of 20 Hz,
# 600 cm/s): at <= 49 spacings a step the restitution is off by about +(1 - e) (the
# collision's dissipation lost to rounding); at 61 to 92, by 1.5e-3 to 1.7e-3 on average
# (<= 7 % of 1 - e); from 147 up, by < 8e-4.
FLOAT32_MIN_SPACINGS = 60.0
WALL_KINDS = ("rough", "smooth", "none")  # make_scene(walls=...): True = "rough", False = "none"

# Hertz: t_c = 3.218065 (m^2 / (k^2 v))^(1/5), k = (2/3) Y* sqrt(R_eff).
_HERTZ_TC = 3.218065


def wide_dtype():
    """The dtype of granjax's accumulators (the energy ledger, the time series, the drive):
    float64 when JAX's 64-bit types are on, else float32.

    granjax does not switch them on for the process (that would change the dtype of every
    array a user makes): its command line and experiment scripts do, as their first step;
    a library user who wants float64 scenes or float64 accumulators calls
    ``jax.config.update("jax_enable_x64", True)`` before making arrays. float32 scenes run
    with it off, their ledger then accumulating in float32.
    """
    return jnp.float64 if jax.config.read("jax_enable_x64") else jnp.float32


def require_x64(what: str):
    """Raise a SceneError naming ``what`` unless JAX's 64-bit types are on."""
    if not jax.config.read("jax_enable_x64"):
        raise SceneError(f"{what} needs JAX's 64-bit types: call jax.config.update('jax_enable_x64', True) "
                         f"before making any array (or set JAX_ENABLE_X64=1)")


class SceneError(ValueError):
    """The scene as asked for cannot be built or run (bad user input)."""


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration; hashable. Changing any field recompiles the step.

    Attributes:
      n_grains: number of mobile disks.
      wall_per_side: wall disks per container side; 0 means no wall disks
        (no container, or smooth walls: see ``backstop``).
      gravity: whether gravity acts (downwards, -y).
      friction: tangential force, eq. (2), and disk rotation.
      backstop: flat Hertz walls on the four box sides. With wall disks it is
        the stiff backstop behind them (rough walls); without wall disks it is
        the container itself (smooth walls, ``make_scene(walls="smooth")``,
        frictionless, by default of the grains' own material).
      attractive: allow F_N < 0 at the end of a contact (default: clip at 0).
      dtype: "float32" or "float64".
      integrator: time-stepping scheme, see :mod:`granjax.integrators`.
      neighbors: "list" (jax-md cell/neighbour list) or "all_pairs".
      cutoff: largest contact distance R_i + R_j in the scene (cm).
      skin: skin of the pair list (cm): it is rebuilt when a grain has moved
        more than skin/2 since the last build (see :mod:`granjax.neighbors`).
      coarse_skin: skin of the jax-md list the pair list is built from (cm,
        larger than ``skin``); it is rebuilt after moves of (coarse_skin - skin)/2.
      capacity_multiplier: spare neighbour slots at allocation.
      backstop_stiffness: the flat backstop is this many times stiffer than the
        grains (Y* and gamma_n scaled alike): it stands for the rigid container
        wall behind the wall disks (see :mod:`granjax.walls`); for smooth walls
        ``make_scene(wall_stiffness=...)``, default 1.
      fault_overlap: a run stops when a compression xi exceeds this fraction of
        the contact distance R_i + R_j (0.9: centres within a tenth of it, the
        disks about to pass through each other). In this soft material the
        paper's strong drives crush grains past each other's centres in
        multi-body impacts (xi / (R_i + R_j) up to ~0.6 measured; 0.5 puts the
        centre of one of two equal disks on the other's rim): that is the
        model's physics, reported as ``max_overlap``, not a fault.
      shear_mass: the shear force is gamma_S m_eff v_rel as the paper's eq. (2)
        writes it (gamma_S in 1/s); False: gamma_S v_rel (gamma_S in g/s), as in
        codes laid out after Poeschel and Schwager's book (a paper variant).
    """

    n_grains: int
    wall_per_side: int = 0
    gravity: bool = True
    friction: bool = True
    backstop: bool = True
    attractive: bool = False
    dtype: str = "float32"
    integrator: str = "verlet"
    neighbors: str = "list"
    cutoff: float = 2.8
    skin: float = 0.6
    coarse_skin: float = 5.0
    capacity_multiplier: float = 1.5
    fault_overlap: float = 0.9
    backstop_stiffness: float = 100.0
    shear_mass: bool = True

    @property
    def walls(self) -> bool:
        return self.wall_per_side > 0

    @property
    def wall_kind(self) -> str:
        """"rough" (wall disks + backstop), "smooth" (flat walls only) or "none"."""
        if self.walls:
            return "rough"
        return "smooth" if self.backstop else "none"

    @property
    def n_wall(self) -> int:
        return 4 * self.wall_per_side

    @property
    def n_total(self) -> int:
        return self.n_grains + self.n_wall

    @property
    def jnp_dtype(self):
        return jnp.dtype(self.dtype)


@pytree_dataclass
class Params:
    """Physical parameters, all array leaves (differentiable, vmappable)."""

    radius: jnp.ndarray  # (N,) grain radii, cm
    mass: jnp.ndarray  # (N,) grain masses, g
    youngs: jnp.ndarray  # Y/(1-nu^2)
    gamma_n: jnp.ndarray  # a Y/(1-nu^2)
    gamma_s: jnp.ndarray  # 1/s
    mu: jnp.ndarray  # Coulomb coefficient
    gravity: jnp.ndarray  # g, cm/s^2 (used when Config.gravity)
    amplitude: jnp.ndarray  # A, cm; float64 (as asked): the step casts it to the run's dtype
    frequency: jnp.ndarray  # f, Hz; float64 like A: the drive is x(t) = A sin(2 pi f t)
    box_side: jnp.ndarray  # L, cm
    wall_radius: jnp.ndarray  # cm
    dt: jnp.ndarray  # time step, s

    @property
    def inertia(self):
        return 0.5 * self.mass * self.radius**2

    @property
    def omega(self):
        """2 pi f, rad/s (float64, as ``frequency``)."""
        return (2.0 * math.pi) * self.frequency


@dataclasses.dataclass(frozen=True)
class Scene:
    """A ready-to-run scene: configuration, parameters and the initial disks."""

    config: Config
    params: Params
    position: np.ndarray  # (N, 2) container frame, cm
    velocity: np.ndarray  # (N, 2) container frame, cm/s
    spin: np.ndarray  # (N,) angular velocity, rad/s
    steps_per_cycle: int = 0  # 0 when undriven; else a cycle is this many steps
    seed: Optional[int] = None
    records_per_cycle: int = 20  # rows of the time series per drive cycle (granjax.engine)

    # The drive is stored once, in ``params`` (float64 leaves, as asked): these read it, so
    # they follow ``params.replace(amplitude=...)``.
    @property
    def frequency(self) -> float:
        return float(self.params.frequency)

    @property
    def amplitude(self) -> float:
        return float(self.params.amplitude)

    @property
    def n_grains(self) -> int:
        return self.config.n_grains

    def wall_positions(self) -> np.ndarray:
        if not self.config.walls:
            return np.zeros((0, 2))
        return np.asarray(wall_positions(self.params.box_side, self.config.wall_per_side))

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)


# --- time step ----------------------------------------------------------------


def hertz_contact_time(m_eff, r_eff, speed, youngs):
    """Duration of an undamped Hertz collision at normal speed ``speed``."""
    k = (2.0 / 3.0) * youngs * np.sqrt(r_eff)
    return _HERTZ_TC * (m_eff**2 / (k**2 * speed)) ** 0.2


def hertz_max_compression(m_eff, r_eff, speed, youngs):
    k = (2.0 / 3.0) * youngs * np.sqrt(r_eff)
    return (5.0 * m_eff * speed**2 / (4.0 * k)) ** 0.4


def _critical_pairs(radius, mass, wall_radius, walls):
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


def time_step_rule(radius, mass, youngs, wall_radius, walls, impact_speed, steps_per_contact,
                   integrator="verlet"):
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
    for m_eff, r_eff in _critical_pairs(radius, mass, wall_radius, walls):
        tcs.append(hertz_contact_time(m_eff, r_eff, impact_speed, youngs))
        xi = hertz_max_compression(m_eff, r_eff, impact_speed, youngs)
        stiffness = youngs * math.sqrt(r_eff * xi)
        bounds.append(limit / math.sqrt(stiffness / m_eff))
    t_c = min(tcs)
    return t_c / steps_per_contact, min(bounds), t_c


# --- input checks ---------------------------------------------------------------


def _finite_scalar(name, value, *, positive=False, nonnegative=False):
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


def _check_disks(position, radius, mass, velocity, spin, box_side, wall_radius, wall_per_side):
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


def _wall_kind(walls) -> str:
    """make_scene's ``walls`` argument as one of :data:`WALL_KINDS`."""
    if isinstance(walls, (bool, np.bool_)):
        return "rough" if walls else "none"
    if isinstance(walls, str) and walls in WALL_KINDS:
        return walls
    raise SceneError(f"walls must be True (rough), False (none) or one of {WALL_KINDS}, got {walls!r}")


def _as_array(name, value):
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"{name} must be numeric") from None


def _round_up_2_digits(x: float) -> float:
    scale = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / scale - 1e-9) * scale


def make_scene(
    position,
    radius,
    velocity=None,
    spin=None,
    mass=None,
    *,
    density: float = PAPER_DENSITY,
    box_side: float = PAPER_BOX,
    walls=True,
    wall_radius: float = 1.0,
    wall_gap: float = 0.0,
    wall_stiffness: float = 1.0,
    gravity: bool = True,
    g: float = GRAVITY,
    friction: bool = True,
    backstop: bool = True,
    attractive: bool = False,
    youngs: float = PAPER_YOUNGS,
    gamma_n: float = PAPER_GAMMA_N,
    gamma_s: float = PAPER_GAMMA_S,
    mu: float = PAPER_MU,
    frequency: float = 0.0,
    amplitude: float = 0.0,
    dt: Optional[float] = None,
    steps_per_contact: float = 50.0,
    allow_unstable_dt: bool = False,
    allow_coarse_float32: bool = False,
    records_per_cycle: int = 20,
    dtype: str = "float32",
    integrator: str = "verlet",
    neighbors: str = "list",
    skin: float = 0.6,
    coarse_skin: float = 5.0,
    fault_overlap: float = 0.9,
    shear_mass: bool = True,
    seed: Optional[int] = None,
) -> Scene:
    """Build a scene from explicit disks; every input is checked first.

    Positions and velocities are in the container frame (cm, cm/s), spins in
    rad/s. Masses default to ``density * pi * R^2`` (areal density, g/cm^2);
    moments of inertia are m R^2 / 2. The container is the square [0, L]^2,
    L = ``box_side``. ``walls``: True or "rough" (the paper's), its sides carry
    fixed disks of radius ``wall_radius`` spaced ``2 * wall_radius + wall_gap``
    apart (rounded so that a whole number fits a side), with a stiff flat
    ``backstop`` behind them; "smooth", flat frictionless Hertz walls of the
    grains' own material on the four sides (a grain touches one when its centre
    is within R of the side), or ``wall_stiffness`` times stiffer (Y* and
    gamma_n alike; smooth walls only); False or "none", no container. The drive
    is x(t) = A sin(2 pi f t).

    ``dt=None`` picks dt = t_c / ``steps_per_contact`` (t_c: Hertz contact time of
    the lightest pair at the expected impact speed, see :func:`time_step_rule`);
    with a drive, dt is then shortened so that one cycle is a whole number of
    steps, a multiple of ``records_per_cycle``. A dt above the stability bound is
    refused unless ``allow_unstable_dt``. ``fault_overlap`` is the compression, as a
    fraction of R_i + R_j, at which a run stops (see :class:`Config`).

    float32 positions are spaced 7.6e-6 cm near the far side of the paper's box: a
    float32 scene whose container moves fewer than :data:`FLOAT32_MIN_SPACINGS` of
    those a step at its peak speed A omega is refused (collisions at the drive's
    speed lose their dissipation there; experiments/results/stability.md) unless
    ``allow_coarse_float32``.
    """
    if dtype not in DTYPES:
        raise SceneError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    if dtype == "float64":
        require_x64("a float64 scene")
    if integrator not in INTEGRATORS:
        raise SceneError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if neighbors not in NEIGHBOR_MODES:
        raise SceneError(f"neighbors must be one of {NEIGHBOR_MODES}, got {neighbors!r}")
    box_side = _finite_scalar("box side", box_side, positive=True)
    density = _finite_scalar("density", density, positive=True)
    youngs = _finite_scalar("Y/(1-nu^2)", youngs, positive=True)
    gamma_n = _finite_scalar("gamma_n", gamma_n, nonnegative=True)
    gamma_s = _finite_scalar("gamma_s", gamma_s, nonnegative=True)
    mu = _finite_scalar("mu", mu, nonnegative=True)
    g = _finite_scalar("gravity g", g, nonnegative=True)
    frequency = _finite_scalar("frequency", frequency, nonnegative=True)
    amplitude = _finite_scalar("amplitude", amplitude, nonnegative=True)
    wall_radius = _finite_scalar("wall radius", wall_radius, positive=True)
    wall_gap = _finite_scalar("wall gap", wall_gap, nonnegative=True)
    skin = _finite_scalar("skin", skin, positive=True)
    coarse_skin = _finite_scalar("coarse skin", coarse_skin, positive=True)
    fault_overlap = _finite_scalar("fault_overlap", fault_overlap, positive=True)
    if fault_overlap >= 1.0:
        raise SceneError(f"fault_overlap must be below 1 (coincident centres), got {fault_overlap}")
    if coarse_skin <= skin:
        raise SceneError(f"coarse_skin ({coarse_skin}) must exceed skin ({skin})")
    steps_per_contact = _finite_scalar("steps per contact", steps_per_contact, positive=True)
    if int(records_per_cycle) < 1:
        raise SceneError("records_per_cycle must be at least 1")
    wall_kind = _wall_kind(walls)
    wall_stiffness = _finite_scalar("wall stiffness", wall_stiffness, positive=True)

    radius = _as_array("radii", radius).reshape(-1)
    n = radius.shape[0]
    if n < 1:
        raise SceneError("a scene needs at least one disk")
    position = _as_array("positions", position)
    velocity = np.zeros((n, 2)) if velocity is None else _as_array("velocities", velocity)
    spin = np.zeros(n) if spin is None else _as_array("spins", spin).reshape(-1)
    if mass is None:
        mass = density * np.pi * radius**2
    else:
        mass = _as_array("masses", mass).reshape(-1)

    wall_per_side = 0
    if wall_kind == "rough":
        # Rounded to a whole number per side; wall disks never interact with
        # each other, so a hair of overlap from the rounding is harmless.
        wall_per_side = max(int(round(box_side / (2.0 * wall_radius + wall_gap))), 1)
    _check_disks(position, radius, mass, velocity, spin, box_side, wall_radius, wall_per_side)

    omega = 2.0 * math.pi * frequency
    impact = expected_impact_speed(amplitude, omega, gravity, g, box_side, velocity)
    dt_auto, dt_max, t_c = time_step_rule(
        radius, mass, youngs, wall_radius,
        ("smooth", wall_stiffness) if wall_kind == "smooth" else wall_kind, impact, steps_per_contact,
        integrator,
    )
    steps_per_cycle = 0
    if dt is None:
        dt = dt_auto
        if omega > 0:
            per = int(records_per_cycle)
            steps_per_cycle = per * math.ceil((2 * math.pi / omega) / (dt * per))
            dt = (2 * math.pi / omega) / steps_per_cycle
    else:
        dt = _finite_scalar("dt", dt, positive=True)
        if omega > 0:
            ratio = (2 * math.pi / omega) / dt
            if abs(ratio - round(ratio)) < 1e-6 * ratio:
                steps_per_cycle = int(round(ratio))
    if dt > dt_max and not allow_unstable_dt:
        raise SceneError(
            f"dt = {dt:.3g} s exceeds the stability bound {dt_max:.3g} s ({integrator}, peak Hertz "
            f"stiffness at impact speed {impact:.0f} cm/s; contact time {t_c:.3g} s). "
            f"Use a smaller dt or dt=None for the automatic rule"
        )
    drive_speed = amplitude * omega
    if dtype == "float32" and drive_speed > 0 and not allow_coarse_float32:
        spacing = float(np.spacing(np.float32(box_side)))
        per_step = drive_speed * dt / spacing
        if per_step < FLOAT32_MIN_SPACINGS:
            raise SceneError(
                f"float32 cannot resolve this drive: at A omega = {drive_speed:.3g} cm/s the container "
                f"moves {drive_speed * dt:.2g} cm a step, {per_step:.0f} float32 spacings ({spacing:.2g} cm "
                f"at x = {box_side:g} cm; at least {FLOAT32_MIN_SPACINGS:.0f} needed): collisions at that "
                f"speed would lose their damping to rounding. Use dtype='float64' "
                f"(or allow_coarse_float32=True to run anyway)"
            )

    rmax = float(radius.max())
    cutoff = 2.0 * rmax if wall_kind != "rough" else rmax + max(rmax, wall_radius)
    # Rounded up to two significant digits: the cutoff is static (it shapes the neighbour
    # list), so scenes drawn with other seeds share one Config, one batch and one compiled
    # program; a reach up to 10 % longer only adds candidate pairs, never drops one.
    cutoff = _round_up_2_digits(cutoff)
    # smooth walls are the backstop alone, by default with the grains' own stiffness
    flat_walls = dict(backstop=True, backstop_stiffness=wall_stiffness) if wall_kind == "smooth" else dict(
        backstop=bool(backstop and wall_kind == "rough"))
    config = Config(
        n_grains=n,
        wall_per_side=wall_per_side,
        gravity=bool(gravity),
        friction=bool(friction),
        attractive=bool(attractive),
        dtype=dtype,
        integrator=integrator,
        neighbors=neighbors,
        cutoff=cutoff,
        skin=skin,
        coarse_skin=coarse_skin,
        fault_overlap=fault_overlap,
        shear_mass=bool(shear_mass),
        **flat_walls,
    )
    f = config.jnp_dtype

    def arr(x):
        return jnp.asarray(x, dtype=f)

    params = Params(
        radius=arr(radius),
        mass=arr(mass),
        youngs=arr(youngs),
        gamma_n=arr(gamma_n),
        gamma_s=arr(gamma_s),
        mu=arr(mu),
        gravity=arr(g),
        amplitude=jnp.asarray(amplitude, wide_dtype()),
        frequency=jnp.asarray(frequency, wide_dtype()),
        box_side=arr(box_side),
        wall_radius=arr(wall_radius),
        dt=arr(dt),
    )
    return Scene(
        config=config,
        params=params,
        position=position,
        velocity=velocity,
        spin=spin,
        steps_per_cycle=steps_per_cycle,
        seed=seed,
        records_per_cycle=int(records_per_cycle),
    )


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


# Named readings of the paper where it is ambiguous (issue: "which reading reproduces its
# magnitudes"); each is a set of scene options, never a constant tuned to match.
PAPER_FILL_GRAINS = 606  # 500 disks with R ~ U[0.6, 1.4] fill 16.5 % of the box; 606 fill 20 %
VARIANTS = {
    "literal": {},  # eqs. (1)-(3) as printed, rough walls of touching disks, 500 grains
    "shear_without_meff": {"shear_mass": False},  # F_S = gamma_S v_rel, gamma_S = 30 g/s
    "smooth_walls": {"walls": "smooth", "wall_stiffness": 10.0},  # flat walls, no wall disks
    "fill_20": {"n_grains": PAPER_FILL_GRAINS},  # the 20 % filling the paper quotes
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
    "literal" (default), "shear_without_meff", "smooth_walls", "fill_20". A variant's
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
    if variant not in VARIANTS:
        raise SceneError(f"variant must be one of {tuple(VARIANTS)}, got {variant!r}")
    chosen = dict(VARIANTS[variant])
    if "n_grains" in chosen and n_grains == PAPER_N_GRAINS:
        n_grains = chosen.pop("n_grains")
    chosen.pop("n_grains", None)
    kwargs = {**chosen, **kwargs}
    frequency = _finite_scalar("frequency", frequency, nonnegative=True)
    omega = 2 * math.pi * frequency
    if amplitude is None:
        velocity = _finite_scalar("velocity amplitude", velocity, nonnegative=True)
        if velocity > 0 and omega == 0:
            raise SceneError("a velocity amplitude needs a positive frequency")
        amplitude = velocity / omega if omega > 0 else 0.0
    amplitude = _finite_scalar("amplitude", amplitude, nonnegative=True)
    if not isinstance(n_grains, (int, np.integer)) or n_grains < 1:
        raise SceneError(f"n_grains must be a positive integer, got {n_grains!r}")
    lo, hi = (_finite_scalar("radius", r, positive=True) for r in radius_range)
    if hi < lo:
        raise SceneError(f"radius range must be (min, max), got {radius_range}")
    init_speed = _finite_scalar("init_speed", init_speed, nonnegative=True)
    box_side = _finite_scalar("box side", box_side, positive=True)
    wall_kind = _wall_kind(kwargs.get("walls", True))
    wall_radius = kwargs.get("wall_radius", 1.0)
    margin = {"rough": float(wall_radius) + 0.05, "smooth": 0.05, "none": 0.0}[wall_kind]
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
