"""The pair list: each pair once, compacted from the jax-md list and the wall windows.

A pair (i a grain; j a grain with j > i, or a wall disk) is kept when
|r_i - r_j| < R_i + R_j + skin. Grain partners come from the jax-md list's rows;
wall partners from the geometry: the wall disks are fixed in the container frame
(:mod:`granjax.walls`), evenly spaced along the sides, so the ones a grain can reach
are a window of ``m`` consecutive disks along its nearest vertical and its nearest
horizontal side (:func:`wall_window`). Kept candidates are compacted into the list's
slots in row-major order by packed bits (:func:`compact`); the force kernel visits
only the shortest prefix of the list that holds every filled slot (:func:`prefix_index`).
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jax import lax

from ..scene import Config
from .capacity import round_up


def radii_all(config: Config, radius, wall_radius):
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


def wall_candidates(config: Config, grains, box_side, window):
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


def candidates(config: Config, coarse_idx, grains, box_side, window):
    """(N, K + 2m) candidate partners of each grain: jax-md's grain neighbours, then wall disks."""
    n, n_total = config.n_grains, config.n_total
    j = jnp.where(coarse_idx < n, coarse_idx, n_total)  # jax-md marks empty slots with n_grains
    return jnp.concatenate([j, wall_candidates(config, grains, box_side, window)], 1)


def kept_candidates(config: Config, j, positions_all, radii):
    """(N, C) mask over the candidates ``j``: j > i, a real particle, within R_i + R_j + skin."""
    n, n_total = config.n_grains, config.n_total
    jc = jnp.minimum(j, n_total - 1)
    table = jnp.concatenate([positions_all, radii[:, None]], 1)  # one row gather per candidate
    other = table[jc]
    dx = positions_all[:n, 0, None] - other[..., 0]
    dy = positions_all[:n, 1, None] - other[..., 1]
    reach = radii[:n, None] + other[..., 2] + config.skin
    rows = jnp.arange(n, dtype=j.dtype)[:, None]
    return j, (j < n_total) & (j > rows) & (dx * dx + dy * dy < reach * reach)


def build_pairs(config: Config, coarse_idx, positions_all, radii, capacity: int, box_side, window):
    """Compact the pair list from the jax-md list's rows ``coarse_idx`` and the wall windows;
    returns (i, j, overflow).

    Slot s holds the (s+1)-th kept candidate in row-major order (:func:`compact`).
    """
    grains = positions_all[: config.n_grains]
    j, keep = kept_candidates(config, candidates(config, coarse_idx, grains, box_side, window),
                              positions_all, radii)
    if j.shape[1] == 0:  # jax-md allocated no slots (nothing near anything): an empty pair list
        return (jnp.full((capacity,), config.n_grains, jnp.int32),
                jnp.full((capacity,), config.n_total, jnp.int32), jnp.zeros((), bool))
    row, col, filled, total = compact(keep, capacity)
    pi = jnp.where(filled, row, config.n_grains).astype(jnp.int32)
    pj = jnp.where(filled, j[row, col], config.n_total).astype(jnp.int32)
    return pi, pj, total > capacity


def compact(keep, capacity: int):
    """Row and column of the first ``capacity`` True entries of the (N, C) mask ``keep`` in
    row-major order, which of the slots are filled, and the count of True entries.

    Every row is packed into 32-bit words; a slot finds its row by a binary search in the
    running count of the rows (N long), its word by the words' counts, and its bit by a binary
    search with popcounts. Gathers only (scatters are slow on CPUs), and no running count over
    the N * C flat mask: XLA on a CPU lowers a cumsum to a reduce-window whose cost grows with
    its length (several times dearer here at the candidates of a strong drive).
    """
    n = keep.shape[0]
    words, word_counts = pack_bits(keep)  # (N, W)
    row_counts = jnp.sum(word_counts, axis=1)
    ends = jnp.cumsum(row_counts)  # entries up to and including each row
    wanted = jnp.arange(1, capacity + 1, dtype=jnp.int32)
    row = jnp.minimum(jnp.searchsorted(ends, wanted, method="scan"), n - 1).astype(jnp.int32)
    rank = wanted - (ends[row] - row_counts[row])  # of the slot's entry within its row, from 1
    return row, nth_set_bit(words[row], word_counts[row], rank), wanted <= ends[-1], ends[-1]


def pack_bits(mask):
    """(..., C) bool -> (..., W) uint32 words (bit b of word w: column 32 w + b) and their popcounts."""
    c = mask.shape[-1]
    n_words = -(-c // 32)
    pad = [(0, 0)] * (mask.ndim - 1) + [(0, 32 * n_words - c)]
    bits = jnp.pad(mask, pad).reshape(mask.shape[:-1] + (n_words, 32)).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)
    return words, lax.population_count(words).astype(jnp.int32)


def nth_set_bit(words, word_counts, rank):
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


def all_pairs(config: Config):
    """(i, j): every grain-grain and grain-wall pair once (no wall-wall pairs)."""
    n, n_total = config.n_grains, config.n_total
    i, j = np.triu_indices(n_total, 1)
    keep = i < n  # no wall-wall pairs
    i, j = i[keep], j[keep]
    if len(i) == 0:  # a single disk and no walls
        i, j = np.array([n]), np.array([n_total])
    return jnp.asarray(i, jnp.int32), jnp.asarray(j, jnp.int32)


# The force kernel visits only the front of the pair list, down to the shortest of these
# prefixes that holds every filled slot (the build fills slots from the front). A list sized
# for the peak of a cycle (a slow strong drive piles the bed against a wall) mostly holds far
# fewer pairs, and every slot visited costs.
PREFIX_QUARTERS = (1, 2, 3, 4)
PREFIX_MIN = 128


def pair_prefixes(config: Config, capacity: int) -> tuple:
    """The prefix lengths (ascending, the last the whole list) the force kernel may stop at.

    Quarters of the capacity, rounded up to multiples of 64, none under PREFIX_MIN. The
    ``all_pairs`` list is not compacted (every slot holds a pair): the whole list only.
    """
    if config.neighbors == "all_pairs":
        return (capacity,)
    sizes = {min(capacity, round_up(-(-capacity * q // 4), 64)) for q in PREFIX_QUARTERS}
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
