"""Neighbour search: a jax-md neighbour list feeding a compact list of pairs.

Two levels, because on a CPU the force kernel's cost grows with the number of
slots it visits and jax-md's rebuild costs about 1 ms for the paper scene:

1. ``coarse``: a jax-md Dense neighbour list (cell list inside) over the grains,
   with cutoff ``max(R_i + R_j) + skin`` and its own extra skin
   ``coarse_skin - skin``; rebuilt when a grain has moved more than
   ``(coarse_skin - skin) / 2`` since its last build (checked when pairs are built).
   jax-md allocates it; the rebuilds inside a run (:func:`_rebuilt`) take jax-md's cell
   list and compact each grain's row themselves, 4 times cheaper than jax-md's update.
2. ``i, j``: each pair once (i a grain; j a grain with j > i, or a wall disk),
   kept when |r_i - r_j| < R_i + R_j + skin. It is rebuilt (a cheap compaction)
   when a grain has moved more than ``skin / 2`` since the last pair build, from
   ``coarse`` for grain pairs and, for wall disks, from the geometry: the wall
   disks are fixed in the container frame (:mod:`granjax.walls`), evenly spaced
   along the sides, so the ones a grain can reach are a window of ``m``
   consecutive disks along its nearest vertical and its nearest horizontal side
   (``Neighbors.wall_window``). Keeping the 200 wall disks of the paper scene out
   of the jax-md list makes its rebuild 2.6 times cheaper (measured).

Why no contact is ever missed: at a pair build every grain pair within
R_i + R_j + skin is in ``coarse`` (jax-md's guarantee with the cutoff above),
and every wall disk within R_i + R_w + skin of a grain is in its window (the
window spans 2 (cutoff + skin) along the side; a grain within that reach of a
side is nearer to it than to the opposite side while L >= 2 (cutoff + skin),
else every grain gets every wall disk); so it is in the pair list. Until the
next pair build no grain moves more than skin/2, so a pair left out (farther
than R_i + R_j + skin) cannot touch.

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
import math
import importlib.util
import sys
import types
from typing import Any, NamedTuple

import jax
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
    wall_window: Any  # (m,) int32 0..m-1: wall disks a grain may reach along a side; (0,) without wall disks


def list_margin(config: Config) -> float:
    """Offset between container coordinates and jax-md's box [0, L + 2 margin)."""
    return config.cutoff + config.coarse_skin


@functools.lru_cache(maxsize=64)
def neighbor_fns(config: Config, box_side: float):
    """jax-md ``NeighborListFns`` for this configuration (cached: one per scene kind)."""
    partition, space = jax_md_modules()
    displacement, _ = space.free()
    box = box_side + 2.0 * list_margin(config)
    return partition.neighbor_list(
        displacement,
        box,
        r_cutoff=config.cutoff + config.skin,
        dr_threshold=config.coarse_skin - config.skin,
        capacity_multiplier=config.capacity_multiplier,
        format=partition.NeighborListFormat.Dense,
    )


def _radii_all(config: Config, radius, wall_radius):
    if not config.walls:
        return radius
    return jnp.concatenate([radius, jnp.full((config.n_wall,), wall_radius, radius.dtype)])


def wall_window(config: Config, box_side: float):
    """Offsets 0..m-1 of the wall disks a grain may reach along one side (host side).

    ``box_side``: the smallest container side the window must serve (a batch's smallest).
    m = floor(2 (cutoff + skin) / spacing) + 2 covers every disk whose centre lies within
    cutoff + skin of the grain's projection on the side. In a box too small for the
    nearest-side rule (L < 2 (cutoff + skin)), or when the window would hold every disk,
    m = n_wall: every grain gets every wall disk.
    """
    if not config.walls or config.n_wall == 0:
        return jnp.zeros((0,), jnp.int32)
    reach = config.cutoff + config.skin
    spacing = box_side / config.wall_per_side
    m = int(math.floor(2.0 * reach / spacing)) + 2
    if box_side < 2.0 * reach or 2 * m >= config.n_wall:
        m = config.n_wall
    return jnp.arange(m, dtype=jnp.int32)


def _wall_candidates(config: Config, grains, box_side, window):
    """(N, 2m) columns (n_grains + g) of the wall disks g near each grain's nearest sides.

    Wall disk g sits at perimeter coordinate u = g L / per_side, counter-clockwise from
    (0, 0) (:func:`granjax.walls.wall_positions`): bottom u = x, right u = L + y,
    top u = 3L - x, left u = 4L - y, modulo 4L (the corners close the loop). A disk of
    the horizontal side's window that is also in the vertical side's (near a corner) is
    dropped (n_total), so no pair appears twice.
    """
    n, n_total, nw = config.n_grains, config.n_total, config.n_wall
    m = window.shape[0]
    if m == 0:
        return jnp.zeros((n, 0), jnp.int32)
    if m == nw:
        return jnp.broadcast_to(n + window, (n, nw))
    L = jnp.asarray(box_side, grains.dtype)
    spacing = L / config.wall_per_side
    reach = config.cutoff + config.skin
    x, y = grains[:, 0], grains[:, 1]
    u_vertical = jnp.where(x < 0.5 * L, 4.0 * L - y, L + y)
    u_horizontal = jnp.where(y < 0.5 * L, x, 3.0 * L - x)
    start_v = jnp.floor((u_vertical - reach) / spacing).astype(jnp.int32)
    start_h = jnp.floor((u_horizontal - reach) / spacing).astype(jnp.int32)
    g_v = jnp.mod(start_v[:, None] + window, nw)
    g_h = jnp.mod(start_h[:, None] + window, nw)
    twice = jnp.mod(g_h - start_v[:, None], nw) < m
    return jnp.concatenate([n + g_v, jnp.where(twice, n_total, n + g_h)], 1)


def _candidates(config: Config, coarse_idx, grains, box_side, window):
    """(N, K + 2m) candidate partners of each grain: jax-md's grain neighbours, then wall disks."""
    n, n_total = config.n_grains, config.n_total
    j = jnp.where(coarse_idx < n, coarse_idx, n_total)  # jax-md marks empty slots with n_grains
    return jnp.concatenate([j, _wall_candidates(config, grains, box_side, window)], 1)


def _kept_candidates(config: Config, j, positions_all, radii_all):
    """(N, C) mask over the candidates ``j``: j > i, a real particle, within R_i + R_j + skin."""
    n, n_total = config.n_grains, config.n_total
    jc = jnp.minimum(j, n_total - 1)
    table = jnp.concatenate([positions_all, radii_all[:, None]], 1)  # one row gather per candidate
    other = table[jc]
    dx = positions_all[:n, 0, None] - other[..., 0]
    dy = positions_all[:n, 1, None] - other[..., 1]
    reach = radii_all[:n, None] + other[..., 2] + config.skin
    rows = jnp.arange(n, dtype=j.dtype)[:, None]
    return j, (j < n_total) & (j > rows) & (dx * dx + dy * dy < reach * reach)


def build_pairs(config: Config, coarse, positions_all, radii_all, capacity: int, box_side, window):
    """Compact the pair list from the jax-md list and the wall windows; returns (i, j, overflow).

    Slot s holds the (s+1)-th kept candidate in row-major order (:func:`_compact`).
    """
    grains = positions_all[: config.n_grains]
    j, keep = _kept_candidates(config, _candidates(config, coarse.idx, grains, box_side, window),
                               positions_all, radii_all)
    if j.shape[1] == 0:  # jax-md allocated no slots (nothing near anything): an empty pair list
        return (jnp.full((capacity,), config.n_grains, jnp.int32),
                jnp.full((capacity,), config.n_total, jnp.int32), jnp.zeros((), bool))
    row, col, filled, total = _compact(keep, capacity)
    pi = jnp.where(filled, row, config.n_grains).astype(jnp.int32)
    pj = jnp.where(filled, j[row, col], config.n_total).astype(jnp.int32)
    return pi, pj, total > capacity


def _compact(keep, capacity: int):
    """Row and column of the first ``capacity`` True entries of the (N, C) mask ``keep`` in
    row-major order, which of the slots are filled, and the count of True entries.

    Every row is packed into 32-bit words; a slot finds its row by a binary search in the
    running count of the rows (N long), its word by the words' counts, and its bit by a binary
    search with popcounts. Gathers only (scatters are slow on CPUs), and no running count over
    the N * C flat mask: XLA on a CPU lowers a cumsum to a reduce-window whose cost grows with
    its length. Measured (probe in a loop of 200, one core, 2026-12-17): 49 us against 116 for
    the running count of the flat mask over the 500 x 58 candidates of a strong 2.5 Hz drive,
    97 against 380 at 500 x 101.
    """
    n = keep.shape[0]
    words, word_counts = _packed(keep)  # (N, W)
    row_counts = jnp.sum(word_counts, axis=1)
    ends = jnp.cumsum(row_counts)  # entries up to and including each row
    wanted = jnp.arange(1, capacity + 1, dtype=jnp.int32)
    row = jnp.minimum(jnp.searchsorted(ends, wanted, method="scan"), n - 1).astype(jnp.int32)
    rank = wanted - (ends[row] - row_counts[row])  # of the slot's entry within its row, from 1
    return row, _nth_set_bit(words[row], word_counts[row], rank), wanted <= ends[-1], ends[-1]


def _packed(mask):
    """(..., C) bool -> (..., W) uint32 words (bit b of word w: column 32 w + b) and their popcounts."""
    c = mask.shape[-1]
    n_words = -(-c // 32)
    pad = [(0, 0)] * (mask.ndim - 1) + [(0, 32 * n_words - c)]
    bits = jnp.pad(mask, pad).reshape(mask.shape[:-1] + (n_words, 32)).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)
    return words, lax.population_count(words).astype(jnp.int32)


def _nth_set_bit(words, word_counts, rank):
    """Column (32 w + b) of the ``rank``-th set bit (from 1) of each row of packed ``words``
    (..., W) with popcounts ``word_counts``; ``rank`` broadcasts against the leading axes.
    The word by the words' running counts, the bit by a binary search with popcounts. A rank
    past the row's count gives some column of its last word (the caller masks it)."""
    word = jnp.zeros(rank.shape, jnp.int32)
    before = jnp.zeros(rank.shape, jnp.int32)  # set bits in the words before the rank's word
    running = jnp.zeros(rank.shape, jnp.int32)
    for w in range(words.shape[-1] - 1):
        running = running + word_counts[..., w]
        past = running < rank
        word = word + past
        before = jnp.where(past, running, before)
    rank = rank - before
    bits = jnp.zeros(rank.shape, jnp.uint32)
    for w in range(words.shape[-1]):
        bits = jnp.where(word == w, words[..., w], bits)
    low = jnp.zeros(rank.shape, jnp.int32)  # the largest b with fewer than `rank` set bits in 0..b-1
    for step in (16, 8, 4, 2, 1):
        probe = low + step
        below = bits & ((jnp.uint32(1) << probe.astype(jnp.uint32)) - jnp.uint32(1))
        low = jnp.where(lax.population_count(below).astype(jnp.int32) < rank, probe, low)
    return 32 * word + low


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


def _ladder(value: int, multiple: int = 1) -> int:
    """The smallest rung of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and 3 2^(k-1)) that is at
    least ``value``, rounded up to a multiple of ``multiple`` (see _normalized)."""
    value = max(int(value), 1)
    rung = 1
    while rung < value:
        if rung >= 2 and rung * 3 // 2 >= value:
            rung = rung * 3 // 2
            break
        rung *= 2
    return _round_up(rung, multiple)


# Spare room of the pair list over the pairs kept at allocation, before the ladder adds its
# own (up to 1.5 times). Every pair slot is visited on every step: in the settled bed at the end
# of a 10 Hz slow chain (1435 pairs) a step cost 135 us with 3072 slots (1.5 x spare room, then
# the ladder), 116 with 2560 and 97 with 2048 (measured 2026-12-16, float64, one core).
PAIR_ROOM = 1.25


def _pair_capacity(config: Config, count: int) -> int:
    """Pair slots for ``count`` kept pairs: spare room, rounded up a ladder (see _normalized)."""
    return _ladder(max(int(count * PAIR_ROOM) + 32, config.n_grains), 64)


# The force kernel visits only the front of the pair list, down to the shortest of these
# prefixes that holds every filled slot (the build fills slots from the front). A list sized
# for the peak of a cycle (a 2.5 Hz drive at 804 cm/s piles the bed against a wall: 2048 slots)
# mostly holds far fewer pairs (357 on average there, at most 504 over 4000 steps), and every
# slot visited costs: at that state a step cost 260-300 us with 768 slots and 360-400 with 2048
# (measured 2026-12-17, float64, one core, the other busy).
PREFIX_QUARTERS = (1, 2, 3, 4)
PREFIX_MIN = 128


def pair_prefixes(config: Config, capacity: int) -> tuple:
    """The prefix lengths (ascending, the last the whole list) the force kernel may stop at.

    Quarters of the capacity, rounded up to multiples of 64, none under PREFIX_MIN. The
    ``all_pairs`` list is not compacted (every slot holds a pair): the whole list only.
    """
    if config.neighbors == "all_pairs":
        return (capacity,)
    sizes = {min(capacity, _round_up(-(-capacity * q // 4), 64)) for q in PREFIX_QUARTERS}
    return tuple(sorted(size for size in sizes if size >= PREFIX_MIN or size == capacity))


def prefix_index(config: Config, j):
    """Index into :func:`pair_prefixes` of the shortest prefix holding every filled slot of
    ``j`` (..., P): the number of shorter prefixes whose first slot beyond is filled. With
    leading batch axes, the shortest that serves every member (one index for the batch)."""
    sizes = pair_prefixes(config, j.shape[-1])
    if len(sizes) == 1:
        return jnp.zeros((), jnp.int32)
    filled = j[..., np.asarray(sizes[:-1])] < config.n_total  # (..., k): slot `size` in use
    if filled.ndim > 1:
        filled = jnp.any(filled, axis=tuple(range(filled.ndim - 1)))
    return jnp.sum(filled.astype(jnp.int32))


_STATIC_FNS: dict = {}


class Capacity(NamedTuple):
    """The sizes that shape a neighbour structure (and so the compiled step): jax-md's cell
    capacity, its neighbour slots per grain, and the pair list's length."""

    cell: int
    slots: int
    pairs: int

    def covers(self, other) -> bool:
        return all(a >= b for a, b in zip(self, other))

    def next_rung(self):
        """One rung up the ladder in every size (pairs in multiples of 64, slots of 8)."""
        return Capacity(_ladder(self.cell + 1), _ladder(self.slots + 1, 8), _ladder(self.pairs + 1, 64))


def reusable(needed: Capacity, known) -> Capacity:
    """The smallest of ``known`` capacities that holds ``needed`` and is at most one ladder rung
    above it in every size, else ``needed`` itself.

    Why: every new capacity compiles the chunk and the allocation pieces again, about 7 s for
    the paper scene on this project's CPU, while a capacity one rung up makes every step
    dearer (measured 2026-12-16, float64, 20 Hz, batch of one: 74 us a step with cells of 12,
    94 with 24, 106 with 32, 125 with 32 and 768 pairs). A sweep passes the capacities it has
    compiled only for short batches, where a compile outweighs the dearer steps.
    """
    if not known:
        return needed
    top = needed.next_rung()
    fits = [k for k in known if k.covers(needed) and top.covers(k)]
    return min(fits, key=lambda k: (k.pairs, k.cell, k.slots)) if fits else needed


def capacity_of(nbrs) -> Capacity:
    """The :class:`Capacity` of a (single or stacked) neighbour structure."""
    if nbrs.coarse is None:
        return Capacity(0, 0, int(nbrs.i.shape[-1]))
    return Capacity(int(nbrs.coarse.cell_list_capacity or 0), int(nbrs.coarse.idx.shape[-1]), int(nbrs.i.shape[-1]))


def _normalized(config: Config, box_side: float, coarse):
    """A freshly allocated jax-md list with static fields that repeat across allocations.

    jax-md keeps in a list's static (pytree auxiliary) fields the functions it made at
    allocation (the cell list's and the update's) and its capacities; every allocation makes
    new functions and slightly different capacities, so every jitted program that carries a
    fresh list would be traced and compiled again (each sweep batch, each slow-cooling rung)
    and keep one more executable. Here the functions are the first ones made for this
    configuration and box (they close over the same box, cell size and cutoff), and the cell
    capacity and the neighbour slots (empty slots, as jax-md pads them) are rounded up a
    ladder of ratio 1.5 or less (8, 12, 16, 24, 32, 48, ...; :func:`_ladder`), and so is the
    pair capacity. More room never loses a neighbour. Why a coarse ladder: a compile of the
    chunk costs about 5-8 s (paper scene, this project's CPU), as much as a whole point at
    40-80 Hz; with rounding to the next multiple of 4 and 8 the settling bed of a slow-cooling
    chain met new capacities at nearly every rung and compiled again (measured 2026-12-16:
    a sweep step cost about twice a bench step). The price is up to 1.5 times the slots in the
    rebuilds and the pair kernel (the sweep weighs both, see :func:`reusable`).
    """
    key = (config, float(box_side))
    cell_list_fn, update_fn = _STATIC_FNS.setdefault(key, (coarse.cell_list_fn, coarse.update_fn))
    cap = coarse.cell_list_capacity
    if cap is not None:
        cap = _ladder(cap)
    n_total = coarse.idx.shape[0]
    width = 9 * cap if cap is not None else n_total  # candidate columns of a rebuild (3 x 3 cells in 2D)
    k = coarse.idx.shape[1]
    slots = max(k, min(_ladder(k, 8), width))
    idx = jnp.pad(coarse.idx, ((0, 0), (0, slots - k)), constant_values=n_total)
    return coarse.set(idx=idx, max_occupancy=slots, cell_list_capacity=cap, cell_list_fn=cell_list_fn,
                      update_fn=update_fn)


def _shift(config, positions_all):
    return positions_all + list_margin(config)


def _allocate_one(config: Config, params, positions_all, *, cell_extra: int = 0, slot_extra: int = 0,
             at_least=None, pair_capacity=None) -> Neighbors:
    """A fresh neighbour structure for these positions (host side, not jittable).

    ``cell_extra``, ``slot_extra``: room over jax-md's own in the cell list and in the
    neighbour slots; ``at_least``: a :class:`Capacity` whose cells and slots the new list
    keeps at the least (after an overflow, see :func:`grown`)."""
    grains = positions_all[: config.n_grains]
    if config.neighbors == "all_pairs":
        i, j = _all_pairs(config)
        return Neighbors(None, i, j, grains, jnp.zeros((), bool), jnp.zeros((0,), jnp.int32))
    box_side = float(params.box_side)
    fns = neighbor_fns(config, box_side)
    floor = at_least or Capacity(0, 0, 0)
    shifted = _shift(config, grains)
    coarse = fns.allocate(shifted, extra_capacity=int(cell_extra))
    cap = coarse.cell_list_capacity
    if cap is not None and cap < floor.cell:  # jax-md's cell capacity is its fill times a factor plus the extra
        coarse = fns.allocate(shifted, extra_capacity=int(cell_extra) + floor.cell - cap)
    if cell_extra or slot_extra or floor.slots:  # jax-md adds its extra to both levels: slots from the occupancy
        width = 9 * coarse.cell_list_capacity if coarse.cell_list_capacity is not None else coarse.idx.shape[0]
        slots = _slot_count(config, int(_occupancy(coarse.idx)), slot_extra, floor.slots, width)
        n_total = coarse.idx.shape[0]
        idx = jnp.pad(coarse.idx, ((0, 0), (0, max(slots - coarse.idx.shape[1], 0))), constant_values=n_total)
        coarse = coarse.set(idx=idx[:, :slots], max_occupancy=slots)
    coarse = _normalized(config, box_side, coarse)
    window = wall_window(config, box_side)
    radii = _radii_all(config, params.radius, params.wall_radius)
    if pair_capacity is None:
        candidates = _candidates(config, coarse.idx, grains, params.box_side, window)
        count = int(jnp.sum(_kept_candidates(config, candidates, positions_all, radii)[1]))
        pair_capacity = _pair_capacity(config, count)
    pi, pj, overflow = build_pairs(config, coarse, positions_all, radii, int(pair_capacity), params.box_side,
                                   window)
    return Neighbors(coarse, pi, pj, grains, overflow, window)


def update_one(config: Config, params, nbrs: Neighbors, positions_all) -> Neighbors:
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
        shifted = _shift(config, grains)
        coarse = lax.cond(
            _max_move(config, shifted, nbrs.coarse.reference_position) > _coarse_limit(config),
            lambda c: _rebuilt(config, c, shifted),  # the check is done: skip jax-md's own
            lambda c: c,
            nbrs.coarse,
        )
        radii = _radii_all(config, params.radius, params.wall_radius)
        pi, pj, overflow = build_pairs(config, coarse, positions_all, radii, nbrs.i.shape[0], params.box_side,
                                       nbrs.wall_window)
        return coarse, pi, pj, grains, overflow | nbrs.overflow

    def keep(_):
        return nbrs.coarse, nbrs.i, nbrs.j, nbrs.reference, nbrs.overflow

    coarse, pi, pj, ref, overflow = lax.cond(moved > _pair_limit(config), rebuild, keep, None)
    return Neighbors(coarse, pi, pj, ref, overflow, nbrs.wall_window)


def _pair_limit(config: Config):
    return (0.5 * config.skin) ** 2


def _coarse_limit(config: Config):
    return (0.5 * (config.coarse_skin - config.skin)) ** 2


def _overflowed_one(config: Config, nbrs: Neighbors) -> bool:
    if config.neighbors == "all_pairs":
        return False
    return bool(nbrs.coarse.did_buffer_overflow) or bool(nbrs.overflow)


def _grown_one(config: Config, params, nbrs: Neighbors, positions_all, attempt: int) -> Neighbors:
    """Reallocate after an overflow with more room in whichever level overflowed."""
    cell_extra, slot_extra = coarse_extras(nbrs, attempt)
    capacity = nbrs.i.shape[0] * (2 if bool(nbrs.overflow) else 1)
    return _allocate_one(config, params, positions_all, cell_extra=cell_extra, slot_extra=slot_extra,
                    at_least=capacity_of(nbrs), pair_capacity=capacity)


def _slot_count(config: Config, occupancy: int, slot_extra, floor_slots: int, width: int) -> int:
    """jax-md neighbour slots for a list whose fullest row holds ``occupancy``: spare room, the
    extra, up the ladder, at least ``floor_slots``, at most ``width`` candidates, never fewer
    than the occupancy."""
    wanted = _ladder(max(int(occupancy * config.capacity_multiplier) + int(slot_extra), 1), 8)
    return max(min(max(wanted, floor_slots), width), occupancy)


def coarse_extras(nbrs: Neighbors, attempt: int):
    """(cell_extra, slot_extra): room to add to the jax-md list's cells and to its neighbour
    slots after an overflow (single or stacked lists): half the current size times ``attempt``
    in the level that overflowed, none in the other (which keeps its size: ``at_least``). Why apart: every cell of room adds 9
    candidates a grain to each rebuild, and room added to both levels on an overflow of the
    slots alone took a strong 2.5 Hz drive (465 cm/s, fast setting, 8 cycles) to cells of 64 and
    96 slots where (32, 96) serve; one jax-md rebuild there cost 13.5 ms with cells of 64 and
    8.4 with 32 (measured 2026-12-17, float64, one core, the other busy)."""
    partition, _ = jax_md_modules()
    code = np.bitwise_or.reduce(np.asarray(nbrs.coarse.error.code).ravel())
    cells = bool(code & partition.PartitionErrorCode.CELL_LIST_OVERFLOW)
    slots = bool(code & partition.PartitionErrorCode.NEIGHBOR_LIST_OVERFLOW)
    cell = int(nbrs.coarse.cell_list_capacity or 0)
    return (max(2, cell // 2) * attempt if cells else 0,
            max(4, nbrs.coarse.idx.shape[-1] // 2) * attempt if slots else 0)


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


def _rebuilt(config: Config, coarse, shifted):
    """The jax-md list rebuilt for grain positions ``shifted`` (jax-md's box): jax-md's cell
    list, then the neighbours within ``cutoff + coarse_skin`` among the 3 x 3 cells around each
    grain, each row compacted into the list's slots by :func:`_nth_set_bit`; the same list as
    ``_forced(coarse).update(shifted)`` (each grain's neighbours, perhaps in another order of
    its slots, and the overflow bits raised alike; tests/test_neighbors.py), at a fraction of its cost: jax-md
    compacts with a cumsum and a scatter over every candidate, both slow on a CPU. Measured
    (2026-12-17, float64, one core, the other busy; strong 2.5 Hz drive at 465 cm/s, fast
    setting, cells of 32, 96 slots): a rebuild 1.2 ms against 5.3 for jax-md's update, a whole
    step 244 us against 444 (same state, same process). jax-md still allocates every list.
    In a box of fewer than 3 cells a side jax-md keeps no cell list: its own update then."""
    if coarse.cell_list_fn is None:
        return _forced(coarse).update(shifted)
    partition, _ = jax_md_modules()
    n, slots = shifted.shape[0], coarse.idx.shape[-1]
    cl = coarse.cell_list_fn.update(shifted, coarse.cell_list_capacity)
    ids = cl.id_buffer[..., 0]  # (cells y, cells x, capacity); empty slots hold n
    cx, cy = cl.particle_cell_id[:, 0], cl.particle_cell_id[:, 1]  # at least 3 cells a side: 9 distinct
    cells = [(jnp.mod(cy + dy, ids.shape[0]), jnp.mod(cx + dx, ids.shape[1])) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    candidates = jnp.concatenate([ids[y, x] for y, x in cells], axis=1)  # (N, 9 capacity)
    # the candidates' positions from the cell list's own buffer: a gather of whole cells,
    # several times cheaper on a CPU than one of every candidate's row
    other = jnp.concatenate([cl.position_buffer[y, x] for y, x in cells], axis=1)  # (N, 9 capacity, 2)
    dx, dy = shifted[:, None, 0] - other[..., 0], shifted[:, None, 1] - other[..., 1]
    d2 = dx * dx + dy * dy  # (not a sum over the last axis: XLA then materializes `other`, 10 times dearer)
    reach = config.cutoff + config.coarse_skin
    rows = jnp.arange(n, dtype=candidates.dtype)[:, None]
    near = (candidates < n) & (candidates != rows) & (d2 < reach * reach)
    words, word_counts = _packed(near)
    occupancy = jnp.sum(word_counts, axis=-1)
    rank = jnp.arange(1, slots + 1, dtype=jnp.int32)[None, :]
    column = _nth_set_bit(words[:, None, :], word_counts[:, None, :], rank)
    column = jnp.minimum(column, candidates.shape[1] - 1)  # ranks past the count: masked below
    idx = jnp.where(rank <= occupancy[:, None], jnp.take_along_axis(candidates, column, axis=1), n)
    error = coarse.error.update(partition.PartitionErrorCode.CELL_LIST_OVERFLOW, cl.did_buffer_overflow)
    error = error.update(partition.PartitionErrorCode.NEIGHBOR_LIST_OVERFLOW, jnp.max(occupancy) > slots)
    return coarse.set(idx=idx.astype(coarse.idx.dtype), reference_position=shifted, error=error)


def _forced(coarse):
    """The jax-md list with its reference pushed far away, so that .update() rebuilds."""
    return coarse.set(reference_position=coarse.reference_position + 1e9)


_TEMPLATES: dict = {}


def _template(config: Config, box_side: float, shifted):
    """The first jax-md list allocated for this configuration and box: allocate_batch takes
    its functions and static fields and sizes it (_sized) instead of allocating anew."""
    key = (config, float(box_side))
    if key not in _TEMPLATES:
        _TEMPLATES[key] = _normalized(config, box_side, neighbor_fns(config, box_side).allocate(shifted))
    return _TEMPLATES[key]


def _sized(template, cell: int, slots: int):
    """The template with these capacities, no error bits, and a reference that forces a rebuild."""
    partition, _ = jax_md_modules()
    n = template.idx.shape[0]
    return template.set(idx=jnp.full((n, slots), n, jnp.int32), max_occupancy=slots, cell_list_capacity=cell,
                        error=partition.PartitionError(jnp.zeros((), jnp.uint8)))


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _cell_fill(config: Config, box_side: float, cell_size: float, shifted_b):
    """(B,) the most grains in one cell of jax-md's cell list, per member."""
    partition, _ = jax_md_modules()
    box = box_side + 2.0 * list_margin(config)
    return jax.vmap(lambda x: jnp.max(partition.count_cell_filling(x, box, cell_size)))(shifted_b)


@jax.jit
def _occupancy(idx_b):
    """The most neighbours of any grain of any member (jax-md pads with the grain count)."""
    return jnp.max(jnp.sum(idx_b < idx_b.shape[-2], axis=-1))


@functools.partial(jax.jit, static_argnums=0)
def _pair_counts(config: Config, coarse_b, positions_b, radii_b, sides_b, window):
    def count(c, x, r, side):
        candidates = _candidates(config, c.idx, x[: config.n_grains], side, window)
        return jnp.sum(_kept_candidates(config, candidates, x, r)[1])

    return jax.vmap(count)(coarse_b, positions_b, radii_b, sides_b)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _pairs_batch(config: Config, capacity: int, coarse_b, positions_b, radii_b, sides_b, window):
    return jax.vmap(lambda c, x, r, side: build_pairs(config, c, x, r, capacity, side, window))(
        coarse_b, positions_b, radii_b, sides_b)


@jax.jit
def _forced_update_all(template, shifted_b):
    """Each member's list from the template (compiled once per template shape, see _normalized)."""
    return jax.vmap(lambda p: _forced(template).update(p))(shifted_b)


def _max_move(config: Config, a, b):
    n = config.n_grains
    dx, dy = a[:n, 0] - b[:n, 0], a[:n, 1] - b[:n, 1]
    return jnp.max(dx * dx + dy * dy)


def allocate_batch(config: Config, params_b, positions_b, *, cell_extra: int = 0, slot_extra: int = 0,
                   at_least=None, pair_capacity=None,
                   box_side=None, known=()) -> Neighbors:
    """Stacked neighbour structures, one per member, with shared capacities (host side).

    ``params_b`` and ``positions_b`` carry a leading batch axis. The first jax-md
    list allocated for this configuration and box is the template (_template); the
    capacities come from the members' fullest cell and most-neighboured grain, times
    the spare room, up the ladder; each member's list is a forced update of the
    template at those capacities, so all share them. The cell capacity grows until no
    member overflows. ``box_side``: the largest
    container side of the batch (the cell list covers it). ``known``: capacities
    (:class:`Capacity`) the batch may take instead of its own, see :func:`reusable`.
    """
    if config.neighbors == "all_pairs":
        single = _allocate_one(config, jax.tree_util.tree_map(lambda x: x[0], params_b), positions_b[0])
        b = positions_b.shape[0]
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), single)
    if box_side is None:
        box_side = float(np.max(np.asarray(params_b.box_side)))
    grains_b = positions_b[:, : config.n_grains]
    shifted = _shift(config, grains_b)
    window = wall_window(config, float(np.min(np.asarray(params_b.box_side))))
    base = _template(config, box_side, shifted[0])
    mult = config.capacity_multiplier
    # every piece below is compiled once per capacity rung (and reused by every later
    # allocation on that rung): only the capacities, never the raw estimates, shape a program
    fill = int(jnp.max(_cell_fill(config, box_side, base.cell_size, shifted)))
    floor = at_least or Capacity(0, 0, 0)
    cell = max(_ladder(max(int(fill * mult) + int(cell_extra), 1)), floor.cell)
    for _ in range(8):
        full = _forced_update_all(_sized(base, cell, 9 * cell), shifted)
        if not bool(jnp.any(full.did_buffer_overflow)):
            break
        cell = _ladder(cell + 1)
    else:
        raise RuntimeError("could not allocate a neighbour list for every member of the batch")
    slots = _slot_count(config, int(_occupancy(full.idx)), slot_extra, floor.slots, 9 * cell)
    coarse = full.set(idx=full.idx[..., :slots], max_occupancy=slots)
    radii = jax.vmap(lambda p: _radii_all(config, p.radius, p.wall_radius))(params_b)
    if pair_capacity is None:
        counts = _pair_counts(config, coarse, positions_b, radii, params_b.box_side, window)
        pair_capacity = _pair_capacity(config, int(jnp.max(counts)))
    got = reusable(Capacity(cell, slots, int(pair_capacity)), known)
    if (got.cell, got.slots) != (cell, slots):  # more room, the same neighbours (padding)
        n = coarse.idx.shape[-2]
        idx = jnp.pad(coarse.idx, ((0, 0), (0, 0), (0, got.slots - slots)), constant_values=n)
        coarse = coarse.set(idx=idx, max_occupancy=got.slots, cell_list_capacity=got.cell)
    pi, pj, overflow = _pairs_batch(config, got.pairs, coarse, positions_b, radii, params_b.box_side, window)
    windows = jnp.broadcast_to(window, (positions_b.shape[0],) + window.shape)
    return Neighbors(coarse, pi, pj, grains_b, overflow, windows)


def update_batch(config: Config, params_b, nbrs_b: Neighbors, positions_b, active_b) -> Neighbors:
    """:func:`update` for a batch (jittable): one rebuild decision per level for all members.

    ``active_b`` (B,) masks members that are finished or failed: their moves do
    not trigger rebuilds and their overflow flags are not raised. As in
    :func:`update`, the jax-md lists are checked only when the pair lists are rebuilt.
    """
    if config.neighbors == "all_pairs":
        return nbrs_b
    grains = positions_b[:, : config.n_grains]
    moved = jax.vmap(lambda a, b: _max_move(config, a, b))(grains, nbrs_b.reference)

    def rebuild(_):
        shifted = _shift(config, grains)
        coarse_moved = jax.vmap(lambda a, b: _max_move(config, a, b))(shifted, nbrs_b.coarse.reference_position)
        coarse = lax.cond(
            jnp.any(active_b & (coarse_moved > _coarse_limit(config))),
            lambda c: jax.vmap(lambda ci, p: _rebuilt(config, ci, p))(c, shifted),
            lambda c: c,
            nbrs_b.coarse,
        )

        def one(p, c, x, old_overflow, window):
            radii = _radii_all(config, p.radius, p.wall_radius)
            pi, pj, overflow = build_pairs(config, c, x, radii, nbrs_b.i.shape[1], p.box_side, window)
            return pi, pj, x[: config.n_grains], overflow | old_overflow

        return (coarse, *jax.vmap(one)(params_b, coarse, positions_b, nbrs_b.overflow, nbrs_b.wall_window))

    def keep(_):
        return nbrs_b.coarse, nbrs_b.i, nbrs_b.j, nbrs_b.reference, nbrs_b.overflow

    coarse, pi, pj, ref, overflow = lax.cond(jnp.any(active_b & (moved > _pair_limit(config))), rebuild, keep, None)
    return Neighbors(coarse, pi, pj, ref, overflow, nbrs_b.wall_window)


def overflowed_members(config: Config, nbrs_b: Neighbors) -> np.ndarray:
    """(B,) bool: which members' lists overflowed (host side)."""
    if config.neighbors == "all_pairs":
        return np.zeros(nbrs_b.i.shape[0], bool)
    return np.asarray(nbrs_b.coarse.did_buffer_overflow).astype(bool) | np.asarray(nbrs_b.overflow)


# --- transitional: the batch-axis API ---------------------------------------------------

allocate = allocate_batch
update = update_batch
overflowed = overflowed_members


def grown(config: Config, params_b, positions_b, over_nbrs, attempt, known=()):
    """Reallocate every member's lists with more room in the level that overflowed."""
    cell_extra, slot_extra = (0, 0) if config.neighbors == "all_pairs" else coarse_extras(over_nbrs, attempt)
    capacity = over_nbrs.i.shape[-1] * (2 if bool(jnp.any(over_nbrs.overflow)) else 1)
    return allocate_batch(config, params_b, positions_b, cell_extra=cell_extra, slot_extra=slot_extra,
                          at_least=capacity_of(over_nbrs), pair_capacity=capacity, known=known)
