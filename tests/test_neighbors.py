"""Neighbour lists: the same forces as all pairs; overflow grows the list, never drops contacts."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import granjax as gj
from granjax import neighbors as nb
from granjax import simulate as sim
from granjax.neighbors import jaxmd
from granjax.build import random_disks
from granjax.walls import wall_positions

from conftest import TOL

T = TOL["float64"]


def particles(cfg, p, position):
    """Grains, then wall disks: what the neighbour structure is built over."""
    position = jnp.asarray(position)
    if not cfg.walls:
        return position
    return jnp.concatenate([position, wall_positions(p.box_side, cfg.wall_per_side).astype(position.dtype)])


def one(tree):
    return jax.tree_util.tree_map(lambda x: x[None], tree)


def member0(tree):
    return jax.tree_util.tree_map(lambda x: x[0], tree)


def allocate_one(cfg, p, positions_all, **kw):
    """A single scene's neighbour structure: a batch of one, member 0."""
    return member0(nb.allocate(cfg, one(p), jnp.asarray(positions_all)[None], **kw))


def settled_pile(neighbors="list", dtype="float64", n=200, box=40.0, steps=3000, **kw):
    pos, rad = random_disks(n, (0.6, 1.4), box, 1.05, 11)
    vel = np.random.default_rng(2).normal(0, 200.0, (n, 2))
    scene = gj.make_scene(pos, rad, vel, box_side=box, dtype=dtype, neighbors=neighbors,
                          frequency=20.0, amplitude=2.0, **kw)
    return scene


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_list_forces_equal_all_pairs_on_dense_moving_pile():
    scene = settled_pile()
    state = gj.run(scene, steps=3000).state  # dense pile at the bottom, still moving
    cfg, p = scene.config, scene.params
    cfg_all = dataclasses.replace(cfg, neighbors="all_pairs")
    t = sim.time_of(state, p)
    args = (state.position, state.velocity, state.spin, t)
    a1, w1, aux1 = sim.contact_forces(cfg, p, *args, state.nbrs)
    all_pairs = allocate_one(cfg_all, p, particles(cfg_all, p, state.position))
    a2, w2, aux2 = sim.contact_forces(cfg_all, p, *args, all_pairs)
    # a dense pile: many grains touch something
    empty = state.nbrs.replace(j=jnp.full_like(state.nbrs.j, cfg.n_total))
    touching = np.sum(np.abs(np.asarray(a1) - np.asarray(
        sim.contact_forces(cfg, p, *args, empty)[0])).sum(1) > 0)
    assert touching > 0.3 * cfg.n_grains
    tol = TOL["float64"]["forces"]
    scale = np.max(np.abs(a2))
    assert np.max(np.abs(np.asarray(a1) - np.asarray(a2))) < tol * scale
    assert np.max(np.abs(np.asarray(w1) - np.asarray(w2))) < tol * np.max(np.abs(w2))
    for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw", "elastic"):
        assert float(aux1[k]) == pytest.approx(float(aux2[k]), rel=T["pair_sums"],
                                               abs=T["pair_sums"] * abs(float(aux2["elastic"])))


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_overflow_is_detected_and_run_matches_all_pairs():
    """A list allocated with no spare room overflows as the gas collapses into a pile;
    run() reallocates and redoes the chunk, and the trajectory equals all pairs."""
    tight = settled_pile()
    tight = tight.replace(config=dataclasses.replace(tight.config, capacity_multiplier=1.0))
    ref = settled_pile(neighbors="all_pairs")
    r1 = gj.run(tight, steps=2000, record=gj.Record(every=100))
    r2 = gj.run(ref, steps=2000, record=gj.Record(every=100))
    assert r1.reallocations >= 1
    np.testing.assert_allclose(np.asarray(r1.state.position), np.asarray(r2.state.position),
                               atol=T["list_trajectory"])
    np.testing.assert_allclose(r1.records["total_lab"], r2.records["total_lab"], rtol=T["pair_sums"])


def test_a_box_too_small_for_a_cell_list_runs_as_all_pairs():
    """jax-md keeps no cell list in a box of fewer than 3 cells a side; the list's rebuilds then
    fall back on jax-md's own update, and a run equals all pairs."""
    pos, rad = random_disks(5, (0.5, 0.7), 6.0, 1.05, 3)
    vel = np.random.default_rng(4).normal(0, 100.0, (5, 2))
    runs = [gj.run(gj.make_scene(pos, rad, vel, box_side=6.0, dtype="float64", neighbors=kind,
                                 frequency=20.0, amplitude=1.0), steps=1500) for kind in ("list", "all_pairs")]
    assert nb.capacity_of(runs[0].state.nbrs).cell == 0  # no cell list
    assert nb.capacity_of(runs[0].state.nbrs).slots > 0
    np.testing.assert_allclose(np.asarray(runs[0].state.position), np.asarray(runs[1].state.position),
                               atol=T["list_trajectory"])


def test_fresh_allocations_repeat_static_fields_so_programs_are_not_traced_again():
    """Scenes of one configuration, allocated apart: the same pytree structure and shapes, so
    a jitted program that carries their states is traced once (jax-md's own allocations differ
    in static functions and capacities: each would retrace). Capacities are rounded up, not
    fixed: an allocation that needs more room still gets its own (larger) shape."""
    from granjax.build import paper_scene
    from granjax.simulate import init_state, rollout

    states = [init_state(paper_scene(n_grains=100, seed=seed, dtype="float32")) for seed in (0, 2, 4)]
    scene = paper_scene(n_grains=100, seed=0, dtype="float32")
    traces = []

    def short(state):
        traces.append(1)
        return rollout(scene.config, scene.params, state, 3)

    fn = jax.jit(short)
    shapes = [jax.tree_util.tree_map(lambda x: x.shape, s) for s in states]
    assert all(jax.tree_util.tree_structure(s) == jax.tree_util.tree_structure(states[0]) for s in states)
    assert all(sh == shapes[0] for sh in shapes), shapes
    for s in states:
        jax.block_until_ready(fn(s).position)
    assert len(traces) == 1
    for s in states:  # capacities on the ladder 8, 12, 16, 24, ... (times 8 and 64 for slots, pairs)
        cap = nb.capacity_of(s.nbrs)
        assert nb.ladder(cap.cell) == cap.cell and cap.slots in (nb.ladder(cap.slots, 8), 9 * cap.cell)
        assert cap.pairs == nb.ladder(cap.pairs, 64)


def test_fresh_allocations_compile_a_chunk_once_and_hold_the_memory_mappings_flat():
    """150 fresh allocations of the same capacities in one process: a jitted rollout that
    carries them is traced and compiled once, and the process's memory mappings (each
    compiled program maps some hundreds) do not grow with the allocations."""
    from granjax.build import paper_scene
    from granjax.simulate import init_state, rollout

    scene = paper_scene(n_grains=100, seed=0, dtype="float32")
    cfg, p = scene.config, scene.params
    state = init_state(scene)
    positions = particles(cfg, p, state.position)
    traces = []

    @jax.jit
    def chunk(s):
        traces.append(1)
        return rollout(cfg, p, s, 3)

    def mappings():
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)

    counts, capacities = [], set()
    for k in range(150):
        nbrs = allocate_one(cfg, p, positions)
        capacities.add(nb.capacity_of(nbrs))
        jax.block_until_ready(chunk(state.replace(nbrs=nbrs)).position)
        counts.append(mappings())
    assert len(capacities) == 1
    assert len(traces) == 1 and chunk._cache_size() == 1
    assert counts[-1] - counts[9] < 100, (counts[9], counts[-1])



def test_ladder_rungs():
    ladder = nb.ladder
    assert [ladder(v) for v in (1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49)] == [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64]
    assert ladder(90, 8) == 96 and ladder(500, 64) == 512 and ladder(513, 64) == 768
    for v in range(1, 3000):  # never below the value, never more than 1.5 times it (past the first rungs)
        assert v <= ladder(v) <= max(1.5 * v, 4)


def test_reusable_takes_a_known_capacity_at_most_one_rung_up():
    Capacity, reusable = nb.Capacity, nb.reusable
    need = Capacity(12, 32, 512)
    assert reusable(need, ()) == need
    assert reusable(need, [Capacity(16, 48, 768), Capacity(24, 48, 512)]) == Capacity(16, 48, 768)
    assert reusable(need, [Capacity(24, 48, 512)]) == need  # two rungs up in cells: compile instead
    assert reusable(need, [Capacity(8, 48, 768)]) == need  # too small somewhere: never
    assert reusable(need, [Capacity(12, 40, 512), Capacity(16, 40, 512)]) == Capacity(12, 40, 512)


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_a_reused_larger_capacity_gives_the_same_neighbours_and_steps():
    """allocate taking a known larger capacity (what a sweep does for short batches, so
    that its points share one compiled chunk): that capacity, the same neighbours, the same
    trajectory."""
    from granjax import batch as gb
    from granjax.build import paper_scene

    scenes = [paper_scene(n_grains=100, seed=seed, frequency=40.0, velocity=300.0, dtype="float64") for seed in (0, 1)]
    config = gb.batch_config(scenes)
    plain = gb.init_batch(config, scenes)
    need = nb.capacity_of(plain[1].nbrs)
    bigger = need.next_rung()
    roomy = gb.init_batch(config, scenes, [bigger])
    assert nb.capacity_of(roomy[1].nbrs) == bigger != need
    for b in range(2):
        a, r = jax.tree_util.tree_map(lambda x: x[b], (plain[1].nbrs, roomy[1].nbrs))
        pairs = lambda n: {(int(i), int(j)) for i, j in zip(n.i, n.j) if i < config.n_grains}
        assert pairs(a) == pairs(r) and len(pairs(a)) > 0
        rows = lambda n: [sorted(int(k) for k in row if k < config.n_grains) for row in np.asarray(n.coarse.idx)]
        assert rows(a) == rows(r)
    n = 300
    end_plain = gb.batch_rollout(config, plain[0], plain[1], n)
    end_roomy = gb.batch_rollout(config, roomy[0], roomy[1], n)
    np.testing.assert_allclose(np.asarray(end_roomy.position), np.asarray(end_plain.position), rtol=0,
                               atol=T["regrown_trajectory"])
    assert int(end_plain.nbrs.i.shape[-1]) == need.pairs  # rebuilds keep the capacity they were given
    assert int(end_roomy.nbrs.i.shape[-1]) == bigger.pairs


@pytest.mark.parametrize("shape, p, capacity", [
    ((500, 58), 0.05, 1024),  # the strong 2.5 Hz drive's candidates, room to spare
    ((500, 58), 0.05, 1000),  # fewer slots than entries: the first ones, and the count says so
    ((500, 101), 0.3, 4096),  # four words a row
    ((50, 64), 1.0, 50 * 64 + 3),  # every bit of every word set
    ((7, 1), 0.5, 8), ((3, 40), 0.9, 64), ((1, 5), 0.0, 4)])
def test_compaction_finds_the_true_entries_in_row_major_order(shape, p, capacity):
    """The pair build's compaction against numpy's nonzero."""
    from granjax.neighbors.pairs import compact

    keep = np.random.default_rng(shape[1]).random(shape) < p
    rows, cols = np.nonzero(keep)
    row, col, filled, total = (np.asarray(x) for x in jax.jit(compact, static_argnums=1)(jnp.asarray(keep), capacity))
    m = min(capacity, len(rows))
    assert int(total) == len(rows)
    np.testing.assert_array_equal(filled, np.arange(capacity) < m)
    np.testing.assert_array_equal(row[:m], rows[:m])
    np.testing.assert_array_equal(col[:m], cols[:m])


def test_the_coarse_rebuild_gives_jax_md_lists_neighbours_and_overflow_bits():
    """granjax's rebuild of the jax-md list (jaxmd.rebuilt) against jax-md's own update
    (jaxmd.jaxmd_rebuilt): each grain's neighbour set, the reference positions and the error
    code, on moved grains, with too few slots (neighbour-list overflow) and with the pile
    squeezed into a few cells (cell overflow)."""
    scene = settled_pile()
    cfg, p = scene.config, scene.params
    allp = particles(cfg, p, scene.position)
    nbrs = allocate_one(cfg, p, allp)
    shifted = jaxmd.shift(cfg, allp[: cfg.n_grains])
    ours = jax.jit(lambda c, x: jaxmd.rebuilt(cfg, c, x))
    theirs = jax.jit(lambda c, x: jaxmd.jaxmd_rebuilt(cfg, c, x))
    moved = shifted + jnp.asarray(np.random.default_rng(1).normal(0, 1.0, shifted.shape))
    few_slots = nbrs.coarse.replace(idx=nbrs.coarse.idx[:, :4])
    squeezed = 0.3 * shifted + 10.0
    n = cfg.n_grains
    for coarse, x, code in ((nbrs.coarse, moved, 0), (few_slots, moved, 1), (nbrs.coarse, squeezed, 3)):
        a, b = ours(coarse, x), theirs(coarse, x)
        assert int(a.error) == int(b.error) == code
        np.testing.assert_array_equal(np.asarray(a.reference), np.asarray(b.reference))
        if code == 0:
            rows_a = [set(r[r < n].tolist()) for r in np.asarray(a.idx)]
            rows_b = [set(r[r < n].tolist()) for r in np.asarray(b.idx)]
            assert rows_a == rows_b and sum(map(len, rows_a)) > 4 * n
        assert nb.overflowed(cfg, one(nbrs.replace(coarse=a)))[0] == bool(code)


def test_an_overflow_grows_only_the_level_that_overflowed_and_the_other_keeps_its_size():
    """Room after an overflow: slots for a neighbour-list overflow, cells for a cell-list one,
    growing with the attempt; the reallocated list keeps at least the old cells and slots
    (``at_least``); a pair-list overflow doubles the pair list."""
    from granjax.neighbors.capacity import growth_extras

    scene = settled_pile()
    cfg, p = scene.config, scene.params
    allp = particles(cfg, p, scene.position)[None]
    nbrs = nb.allocate(cfg, one(p), allp)
    have = nb.capacity_of(nbrs)
    cell, slots = have.cell, have.slots

    def with_code(code, pairs=False):
        return nbrs.replace(coarse=nbrs.coarse.replace(error=jnp.full((1,), code, jnp.uint8)),
                            overflow=jnp.full((1,), pairs))

    assert growth_extras(False, True, cell, slots, 1) == (0, max(4, slots // 2))
    assert growth_extras(True, False, cell, slots, 2) == (2 * max(2, cell // 2), 0)
    assert growth_extras(True, True, cell, slots, 1) == (max(2, cell // 2), max(4, slots // 2))
    assert not nb.overflowed(cfg, nbrs)[0] and all(nb.overflowed(cfg, with_code(c))[0] for c in (1, 2, 3))
    grow = lambda code, attempt=1, pairs=False: nb.capacity_of(nb.grown(cfg, one(p), allp, with_code(code, pairs),
                                                                         attempt))
    slots_1, slots_2, cells_1 = grow(1), grow(1, 2), grow(2)
    assert slots_1.cell == cell and slots_2.cell == cell and slots < slots_1.slots <= slots_2.slots
    assert cells_1.cell > cell and cells_1.slots == slots
    assert grow(0, pairs=True) == have._replace(pairs=2 * have.pairs)
    floor = nb.Capacity(2 * cell, 2 * slots, 0)
    got = nb.capacity_of(nb.allocate(cfg, one(p), allp, at_least=floor))
    assert got.cell >= 2 * cell and got.slots >= 2 * slots


@pytest.mark.parametrize("box, wall_radius, wall_gap", [(30.0, 1.0, 0.0), (23.0, 0.7, 1.3), (4.0, 1.0, 0.0)])
def test_pair_list_holds_every_grain_and_wall_pair_within_reach_once(box, wall_radius, wall_gap):
    """Grains along every side and in every corner (where the wall windows of two sides meet):
    the pair list holds exactly the pairs within R_i + R_j + skin that brute force finds, each
    once. Walls of touching disks, of gapped disks, and a box too small for the nearest-side
    rule (every grain gets every wall disk)."""
    rng = np.random.default_rng(5)
    r = 0.6
    c = wall_radius + r + 0.1  # clear of the wall disks, within the skin of them
    corners = [(c, c), (box - c, c), (box - c, box - c), (c, box - c)]
    edges = [(box / 2, c), (box - c, box / 3), (box / 3, box - c - 0.2), (c + 0.3, 2 * box / 3)]
    pos = np.array(corners + edges if box > 10 else [(box / 2, box / 2)])
    if box > 10:
        extra = rng.uniform(c, box - c, (200, 2))
        for p in extra:  # add non-overlapping grains anywhere
            if np.all(np.hypot(*(pos - p).T) > 2 * r + 0.01):
                pos = np.vstack([pos, p])
    rad = np.full(len(pos), r)
    scene = gj.make_scene(pos, rad, box_side=box, wall_radius=wall_radius, wall_gap=wall_gap, dtype="float64")
    cfg, p = scene.config, scene.params
    allp = np.asarray(particles(cfg, p, pos))
    nbrs = allocate_one(cfg, p, allp)
    radii = np.concatenate([rad, np.full(cfg.n_wall, wall_radius)])
    n = cfg.n_grains
    d = np.hypot(allp[:n, None, 0] - allp[None, :, 0], allp[:n, None, 1] - allp[None, :, 1])
    within = d < radii[:n, None] + radii[None, :] + cfg.skin
    expected = {(i, j) for i, j in zip(*np.nonzero(within)) if j > i}
    i, j = np.asarray(nbrs.i), np.asarray(nbrs.j)
    listed = [(a, b) for a, b in zip(i, j) if b < cfg.n_total]
    assert len(listed) == len(set(listed))  # no pair twice
    assert set(listed) == expected
    assert any(b >= n for _, b in expected)  # wall pairs are tested
    if box < 10:
        assert nbrs.wall_window.shape[0] == cfg.n_wall
    else:
        assert nbrs.wall_window.shape[0] < cfg.n_wall // 2


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_the_force_kernel_stops_at_the_shortest_prefix_that_holds_every_pair():
    """A pair list with far more slots than pairs: the kernel over the chosen prefix gives the
    forces of the whole list (the slots it skips are empty), and the index is the shortest
    prefix that holds every filled slot, for one scene and for a batch (the longest need)."""
    scene = settled_pile(steps=0)
    cfg, p = scene.config, scene.params
    state = gj.run(scene, steps=500).state
    positions = particles(cfg, p, state.position)
    need = nb.capacity_of(allocate_one(cfg, p, positions)).pairs
    roomy = allocate_one(cfg, p, positions, pair_capacity=4 * need)
    count = int(np.sum(np.asarray(roomy.j) < cfg.n_total))
    sizes = nb.pair_prefixes(cfg, roomy.i.shape[0])
    assert sizes[-1] == roomy.i.shape[0] and len(sizes) == 4 and list(sizes) == sorted(sizes)
    index = int(nb.prefix_index(cfg, roomy.j))
    assert sizes[index] >= count and (index == 0 or sizes[index - 1] < count)
    assert index < len(sizes) - 1  # the test exercises a real prefix
    t = sim.time_of(state, p)
    args = (state.position, state.velocity, state.spin, t)
    a_auto, w_auto, aux_auto = sim.contact_forces(cfg, p, *args, roomy)
    a_full, w_full, aux_full = sim.contact_forces(cfg, p, *args, roomy, prefix=len(sizes) - 1)
    np.testing.assert_array_equal(np.asarray(a_auto), np.asarray(a_full))
    np.testing.assert_array_equal(np.asarray(w_auto), np.asarray(w_full))
    for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw", "elastic", "overlap"):
        assert float(aux_auto[k]) == pytest.approx(float(aux_full[k]), rel=T["prefix"], abs=1e-300)
    # too short a prefix drops pairs: the choice matters
    if index > 0:
        a_short = sim.contact_forces(cfg, p, *args, roomy, prefix=index - 1)[0]
        assert np.max(np.abs(np.asarray(a_short) - np.asarray(a_full))) > 0
    # a batch takes the prefix its fullest member needs
    slots = jnp.arange(roomy.j.shape[0])
    fuller = jnp.where(slots <= sizes[-2], 0, cfg.n_total)  # a member filled past the last prefix
    assert int(nb.prefix_index(cfg, jnp.stack([roomy.j, fuller]))) == len(sizes) - 1
    assert int(nb.prefix_index(cfg, jnp.stack([roomy.j, roomy.j]))) == index
    # the all-pairs list is not compacted: always whole
    assert nb.pair_prefixes(dataclasses.replace(cfg, neighbors="all_pairs"), 4096) == (4096,)


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_the_spare_room_after_an_overflow_grows_with_the_retries_of_that_chunk_only(monkeypatch):
    """Overflows in chunks 2, 4 and twice in a row in chunk 6: run() grows with attempts 1, 1,
    1, 2 (not 1, 2, 3, 4: room that grew with every overflow of a run reached cells of 256 and
    256 slots over a 60-cycle strong drive); the trajectory equals the run without them."""
    scene = settled_pile()
    calls, attempts = {"n": 0}, []
    real_over, real_grown = nb.overflowed, nb.grown

    def over(config, nbrs_b):  # chunks 2, 4 and the first two tries of chunk 6
        calls["n"] += 1
        return real_over(config, nbrs_b) | (calls["n"] in (2, 5, 8, 9))

    def grown(config, params_b, positions_b, nbrs_b, attempt, known=()):
        attempts.append(attempt)
        return real_grown(config, params_b, positions_b, nbrs_b, attempt, known)

    ref = gj.run(scene, steps=800, record=gj.Record(every=100))
    monkeypatch.setattr(nb, "overflowed", over)
    monkeypatch.setattr(nb, "grown", grown)
    r = gj.run(scene, steps=800, record=gj.Record(every=100, chunk_steps=100))
    assert attempts == [1, 1, 1, 2] and r.reallocations == 4
    np.testing.assert_allclose(np.asarray(r.state.position), np.asarray(ref.state.position),
                               atol=T["regrown_trajectory"])


def test_one_update_over_a_batch_axis_equals_the_unbatched_update_per_member():
    """update() on a batch of one is update_one(); on a batch of two alike members (one of them
    inactive) every member gets update_one's lists; a move within the skin rebuilds nothing."""
    scene = settled_pile()
    cfg, p = scene.config, scene.params
    allp = particles(cfg, p, scene.position)
    nbrs = allocate_one(cfg, p, allp)
    kick = jnp.asarray(np.random.default_rng(3).normal(0, 1.0, (cfg.n_grains, 2)))
    moved = allp.at[: cfg.n_grains].add(kick)  # far past both skins: both levels rebuild
    single = jax.jit(nb.update_one, static_argnums=0)(cfg, p, nbrs, moved)
    batched = jax.jit(nb.update, static_argnums=0)
    of_one = batched(cfg, one(p), one(nbrs), moved[None], jnp.asarray([True]))
    two = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), (p, nbrs))
    of_two = batched(cfg, *two, jnp.stack([moved, moved]), jnp.asarray([True, False]))
    assert not np.array_equal(np.asarray(single.i), np.asarray(nbrs.i))  # it rebuilt
    for got in (member0(of_one), member0(of_two), jax.tree_util.tree_map(lambda x: x[1], of_two)):
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(single)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    still = batched(cfg, one(p), one(nbrs), allp[None] + 0.1 * cfg.skin, jnp.asarray([True]))
    np.testing.assert_array_equal(np.asarray(still.reference[0]), np.asarray(nbrs.reference))
    frozen = batched(cfg, one(p), one(nbrs), moved[None], jnp.asarray([False]))
    np.testing.assert_array_equal(np.asarray(frozen.i[0]), np.asarray(nbrs.i))
