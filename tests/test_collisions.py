"""Binary collisions under granjax's step against closed forms and an independent ODE."""
import dataclasses
import math

import numpy as np
import pytest

from granjax.build import Material, Parts
from granjax.collide import collide
from granjax.scene import SceneError

from conftest import TOL
from reference import collision as reference_collision

Y, GAMMA_N, DENSITY = 7.5e7, 7.0e2, 2.0
SPEEDS = [1.0, 10.0, 100.0, 1000.0]
PAIRS = [(1.0, 1.0), (0.6, 1.4), (0.6, 0.6), (1.4, 1.4)]
UNDAMPED, FRICTIONLESS = Material(gamma_n=0.0), Parts(friction=False)


def pair_constants(r1, r2):
    m1, m2 = DENSITY * math.pi * r1**2, DENSITY * math.pi * r2**2
    meff, reff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    k = (2.0 / 3.0) * Y * math.sqrt(reff)
    return meff, reff, k


def pade_clipped(D):
    """Mueller & Poeschel (2011) Pade [1/4] for the clipped force, x = sqrt(D)."""
    x = math.sqrt(D)
    return (1 + 0.501086 * x) / (1 + 0.501086 * x + 1.15345 * x**2 + 0.577977 * x**3 + 0.532178 * x**4)


@pytest.mark.parametrize("r1,r2", PAIRS)
@pytest.mark.parametrize("v", SPEEDS)
def test_undamped_hertz_contact_time_and_compression(r1, r2, v):
    meff, reff, k = pair_constants(r1, r2)
    xi_max = (5 * meff * v**2 / (4 * k)) ** 0.4
    t_c = 2.943275 * xi_max / v
    out = collide(r1, r2, v, material=UNDAMPED, parts=FRICTIONLESS)
    tol = TOL["float64"]["closed_form"]
    assert abs(out.max_compression / xi_max - 1) < tol
    assert abs(out.contact_time / t_c - 1) < tol
    assert abs(out.restitution - 1) < TOL["float64"]["elastic"]


@pytest.mark.parametrize("r1,r2", PAIRS)
@pytest.mark.parametrize("v", SPEEDS)
def test_damped_restitution_matches_pade(r1, r2, v):
    meff, reff, k = pair_constants(r1, r2)
    c = 1.5 * GAMMA_N / Y
    D = c * (k / meff) ** 0.4 * v**0.2
    out = collide(r1, r2, v, parts=FRICTIONLESS)
    assert abs(out.restitution - pade_clipped(D)) < TOL["float64"]["restitution"]


# SPEC table: e (clipped rule) against D; reached by scaling gamma_n at v = 100.
TABLE = [(0.01, 0.988547), (0.05, 0.944397), (0.1, 0.892859), (0.2, 0.800965), (0.5, 0.595252), (1.0, 0.393931)]


@pytest.mark.parametrize("D,e", TABLE)
def test_restitution_table_over_damping(D, e):
    r, v = 1.0, 100.0
    meff, reff, k = pair_constants(r, r)
    c = D / ((k / meff) ** 0.4 * v**0.2)
    gamma_n = c / 1.5 * Y
    out = collide(r, r, v, material=Material(gamma_n=gamma_n), parts=FRICTIONLESS)
    assert abs(out.restitution - e) < TOL["float64"]["restitution"]


@pytest.mark.parametrize("D", [0.05, 0.1, 0.3])
def test_attractive_force_lowers_restitution(D):
    """Attraction allowed until xi = 0: e matches the ODE reference and lies below the
    clipped e by about (4/15) D^{5/2} (the leading term; higher orders are sizeable)."""
    r, v = 1.0, 100.0
    meff, reff, k = pair_constants(r, r)
    gamma_n = D / ((k / meff) ** 0.4 * v**0.2) / 1.5 * Y
    clipped = collide(r, r, v, material=Material(gamma_n=gamma_n), parts=FRICTIONLESS).restitution
    attractive = collide(r, r, v, material=Material(gamma_n=gamma_n),
                         parts=Parts(friction=False, attractive=True)).restitution
    ref = reference_collision(r, r, v, gamma_n=gamma_n, attractive=True, friction=False)
    assert abs(attractive - ref["restitution"]) < TOL["float64"]["restitution"]
    assert 0.6 < (clipped - attractive) / ((4 / 15) * D**2.5) < 1.3


@pytest.mark.parametrize("r1,r2", [(1.0, 1.0), (0.6, 1.4)])
@pytest.mark.parametrize("v", SPEEDS)
@pytest.mark.parametrize("angle", [0.0, 30.0, 70.0])
def test_against_independent_ode(r1, r2, v, angle):
    out = collide(r1, r2, v, angle)
    ref = reference_collision(r1, r2, v, angle)
    tol = TOL["float64"]
    assert abs(out.restitution - ref["restitution"]) < tol["restitution"]
    assert abs(out.contact_time / ref["contact_time"] - 1) < tol["closed_form"]
    assert abs(out.max_compression / ref["max_compression"] - 1) < tol["closed_form"]
    if angle:
        assert abs(out.tangential_restitution - ref["tangential_restitution"]) < tol["tangential"]


@pytest.mark.parametrize("r1,r2", [pytest.param(1.0, 1.0, marks=pytest.mark.slow), (0.6, 1.4)])
def test_full_sliding_limit(r1, r2):
    """Coulomb cap binding throughout: Delta v_t = -3 mu (1 + e) v_n.

    The closed form assumes a fixed line of centres; in an oblique impact it
    turns by about v_t t_c / (R_1 + R_2), an error that grows like v^0.8
    (measured: 2e-4 at 0.01 cm/s, 7e-3 at 1 cm/s). The closed form is checked at
    0.01 cm/s, the turning case at 10 cm/s against the ODE reference.
    """
    mu, angle = 0.5, math.degrees(math.atan(5.0))
    v = 0.01
    out = collide(r1, r2, v, angle, material=Material(gamma_s=1e7, mu=mu))
    vn, vt = v * math.cos(math.radians(angle)), v * math.sin(math.radians(angle))
    dvt = vt * (out.tangential_restitution - 1)
    expected = -3 * mu * (1 + out.restitution) * vn
    assert abs(dvt / expected - 1) < TOL["float64"]["tangential"]
    out = collide(r1, r2, 10.0, angle, material=Material(gamma_s=1e7, mu=mu))
    ref = reference_collision(r1, r2, 10.0, angle, gamma_s=1e7, mu=mu)
    assert abs(out.tangential_restitution - ref["tangential_restitution"]) < TOL["float64"]["tangential"]


@pytest.mark.parametrize("r1,r2", [(1.0, 1.0), (0.6, 1.4)])
def test_viscous_limit(r1, r2):
    """mu large: v_t' = v_t exp(-3 gamma_S t_F), t_F the time with F_N > 0
    (at low speed, where the line of centres barely turns; see the sliding test)."""
    v, angle, gamma_s = 0.01, 30.0, 30.0
    out = collide(r1, r2, v, angle, material=Material(mu=1e6, gamma_s=gamma_s))
    vn = v * math.cos(math.radians(angle))
    ref = reference_collision(r1, r2, vn, 0.0, mu=1e6, friction=False)  # normal motion only: t_F
    expected = math.exp(-3 * gamma_s * ref["force_time"])
    assert abs(out.tangential_restitution - expected) < TOL["float64"]["tangential"]


def test_verlet_energy_error_converges_at_second_order_or_better():
    """Undamped collision: energy loss 1 - e^2 against dt; slope of log error vs log dt >= 2."""
    spc = np.array([25.0, 50.0, 100.0, 200.0])
    err = np.array([abs(1 - collide(1.0, 1.0, 100.0, material=UNDAMPED, parts=FRICTIONLESS,
                                    steps_per_contact=n).restitution ** 2) for n in spc])
    slope = np.polyfit(np.log(1 / spc), np.log(err), 1)[0]
    assert slope > 2.0
    assert err[1] < TOL["float64"]["elastic"]  # t_c/50: the issue quotes about 2e-6


def test_collide_rejects_bad_input():
    with pytest.raises(SceneError):
        collide(-1.0, 1.0, 10.0)
    with pytest.raises(SceneError):
        collide(1.0, 1.0, 0.0)
    with pytest.raises(SceneError):
        collide(1.0, 1.0, 10.0, 90.0)


def test_the_result_is_a_frozen_collision_whose_dict_is_its_fields_in_order():
    out = collide(0.6, 1.4, 300.0, 20.0)
    assert list(out.as_dict()) == ["radius1", "radius2", "speed", "angle", "damping", "restitution",
                                   "tangential_restitution", "contact_time", "max_compression",
                                   "steps_in_contact", "dt"]
    assert out.as_dict()["restitution"] == out.restitution and out.damping is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.restitution = 1.0


def test_damping_is_reported_off_with_gamma_n_zero_and_gravity_is_never_read():
    undamped = collide(1.0, 1.0, 100.0, material=UNDAMPED)
    assert undamped.damping is False and undamped.restitution > collide(1.0, 1.0, 100.0).restitution
    # two free disks: a Parts with gravity (its default) and one without give the same impact
    assert (collide(1.0, 1.0, 100.0, 30.0, parts=Parts(gravity=True, g=1e6)).as_dict()
            == collide(1.0, 1.0, 100.0, 30.0, parts=Parts(gravity=False)).as_dict())


@pytest.mark.parametrize("options, needle", [
    (dict(material={"mu": 0.5}), "material must be a granjax.Material"),
    (dict(parts="friction"), "parts must be a granjax.Parts"),
])
def test_collide_refuses_options_that_are_not_the_option_objects(options, needle):
    with pytest.raises(SceneError, match=needle):
        collide(1.0, 1.0, 10.0, **options)
