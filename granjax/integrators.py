"""Time-stepping schemes. Each advances (x, v, Omega) by one dt with one force evaluation.

A scheme is a :class:`Scheme`, a pair of pure functions split around the force
evaluation (so that the neighbour list can be brought up to date, for one scene
or for a whole batch at once, at the positions where the forces will be read):

- ``predict(x, v, w, a, alpha, extra, dt) -> (x_eval, v_eval, w_eval, t_offset)``:
  where, and with which velocities, the forces of this step are evaluated;
  ``t_offset`` (0 or 1) says at which end of the step (t + t_offset dt).
- ``correct(x, v, w, a, alpha, extra, x_eval, v_eval, w_eval, a_new, alpha_new, dt)
  -> (x1, v1, w1, extra1)``: the state at t + dt from the new accelerations.

``extra`` is the scheme's own state (higher derivatives for predictor-corrector
schemes; ``()`` for velocity Verlet), made by ``init(x, v, w, a, alpha)``.
The accelerations (a, alpha) carried in the simulation state are those of the
last force evaluation.
"""
from __future__ import annotations

from typing import Callable, NamedTuple


class Scheme(NamedTuple):
    init: Callable
    predict: Callable
    correct: Callable
    order: int  # global order of accuracy of positions for smooth forces


def _no_extra(x, v, w, a, alpha):
    return ()


def _verlet_predict(x, v, w, a, alpha, extra, dt):
    # the damping and friction forces depend on velocity, which Verlet knows only
    # at the half step: they are evaluated with the prediction v + dt a
    # (second-order accurate), as is usual in DEM codes
    x1 = x + dt * v + (0.5 * dt * dt) * a
    return x1, v + dt * a, w + dt * alpha, 1


def _verlet_correct(x, v, w, a, alpha, extra, x_eval, v_eval, w_eval, a_new, alpha_new, dt):
    half = 0.5 * dt
    return x_eval, v + half * (a + a_new), w + half * (alpha + alpha_new), ()


velocity_verlet = Scheme(_no_extra, _verlet_predict, _verlet_correct, 2)
"""Velocity Verlet with a predicted velocity for the velocity-dependent forces."""

SCHEMES = {"verlet": velocity_verlet}
