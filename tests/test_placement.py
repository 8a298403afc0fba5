"""The cell-grid overlap search of granjax.placement against a brute-force check of every pair,
and the refusals it words."""
import numpy as np
import pytest

from granjax import make_scene
from granjax.placement import PAIRS_PER_CHUNK, close_pairs, deepest_overlap, random_disks
from granjax.scene import SceneError


def brute_force_pairs(pos_a, rad_a, pos_b=None, rad_b=None):
    """{(i, j): gap} of every overlapping pair, from the full N x M matrix of gaps."""
    same = pos_b is None
    pos_b, rad_b = (pos_a, rad_a) if same else (pos_b, rad_b)
    gap = np.linalg.norm(pos_a[:, None] - pos_b[None], axis=-1) - (rad_a[:, None] + rad_b[None])
    i, j = np.nonzero(gap < 0)
    keep = i < j if same else np.ones(len(i), bool)
    return {(int(a), int(b)): gap[a, b] for a, b in zip(i[keep], j[keep])}


def grid_pairs(*disks):
    found = {}
    for i, j, gap in close_pairs(*disks):
        for a, b, g in zip(i, j, gap):
            assert (int(a), int(b)) not in found, "a pair found twice"
            found[(int(a), int(b))] = g
    return found


@pytest.mark.parametrize("seed", range(4))
def test_the_grid_finds_the_overlapping_pairs_a_brute_force_check_finds(seed):
    """Random disks of mixed sizes, dense enough for many overlaps (a few hundred pairs),
    in a box whose corner is off the origin: the same pairs, with the same gaps."""
    rng = np.random.default_rng(seed)
    n = 400
    pos = rng.uniform(-7.0, 33.0, size=(n, 2))
    rad = rng.uniform(0.2, 1.5, size=n)
    expected = brute_force_pairs(pos, rad)
    assert len(expected) > 100
    found = grid_pairs(pos, rad)
    assert found.keys() == expected.keys()
    assert all(found[k] == expected[k] for k in expected)
    deepest = min(expected, key=lambda k: (expected[k], k))
    assert deepest_overlap(pos, rad) == (*deepest, expected[deepest])


def test_the_grid_finds_the_pairs_between_two_sets():
    """Grains against a ring of larger wall disks: the same pairs as every grain-wall pair."""
    rng = np.random.default_rng(7)
    pos = rng.uniform(0.0, 20.0, size=(300, 2))
    rad = rng.uniform(0.3, 0.9, size=300)
    angle = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    walls = 10.0 + 9.0 * np.stack([np.cos(angle), np.sin(angle)], -1)
    wall_rad = np.full(40, 1.2)
    expected = brute_force_pairs(pos, rad, walls, wall_rad)
    assert len(expected) > 20
    assert grid_pairs(pos, rad, walls, wall_rad) == expected


def test_disks_stacked_on_one_point_are_searched_in_chunks(monkeypatch):
    """Every disk in one cell: the candidate pairs come in chunks, every pair still found."""
    monkeypatch.setattr("granjax.placement.PAIRS_PER_CHUNK", 50)
    pos = np.full((30, 2), 5.0) + np.linspace(0, 1e-3, 30)[:, None]
    rad = np.full(30, 1.0)
    assert grid_pairs(pos, rad).keys() == brute_force_pairs(pos, rad).keys()
    assert len(brute_force_pairs(pos, rad)) == 30 * 29 // 2 and PAIRS_PER_CHUNK > 50


def test_touching_disks_do_not_overlap():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    assert deepest_overlap(pos, np.ones(3)) is None


def test_the_refusals_name_the_deepest_overlap():
    """make_scene names the pair that overlaps most, as the brute-force check of every pair did."""
    pos = [[10.0, 10.0], [11.9, 10.0], [20.0, 20.0], [21.0, 20.0]]
    with pytest.raises(SceneError, match=r"^initial disks 2 and 3 overlap by 1 cm$"):
        make_scene(pos, [1.0] * 4, box_side=40.0)
    with pytest.raises(SceneError, match=r"^initial disk 1 overlaps wall disk 1 by 0.419 cm "):
        make_scene([[20.0, 20.0], [1.5, 1.5]], [1.0, 1.0], box_side=40.0)


def test_random_disks_keep_the_gap_between_every_pair():
    pos, rad = random_disks(500, (0.6, 1.4), 100.0, 1.05, seed=3)
    assert brute_force_pairs(pos, rad + 0.05 / 2 - 1e-12) == {}
    assert np.all((pos - rad[:, None] >= 1.05) & (pos + rad[:, None] <= 100.0 - 1.05))
