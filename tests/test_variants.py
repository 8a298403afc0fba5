"""The named readings of the paper (granjax.build.VARIANTS), each checked against what it claims."""
import math

import numpy as np
import pytest

import granjax as gj
from granjax.build import PAPER_FILL_GRAINS, VARIANTS

from conftest import TOL


def test_shear_without_meff_is_the_literal_law_with_gamma_s_divided_by_m_eff():
    # equal disks R = 1: m = 2 pi, m_eff = pi; a glancing impact slides viscously (small v)
    m_eff = 2 * math.pi / 2
    kw = dict(speed=5.0, angle=40.0)
    without = gj.collide_pair(1.0, 1.0, material=gj.Material(gamma_s=30.0), parts=gj.Parts(shear_mass=False), **kw)
    literal_scaled = gj.collide_pair(1.0, 1.0, material=gj.Material(gamma_s=30.0 / m_eff), **kw)
    literal = gj.collide_pair(1.0, 1.0, material=gj.Material(gamma_s=30.0), **kw)
    assert without.tangential_restitution == pytest.approx(literal_scaled.tangential_restitution,
                                                           rel=TOL["float64"]["same_route"])
    # and it is a different law from the literal one at the same gamma_s
    assert abs(without.tangential_restitution - literal.tangential_restitution) > 1e-3


def test_fill_20_fills_twenty_percent_and_the_literal_scene_sixteen():
    fills = {}
    for variant in ("literal", "fill_20"):
        f = []
        for seed in range(4):
            s = gj.paper_scene(variant=variant, seed=seed)
            f.append(float(np.sum(np.pi * np.asarray(s.params.radius, np.float64) ** 2)) / 100.0**2)
        fills[variant] = np.mean(f)
    assert gj.paper_scene(variant="fill_20").n_grains == PAPER_FILL_GRAINS
    assert fills["fill_20"] == pytest.approx(0.20, abs=0.01)
    assert fills["literal"] == pytest.approx(0.165, abs=0.01)


def test_variants_change_only_what_they_name():
    base = gj.paper_scene()
    smooth = gj.paper_scene(variant="smooth_walls")
    shear = gj.paper_scene(variant="shear_without_meff")
    assert smooth.config.wall_per_side == 0 and smooth.config.backstop
    assert not shear.config.shear_mass and base.config.shear_mass
    assert shear.config == base.config.__class__(**{**base.config.__dict__, "shear_mass": False})
    with pytest.raises(gj.SceneError, match="variant"):
        gj.paper_scene(variant="tuned")
    assert set(VARIANTS) == {"literal", "shear_without_meff", "smooth_walls", "fill_20", "stiff_10",
                             "stiff_10_gamma_kept", "stiff_100"}


def test_stiff_variants_scale_the_modulus_and_keep_or_scale_gamma_n():
    base = gj.paper_scene(dtype="float64")
    for name, k_y, k_g in (("stiff_10", 10, 10), ("stiff_10_gamma_kept", 10, 1), ("stiff_100", 100, 100)):
        s = gj.paper_scene(variant=name, dtype="float64")
        assert float(s.params.modulus) == pytest.approx(k_y * float(base.params.modulus), rel=TOL["float64"]["same_route"])
        assert float(s.params.gamma_n) == pytest.approx(k_g * float(base.params.gamma_n), rel=TOL["float64"]["same_route"])
        # the automatic time step follows the Hertz contact time, t_c ~ Y*^(-2/5)
        assert float(s.params.dt) < float(base.params.dt)
