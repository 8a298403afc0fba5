"""The command line's exit codes and the bounds of what it accepts, in one place.

Plain constants: the argparse types (:mod:`granjax.cli.args`) and the checks
(:mod:`granjax.cli.checks`) read them; nothing here imports JAX or the library.
"""

EXIT_USAGE = 2
EXIT_UNSTABLE = 3
EXIT_WRITE = 4  # an output could not be written (disk full, quota, folder gone); the result is rescued

# Bounds on what the command line accepts, checked before any compute (docs/output-safety.md).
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
