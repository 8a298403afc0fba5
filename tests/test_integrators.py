"""The integrators (granjax.integrators): convergence orders measured by regressing log error
on log dt, differentiability, energy drift and the energy ledger, per scheme.

Every measurement batches its dt values (and phases of the first contact within a step) in one
vmapped run, so each scheme compiles once per test.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import granjax as gj
from granjax import simulate as sim
from granjax.integrators import SCHEMES, GearState
from granjax.build import random_disks

from conftest import TOL
from reference import collision as reference_collision

SCHEME_NAMES = ["verlet", "gear", "euler"]
Y, GAMMA_N = 7.5e7, 7.0e2
R, V = 1.0, 100.0  # two R = 1 disks at 100 cm/s
M_EFF, R_EFF = math.pi, 0.5
K_HERTZ = (2.0 / 3.0) * Y * math.sqrt(R_EFF)
T_C = 3.218065 * (M_EFF**2 / (K_HERTZ**2 * V)) ** 0.2  # undamped Hertz contact time
STEPS_PER_CONTACT = np.array([25, 35, 50, 70, 100, 140, 200])
PHASES = np.arange(8) / 8


def slope(dts, errors):
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


def test_every_scheme_is_offered():
    assert set(SCHEMES) == set(SCHEME_NAMES) == set(gj.build.INTEGRATORS)
    assert [SCHEMES[n].order for n in SCHEME_NAMES] == [2, 5, 1]


# --- binary collisions --------------------------------------------------------------------


def impacts(integrator, cases):
    """Collisions of two R = 1 disks at V, with friction, one vmapped run over ``cases``, rows
    of (steps per contact, phase, gamma_n, angle in degrees off head-on).

    The disks start (phase + 0.5) steps before touching, placed so that their centres lie on
    the x axis at the first touch. From the free flight after the contact: the normal and
    tangential restitution as tests/reference.py defines them (the contact-point tangential
    velocity g . t + R1 w1 + R2 w2, with n and t where the outgoing straight line leaves
    |d| = R1 + R2), and the contact time: from the first touch (exact: nothing acts before)
    to that exit (extrapolated back from the final state, long after the contact)."""
    cases = np.asarray(cases, float)
    size = 40.0
    c = size / 2
    scene = gj.make_scene([[c - 1.5, c], [c + 1.5, c]], [R, R], np.zeros((2, 2)), box_side=size, walls=False,
                          gravity=False, friction=True, neighbors="all_pairs", dtype="float64",
                          integrator=integrator, dt=T_C / 1000)
    state0 = sim.init_state(scene)
    dt = T_C / cases[:, 0]
    approach = (cases[:, 1] + 0.5) * dt
    n_steps = np.ceil(cases[:, 1] + 0.5 + 3.0 * T_C / dt).astype(np.int32)
    theta = np.radians(cases[:, 3])

    def one(dt_i, approach_i, gamma_i, th, n_i):
        p = scene.params.replace(dt=dt_i, gamma_n=gamma_i)
        g0 = V * jnp.stack([jnp.cos(th), jnp.sin(th)])  # v1 - v2
        half = 0.5 * (jnp.array([2 * R, 0.0]) + g0 * approach_i)  # (x2 - x1) / 2 at t = 0
        s = state0.replace(position=jnp.stack([c - half, c + half]), velocity=jnp.stack([0.5 * g0, -0.5 * g0]))
        s = lax.fori_loop(0, n_i, lambda k, s: sim.step(scene.config, p, s), s)
        d = s.position[0] - s.position[1]  # from disk 2 to disk 1
        g = s.velocity[0] - s.velocity[1]
        dg, gg, dd = jnp.dot(d, g), jnp.dot(g, g), jnp.dot(d, d)
        tau = (dg - jnp.sqrt(dg * dg - gg * (dd - (2 * R) ** 2))) / gg  # back to |d| = 2 R
        n = (d - g * tau) / (2 * R)
        t = jnp.array([n[1], -n[0]])
        e_n = jnp.dot(g, n) / g0[0]
        v_t = jnp.dot(g, t) + R * s.spin[0] + R * s.spin[1]
        return e_n, v_t, s.step * dt_i - tau - approach_i

    e_n, v_t, t_contact = (np.asarray(a) for a in jax.jit(jax.vmap(one))(
        jnp.asarray(dt), jnp.asarray(approach), jnp.asarray(cases[:, 2]), jnp.asarray(theta),
        jnp.asarray(n_steps)))
    with np.errstate(invalid="ignore", divide="ignore"):
        e_t = np.where(theta > 0, v_t / (V * np.sin(theta)), np.nan)
    return e_n, e_t, t_contact


@pytest.fixture(scope="module")
def references():
    damped = reference_collision(R, R, V, gamma_n=GAMMA_N, friction=False)
    oblique = reference_collision(R, R, V, 30.0, gamma_n=GAMMA_N)
    return {0.0: (1.0, T_C), GAMMA_N: (damped["restitution"], damped["contact_time"]),
            "oblique": (oblique["restitution"], oblique["tangential_restitution"])}


# measured (2 CPU cores): log-log slopes of the RMS error over 8 phases, 25 to 200 steps per
# contact. The Hertz force is not smooth where a contact opens (F ~ xi^{3/2}, and with damping
# ~ xi^{1/2} dxi/dt), which caps every scheme near order 2 to 2.6 for collisions.
#                 undamped e   undamped t_c   damped e   damped t_c
#   verlet        2.60         2.00           1.90       2.03
#   gear          2.57         2.56           1.87       1.77
#   euler         2.60         2.00           1.87       1.31
# (Symplectic Euler's positions are Verlet's, x_{n+1} - 2 x_n + x_{n-1} = dt^2 a(x_n), when the
# forces do not depend on velocity and a(x_0) = 0: undamped collisions from free flight are
# the same to round-off. Damping, read at the half-step velocity, makes it first order.)
MIN_SLOPES = {
    "verlet": dict(e0=2.3, t0=1.8, e1=1.6, t1=1.8),
    "gear": dict(e0=2.3, t0=2.3, e1=1.6, t1=1.5),
    "euler": dict(e0=2.3, t0=1.8, e1=1.6, t1=1.0),
}
OBLIQUE_STEPS = (50, 200)
OBLIQUE_PHASES = (0.0, 0.25, 0.5, 0.75)


@pytest.fixture(scope="module")
def collision_errors(references):
    """Per scheme: RMS over phases of the head-on restitution and contact-time errors, per
    gamma_n and dt; and the largest over phases of the oblique (30 degrees, friction) normal
    and tangential restitution errors at OBLIQUE_STEPS."""
    gammas = [0.0, GAMMA_N]
    head_on = [(n, p, g, 0.0) for n in STEPS_PER_CONTACT for p in PHASES for g in gammas]
    oblique = [(n, p, GAMMA_N, 30.0) for n in OBLIQUE_STEPS for p in OBLIQUE_PHASES]
    out = {}
    for name in SCHEME_NAMES:
        e_n, e_t, t = impacts(name, head_on + oblique)
        k = len(head_on)
        shape = (len(STEPS_PER_CONTACT), len(PHASES), len(gammas))
        e, tc = e_n[:k].reshape(shape), t[:k].reshape(shape)
        for j, g in enumerate(gammas):
            e_ref, t_ref = references[g]
            out[name, g] = (np.sqrt(np.mean((e[:, :, j] - e_ref) ** 2, 1)),
                            np.sqrt(np.mean((tc[:, :, j] / t_ref - 1) ** 2, 1)))
        en_ref, et_ref = references["oblique"]
        shape = (len(OBLIQUE_STEPS), len(OBLIQUE_PHASES))
        out[name, "oblique"] = (np.max(np.abs(e_n[k:].reshape(shape) - en_ref), 1),
                                np.max(np.abs(e_t[k:].reshape(shape) - et_ref), 1))
    return out


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_collision_convergence_orders(name, collision_errors):
    """(a) undamped Hertz against the closed form (e = 1, t_c); (b) the paper's damping against
    the independent ODE reference (tests/reference.py). Each error must fall with dt at the
    scheme's measured order, and be small at the automatic dt (50 steps a contact)."""
    dts = T_C / STEPS_PER_CONTACT
    lows = MIN_SLOPES[name]
    at_50 = list(STEPS_PER_CONTACT).index(50)
    for g, tag in ((0.0, "0"), (GAMMA_N, "1")):
        e_err, t_err = collision_errors[name, g]
        assert slope(dts, e_err) > lows["e" + tag], (name, g, e_err)
        assert slope(dts, t_err) > lows["t" + tag], (name, g, t_err)
        assert e_err[at_50] < TOL["float64"]["restitution"]
        assert t_err[at_50] < TOL["float64"]["closed_form"]


def test_scheme_differences_in_collisions(collision_errors):
    """What the orders alone do not show: Gear's contact times are ~30 times closer than
    Verlet's at equal dt; Euler is first order once damping is on (slope < 1.6) and Verlet is not."""
    v_t0, g_t0 = collision_errors["verlet", 0.0][1], collision_errors["gear", 0.0][1]
    assert np.all(g_t0 < 0.1 * v_t0)
    dts = T_C / STEPS_PER_CONTACT
    assert slope(dts, collision_errors["euler", GAMMA_N][1]) < 1.6
    assert slope(dts, collision_errors["verlet", GAMMA_N][1]) > 1.8


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_oblique_impact_with_friction(name, collision_errors):
    """Friction and spin through an impact: 30 degrees off head-on, against the independent
    reference (tests/reference.py), at 50 and 200 steps a contact, 4 phases. Measured (largest
    over phases, 50 / 200 steps): tangential restitution off by 2.4e-4 / 1.2e-5 (verlet),
    2.5e-4 / 9.8e-6 (gear), 4.3e-4 / 5.7e-5 (euler): the Coulomb cap switching on and off is
    not smooth, and the schemes come out alike (the smooth test below tells them apart)."""
    err_n, err_t = collision_errors[name, "oblique"]
    assert err_n[0] < TOL["float64"]["restitution"], err_n
    assert err_t[0] < TOL["float64"]["tangential"], err_t
    assert err_t[1] < err_t[0] / 3, err_t


# --- a smooth problem: the nominal orders ----------------------------------------------------

CREVICE_AMPLITUDE = 5e-4  # cm above the rest height
CREVICE_SPIN = 2.0  # rad/s at the start
CREVICE_HORIZON = 0.02  # s, 2.5 periods of the oscillation
CREVICE_STEPS = np.array([250, 354, 500, 707, 1000])  # omega dt = 0.06 to 0.015
WALL_DISKS = (np.array([2.0, 0.0]), np.array([4.0, 0.0]))
GAMMA_S, MU = 30.0, 0.5


def crevice_rhs(gamma_n):
    """One R = 1 grain (m = 2 pi, I = m / 2) in the crevice of two fixed wall disks (R = 1,
    centres 2 apart) under gravity, with friction: eqs. (1)-(3) written again. State (x, y,
    vx, vy, Omega)."""
    m = 2 * math.pi

    def rhs(t, s):
        x, y, vx, vy, w = s
        force, torque = np.array([0.0, -981.0 * m]), 0.0
        for wall in WALL_DISKS:
            d = np.array([x, y]) - wall
            dist = math.hypot(*d)
            n = d / dist
            xi, xi_dot = 2.0 - dist, -(vx * n[0] + vy * n[1])
            fn = max(math.sqrt(0.5) * (Y * 2 / 3 * xi**1.5 + gamma_n * math.sqrt(xi) * xi_dot), 0.0)  # R_eff 1/2
            t_dir = np.array([n[1], -n[0]])
            v_rel = vx * t_dir[0] + vy * t_dir[1] + 1.0 * w
            fs = min(max(GAMMA_S * m * v_rel, -MU * fn), MU * fn)  # m_eff = m against a fixed disk
            force += fn * n - fs * t_dir
            torque -= 1.0 * fs
        return [vx, vy, force[0] / m, force[1] / m, torque / (0.5 * m)]

    return rhs


def crevice_start():
    rhs = crevice_rhs(0.0)
    y_rest = brentq(lambda y: rhs(0.0, [3.0, y, 0.0, 0.0, 0.0])[3], 1.5, 1.732)
    return [3.0, y_rest + CREVICE_AMPLITUDE, 0.0, 0.0, CREVICE_SPIN]


def exact_higher_derivatives(gamma_n, s0):
    """(a_x, a_y, alpha) and their first three time derivatives at t = 0 of the reference
    solution, by a polynomial fit around t = 0: returns (3, 3), rows x, y, Omega."""
    rhs = crevice_rhs(gamma_n)
    h = 2e-5
    ts = np.arange(-4, 5) * h
    sols = [solve_ivp(rhs, (0, s * 5 * h), s0, method="DOP853", rtol=1e-13, atol=1e-16, dense_output=True)
            for s in (-1, 1)]
    acc = np.array([rhs(t, sols[int(t >= 0)].sol(t))[2:] for t in ts])
    return np.array([[np.polyval(np.polyder(np.polyfit(ts, acc[:, c], 6), k), 0.0) for k in (1, 2, 3)]
                     for c in range(3)])


def crevice_errors(integrator, cases):
    """The grain released above its rest position and spinning: it oscillates, rolls and slides
    against viscous friction (below the Coulomb cap) and never leaves the contacts: smooth,
    velocity-dependent forces. Errors |x - x_ref| / amplitude, |y - y_ref| / amplitude and
    |Omega - Omega_ref| / Omega_0 at CREVICE_HORIZON, for each case (gamma_n, exact_start) and
    each step count, in one vmapped run: shape (cases, 3, steps). ``exact_start``: Gear's
    higher derivatives from the reference solution, else zeros."""
    s0 = crevice_start()
    scene = gj.make_scene([[3.0, 3.0]], [1.0], [[0.0, 0.0]], [CREVICE_SPIN], box_side=10.0, walls=True,
                          gravity=True, friction=True, gamma_s=GAMMA_S, mu=MU, neighbors="all_pairs",
                          dtype="float64", integrator=integrator, dt=CREVICE_HORIZON / CREVICE_STEPS.max())
    scene = scene.replace(position=np.array([s0[:2]]))  # pressed into the wall disks
    state0 = sim.init_state(scene)
    refs, gammas, starts, steps = [], [], [], []
    for gamma_n, exact_start in cases:
        ref = solve_ivp(crevice_rhs(gamma_n), (0, CREVICE_HORIZON), s0, method="DOP853", rtol=1e-13, atol=1e-16)
        d = exact_higher_derivatives(gamma_n, s0) if exact_start else np.zeros((3, 3))
        for n in CREVICE_STEPS:
            refs.append(ref.y[[0, 1, 4], -1])
            gammas.append(gamma_n)
            starts.append(d)
            steps.append(n)

    def one(gamma_n, d, n):
        p = scene.params.replace(dt=CREVICE_HORIZON / n, gamma_n=gamma_n)
        s = state0
        if isinstance(s.extra, GearState):
            s = s.replace(extra=GearState(d[None, :2, 0], d[None, :2, 1], d[None, :2, 2],
                                          d[2:, 0], d[2:, 1], d[2:, 2]))
        s = lax.fori_loop(0, n, lambda k, s: sim.step(scene.config, p, s), s)
        return jnp.stack([s.position[0, 0], s.position[0, 1], s.spin[0]])

    out = jax.jit(jax.vmap(one))(jnp.asarray(gammas), jnp.asarray(np.array(starts)), jnp.asarray(steps, jnp.int32))
    scale = np.array([CREVICE_AMPLITUDE, CREVICE_AMPLITUDE, CREVICE_SPIN])
    err = np.abs(np.asarray(out) - np.array(refs)) / scale
    return err.reshape(len(cases), len(CREVICE_STEPS), 3).transpose(0, 2, 1)


# Measured slopes (x, y, Omega): verlet 2.00, 2.00, 2.00; euler 0.99, 1.02, 1.00; gear from the
# exact higher derivatives 4.6, 4.7, 4.2 (errors at 250 steps 1.8e-9, 4.4e-8, 9.5e-11), from
# zeros 2.0 (a'(0) != 0 once forces depend on velocity: the missing x''' at t = 0 costs
# O(dt^2); errors 1.3e-5, 3.4e-6, 8.0e-7 against Verlet's 7.8e-5, 5.5e-4, 1.1e-5). An uncorrected
# Gear spin (the prediction kept) leaves the slopes but makes the spin error 1e-8.
SMOOTH_CASES = {
    "verlet": [((GAMMA_N, False), 1.9, 2.1, None)],
    "euler": [((GAMMA_N, False), 0.9, 1.15, None)],
    "gear": [((GAMMA_N, True), 3.8, 5.5, (2e-8, 2e-7, 1e-9)), ((GAMMA_N, False), 1.8, 2.2, (5e-5, 2e-5, 4e-6))],
}


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_nominal_order_on_a_smooth_problem(name):
    """Where the forces are smooth each scheme shows its order (Scheme.order), in positions and
    in the spin: a grain rolling in a lasting contact, against an ODE reference (DOP853)."""
    cases = SMOOTH_CASES[name]
    errors = crevice_errors(name, [c[0] for c in cases])
    for (case, low, high, largest), err in zip(cases, errors):
        for k, e in enumerate(err):  # x, y, Omega
            assert low < slope(1.0 / CREVICE_STEPS, e) < high, (case, k, e)
            if largest is not None:
                assert e[0] < largest[k], (case, k, e)


# --- differentiability ------------------------------------------------------------------------


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_grad_of_restitution_wrt_gamma_n(name):
    """d e / d gamma_n through a whole damped collision: finite, negative, and equal to central
    differences of the same discrete map (TOL grad_fd)."""
    dt = T_C / 50
    scene = gj.make_scene([[18.95, 20.0], [21.05, 20.0]], [R, R], [[V / 2, 0.0], [-V / 2, 0.0]], box_side=40.0,
                          walls=False, gravity=False, friction=False, neighbors="all_pairs", dtype="float64",
                          integrator=name, dt=dt)
    state0 = sim.init_state(scene)
    n = int(2.5 * T_C / dt) + 50

    def restitution(gamma_n):
        s = sim.rollout(scene.config, scene.params.replace(gamma_n=gamma_n), state0, n)
        return (s.velocity[1, 0] - s.velocity[0, 0]) / V

    g0 = jnp.asarray(GAMMA_N)
    grad = float(jax.jit(jax.grad(restitution))(g0))
    f = jax.jit(restitution)
    h = 1e-3 * GAMMA_N
    fd = (float(f(g0 + h)) - float(f(g0 - h))) / (2 * h)
    assert np.isfinite(grad) and grad < 0
    assert abs(grad - fd) <= TOL["float64"]["grad_fd"] * abs(fd), (grad, fd)
    # and it is the physics: the closed form's de/dgamma (C1 D / gamma to leading order)
    D = 1.5 * GAMMA_N / Y * (K_HERTZ / M_EFF) ** 0.4 * V**0.2
    assert grad == pytest.approx(-1.153449 * D / GAMMA_N * (1 - 2 * 0.798267 / 1.153449 * D),
                                 rel=TOL["float64"]["grad_closed_form"])


# --- energy: drift of a conservative scene and the ledger of a shaken one --------------------


def box_scene(integrator, *, conservative, dtype="float64", n=30, box=16.0, seed=3):
    pos, rad = random_disks(n, (0.6, 1.4), box, 1.05, seed)
    vel = np.random.default_rng(seed).normal(0, 100.0, (n, 2))
    kw = dict(gamma_n=0.0, gamma_s=0.0, amplitude=0.0) if conservative else dict(amplitude=1.0)
    # one Config for both (gamma_n, gamma_s and the drive are parameters): one compilation
    return gj.make_scene(pos, rad, vel, box_side=box, frequency=40.0, dtype=dtype, integrator=integrator,
                         steps_per_contact=50.0, neighbors="all_pairs", **kw)


# Largest relative energy excursion |E - E0| / E0 over 3000 steps at the automatic dt, float64,
# measured: verlet 4.3e-5, gear 4.1e-6, euler 1.7e-3 (Euler's state holds the half-step
# velocity, so the energy it reports is off by O(dt) while contacts are loaded).
DRIFT = {"verlet": TOL["float64"]["drift"], "gear": TOL["float64"]["drift_gear"],
         "euler": TOL["float64"]["drift_euler"]}
# Energy-balance residual (observables.balance_error) over the same steps driven, with damping
# and friction, measured: verlet 4.8e-4, gear 7.2e-6, euler 2.2e-3 (the ledger's trapezoid rule
# pairs each force evaluation with the state it belongs to, for every scheme: t_offset 1).
BALANCE = {"verlet": TOL["float64"]["balance"], "gear": TOL["float64"]["balance_gear"],
           "euler": TOL["float64"]["balance_euler"]}


N_BOX_STEPS = 3000


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_energy_drift_and_ledger(name):
    conservative = box_scene(name, conservative=True)
    result = gj.run(conservative, steps=N_BOX_STEPS, record=gj.Record(every=100, chunk_steps=N_BOX_STEPS))
    e, e0 = result.records["total_lab"], result.initial["total_lab"]
    drift = np.max(np.abs(e - e0)) / abs(e0)
    assert np.max(result.records["elastic"]) > 0  # it collided
    assert result.records["normal_gg"][-1] == 0
    assert drift < DRIFT[name], drift
    driven = gj.run_summary(gj.run(box_scene(name, conservative=False), steps=N_BOX_STEPS,
                                   record=gj.Record(every=100, chunk_steps=N_BOX_STEPS)))
    assert driven["dissipation_power"] > 0 and driven["wall_power"] != 0
    assert driven["balance_error"] < BALANCE[name], driven["balance_error"]
