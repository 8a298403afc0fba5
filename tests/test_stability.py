"""Stability (experiments/stability.py maps it): the per-integrator dt bound, the automatic dt's
margin at the paper's drive points, refusal before a run, forced unstable runs stopping with
SimulationError, and float32's limit (refused with a message)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import granjax as gj
from granjax import SceneError, SimulationError
from granjax import simulate as sim
from granjax.integrators import STABILITY_LIMIT
from granjax.build import expected_impact_speed, hertz_contact_time, time_step_rule

from conftest import TOL

SCHEME_NAMES = ["verlet", "gear", "euler"]
Y, GAMMA_N, L, G = 7.5e7, 7.0e2, 100.0, 981.0
PAPER_FREQUENCIES = (2.5, 5.0, 10.0, 20.0, 40.0, 80.0)
PAPER_VELOCITIES = np.geomspace(1.0, 2000.0, 15)  # A omega, cm/s
LIGHTEST = 0.6  # cm, the paper's smallest grain (the dt rule's worst case)
TC_OMEGA = 2.943275 * math.sqrt(1.5 * 5.0 / 4.0)  # t_c omega_max of any Hertz impact (4.03)

# The stated margins: the automatic dt (t_c / 50) is at least this many times below
# (linear) the refusal bound dt_max = STABILITY_LIMIT / omega_max, and (measured) the largest
# dt at which a head-on impact of the lightest pairs, with the paper's damping or without,
# stays stable (finite, no overlap, e <= 1.01) at every phase (experiments/results/stability.md).
LINEAR_MARGIN = {"verlet": 24.0, "euler": 24.0, "gear": 9.0}
MEASURED_MARGIN = 5.0


def paper_drive_points():
    for f in PAPER_FREQUENCIES:
        for v in PAPER_VELOCITIES:
            yield f, v


def paper_rule(f, v, integrator):
    """time_step_rule as make_scene applies it to the paper's scene at (f, A omega), for its
    lightest grain; then the shortening to a whole number of steps per cycle (20 a record)."""
    omega = 2 * math.pi * f
    impact = expected_impact_speed(v / omega, omega, True, G, L, np.zeros((0, 2)))
    radius = np.array([LIGHTEST, 1.4])
    dt_auto, dt_max, t_c = time_step_rule(radius, 2 * math.pi * radius**2, Y, 1.0, True, impact, 50.0,
                                          integrator)
    period = 2 * math.pi / omega
    dt = period / (20 * math.ceil(period / (dt_auto * 20)))
    return dt, dt_max, t_c, impact


@pytest.mark.parametrize("integrator", SCHEME_NAMES)
def test_automatic_dt_has_the_linear_margin_at_every_paper_drive_point(integrator):
    for f, v in paper_drive_points():
        dt, dt_max, t_c, impact = paper_rule(f, v, integrator)
        assert dt <= t_c / 50 * (1 + 1e-12)
        assert dt_max / dt >= LINEAR_MARGIN[integrator], (f, v, dt, dt_max)
        # the bound is the scheme's limit at the peak stiffness: the same fraction of t_c
        assert dt_max / t_c == pytest.approx(STABILITY_LIMIT[integrator] / TC_OMEGA,
                                             rel=TOL["float64"]["stability_bound"])


def test_bounds_differ_per_integrator():
    radius = np.array([0.6, 1.4])
    bounds = {name: time_step_rule(radius, 2 * math.pi * radius**2, Y, 1.0, True, 1000.0, 50.0, name)[1]
              for name in SCHEME_NAMES}
    assert bounds["gear"] < bounds["verlet"] == bounds["euler"]
    assert bounds["gear"] / bounds["verlet"] == pytest.approx(0.75 / 2.0)
    with pytest.raises(SceneError, match="integrator"):
        time_step_rule(radius, 2 * math.pi * radius**2, Y, 1.0, True, 1000.0, 50.0, "rk4")


# --- binary collisions of the lightest pairs ---------------------------------------------------


def impacts(integrator, speeds, ratios, dtype="float64", *, x_contact=50.0, dt=None, n_phases=8,
            gammas=(GAMMA_N, 0.0)):
    """Head-on impacts, one vmapped run over (ratio, pair, speed, phase, gamma_n): R = 0.6 on
    R = 0.6 (free) and R = 0.6 on R = 1 (a wall disk: held by a huge mass), at dt = ratio
    t_c(speed), or the given dt where a ratio is None. Returns restitution, max_overlap,
    finite, passed, each of shape (ratios, 2, speeds, phases, gammas)."""
    scene = gj.make_scene([[10.0, 50.0], [14.0, 50.0]], [0.6, 1.0], np.zeros((2, 2)), box_side=L, walls=False,
                          gravity=False, friction=False, neighbors="all_pairs", dtype=dtype,
                          integrator=integrator, dt=1e-6)
    state0 = sim.init_state(scene)
    rows = []
    for ratio in ratios:
        for r2, fixed in ((0.6, False), (1.0, True)):
            m1, m2 = 2 * math.pi * 0.36, 2 * math.pi * r2**2
            m_eff = m1 if fixed else m1 * m2 / (m1 + m2)
            if fixed:
                m2 = 1e12 * m1
            for v in speeds:
                t_c = hertz_contact_time(m_eff, 0.6 * r2 / (0.6 + r2), v, Y)
                step = ratio * t_c if ratio is not None else dt
                for p in range(n_phases):
                    for g in gammas:
                        gap = (p / n_phases + 0.5) * step * v
                        x2 = x_contact + r2
                        rows.append((step, g, 0.6, r2, m1, m2, x2 - 0.6 - r2 - gap, x2, v * m2 / (m1 + m2),
                                     -v * m1 / (m1 + m2), int(math.ceil(p / n_phases + 2.5 + 3 * t_c / step))))
    a = np.array(rows)

    def one(dt_i, g_i, r1, r2, m1, m2, x1, x2, v1, v2, n_i):
        p = scene.params.replace(dt=dt_i, gamma_n=g_i, radius=jnp.stack([r1, r2]), mass=jnp.stack([m1, m2]))
        s = state0.replace(position=jnp.array([[x1, 50.0], [x2, 50.0]]), velocity=jnp.array([[v1, 0.0], [v2, 0.0]]))
        s = lax.fori_loop(0, n_i, lambda k, s: sim.step(scene.config, p, s), s)
        e = (s.velocity[1, 0] - s.velocity[0, 0]) / (v1 - v2)
        finite = jnp.all(jnp.isfinite(s.position)) & jnp.all(jnp.isfinite(s.velocity))
        return e, s.max_overlap, finite, s.position[1, 0] < s.position[0, 0]

    f = scene.config.jnp_dtype
    cols = [jnp.asarray(a[:, k], f) for k in range(10)] + [jnp.asarray(a[:, 10], jnp.int32)]
    out = jax.jit(jax.vmap(one))(*cols)
    shape = (len(ratios), 2, len(speeds), n_phases, len(gammas))
    return [np.asarray(o).reshape(shape) for o in out]


@pytest.mark.parametrize("integrator", SCHEME_NAMES)
def test_automatic_dt_has_the_measured_margin(integrator):
    """At MEASURED_MARGIN times the automatic dt, impacts of the lightest pairs at the slowest
    and the fastest impact speeds the paper's drive points plan for are still stable, damped
    and undamped, at every phase; at the automatic dt they are accurate."""
    planned = [paper_rule(f, v, integrator)[3] for f, v in paper_drive_points()]
    speeds = [min(planned), max(planned)]
    assert speeds[0] == pytest.approx(math.sqrt(2 * G * L) + 2 * 1.0) and speeds[1] == pytest.approx(4443, rel=1e-3)
    e, overlap, finite, passed = impacts(integrator, speeds, [MEASURED_MARGIN / 50.0, 1 / 50.0])
    assert np.all(finite) and not np.any(passed)
    assert np.max(overlap) < 0.9
    assert np.max(e[0]) < 1.01, np.max(e[0])
    assert np.max(np.abs(e[1, ..., 1] - 1.0)) < TOL["float64"]["restitution"]  # undamped: e = 1


# --- refusal before the run, and the forced run ----------------------------------------------


def head_on_pair(integrator, dt=None, allow=False):
    """Two R = 1 disks meeting head-on at 1000 cm/s; and the scene's stability bound."""
    vel = np.array([[500.0, 0.0], [-500.0, 0.0]])
    scene = gj.make_scene([[10.0, 10.0], [12.2, 10.0]], [1.0, 1.0], vel, box_side=30.0, walls=False,
                          gravity=False, integrator=integrator, neighbors="all_pairs", dtype="float64", dt=dt,
                          allow_unstable_dt=allow)
    impact = expected_impact_speed(0.0, 0.0, False, G, 30.0, vel)
    dt_max = time_step_rule(np.ones(2), 2 * math.pi * np.ones(2), Y, 1.0, False, impact, 50.0, integrator)[1]
    return scene, dt_max


@pytest.mark.parametrize("integrator", SCHEME_NAMES)
def test_dt_above_the_bound_is_refused_before_the_run(integrator):
    _, dt_max = head_on_pair(integrator)
    with pytest.raises(SceneError, match=f"stability bound .*{integrator}"):
        head_on_pair(integrator, dt=1.01 * dt_max)
    scene, _ = head_on_pair(integrator, dt=0.99 * dt_max)
    assert float(scene.params.dt) == pytest.approx(0.99 * dt_max)


@pytest.mark.parametrize("integrator", SCHEME_NAMES)
def test_forced_unstable_run_stops_with_an_error(integrator):
    """allow_unstable_dt=True at 1.5 times the bound: the collision throws the disks out of the
    box (measured at step 6 for Verlet and Euler, 63 for Gear) and the run raises
    SimulationError naming the step and time, with a finite last good state, instead of
    returning numbers."""
    _, dt_max = head_on_pair(integrator)
    scene, _ = head_on_pair(integrator, dt=1.5 * dt_max, allow=True)
    with pytest.raises(SimulationError, match="simulation unstable at step .* left the container") as info:
        gj.run(scene, steps=200, record=gj.Record(every=20))
    err = info.value
    assert 0 < err.step <= 200 and err.time == pytest.approx(err.step * 1.5 * dt_max)
    assert np.all(np.isfinite(np.asarray(err.state.position)))


# --- float32 ------------------------------------------------------------------------------------


def test_float32_refuses_drives_it_cannot_resolve():
    with pytest.raises(SceneError, match="float32 cannot resolve this drive.*float64"):
        gj.paper_scene(frequency=20.0, velocity=15.0, n_grains=10)
    assert gj.paper_scene(frequency=20.0, velocity=15.0, n_grains=10, dtype="float64")
    assert gj.paper_scene(frequency=20.0, velocity=15.0, n_grains=10, allow_coarse_float32=True)
    assert gj.paper_scene(frequency=40.0, velocity=30.0, n_grains=10)  # 76 spacings a step


def test_float32_loses_the_damping_of_slow_impacts_near_the_far_wall():
    """Why the refusal: at the automatic dt of 20 Hz, 600 cm/s, two R = 0.6 grains meeting at
    x = 95 cm at 10 cm/s (31 float32 spacings a step) come out with e off by about 1 - e (+0.029
    measured); at 300 cm/s (919 spacings) e is right to TOL."""
    dt = float(gj.paper_scene(frequency=20.0, velocity=600.0, n_grains=1).params.dt)
    speeds = [10.0, 300.0]

    def pade(v):
        m_eff, r_eff = math.pi * 0.36, 0.3
        x = math.sqrt(1.5 * GAMMA_N / Y * ((2 / 3) * Y * math.sqrt(r_eff) / m_eff) ** 0.4 * v**0.2)
        return (1 + 0.501086 * x) / (1 + 0.501086 * x + 1.15345 * x**2 + 0.577977 * x**3 + 0.532178 * x**4)

    ref = np.array([pade(v) for v in speeds])
    e = impacts("verlet", speeds, [None], "float32", x_contact=95.0, dt=dt, gammas=(GAMMA_N,))[0][0, 0, :, :, 0]
    err = np.mean(e, -1) - ref  # float64 gets both right to 1e-4 (experiments/results/stability.md)
    assert err[0] > 0.5 * (1 - ref[0]), err
    assert abs(err[1]) < TOL["float32"]["restitution"], err
