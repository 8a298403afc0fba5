"""Time-stepping schemes. Each advances (x, v, Omega) by one dt with one force evaluation.

A scheme is a :class:`Scheme`, a pair of pure functions split around the force
evaluation (so that the neighbour list can be brought up to date, for one scene
or for a whole batch at once, at the positions where the forces will be read).
Both read and return the grains' motion as a :class:`Kinematics` (x, v, Omega and
the accelerations x'', Omega'' found at the last force evaluation):

- ``predict(k, extra, dt) -> (k_eval, t_offset)``: where, and with which
  velocities, the forces of this step are evaluated (``k_eval``'s accelerations
  are the prediction's); ``t_offset`` (0 or 1) says at which end of the step
  (t + t_offset dt).
- ``correct(k, extra, k_eval, accel, spin_accel, dt) -> (k1, extra1)``: the motion
  at t + dt from the accelerations ``accel``, ``spin_accel`` found at ``k_eval``
  (``k1`` carries them).

``extra`` is the scheme's own state (higher derivatives for predictor-corrector
schemes; ``()`` for velocity Verlet), made by ``init(k)``.

:func:`granjax.simulate.advance` pairs the rates of a step's force evaluation
(dissipation, wall force, elastic energy) with the time t + dt of the new state
(trapezoid rule over the steps): the schemes here all evaluate at
``t_offset`` 1, which is where the state they return lives (exactly for Verlet
and Euler, to the corrector's O(dt^6) change for Gear).

Schemes (``Config.integrator``; stability bounds in :data:`STABILITY_LIMIT`):

- ``"verlet"``: velocity Verlet, order 2, one force evaluation a step.
- ``"gear"``: 6-value Gear predictor-corrector (order 5 for smooth forces).
- ``"euler"``: semi-implicit (symplectic) Euler, order 1.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class Kinematics(NamedTuple):
    """The grains' motion at one instant, as the schemes read and return it."""

    position: jax.Array  # x (N, 2) cm
    velocity: jax.Array  # v = x' (N, 2) cm/s
    spin: jax.Array  # Omega (N,) rad/s
    accel: jax.Array  # a = x'' (N, 2) cm/s^2
    spin_accel: jax.Array  # alpha = Omega' (N,) rad/s^2


class Scheme(NamedTuple):
    """One time-stepping scheme: the three functions of the module's interface and its order."""

    init: Callable  # init(k) -> extra
    predict: Callable  # predict(k, extra, dt) -> (k_eval, t_offset)
    correct: Callable  # correct(k, extra, k_eval, accel, spin_accel, dt) -> (k1, extra1)
    order: int  # global order of accuracy of positions for smooth forces


def _no_extra(k):
    return ()


def _verlet_predict(k, extra, dt):
    # the damping and friction forces depend on velocity, which Verlet knows only
    # at the half step: they are evaluated with the prediction v + dt a
    # (second-order accurate), as is usual in DEM codes
    x1 = k.position + dt * k.velocity + (0.5 * dt * dt) * k.accel
    return k._replace(position=x1, velocity=k.velocity + dt * k.accel, spin=k.spin + dt * k.spin_accel), 1


def _verlet_correct(k, extra, k_eval, accel, spin_accel, dt):
    half = 0.5 * dt
    v1 = k.velocity + half * (k.accel + accel)
    w1 = k.spin + half * (k.spin_accel + spin_accel)
    return Kinematics(k_eval.position, v1, w1, accel, spin_accel), ()


velocity_verlet = Scheme(_no_extra, _verlet_predict, _verlet_correct, 2)
"""Velocity Verlet with a predicted velocity for the velocity-dependent forces."""


# --- semi-implicit (symplectic) Euler ------------------------------------------------


def _euler_predict(k, extra, dt):
    # v_{n+1} = v_n + dt a(x_n, v_n, t_n),  x_{n+1} = x_n + dt v_{n+1}.
    # a = a(x_n, v_n, t_n) is the acceleration carried in the state, read at the end
    # of the previous step, so the whole update happens here and this step's one
    # force evaluation is at the new state (t_offset 1): it is a(x_{n+1}, v_{n+1}),
    # which the next step uses. The same sequence of states as evaluating the forces
    # at the start of each step, and the ledger, the elastic energy and the
    # neighbour list of each state refer to the state's own positions and time.
    v1 = k.velocity + dt * k.accel
    return k._replace(position=k.position + dt * v1, velocity=v1, spin=k.spin + dt * k.spin_accel), 1


def _euler_correct(k, extra, k_eval, accel, spin_accel, dt):
    return k_eval._replace(accel=accel, spin_accel=spin_accel), ()


symplectic_euler = Scheme(_no_extra, _euler_predict, _euler_correct, 1)
"""Semi-implicit (symplectic) Euler, first order: the velocity first, then the position
with the new velocity; forces (velocity-dependent ones included) at the start-of-step
state."""


# --- Gear predictor-corrector ---------------------------------------------------------

# Allen & Tildesley (Computer Simulation of Liquids, 1987, app. E), 6-value Gear for a
# second-order equation, on the scaled derivatives r_k = dt^k / k! d^k x / dt^k;
# c0 = 3/16 because the forces depend on velocity (3/20 would be for forces of the
# positions alone).
GEAR_COEFFICIENTS = (3.0 / 16.0, 251.0 / 360.0, 1.0, 11.0 / 18.0, 1.0 / 6.0, 1.0 / 60.0)


class GearState(NamedTuple):
    """Higher derivatives of the Gear scheme, unscaled (so a state does not depend on
    the dt it was made with). Zero at the start."""

    jerk: jax.Array  # x''' (N, 2)
    snap: jax.Array  # x'''' (N, 2)
    crackle: jax.Array  # x''''' (N, 2)
    spin_jerk: jax.Array  # Omega'' (N,)
    spin_snap: jax.Array  # Omega''' (N,)
    spin_crackle: jax.Array  # Omega'''' (N,)


def _gear_init(k):
    zx, zw = jnp.zeros_like(k.position), jnp.zeros_like(k.spin)
    return GearState(zx, zx, zx, zw, zw, zw)


def _predict_chain(dt, d):
    """d = (d0, d1, ..., d5) derivatives at t; returns the Taylor predictions at t + dt."""
    n = len(d)
    out = []
    for k in range(n):
        # sum_{j >= k} d_j dt^(j-k) / (j-k)!, by Horner from the highest term
        acc = d[n - 1]
        for j in range(n - 2, k - 1, -1):
            acc = d[j] + (dt / (j - k + 1)) * acc
        out.append(acc)
    return out


def _gear_chains(k, extra, dt):
    """The Taylor predictions at t + dt of the position's chain (x, v, a, x''', x'''', x''''')
    and of the spin's (Omega, alpha, Omega'', Omega''', Omega'''')."""
    position = _predict_chain(dt, (k.position, k.velocity, k.accel, extra.jerk, extra.snap, extra.crackle))
    # rotation: the angle is not tracked (no force depends on it), so the spin is
    # the lowest value of its chain: (Omega, alpha, Omega'', ...), see _gear_correct
    spin = _predict_chain(dt, (k.spin, k.spin_accel, extra.spin_jerk, extra.spin_snap, extra.spin_crackle))
    return position, spin


def _gear_predict(k, extra, dt):
    (xp, vp, ap, _, _, _), (wp, alp, _, _, _) = _gear_chains(k, extra, dt)
    return Kinematics(xp, vp, wp, ap, alp), 1


def _gear_correct(k, extra, k_eval, accel, spin_accel, dt):
    c0, c1, _, c3, c4, c5 = GEAR_COEFFICIENTS
    (_, _, ap, jp, sp, cp), (_, alp, wjp, wsp, wcp) = _gear_chains(k, extra, dt)
    # Delta = r2(true) - r2(predicted) = dt^2/2 (a_new - a_p); r_k += c_k Delta, unscaled:
    # x += c0 Delta, v += c1 Delta / dt, x^(k) += c_k Delta k! / dt^k.
    da = accel - ap
    half_dt2 = 0.5 * dt * dt
    x1 = k_eval.position + (c0 * half_dt2) * da
    v1 = k_eval.velocity + (c1 * 0.5 * dt) * da
    jerk = jp + (3.0 * c3 / dt) * da
    snap = sp + (12.0 * c4 / (dt * dt)) * da
    crackle = cp + (60.0 * c5 / (dt * dt * dt)) * da
    # Rotation, first order in the spin: the same scheme on the angle with the angle
    # dropped, which is exactly the 5-value Gear corrector for a first-order equation
    # Omega' = alpha (coefficients c_{k+1} (k+1)/2 = 251/720, 1, 11/12, 1/3, 1/24 on
    # s_k = dt^k/k! d^k Omega/dt^k): Omega += c1 dt/2 (alpha_new - alpha_p), ...
    dal = spin_accel - alp
    w1 = k_eval.spin + (c1 * 0.5 * dt) * dal
    spin_jerk = wjp + (3.0 * c3 / dt) * dal
    spin_snap = wsp + (12.0 * c4 / (dt * dt)) * dal
    spin_crackle = wcp + (60.0 * c5 / (dt * dt * dt)) * dal
    extra1 = GearState(jerk, snap, crackle, spin_jerk, spin_snap, spin_crackle)
    return Kinematics(x1, v1, w1, accel, spin_accel), extra1


gear = Scheme(_gear_init, _gear_predict, _gear_correct, 5)
"""Gear predictor-corrector, 6 values (positions to their fifth derivative), one force
evaluation a step at the predicted state; order 5 for smooth forces (the Hertz contact
is not smooth where it opens and closes: measured orders in tests/test_integrators.py)."""

SCHEMES = {"verlet": velocity_verlet, "gear": gear, "euler": symplectic_euler}

# Linear stability limit omega dt of each scheme on the oscillator x'' = -omega^2 x -
# 2 zeta omega x' (the contact linearised at its stiffness dF/dxi), with the damping read
# as the scheme reads it. This material's grain contacts have zeta ~ 0.005 to 0.01 at the
# peak of a collision (the backstop's, 100 times stiffer and more damped, ~0.075). Measured
# from the spectral radius rho of the one-step matrix (experiments/stability.py):
# - verlet: 2 undamped; 1.98 at zeta = 0.005, 1.96 at 0.01.
# - euler: 2 undamped; 1.99 at zeta = 0.005, 1.98 at 0.01.
# - gear: undamped, a weak growth from 0.31 (|rho| - 1 < 1e-3 a step up to 0.61) and a strong
#   one from 0.81; with zeta = 0.005 stable to 0.71, 0.01 to 0.76, 0.05 to 0.625, 0.1 to
#   0.495. The bound is 0.75 (grain contacts).
# The refusal bound of granjax.build.time_step_rule is this limit at the peak stiffness of the
# planned impact; measured undamped head-on impacts keep e <= 1.01 only up to dt / t_c = 0.153
# (verlet, euler; the bound is 0.496) and 0.134 (gear; 0.186) (experiments/results/stability.md).
STABILITY_LIMIT = {"verlet": 2.0, "euler": 2.0, "gear": 0.75}
