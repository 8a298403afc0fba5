"""granjax's fixed numbers and names, in one JAX-free module at the ground floor.

Every module, front end, experiment script and test that needs the paper's constants, a
bound of the command line, a schema name, a variant or an integrator name, or a sweep
record's fields imports them from here (this module imports nothing but the standard
library, so a front end can check its input before JAX starts). The few formulas here are
plain float arithmetic on those constants: the drive's Gamma, the paper's scaled units and
the fill rule of the random start.

Units are CGS (cm, g, s, dyn, erg).
"""
from __future__ import annotations

import math

__version__ = "0.2.0"  # granjax's version, written into every file it makes

# --- the paper's constants (eqs. 1-2 and note [3]) --------------------------
PAPER_MODULUS = 7.5e7  # Y* = Y/(1-nu^2), dyn/cm^2
PAPER_GAMMA_N = 7.0e2  # a Y/(1-nu^2)
PAPER_GAMMA_S = 30.0  # 1/s
PAPER_MU = 0.5
GRAVITY = 981.0  # cm/s^2
PAPER_DENSITY = 2.0  # g/cm^2 (areal)
PAPER_N_GRAINS = 500
PAPER_RADII = (0.6, 1.4)  # cm, uniform
PAPER_BOX = 100.0  # cm
PAPER_WALL_RADIUS = 1.0  # cm, the rough walls' disks
PLACEMENT_GAP = 0.05  # cm, the least gap between disks of the random start

# --- the names a scene is built from ----------------------------------------
DTYPES = ("float32", "float64")
INTEGRATORS = ("verlet", "gear", "euler")  # granjax.integrators.SCHEMES
DEFAULT_INTEGRATOR = "verlet"
DEFAULT_STEPS_PER_CONTACT = 50.0  # dt = t_c / this (granjax.build.time_step_rule)
# Named readings of the paper where it is ambiguous; granjax.build.VARIANTS holds the scene
# options of each, in this order.
VARIANT_NAMES = ("literal", "shear_without_meff", "smooth_walls", "fill_20", "stiff_10",
                 "stiff_10_gamma_kept", "stiff_100")
DEFAULT_VARIANT = "literal"

# What a movie frame can be coloured by: name -> (label, signed); container-frame velocities
# unless "_lab" (granjax.movie; here so that the command line lists them without JAX).
MOVIE_QUANTITIES = {
    "speed": ("speed |v| (container frame), cm/s", False),
    "speed_lab": ("speed |v| (lab frame), cm/s", False),
    "vx": ("v_x (container frame), cm/s", True),
    "vy": ("v_y, cm/s", True),
    "vx_lab": ("v_x (lab frame), cm/s", True),
    "spin": ("spin, rad/s", True),
    "radius": ("radius, cm", False),
}

# --- the file schemas ---------------------------------------------------------
RUN_SCHEMA = "granjax.run/1"
SWEEP_SCHEMA = "granjax.sweep/1"
EXPERIMENT_SCHEMA = "granjax.experiment/1"
DESIGN_SCHEMA = "granjax.design/1"
# What each kind of file is called in a message (the HDF5 schemas, and the kinds the output
# policy tells by their first bytes: granjax.files.file_schema).
SCHEMA_NAMES = {RUN_SCHEMA: "a granjax run file", SWEEP_SCHEMA: "a granjax sweep store",
                EXPERIMENT_SCHEMA: "a granjax experiment file",
                DESIGN_SCHEMA: "a granjax design store", "png": "a PNG image", "gif": "a GIF image",
                "mp4": "an MP4 video", "xdmf": "a granjax XDMF sidecar", "extxyz": "a granjax extended-XYZ file"}

# --- the sweep store's records ------------------------------------------------
STATUS = ("pending", "ok", "failed")
# What the container feels over a point's averaging window (granjax.damper.ContainerResponse:
# M' and M'' in g, |M*| in g, |M*| / M, the phase in rad, c_eff in g/s, c_eff / M in 1/s, the
# loss factor eta, the power of the force's harmonic in erg/s and its mismatch with the
# contacts' dissipation, E_d per cycle in erg, the grains' mass M in g). A store written before
# them reads them as NaN.
DAMPER_FIELDS = ("mass_real", "mass_loss", "apparent_mass", "mass_ratio", "phase", "c_eff", "c_eff_per_mass",
                 "loss_factor", "damper_power", "damper_power_mismatch", "dissipated_per_cycle", "grain_mass")
# The observables a point's record holds (NaN where a point has none).
SWEEP_FIELDS = ("damping", "damping_lab_frame", "wall_power", "dissipation_power", "power_mismatch",
                "max_collective_velocity", "balance_error", "max_overlap", "mean_sum_mv2", "dt", "steps",
                "wall_seconds") + DAMPER_FIELDS

# --- bounds on what the command line and the library accept (docs/output-safety.md) ---
MAX_SEED = 2**32 - 1  # numpy's seed words; the HDF5 attribute then always fits
MAX_SEED_COUNT = 1000  # --seeds N
MAX_STEPS = 2**31 - 1  # the step counter of one run is an int32
MAX_FREQUENCY = 1e4  # Hz (the paper: 2.5-80 Hz)
MAX_VELOCITY = 1e5  # cm/s, A omega (the paper: up to 2000; grains crush through each other long before)
MAX_CYCLES = 1e7
MAX_POINTS = 10_000  # points of one sweep
MAX_BATCH = 4096  # scenes per batch
MAX_BENCH_STEPS = 10**7
MAX_REPEATS = 100
RADIUS_RANGE = (1e-3, 1e3)  # cm, collide
MAX_SPEED = 1e7  # cm/s, collide (a pass-through long before: exit 3 with the reason)
MAX_STEPS_PER_CONTACT = 1e6
MAX_DT = 1.0  # s
MAX_FPS = 1000.0  # frames a second of a movie
# An ok point's damping b (1/s) must lie in [0, MAX_DAMPING]: the paper's b is 0.1-10 1/s;
# 1e6 1/s would be a bed that loses its energy within a microsecond.
MAX_DAMPING = 1e6
# The densest random fill of the paper's recipe: random sequential addition jams near 55 %
# (about 0.547 for equal disks in 2D).
MAX_FILL = 0.55


# --- formulas on these constants ----------------------------------------------


def mean_disk_area(radius_range) -> float:
    """pi <R^2> of radii uniform in ``radius_range`` = (lo, hi), cm^2."""
    lo, hi = radius_range
    return math.pi * (lo * lo + lo * hi + hi * hi) / 3.0


def fill_fraction(n, radius_range, side) -> float:
    """The area fraction ``n`` disks of radii uniform in ``radius_range`` take of a square of ``side``.

    Args:
      n, radius_range, side: the count; (R_min, R_max), cm; the square's side, cm.

    Returns:
      the fraction, N pi <R^2> / side^2.
    """
    return n * mean_disk_area(radius_range) / side**2


def most_grains(radius_range, side) -> int:
    """The most disks of radii uniform in ``radius_range`` random sequential addition places
    in a square of ``side`` (a :data:`MAX_FILL` fill).

    Args:
      radius_range, side: (R_min, R_max) and the square's side, cm.

    Returns:
      the count, an int.
    """
    return int(MAX_FILL * side**2 / mean_disk_area(radius_range))


def paper_box_inside(box_side=PAPER_BOX, wall_radius=PAPER_WALL_RADIUS) -> float:
    """The side of the square a rough-walled box leaves its grains: within the wall disks and the gap.

    Args:
      box_side, wall_radius: L and the wall disks' radius, cm.

    Returns:
      the side, cm.
    """
    return box_side - 2 * (wall_radius + PLACEMENT_GAP)


def gamma(amplitude, omega, g=GRAVITY):
    """Gamma = A omega^2 / g, the peak drive acceleration in units of g (floats or arrays).

    Args:
      amplitude, omega, g: A (cm), omega (rad/s), gravity (cm/s^2).

    Returns:
      Gamma, dimensionless.
    """
    return amplitude * omega**2 / g


def scaled_units(amplitude, omega, box_side, g=GRAVITY):
    """The paper's note [10]: A / L, omega / sqrt(g / L), A omega / sqrt(L g).

    Args:
      amplitude, omega: A (cm) and omega (rad/s), floats or arrays.
      box_side, g: L (cm) and gravity (cm/s^2).

    Returns:
      {"amplitude": A / L, "frequency": omega / sqrt(g / L), "velocity": A omega / sqrt(L g)}.
    """
    return {
        "amplitude": amplitude / box_side,
        "frequency": omega / math.sqrt(g / box_side),
        "velocity": amplitude * omega / math.sqrt(box_side * g),
    }
