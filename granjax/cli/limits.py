"""The command line's exit codes and the bounds of what it accepts, in one place.

Plain constants: the argparse types (:mod:`granjax.cli.args`) and the checks
(:mod:`granjax.cli.checks`) read them; nothing here imports JAX or the library beyond the
JAX-free :mod:`granjax.constants`.
"""

EXIT_USAGE = 2
EXIT_UNSTABLE = 3
EXIT_WRITE = 4  # an output could not be written (disk full, quota, folder gone); the result is rescued

# Bounds on what the command line accepts, checked before any compute (docs/output-safety.md):
# granjax.constants holds them (JAX-free), named here for the command line's modules.
from ..constants import MAX_BATCH, MAX_BENCH_STEPS, MAX_CYCLES, MAX_DT, MAX_FPS, MAX_FREQUENCY  # noqa: F401
from ..constants import MAX_POINTS, MAX_REPEATS, MAX_SEED, MAX_SEED_COUNT, MAX_SPEED, MAX_STEPS  # noqa: F401
from ..constants import MAX_FILL, MAX_STEPS_PER_CONTACT, MAX_VELOCITY, RADIUS_RANGE, VARIANT_NAMES  # noqa: F401

# The rows of a run's time series a drive cycle with --snapshots-per-cycle K: the least common
# multiple of these and K, so that any K divides them (granjax.engine.plan_by_cycles).
RECORDS_PER_CYCLE = 20
# The ETA guard: a run is refused when even this throughput (particle-steps/s; faster than
# any measured here: 1.3e7 for one scene on a CPU core, batches on a GPU) would take more than
# --max-hours. It refuses what is certainly absurd, never a run that is merely long.
# sensitivity and design run batches as a sweep does; calibrate batches two-disk rollouts.
FASTEST_RATE = {"run": 3e7, "sweep": 1e8, "sensitivity": 1e8, "design": 1e8, "calibrate": 1e8}
DEFAULT_MAX_HOURS = 24.0
MAX_SEEDS = 1024  # --confirm-seeds of design
# granjax.sensitivity.DEFAULT_DISCARD (not imported here: JAX must not start before the checks)
SETTLE_CYCLES = 12
MAX_SENS_CYCLES = 10_000
