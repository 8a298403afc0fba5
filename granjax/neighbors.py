"""Neighbour search: a jax-md neighbour list feeding a compact list of pairs.

Two levels, because on a CPU the force kernel's cost grows with the number of
slots it visits and jax-md's rebuild costs about 1 ms for the paper scene:

1. ``coarse``: a jax-md Dense neighbour list (cell list inside) over grains *and*
   wall disks, with cutoff ``max(R_i + R_j) + skin`` and its own extra skin
   ``coarse_skin - skin``; jax-md rebuilds it (``lax.cond`` inside the jitted
   step) when a disk has moved more than ``(coarse_skin - skin) / 2`` since its
   last build. Rows of wall disks are masked out (walls need no forces).
2. ``i, j``: each pair once (i a grain; j a grain with j > i, or a wall disk),
   kept when |r_i - r_j| < R_i + R_j + skin. It is rebuilt from ``coarse`` (a
   cheap compaction) when a grain has moved more than ``skin / 2`` since the
   last pair build.

Why no contact is ever missed: at a pair build every pair within
R_i + R_j + skin is in ``coarse`` (jax-md's guarantee with the cutoff above),
so it is in the pair list; until the next pair build no grain moves more than
skin/2, so a pair left out (farther than R_i + R_j + skin) cannot touch.
Wall disks never move (container frame, see :mod:`granjax.walls`).

Capacity: the jax-md list and the pair list have fixed sizes. When a rebuild
needs more room, jax-md sets ``did_buffer_overflow`` and the pair build sets
``overflow``; the host checks both after every chunk, reallocates with more
room and redoes the chunk (:func:`granjax.simulate.run`).

``neighbors="all_pairs"`` lists every grain-grain and grain-wall pair once and
never updates: for small scenes (collisions, tests).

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
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import lax

from ._pytree import pytree_dataclass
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


@pytree_dataclass
class Neighbors:
    """The neighbour structure carried in the simulation state."""

    coarse: Any  # jax-md NeighborList (None for all_pairs)
    i: Any  # (P,) int32, a grain; empty slots hold n_grains
    j: Any  # (P,) int32, a grain > i or a wall disk (>= n_grains); empty slots hold n_total
    reference: Any  # (N, 2) grain positions at the last pair build
    overflow: Any  # bool: a pair build needed more than P slots


def list_margin(config: Config) -> float:
    """Offset between container coordinates and jax-md's box [0, L + 2 margin)."""
    return config.cutoff + config.coarse_skin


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
        r_cutoff=config.cutoff + config.skin,
        dr_threshold=config.coarse_skin - config.skin,
        capacity_multiplier=config.capacity_multiplier,
        custom_mask_function=mask_wall_rows,
        format=partition.NeighborListFormat.Dense,
    )


def _radii_all(config: Config, radius, wall_radius):
    if not config.walls:
        return radius
    return jnp.concatenate([radius, jnp.full((config.n_wall,), wall_radius, radius.dtype)])


def _kept_candidates(config: Config, coarse_idx, positions_all, radii_all):
    """(N, K) mask over the grains' jax-md rows: j > i, a real particle, within R_i + R_j + skin."""
    n, n_total = config.n_grains, config.n_total
    j = coarse_idx[:n]
    jc = jnp.minimum(j, n_total - 1)
    x, y = positions_all[:, 0], positions_all[:, 1]
    dx = x[:n, None] - x[jc]
    dy = y[:n, None] - y[jc]
    reach = radii_all[:n, None] + radii_all[jc] + config.skin
    rows = jnp.arange(n, dtype=j.dtype)[:, None]
    return j, (j < n_total) & (j > rows) & (dx * dx + dy * dy < reach * reach)


def build_pairs(config: Config, coarse, positions_all, radii_all, capacity: int):
    """Compact the pair list from the jax-md list; returns (i, j, overflow).

    Slot s holds the (s+1)-th kept candidate in row-major order, found by a
    binary search in the running count (gathers only: scatters are slow on CPUs).
    """
    j, keep = _kept_candidates(config, coarse.idx, positions_all, radii_all)
    k = j.shape[1]
    if k == 0:  # jax-md allocated no slots (nothing near anything): an empty pair list
        return (jnp.full((capacity,), config.n_grains, jnp.int32),
                jnp.full((capacity,), config.n_total, jnp.int32), jnp.zeros((), bool))
    running = jnp.cumsum(keep.ravel().astype(jnp.int32))
    wanted = jnp.arange(1, capacity + 1, dtype=jnp.int32)
    slot = jnp.minimum(jnp.searchsorted(running, wanted, method="scan"), running.shape[0] - 1)
    filled = wanted <= running[-1]
    pi = jnp.where(filled, slot // k, config.n_grains).astype(jnp.int32)
    pj = jnp.where(filled, j.ravel()[slot], config.n_total).astype(jnp.int32)
    return pi, pj, running[-1] > capacity


def _all_pairs(config: Config):
    n, n_total = config.n_grains, config.n_total
    i, j = np.triu_indices(n_total, 1)
    keep = i < n  # no wall-wall pairs
    i, j = i[keep], j[keep]
    if len(i) == 0:  # a single disk and no walls
        i, j = np.array([n]), np.array([n_total])
    return jnp.asarray(i, jnp.int32), jnp.asarray(j, jnp.int32)


def _round_up(value: int, multiple: int) -> int:
    return -(-int(value) // multiple) * multiple


_STATIC_FNS: dict = {}


def _normalized(config: Config, box_side: float, coarse):
    """A freshly allocated jax-md list with static fields that repeat across allocations.

    jax-md keeps in a list's static (pytree auxiliary) fields the functions it made at
    allocation (the cell list's and the update's) and its capacities; every allocation makes
    new functions and slightly different capacities, so every jitted program that carries a
    fresh list would be traced and compiled again (each sweep batch, each slow-cooling rung)
    and keep one more executable. Here the functions are the first ones made for this
    configuration and box (they close over the same box, cell size and cutoff), the cell
    capacity is rounded up to a multiple of 4 and the neighbour slots to a multiple of 8
    (empty slots, as jax-md pads them). More room never loses a neighbour.
    """
    key = (config, float(box_side))
    cell_list_fn, update_fn = _STATIC_FNS.setdefault(key, (coarse.cell_list_fn, coarse.update_fn))
    cap = coarse.cell_list_capacity
    if cap is not None:
        cap = _round_up(cap, 4)
    n_total = coarse.idx.shape[0]
    width = 9 * cap if cap is not None else n_total  # candidate columns of a rebuild (3 x 3 cells in 2D)
    k = coarse.idx.shape[1]
    slots = max(k, min(_round_up(max(k, 1), 8), width))
    idx = jnp.pad(coarse.idx, ((0, 0), (0, slots - k)), constant_values=n_total)
    return coarse.set(idx=idx, max_occupancy=slots, cell_list_capacity=cap, cell_list_fn=cell_list_fn,
                      update_fn=update_fn)


def _shift(config, positions_all):
    return positions_all + list_margin(config)


def allocate(config: Config, params, positions_all, *, coarse_extra: int = 0, pair_capacity=None) -> Neighbors:
    """A fresh neighbour structure for these positions (host side, not jittable)."""
    grains = positions_all[: config.n_grains]
    if config.neighbors == "all_pairs":
        i, j = _all_pairs(config)
        return Neighbors(None, i, j, grains, jnp.zeros((), bool))
    fns = neighbor_fns(config, float(params.box_side))
    coarse = _normalized(config, box_side=float(params.box_side),
                         coarse=fns.allocate(_shift(config, positions_all), extra_capacity=coarse_extra))
    radii = _radii_all(config, params.radius, params.wall_radius)
    if pair_capacity is None:
        count = int(jnp.sum(_kept_candidates(config, coarse.idx, positions_all, radii)[1]))
        pair_capacity = _round_up(max(int(count * config.capacity_multiplier) + 32, config.n_grains), 64)
    pi, pj, overflow = build_pairs(config, coarse, positions_all, radii, int(pair_capacity))
    return Neighbors(coarse, pi, pj, grains, overflow)


def update(config: Config, params, nbrs: Neighbors, positions_all) -> Neighbors:
    """Keep both levels valid for these positions (jittable, ``lax.cond`` rebuilds).

    Only the pair list is checked every step. The jax-md list is read only when
    pairs are built, so it is checked (and rebuilt when a disk has moved more than
    (coarse_skin - skin)/2 since its build) only then: inside the pair rebuild.
    That is the same guarantee as checking it every step, for one check in ~10 steps.
    """
    if config.neighbors == "all_pairs":
        return nbrs
    n = config.n_grains
    grains = positions_all[:n]
    moved = _max_move(config, grains, nbrs.reference)

    def rebuild(_):
        shifted = _shift(config, positions_all)
        coarse = lax.cond(
            _max_move(config, shifted, nbrs.coarse.reference_position) > _coarse_limit(config),
            lambda c: _forced(c).update(shifted),  # the check is done: skip jax-md's own
            lambda c: c,
            nbrs.coarse,
        )
        radii = _radii_all(config, params.radius, params.wall_radius)
        pi, pj, overflow = build_pairs(config, coarse, positions_all, radii, nbrs.i.shape[0])
        return coarse, pi, pj, grains, overflow | nbrs.overflow

    def keep(_):
        return nbrs.coarse, nbrs.i, nbrs.j, nbrs.reference, nbrs.overflow

    coarse, pi, pj, ref, overflow = lax.cond(moved > _pair_limit(config), rebuild, keep, None)
    return Neighbors(coarse, pi, pj, ref, overflow)


def _pair_limit(config: Config):
    return (0.5 * config.skin) ** 2


def _coarse_limit(config: Config):
    return (0.5 * (config.coarse_skin - config.skin)) ** 2


def overflowed(config: Config, nbrs: Neighbors) -> bool:
    if config.neighbors == "all_pairs":
        return False
    return bool(nbrs.coarse.did_buffer_overflow) or bool(nbrs.overflow)


def grown(config: Config, params, nbrs: Neighbors, positions_all, attempt: int) -> Neighbors:
    """Reallocate after an overflow with more room in whichever level overflowed."""
    coarse_extra = 0
    if bool(nbrs.coarse.did_buffer_overflow):
        coarse_extra = max(4, nbrs.coarse.idx.shape[1] // 2) * attempt
    capacity = nbrs.i.shape[0] * (2 if bool(nbrs.overflow) else 1)
    return allocate(config, params, positions_all, coarse_extra=coarse_extra, pair_capacity=capacity)


# --- batches ---------------------------------------------------------------------
#
# Under jax.vmap a lax.cond becomes a select: both branches run for every member
# on every step, so a vmapped ``update`` rebuilds every list every step. A batch
# therefore decides outside the vmap, once per step for the whole batch: when
# any active member needs a rebuild, every member's list of that level is
# rebuilt (vmapped) and every reference position reset. Rebuilding a list that
# was still valid is harmless, and resetting all references together means the
# batch rebuilds at the rate of its fastest member, not at the sum of the
# members' rates (which unsynchronised per-member rebuilds would cost).


def _forced(coarse):
    """The jax-md list with its reference pushed far away, so that .update() rebuilds."""
    return coarse.set(reference_position=coarse.reference_position + 1e9)


def _forced_update_all_impl(template, shifted_b):
    import jax

    return jax.vmap(lambda p: _forced(template).update(p))(shifted_b)


def _forced_update_all(template, shifted_b):
    """Each member's list from the template (jitted once per template shape, see _normalized)."""
    import jax

    global _forced_update_all_jit
    if _forced_update_all_jit is None:
        _forced_update_all_jit = jax.jit(_forced_update_all_impl)
    return _forced_update_all_jit(template, shifted_b)


_forced_update_all_jit = None


def _max_move(config: Config, a, b):
    n = config.n_grains
    dx, dy = a[:n, 0] - b[:n, 0], a[:n, 1] - b[:n, 1]
    return jnp.max(dx * dx + dy * dy)


def allocate_batch(config: Config, params_b, positions_b, *, coarse_extra: int = 0, pair_capacity=None,
                   box_side=None) -> Neighbors:
    """Stacked neighbour structures, one per member, with shared capacities (host side).

    ``params_b`` and ``positions_b`` carry a leading batch axis. One jax-md list
    is allocated (member 0) as the template; each member's list is then built by
    a forced update of the template, so all share its static capacities. The
    template's room grows until no member overflows. ``box_side``: the largest
    container side of the batch (the cell list covers it).
    """
    import jax

    if config.neighbors == "all_pairs":
        single = allocate(config, jax.tree_util.tree_map(lambda x: x[0], params_b), positions_b[0])
        b = positions_b.shape[0]
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), single)
    if box_side is None:
        box_side = float(np.max(np.asarray(params_b.box_side)))
    fns = neighbor_fns(config, box_side)
    shifted = _shift(config, positions_b)
    extra = int(coarse_extra)
    for _ in range(8):
        template = _normalized(config, box_side, fns.allocate(shifted[0], extra_capacity=extra))
        coarse = _forced_update_all(template, shifted)
        if not bool(jnp.any(coarse.did_buffer_overflow)):
            break
        extra = max(2 * extra, 8)
    else:
        raise RuntimeError("could not allocate a neighbour list for every member of the batch")
    radii = jax.vmap(lambda p: _radii_all(config, p.radius, p.wall_radius))(params_b)
    if pair_capacity is None:
        counts = jax.vmap(lambda c, x, r: jnp.sum(_kept_candidates(config, c.idx, x, r)[1]))(
            coarse, positions_b, radii)
        pair_capacity = _round_up(max(int(int(jnp.max(counts)) * config.capacity_multiplier) + 32, config.n_grains), 64)
    pi, pj, overflow = jax.vmap(lambda c, x, r: build_pairs(config, c, x, r, int(pair_capacity)))(
        coarse, positions_b, radii)
    return Neighbors(coarse, pi, pj, positions_b[:, : config.n_grains], overflow)


def update_batch(config: Config, params_b, nbrs_b: Neighbors, positions_b, active_b) -> Neighbors:
    """:func:`update` for a batch (jittable): one rebuild decision per level for all members.

    ``active_b`` (B,) masks members that are finished or failed: their moves do
    not trigger rebuilds and their overflow flags are not raised. As in
    :func:`update`, the jax-md lists are checked only when the pair lists are rebuilt.
    """
    import jax

    if config.neighbors == "all_pairs":
        return nbrs_b
    grains = positions_b[:, : config.n_grains]
    moved = jax.vmap(lambda a, b: _max_move(config, a, b))(grains, nbrs_b.reference)

    def rebuild(_):
        shifted = _shift(config, positions_b)
        coarse_moved = jax.vmap(lambda a, b: _max_move(config, a, b))(shifted, nbrs_b.coarse.reference_position)
        coarse = lax.cond(
            jnp.any(active_b & (coarse_moved > _coarse_limit(config))),
            lambda c: jax.vmap(lambda ci, p: _forced(ci).update(p))(c, shifted),
            lambda c: c,
            nbrs_b.coarse,
        )

        def one(p, c, x, old_overflow):
            radii = _radii_all(config, p.radius, p.wall_radius)
            pi, pj, overflow = build_pairs(config, c, x, radii, nbrs_b.i.shape[1])
            return pi, pj, x[: config.n_grains], overflow | old_overflow

        return (coarse, *jax.vmap(one)(params_b, coarse, positions_b, nbrs_b.overflow))

    def keep(_):
        return nbrs_b.coarse, nbrs_b.i, nbrs_b.j, nbrs_b.reference, nbrs_b.overflow

    coarse, pi, pj, ref, overflow = lax.cond(jnp.any(active_b & (moved > _pair_limit(config))), rebuild, keep, None)
    return Neighbors(coarse, pi, pj, ref, overflow)


def overflowed_members(config: Config, nbrs_b: Neighbors) -> np.ndarray:
    """(B,) bool: which members' lists overflowed (host side)."""
    if config.neighbors == "all_pairs":
        return np.zeros(nbrs_b.i.shape[0], bool)
    return np.asarray(nbrs_b.coarse.did_buffer_overflow).astype(bool) | np.asarray(nbrs_b.overflow)
