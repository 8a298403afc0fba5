"""Neighbour search: jax-md cell/neighbour lists, or all pairs for small scenes.

One list covers grains and wall disks together (wall disks are fixed in the
container frame, see :mod:`granjax.walls`). Rows of wall disks are masked out
(walls need no forces), so each grain row lists the grains *and* wall disks
within ``cutoff + skin``. The list is jax-md's Dense format: an (N_total, K)
index array whose empty slots hold N_total. The simulator reads the first
N_grains rows.

Validity: jax-md rebuilds the list (inside the jitted step, with ``lax.cond``)
whenever a disk has moved more than skin/2 since the last build, so no pair
closer than the contact distance is ever missing. When a rebuild needs more
slots than were allocated, jax-md sets ``did_buffer_overflow``; the host checks
it after every chunk, reallocates with more room and redoes the chunk (see
:func:`granjax.simulate.run`). Contacts are never silently dropped.

jax-md's package ``__init__`` imports its neural-network modules (flax, e3nn,
jraph), which costs about 7 s; :func:`jax_md_modules` imports only the
``partition`` and ``space`` modules that granjax uses (about 1 s), lazily.
"""
from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
import types

import jax.numpy as jnp
import numpy as np

from .scene import Config


def jax_md_modules():
    """(partition, space) from jax-md, without running jax_md/__init__.py."""
    if "jax_md" in sys.modules:
        import jax_md.partition
        import jax_md.space

        return jax_md.partition, jax_md.space
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError("granjax needs jax-md: pip install jax-md")
    stub = types.ModuleType("jax_md")
    stub.__path__ = list(spec.submodule_search_locations)
    stub.__spec__ = spec
    sys.modules["jax_md"] = stub
    try:
        partition = importlib.import_module("jax_md.partition")
        space = importlib.import_module("jax_md.space")
    except Exception:
        del sys.modules["jax_md"]
        import jax_md  # the ordinary (slow) way

        return jax_md.partition, jax_md.space
    # Drop the stub: a later ``import jax_md`` then runs the real __init__,
    # which finds these submodules already loaded.
    del sys.modules["jax_md"]
    return partition, space


def list_margin(config: Config) -> float:
    """Offset between container coordinates and the list's box [0, L + 2 margin)."""
    return config.cutoff + config.skin


@functools.lru_cache(maxsize=64)
def neighbor_fns(config: Config, box_side: float):
    """jax-md ``NeighborListFns`` for this configuration (cached: one per scene kind)."""
    partition, space = jax_md_modules()
    displacement, _ = space.free()
    n_grains, n_total = config.n_grains, config.n_total

    def mask_wall_rows(idx):
        rows = jnp.arange(idx.shape[0])[:, None]
        return jnp.where(rows >= n_grains, n_total, idx)

    box = box_side + 2.0 * list_margin(config)
    return partition.neighbor_list(
        displacement,
        box,
        r_cutoff=config.cutoff,
        dr_threshold=config.skin,
        capacity_multiplier=config.capacity_multiplier,
        custom_mask_function=mask_wall_rows,
        format=partition.NeighborListFormat.Dense,
    )


def all_pairs_index(config: Config):
    """(N, N_total - 1) index of every other particle: the 'all_pairs' mode."""
    n, n_total = config.n_grains, config.n_total
    idx = np.array([[j for j in range(n_total) if j != i] for i in range(n)], dtype=np.int32)
    if idx.shape[1] == 0:  # a single disk and no walls
        idx = np.full((n, 1), n_total, dtype=np.int32)
    return jnp.asarray(idx)


def _shift(config, positions_all):
    return positions_all + list_margin(config)


def allocate(config: Config, box_side: float, positions_all, extra_capacity: int = 0):
    """A fresh neighbour structure for these positions (host side, not jittable)."""
    if config.neighbors == "all_pairs":
        return all_pairs_index(config)
    fns = neighbor_fns(config, float(box_side))
    return fns.allocate(_shift(config, positions_all), extra_capacity=extra_capacity)


def update(config: Config, nbrs, positions_all):
    """Rebuild the list if any disk moved more than skin/2 (jittable)."""
    if config.neighbors == "all_pairs":
        return nbrs
    return nbrs.update(_shift(config, positions_all))


def grain_rows(config: Config, nbrs):
    """The (N_grains, K) neighbour index read by the force computation."""
    if config.neighbors == "all_pairs":
        return nbrs
    return nbrs.idx[: config.n_grains]


def overflowed(config: Config, nbrs) -> bool:
    if config.neighbors == "all_pairs":
        return False
    return bool(nbrs.did_buffer_overflow)


def capacity(config: Config, nbrs) -> int:
    return int(grain_rows(config, nbrs).shape[1])
