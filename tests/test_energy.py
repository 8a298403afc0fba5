"""Energy: conservation without dissipation, and the balance work-in = dissipation + change."""
import numpy as np
import pytest

import granjax as gj
from granjax.build import random_disks

from conftest import TOL


def conservative_scene(dtype="float64", n=100, box=30.0, seed=3):
    pos, rad = random_disks(n, (0.6, 1.4), box, 1.05, seed)
    vel = np.random.default_rng(seed).normal(0, 100.0, (n, 2))
    return gj.make_scene(pos, rad, vel, box_side=box, gamma_n=0.0, friction=False, dtype=dtype)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_conservative_scene_energy_drift(dtype):
    """Damping and friction off, no drive: |E - E0| / E0 small over 1e5 steps at the automatic dt."""
    scene = conservative_scene(dtype)
    result = gj.run(scene, steps=100_000, record=gj.Record(every=1000))
    e = result.records["total_lab"]
    e0 = result.initial["total_lab"]
    drift = np.max(np.abs(e - e0)) / abs(e0)
    assert drift < TOL[dtype]["drift"], drift
    # the scene must really have collided: elastic energy was stored at some point
    assert np.max(result.records["elastic"]) > 0
    # and nothing dissipated
    assert result.records["normal_gg"][-1] == 0 and result.records["tangential_gg"][-1] == 0


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_energy_balance_in_shaken_paper_box(dtype):
    """E_lab(t) - E_lab(0) = W_walls - D within 1e-3 of the energy that flowed, over several cycles."""
    scene = gj.paper_scene(frequency=20.0, velocity=600.0, dtype=dtype)
    result = gj.run(scene, cycles=3)
    s = gj.run_summary(result)
    assert s["balance_error"] < TOL[dtype]["balance"], s["balance_error"]
    # both sides are substantial: the walls did work and contacts dissipated it
    assert s["wall_power"] > 0 and s["dissipation_power"] > 0
    parts = s["dissipation_parts"]
    assert all(v >= 0 for v in parts.values())
    assert parts["tangential_gg"] > 0 and parts["normal_gw"] > 0
    # the container-frame ledger balances too (inertial work instead of wall work)
    rec, ini = result.records, result.initial
    d = sum(rec[k][-1] - ini[k] for k in ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw"))
    lhs = rec["total"][-1] - ini["total"]
    w = rec["inertial_work"][-1] - ini["inertial_work"]
    assert abs(lhs - (w - d)) / max(abs(w), d) < TOL[dtype]["balance"]


def test_ledger_fields_read_their_own_entry_single_and_batched():
    """The ledger is one float64 vector: each named field reads its own entry, for one
    scene and for a batch (leading axis), and `dissipated` sums the four contact terms."""
    import jax
    import jax.numpy as jnp

    from granjax.simulate import LEDGER_FIELDS, Ledger

    values = {name: (k + 1) * 10.0 ** k for k, name in enumerate(LEDGER_FIELDS)}
    ledger = Ledger.of(**values)
    assert ledger.values.dtype == jnp.float64
    for name, v in values.items():
        assert float(getattr(ledger, name)) == v
    contact = ("normal_gg", "tangential_gg", "normal_gw", "tangential_gw")
    assert float(ledger.dissipated) == sum(values[k] for k in contact)
    batched = jax.vmap(lambda s: Ledger.of(**{k: s * v for k, v in values.items()}))(jnp.arange(3.0))
    for name, v in values.items():
        np.testing.assert_array_equal(np.asarray(getattr(batched, name)), np.arange(3.0) * v)
