"""Shared test settings: one tolerance table per dtype, and small scene builders."""
import numpy as np
import pytest

import granjax  # noqa: F401  (enables x64 before any test builds arrays)

# Tolerances, per dtype, in one place. Physics tests run in float64 unless
# they say otherwise; float32 rows are used where a test covers both.
TOL = {
    "float64": {
        "closed_form": 2e-3,  # contact time, max compression vs Hertz closed form
        "restitution": 1e-3,  # vs Pade / series / ODE reference
        "tangential": 1e-3,
        "drift": 1e-4,  # conservative scene, relative energy drift over 1e5 steps
        "drift_euler": 1e-2,  # the same for symplectic Euler (its half-step velocity: O(dt) in E)
        "drift_gear": 2e-5,  # the same for Gear (tests/test_integrators.py: 3000 steps)
        "balance": 1e-3,  # energy balance in the shaken box
        "balance_euler": 5e-3,  # the same for symplectic Euler (first order)
        "balance_gear": 5e-5,  # the same for Gear (tests/test_integrators.py: 3000 steps)
        "forces": 1e-10,  # neighbour list vs all pairs (relative)
        "pair_sums": 1e-9,  # sums over the same pairs in another order (relative)
        "prefix": 1e-12,  # the force kernel over a prefix of the pair list vs the whole list (relative)
        "list_trajectory": 1e-8,  # cm: a run on the neighbour list vs all pairs
        "regrown_trajectory": 1e-9,  # cm: runs that differ only in list capacities or reallocations
        "vmap": 1e-10,
        "grad_fd": 1e-2,
    },
    "float32": {
        "closed_form": 5e-3,
        "restitution": 3e-3,
        "tangential": 3e-3,
        "drift": 1e-3,
        "drift_euler": 1e-2,
        "drift_gear": 2e-4,
        "balance": 3e-3,
        "balance_euler": 1e-2,
        "balance_gear": 5e-4,
        "forces": 1e-4,
        "vmap": 1e-5,
        "grad_fd": 5e-2,
    },
}


@pytest.fixture(params=["float64"])
def dtype(request):
    return request.param


def relerr(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))
