"""The capacity policy: the sizes that shape a neighbour structure (and so the compiled step).

Sizes climb a coarse ladder (1, 2, 3, 4, 6, 8, 12, 16, 24, ...: 2^k and 3 2^(k-1)), so that
fresh allocations of similar scenes meet the same sizes and share one compiled program; the
price is up to 1.5 times the slots in the rebuilds and the pair kernel. Why a coarse ladder: a
compile of the chunk costs seconds (as much as a whole sweep point at a fast drive), and with
fine rounding (multiples of 4 and 8) the settling bed of a slow-cooling chain met new sizes at
nearly every rung and compiled again. More room never loses a neighbour.
"""
from __future__ import annotations

from typing import NamedTuple

from ..scene import Config


def round_up(value: int, multiple: int) -> int:
    return -(-int(value) // multiple) * multiple


def ladder(value: int, multiple: int = 1) -> int:
    """The smallest rung of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and 3 2^(k-1)) that is at
    least ``value``, rounded up to a multiple of ``multiple``."""
    value = max(int(value), 1)
    rung = 1
    while rung < value:
        if rung >= 2 and rung * 3 // 2 >= value:
            rung = rung * 3 // 2
            break
        rung *= 2
    return round_up(rung, multiple)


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
        return Capacity(ladder(self.cell + 1), ladder(self.slots + 1, 8), ladder(self.pairs + 1, 64))


# Spare room of the pair list over the pairs kept at allocation, before the ladder adds its
# own (up to 1.5 times). Not more: every pair slot is visited on every step, and a step in a
# settled bed costs measurably more with each rung of slots.
PAIR_ROOM = 1.25


def pair_capacity(config: Config, count: int) -> int:
    """Pair slots for ``count`` kept pairs: spare room, rounded up the ladder."""
    return ladder(max(int(count * PAIR_ROOM) + 32, config.n_grains), 64)


def cell_capacity(config: Config, fill: int, cell_extra: int, floor: int) -> int:
    """jax-md cell capacity for a fullest cell of ``fill`` grains: spare room, the extra, up
    the ladder, at least ``floor``."""
    return max(ladder(max(int(fill * config.capacity_multiplier) + int(cell_extra), 1)), floor)


def slot_count(config: Config, occupancy: int, slot_extra, floor_slots: int, width: int) -> int:
    """jax-md neighbour slots for a list whose fullest row holds ``occupancy``: spare room, the
    extra, up the ladder, at least ``floor_slots``, at most ``width`` candidates, never fewer
    than the occupancy."""
    wanted = ladder(max(int(occupancy * config.capacity_multiplier) + int(slot_extra), 1), 8)
    return max(min(max(wanted, floor_slots), width), occupancy)


def growth_extras(cells_overflowed: bool, slots_overflowed: bool, cell: int, slots: int, attempt: int):
    """(cell_extra, slot_extra): room to add to the jax-md list's cells and to its neighbour
    slots after an overflow: half the current size times ``attempt`` in the level that
    overflowed, none in the other (which keeps its size). Why apart: every cell of room adds 9
    candidates a grain to each rebuild, and room added to both levels on an overflow of the
    slots alone took a strong drive to cells twice the size it needed, with rebuilds 1.6
    times dearer."""
    return (max(2, cell // 2) * attempt if cells_overflowed else 0,
            max(4, slots // 2) * attempt if slots_overflowed else 0)


def reusable(needed: Capacity, known) -> Capacity:
    """The smallest of ``known`` capacities that holds ``needed`` and is at most one ladder rung
    above it in every size, else ``needed`` itself.

    Why: every new capacity compiles the chunk and the allocation pieces again (seconds for
    the paper scene on a CPU), while a capacity one rung up makes every step dearer. A sweep
    passes the capacities it has compiled only for short batches, where a compile outweighs
    the dearer steps.
    """
    if not known:
        return needed
    top = needed.next_rung()
    fits = [k for k in known if k.covers(needed) and top.covers(k)]
    return min(fits, key=lambda k: (k.pairs, k.cell, k.slots)) if fits else needed
