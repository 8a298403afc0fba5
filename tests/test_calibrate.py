"""Material calibration by AD through the two-disk rollout (granjax.calibrate)."""
import math

import jax
import numpy as np
import pytest

import granjax as gj
import granjax.calibrate as C

import reference
from conftest import TOL

TRUE = {"gamma_n": 900.0, "modulus": 1.0e8}


def pade(x):
    return (1 + 0.501086 * x) / (1 + 0.501086 * x + 1.15345 * x**2 + 0.577977 * x**3 + 0.532178 * x**4)


def synthetic(speeds, gamma_n, modulus, radius=1.0, density=2.0):
    """e_n from the Pade form of the restitution series, contact times from the ODE reference."""
    m_eff, r_eff = density * math.pi * radius**2 / 2, radius / 2
    k = 2 / 3 * modulus * math.sqrt(r_eff)
    d = 1.5 * gamma_n / modulus * (k / m_eff) ** 0.4 * np.asarray(speeds) ** 0.2
    tc = [reference.collision(radius, radius, v, modulus=modulus, gamma_n=gamma_n)["contact_time"] for v in speeds]
    return {"speed": np.asarray(speeds, float), "e_n": pade(np.sqrt(d)), "contact_time": np.asarray(tc)}


def test_model_derivative_matches_finite_differences():
    model = C.collision_model([3.0, 300.0])
    mat = {"gamma_n": 700.0, "modulus": 7.5e7}
    jac = jax.jacfwd(lambda g, y: model({"gamma_n": g, "modulus": y})["e_n"], argnums=(0, 1))(700.0, 7.5e7)
    for arg, name in enumerate(("gamma_n", "modulus")):
        h = 1e-4 * mat[name]
        plus = np.asarray(model(dict(mat, **{name: mat[name] + h}))["e_n"])
        minus = np.asarray(model(dict(mat, **{name: mat[name] - h}))["e_n"])
        np.testing.assert_allclose(np.asarray(jac[arg]), (plus - minus) / (2 * h), rtol=TOL["float64"]["grad_fd"])
    out = model(mat)
    assert bool(np.all(np.asarray(out["ended"])))
    ref = [reference.collision(1, 1, v)["restitution"] for v in (3.0, 300.0)]
    np.testing.assert_allclose(np.asarray(out["e_n"]), ref, atol=TOL["float64"]["restitution"] / 10)


@pytest.mark.slow
def test_noise_free_data_recover_the_material_within_one_percent():
    r = C.calibrate(synthetic(np.geomspace(1, 1000, 6), **TRUE))
    for name, value in TRUE.items():
        assert r["values"][name] == pytest.approx(value, rel=0.01)
    assert r["converged"]


@pytest.mark.slow
def test_a_noisy_table_recovers_the_material_within_its_stated_error():
    table = synthetic(np.geomspace(1, 1000, 8), **TRUE)
    rng = np.random.default_rng(3)
    table["e_n"] = table["e_n"] + rng.normal(0, 3e-4, table["e_n"].shape)
    table["contact_time"] = table["contact_time"] * (1 + rng.normal(0, 3e-3, table["e_n"].shape))
    r = C.calibrate(table)
    for name, value in TRUE.items():
        assert abs(r["values"][name] - value) < 3 * r["stderr"][name], (name, r)
        assert r["stderr"][name] < 0.1 * value


def test_an_unidentifiable_fit_and_bad_tables_are_refused(tmp_path):
    v = np.array([1.0, 10.0, 100.0])
    with pytest.raises(gj.SceneError, match="contact_time"):
        C.calibrate({"speed": v, "e_n": np.full(3, 0.97)})
    with pytest.raises(gj.SceneError, match="oblique"):
        C.calibrate({"speed": v, "e_n": np.full(3, 0.97)}, fit=("mu",))
    with pytest.raises(gj.SceneError, match="restitutions"):
        C.calibrate({"speed": v, "e_n": np.array([0.9, 1.5, 0.9])}, fit=("gamma_n",))
    bad = tmp_path / "t.csv"
    bad.write_text("speed,e_n,colour\n1,0.9,3\n")
    with pytest.raises(gj.SceneError, match="unknown column"):
        C.read_table(str(bad))
    bad.write_text("speed,e_n\n1,abc\n2,0.9\n")
    with pytest.raises(gj.SceneError, match="number"):
        C.read_table(str(bad))
