"""Sweeps over the (A, omega) plane on the batch engine, with a resumable HDF5 store.

A sweep is a :class:`SweepSpec` (the points, the protocol, the seeds and everything that
decides the numbers). Its pending points become tasks (:mod:`granjax.schedule`), run
longest first in this process, on worker processes (one per core by default from the
command line) or on a Dask cluster. Fast cooling: points are sorted by steps per cycle
(similar drives together: a batch runs in lockstep by cycles) and cut into batches of
``batch_size``, a task each. Slow cooling: one chain per frequency and seed, a task each,
run down the velocities, each point starting from the end of the previous one in its chain
(after a failed point the chain starts afresh from the fluidized start, marked
``chain_start``). A task takes nothing from another (no neighbour capacity compiled for
another point), so a point's numbers depend only on its seed and its batch: the same on
one worker, on two, or on a cluster.

The store (:class:`SweepStore`, schema ``granjax.sweep/1``) holds one record per point and
seed (its parameters, the observables of :func:`granjax.protocols.point_summary`, a status
and a message) and, for slow cooling, each chain's last end state. This process is its
only writer: it is rewritten whole under a temporary name and renamed after every finished
task (and every finished rung of a chain), so a killed sweep leaves either the previous or
the new store, never a torn one; ``resume`` skips points already done. The store also keeps
the neighbour capacities its tasks ended with (for the record). A store written for
another spec is refused.

The spec and its grids are :mod:`granjax.sweep_spec`, the store :mod:`granjax.sweep_store`, the
tasks and their running :mod:`granjax.sweep_run`; this module is their public entry.
"""
from __future__ import annotations

from .constants import SWEEP_FIELDS as FIELDS  # noqa: F401  (the observables a point record holds)
from .constants import SWEEP_SCHEMA as SCHEMA  # noqa: F401
from .sweep_run import (SweepProgress, _failed, _fill, _outcome, _plan, batches_fast, chain_task,  # noqa: F401
                        chain_tasks, check_scene, fast_task, fast_tasks, point_cost, point_scene, run_sweep,
                        run_sweeps, task_devices, task_points)
from .sweep_spec import SweepSpec, check_spec, grid_spec, scaled_grid  # noqa: F401
from .sweep_store import ChainEnd, SweepStore, columns, mean_over_seeds, read_store, record_columns  # noqa: F401
