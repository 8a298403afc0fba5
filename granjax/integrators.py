"""Time-stepping schemes. Each advances (x, v, Omega) by one dt given a force law.

A scheme is a function ``advance(force_fn, x, v, w, a, alpha, t, dt)`` returning
``(x1, v1, w1, a1, alpha1, aux1)``, where ``force_fn(x, v, w, t)`` returns the
translational and angular accelerations and auxiliary contact data at that
instant, and (a, alpha) are the accelerations of the previous evaluation.
"""
from __future__ import annotations


def velocity_verlet(force_fn, x, v, w, a, alpha, t, dt):
    """Velocity Verlet with a predicted velocity for the velocity-dependent forces.

    The damping and friction forces depend on velocity, which Verlet knows only
    at the half step; the force at t + dt is evaluated with the prediction
    v + dt a (second-order accurate), as is usual in DEM codes. One force
    evaluation per step.
    """
    half = 0.5 * dt
    v_half = v + half * a
    w_half = w + half * alpha
    x1 = x + dt * v_half
    a1, alpha1, aux = force_fn(x1, v_half + half * a, w_half + half * alpha, t + dt)
    return x1, v_half + half * a1, w_half + half * alpha1, a1, alpha1, aux


SCHEMES = {"verlet": velocity_verlet}
