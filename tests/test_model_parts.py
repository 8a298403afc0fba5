"""Model parts a scene may switch off: friction, rough walls (smooth walls instead), and what
each switch must keep. A part switched off where it plays no role gives the same answer."""
import math

import numpy as np
import pytest

import granjax as gj
from granjax import SceneError, SimulationError
from granjax.build import random_disks

from conftest import TOL

Y, GAMMA_N, DENSITY = 7.5e7, 7.0e2, 2.0


# --- friction off where friction plays no role ------------------------------------------------


def shaken_pile(friction=True, **kw):
    """40 grains in a rough-walled box of side 25, gravity, shaken at 20 Hz: many contacts."""
    pos, rad = random_disks(40, (0.6, 1.4), 25.0, 1.05, 5)
    vel = np.random.default_rng(5).normal(0, 150.0, (40, 2))
    return gj.make_scene(pos, rad, vel, box_side=25.0, frequency=20.0, amplitude=2.0, friction=friction,
                         dtype="float64", neighbors="all_pairs", **kw)


STEPS = 1000


@pytest.fixture(scope="module")
def frictionless_reference():
    return gj.run(shaken_pile(friction=False), steps=STEPS, record=gj.Record(every=STEPS // 10))


@pytest.mark.parametrize("zero", [dict(mu=0.0), dict(gamma_s=0.0)])
def test_friction_off_equals_friction_on_in_a_frictionless_scene(zero, frictionless_reference):
    """With mu = 0 (or gamma_S = 0) eq. (2) gives F_S = 0: the scene without the tangential part
    follows the same trajectory (and its spins stay zero)."""
    on = gj.run(shaken_pile(friction=True, **zero), steps=STEPS, record=gj.Record(every=STEPS // 10))
    off = frictionless_reference
    assert off.records["elastic"].max() > 0  # the grains did collide
    assert off.state.spin.shape == on.state.spin.shape
    scale = 25.0
    tol = TOL["float64"]["forces"]
    assert np.max(np.abs(np.asarray(on.state.position) - np.asarray(off.state.position))) < tol * scale
    np.testing.assert_allclose(on.records["total_lab"], off.records["total_lab"], rtol=tol)
    assert np.max(np.abs(np.asarray(on.state.spin))) == 0.0
    assert on.records["tangential_gg"][-1] == 0.0 and on.records["tangential_gw"][-1] == 0.0


def test_friction_matters_where_it_plays_a_role(frictionless_reference):
    """The comparison above can fail: with mu = 0.5 the trajectories part."""
    on = gj.run(shaken_pile(friction=True), steps=STEPS, record=gj.Record(every=STEPS // 10))
    diff = np.max(np.abs(np.asarray(on.state.position) - np.asarray(frictionless_reference.state.position)))
    assert diff > 1e-6
    assert on.records["tangential_gg"][-1] > 0


# --- smooth walls -------------------------------------------------------------------------------


def test_wall_kinds():
    pos, rad = [[10.0, 10.0]], [1.0]
    rough = gj.make_scene(pos, rad, box_side=30.0)
    assert rough.config == gj.make_scene(pos, rad, box_side=30.0, walls="rough").config
    assert rough.config.wall_kind == "rough" and rough.config.backstop_stiffness == 100.0
    none = gj.make_scene(pos, rad, box_side=30.0, walls=False)
    assert none.config == gj.make_scene(pos, rad, box_side=30.0, walls="none").config
    assert none.config.wall_kind == "none" and not none.config.backstop
    smooth = gj.make_scene(pos, rad, box_side=30.0, walls="smooth")
    c = smooth.config
    assert c.wall_kind == "smooth" and c.n_wall == 0 and c.backstop and c.backstop_stiffness == 1.0
    assert gj.make_scene(pos, rad, box_side=30.0, walls="smooth", wall_stiffness=10).config.backstop_stiffness == 10
    for bad in ("flat", 1, None):
        with pytest.raises(SceneError, match="walls must be"):
            gj.make_scene(pos, rad, box_side=30.0, walls=bad)
    with pytest.raises(SceneError, match="wall stiffness"):
        gj.make_scene(pos, rad, box_side=30.0, walls="smooth", wall_stiffness=0.0)
    # the paper scene fills the smooth box up to its sides (0.05 cm gap), not inside wall disks
    s = gj.paper_scene(walls="smooth")
    assert s.config.n_wall == 0
    assert np.min(s.position - s.params.radius[:, None]) < 0.5


def half_space_constants(r, stiffness):
    m = DENSITY * math.pi * r**2
    k = (2.0 / 3.0) * stiffness * Y * math.sqrt(r)  # R_eff = R, m_eff = m
    return m, k


def pade_clipped(D):
    """Mueller & Poeschel (2011) Pade [1/4] for the clipped force, x = sqrt(D)."""
    x = math.sqrt(D)
    return (1 + 0.501086 * x) / (1 + 0.501086 * x + 1.15345 * x**2 + 0.577977 * x**3 + 0.532178 * x**4)


def wall_shots(speed, stiffness, gamma_n=GAMMA_N):
    """Two grains, R = 0.6 at the left wall moving left and R = 1.4 at the bottom moving down,
    each just touching; no gravity; run until both contacts are over."""
    radii = np.array([0.6, 1.4])
    pos = np.array([[0.6 * (1 + 1e-9), 10.0], [10.0, 1.4 * (1 + 1e-9)]])
    vel = np.array([[-speed, 0.0], [0.0, -speed]])
    scene = gj.make_scene(pos, radii, vel, box_side=20.0, walls="smooth", wall_stiffness=stiffness,
                          gravity=False, gamma_n=gamma_n, dtype="float64", steps_per_contact=200,
                          neighbors="all_pairs")
    m, k = half_space_constants(1.4, stiffness)
    t_c = 3.218065 * (m**2 / (k**2 * speed)) ** 0.2  # the longer of the two contacts
    steps = int(1.6 * t_c / float(scene.params.dt)) + 20
    result = gj.run(scene, steps=steps, record=gj.Record(every=steps))
    v = np.asarray(result.state.velocity)
    return np.array([v[0, 0], v[1, 1]]) / speed, result, radii


@pytest.mark.parametrize("stiffness", [1.0, 10.0])
@pytest.mark.parametrize("speed", [10.0, 100.0, 1000.0])
def test_smooth_wall_restitution_is_hertz_against_a_half_space(speed, stiffness):
    """e of a grain on a flat wall = the clipped viscoelastic Hertz law with R_eff = R and
    m_eff = m (Pade closed form), the wall's Y* and gamma_n both scaled by its stiffness."""
    e, result, radii = wall_shots(speed, stiffness)
    c = 1.5 * GAMMA_N / Y  # unchanged by the scaling
    for k, r in enumerate(radii):
        m, kk = half_space_constants(r, stiffness)
        D = c * (kk / m) ** 0.4 * speed**0.2
        assert abs(e[k] - pade_clipped(D)) < TOL["float64"]["restitution"], (r, e[k], pade_clipped(D))
    # the ledger: the kinetic energy lost went into the grain-wall normal damping, none to friction
    rec, ini = result.records, result.initial
    lost = ini["kinetic"] - rec["kinetic"][-1]
    assert rec["normal_gw"][-1] == pytest.approx(lost, rel=TOL["float64"]["ledger_contact"])
    assert rec["tangential_gw"][-1] == 0.0 and rec["wall_work"][-1] == 0.0


def test_smooth_wall_undamped_contact_is_elastic():
    e, result, radii = wall_shots(100.0, 1.0, gamma_n=0.0)
    np.testing.assert_allclose(e, 1.0, atol=TOL["float64"]["elastic"])
    assert result.records["normal_gw"][-1] == 0.0
    assert result.records["elastic"][-1] == 0.0  # both contacts over


def test_smooth_wall_dt_rule_includes_the_lightest_grain_on_a_flat_wall():
    """dt = t_c / 50 with t_c the shortest of the lightest pair and the lightest grain on the
    flat wall (at the wall's stiffness); the pair is critical at stiffness 1, the wall at 10."""
    v = 300.0
    impact = 2 * v
    r = 0.6
    m = DENSITY * math.pi * r**2

    def t_c(m_eff, r_eff, modulus):
        k = (2.0 / 3.0) * modulus * math.sqrt(r_eff)
        return 3.218065 * (m_eff**2 / (k**2 * impact)) ** 0.2

    pos, vel = [[5.0, 5.0], [15.0, 5.0]], [[v, 0.0], [0.0, 0.0]]
    for s in (1.0, 10.0):
        scene = gj.make_scene(pos, [r, 1.0], vel, box_side=20.0, walls="smooth", wall_stiffness=s, gravity=False)
        expected = min(t_c(m / 2, r / 2, Y), t_c(m, r, s * Y)) / 50
        assert float(scene.params.dt) == pytest.approx(expected, rel=TOL["float32"]["dt_rule"])
    none = gj.make_scene(pos, [r, 1.0], vel, box_side=20.0, walls=False, gravity=False)
    stiff = gj.make_scene(pos, [r, 1.0], vel, box_side=20.0, walls="smooth", wall_stiffness=10.0, gravity=False)
    assert float(stiff.params.dt) < 0.6 * float(none.params.dt)


def test_no_grain_escapes_a_stiff_smooth_wall_and_a_soft_one_is_reported():
    """A pile driven into a smooth wall at 2000 cm/s stays inside at wall_stiffness 10; a wall
    of the grains' own material lets the smallest grain through at 3000 cm/s (its centre reaches
    the wall: xi_max > R), and run() stops with the fault instead of going on."""
    pos = np.array([[0.65, 20.0], [2.7, 20.0], [5.55, 20.0]])
    vel = np.full((3, 2), [-2000.0, 0.0])
    scene = gj.make_scene(pos, [0.6, 1.4, 1.4], vel, box_side=40.0, walls="smooth", wall_stiffness=10.0,
                          gravity=False, neighbors="all_pairs")
    r = gj.run(scene, steps=800, record=gj.Record(every=100))
    x = np.asarray(r.state.position)
    assert np.all(x > 0.0) and np.all(x < 40.0)
    assert float(r.state.velocity[0, 0]) > 0  # bounced
    soft = gj.make_scene([[0.65, 20.0]], [0.6], [[-3000.0, 0.0]], box_side=40.0, walls="smooth",
                         gravity=False, neighbors="all_pairs")
    with pytest.raises(SimulationError, match="left the container"):
        gj.run(soft, steps=800, record=gj.Record(every=100))


# --- a shaken smooth-walled box: energy balance, and the neighbour list on it -------------------


def smooth_box(neighbors="list"):
    return gj.paper_scene(frequency=20.0, velocity=600.0, n_grains=60, box_side=35.0, walls="smooth",
                          wall_stiffness=10.0, dtype="float64", neighbors=neighbors)


@pytest.fixture(scope="module")
def smooth_run():
    return gj.run(smooth_box(), cycles=0.5)


def test_energy_balance_in_shaken_smooth_box(smooth_run):
    s = gj.run_summary(smooth_run)
    assert s["balance_error"] < TOL["float64"]["balance"], s["balance_error"]
    assert s["wall_power"] > 0
    parts = s["dissipation_parts"]
    assert parts["normal_gw"] > 0 and parts["tangential_gg"] > 0
    assert parts["tangential_gw"] == 0.0  # the smooth walls are frictionless


def test_all_pairs_equals_list_with_smooth_walls(smooth_run):
    """The list with no wall disks (smooth walls: only grain-grain pairs) against all pairs."""
    ref = gj.run(smooth_box("all_pairs"), cycles=0.5)
    tol = TOL["float64"]
    np.testing.assert_allclose(np.asarray(smooth_run.state.position), np.asarray(ref.state.position),
                               atol=tol["pairs_position"])
    np.testing.assert_allclose(smooth_run.records["total_lab"], ref.records["total_lab"], rtol=tol["pairs_energy"])
