"""Grain materials (granjax.materials) against granjax's own binary collision, and the fill
rules (granjax.fill) against hand numbers and a Monte Carlo."""
import math
import pathlib
import re

import numpy as np
import pytest

from granjax import Material, make_scene
from granjax.collide import collide
from granjax.constants import MAX_FILL, mean_disk_area
from granjax.errors import SceneError
from granjax.fill import grains_for_fill, mean_cube_radius
from granjax.materials import (MATERIALS, MIN_RESTITUTION, SHEAR_RATE_CONTACTS, GrainMaterial, contact_time,
                               damping_for_restitution, material_options, max_compression, pade_restitution,
                               sphere_masses)

from conftest import TOL

RADIUS = 0.15  # cm: 3 mm spheres, a particle damper's grains
DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "damper.md"


def sphere_collision(name, radius, speed, angle=0.0, *, soften=1.0, v_ref=None, **override):
    """granjax.collide on two equal spheres of a preset: the areal density (4/3) rho R gives
    density pi R^2 = (4/3) pi rho R^3, the sphere's mass, for this one radius."""
    rho = MATERIALS[name].density
    areal = 4.0 / 3.0 * rho * radius
    assert areal * math.pi * radius**2 == pytest.approx(float(sphere_masses(radius, rho)), rel=1e-14)
    options = {**material_options(name, radius, soften=soften, v_ref=v_ref), **override}
    return collide(radius, radius, speed, angle, material=Material(density=areal, **options))


# --- calibration against the model's own collision -------------------------------------


@pytest.mark.parametrize("name,soften", [("steel", 1.0), ("glass", 1.0), ("nylon", 1.0), ("steel", 100.0),
                                         ("nylon", 10.0)])
def test_restitution_at_the_reference_speed_is_the_presets(name, soften):
    material = MATERIALS[name]
    out = sphere_collision(name, RADIUS, material.restitution_speed, soften=soften)
    assert abs(out.restitution - material.restitution) < TOL["float64"]["restitution"]


def test_restitution_is_matched_at_the_speed_asked_for_and_there_only():
    """v_ref = 30 cm/s: e is the preset's there; at 3 cm/s the model's e is higher (1 - e grows
    as v^{1/5}), by far more than the tolerance."""
    e = MATERIALS["nylon"].restitution
    at_ref = sphere_collision("nylon", RADIUS, 30.0, v_ref=30.0).restitution
    slower = sphere_collision("nylon", RADIUS, 3.0, v_ref=30.0).restitution
    assert abs(at_ref - e) < TOL["float64"]["restitution"]
    expected = pade_restitution(damping_for_restitution(e) * 0.1**0.2)
    assert abs(slower - expected) < TOL["float64"]["restitution"]
    assert slower - e > 20 * TOL["float64"]["restitution"]


def test_shear_damping_lets_the_coulomb_cap_govern_an_impact():
    """Steel at 100 cm/s: at 45 degrees the contact point is stopped within the impact, at 80
    degrees it slides throughout (Delta v_t = -3 mu (1 + e) v_n, off by the turning of the line
    of centres, about v_t t_c / (2 R) = 3e-3); with the paper's gamma_S = 30 1/s the same
    impact would keep its slip."""
    mu = MATERIALS["steel"].mu
    stopped = sphere_collision("steel", RADIUS, 100.0, 45.0)
    assert abs(stopped.tangential_restitution) < 0.01
    assert sphere_collision("steel", RADIUS, 100.0, 45.0, gamma_s=30.0).tangential_restitution > 0.99
    sliding = sphere_collision("steel", RADIUS, 100.0, 80.0)
    v_n, v_t = 100.0 * math.cos(math.radians(80.0)), 100.0 * math.sin(math.radians(80.0))
    full_slide = 1.0 - 3.0 * mu * (1.0 + sliding.restitution) * v_n / v_t
    assert abs(sliding.tangential_restitution - full_slide) < 0.01
    t_c = contact_time(MATERIALS["steel"], RADIUS, 100.0)
    assert 3 * material_options("steel", RADIUS)["gamma_s"] * t_c == pytest.approx(3 * SHEAR_RATE_CONTACTS)


# --- the closed forms ----------------------------------------------------------------------


def test_pade_inversion_round_trips():
    for e in np.linspace(MIN_RESTITUTION, 1.0, 31):
        assert pade_restitution(damping_for_restitution(float(e))) == pytest.approx(e, abs=1e-12)
    for d in (1e-4, 0.01, 0.1, 0.3):
        assert damping_for_restitution(pade_restitution(d)) == pytest.approx(d, rel=1e-9)


@pytest.mark.parametrize("damping,e", [(0.01, 0.988547), (0.05, 0.944397), (0.1, 0.892859), (0.2, 0.800965)])
def test_pade_against_the_tabulated_clipped_restitution(damping, e):
    assert abs(pade_restitution(damping) - e) < TOL["float64"]["restitution"]


def test_softening_divides_the_modulus_and_deepens_the_contacts_as_hertz_says():
    steel, soft = MATERIALS["steel"], MATERIALS["steel"].softened(100.0)
    hard, softer = material_options("steel", RADIUS), material_options("steel", RADIUS, soften=100.0)
    assert softer["modulus"] == pytest.approx(2.0e12 / 100.0 / (1 - 0.29**2), rel=1e-12)
    assert softer["modulus"] == pytest.approx(hard["modulus"] / 100.0, rel=1e-12)
    # gamma_n ~ Y*^{3/5} at fixed e; xi_max ~ Y*^{-2/5}; t_c ~ Y*^{-2/5}
    assert softer["gamma_n"] / hard["gamma_n"] == pytest.approx(100.0 ** -0.6, rel=1e-12)
    ratio = max_compression(soft, RADIUS, 100.0) / max_compression(steel, RADIUS, 100.0)
    assert ratio == pytest.approx(100.0 ** 0.4, rel=1e-12)
    assert soft.restitution == steel.restitution and soft.mu == steel.mu


def test_mean_cube_radius_against_monte_carlo():
    lo, hi = 0.12, 0.25
    cubes = np.random.default_rng(7).uniform(lo, hi, 1_000_000) ** 3
    standard_error = cubes.std() / math.sqrt(cubes.size)
    assert abs(mean_cube_radius((lo, hi)) - cubes.mean()) < 4 * standard_error
    assert mean_cube_radius((0.2, 0.2)) == pytest.approx(0.008, rel=1e-15)


def test_material_options_build_a_scene():
    radius = np.array([0.15, 0.15])
    options = material_options("glass", 0.15)
    scene = make_scene([[1.0, 1.0], [1.5, 1.0]], radius, [[10.0, 0.0], [-10.0, 0.0]], mass=sphere_masses(radius, 2.5),
                       box_side=3.0, walls=False, gravity=False, dtype="float64", **options)
    assert np.allclose(np.asarray(scene.params.mass), 4 / 3 * math.pi * 2.5 * 0.15**3, rtol=1e-14)
    assert float(scene.params.modulus) == pytest.approx(6.3e11 / (1 - 0.23**2), rel=1e-12)
    assert float(scene.params.gamma_s) == pytest.approx(options["gamma_s"], rel=1e-12)


def test_the_docs_table_is_the_modules():
    """Every row of docs/damper.md's compression table recomputed from the module."""
    rows = re.findall(r"^\| (\w+) \| ([\d.]+) \|(.*)\|$", DOC.read_text(), flags=re.M)
    rows = [(name, float(f), cells) for name, f, cells in rows if name in MATERIALS]
    assert len(rows) >= 9
    for name, soften, cells in rows:
        options = material_options(name, RADIUS, soften=soften)
        material = MATERIALS[name].softened(soften)
        t_c = contact_time(material, RADIUS, 100.0)
        expected = [options["modulus"], options["gamma_n"], options["gamma_s"], t_c * 1e6, t_c / 50 * 1e6,
                    max_compression(material, RADIUS, 100.0) / (2 * RADIUS)]
        written = [float(c) for c in cells.split("|")]
        assert written == pytest.approx(expected, rel=6e-3), (name, soften)


# --- fills -------------------------------------------------------------------------------


def test_grains_for_fill_by_count_fraction_and_mass_ratio():
    assert grains_for_fill((0.1, 0.2), 10.0, 5.0, n_grains=100) == 100
    # pi <R^2> = pi (0.36 + 0.84 + 1.96) / 3 = 3.30914 cm^2; 0.2 x 1e4 / 3.30914 = 604.39
    assert grains_for_fill((0.6, 1.4), 100.0, 100.0, fill_fraction=0.2) == 604
    # steel, R = 0.15: m = (4/3) pi 7.8 0.15^3 = 0.110270 g; 0.1 x 1000 g / 0.110270 = 906.9
    assert grains_for_fill((0.15, 0.15), 30.0, 10.0, mass_ratio=0.1, structure_mass=1000.0, density=7.8) == 907
    # <R^3> over [0.1, 0.2] = 0.3 x 0.05 / 4 = 3.75e-3; <m> = (4/3) pi 2.5 3.75e-3 = 0.0392699 g;
    # 0.05 x 50 g / 0.0392699 = 63.66
    assert grains_for_fill((0.1, 0.2), 10.0, 10.0, mass_ratio=0.05, structure_mass=50.0, density=2.5) == 64


def refusal(**kwargs):
    args = {"radius_range": (0.1, 0.2), "length": 10.0, "height": 5.0, **kwargs}
    with pytest.raises(SceneError) as info:
        grains_for_fill(args.pop("radius_range"), args.pop("length"), args.pop("height"), **args)
    message = str(info.value)
    assert "\n" not in message
    return info.value, message


@pytest.mark.parametrize("given", [{}, {"n_grains": 10, "fill_fraction": 0.1},
                                   {"fill_fraction": 0.1, "mass_ratio": 0.1, "n_grains": 3}])
def test_exactly_one_fill_mode(given):
    error, message = refusal(**given)
    assert message.startswith("give exactly one of n_grains, fill_fraction or mass_ratio")
    assert set(error.field if isinstance(error.field, tuple) else (error.field,)) <= {"n_grains", "fill_fraction",
                                                                                      "mass_ratio"}


@pytest.mark.parametrize("missing", ["structure_mass", "density"])
def test_a_mass_ratio_needs_a_structure_mass_and_a_density(missing):
    given = {"mass_ratio": 0.1, "structure_mass": 100.0, "density": 7.8}
    del given[missing]
    error, message = refusal(**given)
    assert error.field == missing and message.startswith(f"mass_ratio needs {missing}")


@pytest.mark.parametrize("option,value", [
    ("length", 0.0), ("height", -1.0), ("length", math.nan), ("height", math.inf), ("fill_fraction", -0.1),
    ("fill_fraction", math.nan), ("mass_ratio", 0.0), ("structure_mass", -5.0), ("density", math.inf),
    ("n_grains", 0), ("n_grains", 2.5), ("radius_range", (0.2, 0.1)), ("radius_range", (0.0, 0.1)),
    ("fill_fraction", "0.2"), ("n_grains", True)])
def test_bad_numbers_are_refused_by_name(option, value):
    mode = option if option in ("n_grains", "fill_fraction", "mass_ratio") else "mass_ratio"
    given = {"mass_ratio": 0.01, "structure_mass": 100.0, "density": 2.5}
    if mode != "mass_ratio":
        given = {}
    given[option] = value
    error, message = refusal(**given)
    assert error.field == option and message.startswith(option), message


def test_an_overfill_names_the_largest_fill_in_the_users_terms():
    area, disk = 50.0, mean_disk_area((0.1, 0.2))
    most = int(MAX_FILL * area / disk)
    error, message = refusal(fill_fraction=0.6)
    assert error.field == "fill_fraction" and message.endswith(f"at most fill_fraction = {MAX_FILL:g}")
    error, message = refusal(n_grains=most + 1)
    assert error.field == "n_grains" and message.endswith(f"at most n_grains = {most}")
    assert grains_for_fill((0.1, 0.2), 10.0, 5.0, n_grains=most) == most
    grain = 4 / 3 * math.pi * 7.8 * mean_cube_radius((0.1, 0.2))
    error, message = refusal(mass_ratio=2.0, structure_mass=100.0, density=7.8)
    assert error.field == "mass_ratio"
    largest = float(re.search(r"at most mass_ratio = ([\d.e+-]+) \(", message).group(1))
    assert largest == pytest.approx(most * grain / 100.0, rel=1e-3)


# --- material refusals --------------------------------------------------------------------


@pytest.mark.parametrize("call,field", [
    (lambda: material_options("brass", 0.15), "material"),
    (lambda: material_options("steel", -0.15), "radius"),
    (lambda: material_options("steel", 0.15, soften=0.0), "soften"),
    (lambda: material_options("steel", 0.15, v_ref=math.nan), "v_ref"),
    (lambda: GrainMaterial("clay", 1e9, 0.3, 2.0, 0.3, 0.5), "restitution"),
    (lambda: GrainMaterial("odd", 1e9, 0.5, 2.0, 0.9, 0.5), "poisson_ratio"),
    (lambda: sphere_masses([0.1, -0.1], 7.8), "radius")])
def test_material_refusals_are_one_line_and_name_the_option(call, field):
    with pytest.raises(SceneError) as info:
        call()
    assert info.value.field == field and "\n" not in str(info.value) and str(info.value).startswith(field)
