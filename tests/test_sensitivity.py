"""The damping-sensitivity estimator (granjax.sensitivity): batch composition, the central
differences and their standard error, bad input refused; the guarded AD path."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import granjax as gj
import granjax.sensitivity as S

from conftest import TOL


def small(frequency=80.0, velocity=300.0, seed=0, **kw):
    return gj.paper_scene(frequency, velocity, n_grains=50, box_side=25.0, dtype="float64", seed=seed, **kw)


def test_members_share_the_start_and_change_one_parameter_each():
    start = small()
    names = ("gamma_n", "amplitude", "frequency", "box_side", "radius_scale", "wall_radius")
    steps = S.steps_for([start], names, 0.1)
    members = S.members(start, names, steps)
    assert len(members) == 2 * len(names) + 1
    base = members[0]
    for k, name in enumerate(names):
        for sign, m in ((1, members[1 + 2 * k]), (-1, members[2 + 2 * k])):
            theta = S.parameter_value(start, name)
            got = float(m.params.radius[0] / base.params.radius[0]) if name == "radius_scale" else \
                S.parameter_value(m, name)
            assert got == pytest.approx(theta + sign * steps[name], rel=TOL["float64"]["same_route"])
            np.testing.assert_array_equal(m.velocity, base.velocity)  # the same start state
            ratio = float(m.params.box_side / base.params.box_side)
            np.testing.assert_allclose(m.position, base.position * ratio, rtol=TOL["float64"]["same_route"])
            if name == "frequency":  # a cycle keeps its steps
                assert float(m.params.dt) * float(m.params.frequency) * m.steps_per_cycle == pytest.approx(1.0)
            if name == "radius_scale":
                np.testing.assert_allclose(np.asarray(m.params.mass), np.asarray(base.params.mass) * got**2)
                assert m.config.cutoff >= 2 * float(np.max(m.params.radius))
            others = [n for n in ("gamma_n", "amplitude", "box_side", "wall_radius") if n != name]
            for other in others:
                assert S.parameter_value(m, other) == S.parameter_value(base, other)


def test_central_estimates_are_the_mean_and_standard_error_of_per_seed_differences():
    rng = np.random.default_rng(1)
    k, slope, h, theta = 6, 0.7, 0.2, 2.0
    noise = rng.normal(0, 0.05, (k, 3))
    b0 = 3.0 + noise[:, 0]
    table = np.stack([b0, b0 + slope * h + noise[:, 1], b0 - slope * h + noise[:, 2]], 1)
    out = S.central_estimates(table, {"mu": h}, ("mu",), {"mu": theta})
    per = (table[:, 1] - table[:, 2]) / (2 * h)
    s = out["sensitivity"]["mu"]
    np.testing.assert_allclose(s["per_seed"], per, rtol=TOL["float64"]["same_route"])
    assert s["value"] == pytest.approx(per.mean(), rel=TOL["float64"]["same_route"])
    assert s["stderr"] == pytest.approx(np.std(per, ddof=1) / math.sqrt(k), rel=TOL["float64"]["same_route"])
    assert s["elasticity"] == pytest.approx(theta / b0.mean() * per.mean(), rel=TOL["float64"]["same_route"])
    assert out["damping_stderr"] == pytest.approx(np.std(b0, ddof=1) / math.sqrt(k))
    # exactly linear, noise-free: the slope itself, zero error, zero curvature
    lin = S.central_estimates(np.stack([np.full(k, 3.0), np.full(k, 3.0 + slope * h), np.full(k, 3.0 - slope * h)], 1),
                              {"mu": h}, ("mu",), {"mu": theta})["sensitivity"]["mu"]
    assert lin["value"] == pytest.approx(slope, rel=TOL["float64"]["same_route"])
    assert abs(lin["curvature"]) < 1e-9 and lin["stderr"] < 1e-12


@pytest.mark.parametrize("kw, words", [
    (dict(params=("nonsense",)), "unknown parameter"),
    (dict(params=("mu", "mu")), "twice"),
    (dict(params=()), "at least one"),
    (dict(seeds=1), "at least 2"),
    (dict(seeds=[3, 3]), "distinct"),
    (dict(spinup=-1), "spinup"),
    (dict(rel_step=0.0), "relative step"),
    (dict(rel_step=0.9), "relative step"),
    (dict(settle=1.5, spinup=0), "settle"),
    (dict(average=0, spinup=0), "average"),
    (dict(discard=1), "ensemble"),  # the loose keywords an ensemble replaced
])
def test_bad_input_is_refused_before_any_run(kw, words, monkeypatch):
    monkeypatch.setattr(S, "run", lambda *a, **k: pytest.fail("a run started"))
    monkeypatch.setattr(S, "run_scenes", lambda *a, **k: pytest.fail("a run started"))
    runs = dict(seeds=2, spinup=0, settle=S.DEFAULT_DISCARD, average=4)
    args = dict(params=("mu",), n_grains=50, box_side=25.0, dtype="float64")
    for name in list(kw):
        (runs if name in runs else args)[name] = kw[name]
    with pytest.raises(gj.SceneError, match=words):
        S.sensitivity(80.0, 300.0, ensemble=gj.Ensemble(**runs), **args)


def test_table_of_the_wrong_shape_is_refused():
    with pytest.raises(gj.SceneError, match="table"):
        S.central_estimates(np.ones((4, 4)), {"mu": 0.1}, ("mu",), {"mu": 0.5})


@pytest.mark.slow
def test_a_parameter_without_effect_has_zero_sensitivity_and_the_base_is_the_plain_run():
    """Friction off: mu enters nothing, so b(mu + h) = b(mu - h) = b(mu) bit for bit in every
    seed; the base member equals a plain run from the same start."""
    out = S.sensitivity(80.0, 300.0, params=("mu",), ensemble=gj.Ensemble(2, settle=0, average=1),
                        n_grains=50, box_side=25.0, dtype="float64", friction=False).as_dict()
    s = out["sensitivity"]["mu"]
    assert s["per_seed"] == [0.0, 0.0] and s["stderr"] == 0.0 and s["curvature"] == 0.0
    alone = gj.damping(gj.run(small(seed=1, friction=False), cycles=1), cycles=1)["damping"]
    assert out["per_seed_damping"][1] == pytest.approx(alone, rel=TOL["float64"]["vmap_cycle"])
    assert set(out) >= {"damping", "damping_stderr", "sensitivity", "method", "seeds", "cycles", "wall_seconds"}


def test_an_ad_window_past_the_horizon_is_refused():
    scene = small(20.0, 600.0)
    rate = 460.0  # 1/s, measured at (20 Hz, 600 cm/s)
    with pytest.raises(gj.SceneError, match="AD window"):
        S.check_ad_window(scene, scene.steps_per_cycle, rate)  # one cycle: 23 e-folds
    assert S.check_ad_window(scene, scene.steps_per_cycle // 10, rate) < S.AD_HORIZON_EFOLDS


@pytest.mark.slow
def test_ad_through_one_cycle_is_not_the_sensitivity():
    """At 20 Hz, 600 cm/s (small scene, float64): over 0.05 cycle forward-mode AD of the window's
    b equals central differences (h = 1e-4 gamma_n); over one cycle AD and the finite
    difference with h = 10 % gamma_n differ by more than 10 times; the tangent grows."""
    scene = small(20.0, 600.0)
    state = gj.run(scene, cycles=0.5).state
    cfg, v0 = scene.config, scene.params.gamma_n

    def b(v, n):
        return S.window_damping(cfg, scene.params.replace(gamma_n=v), state, n)["damping"]

    def ad_fd(n, rel):
        ad = jax.jit(lambda v: jax.jvp(lambda x: b(x, n), (v,), (jnp.ones_like(v),))[1])(v0)
        h = rel * v0
        return float(ad), float((b(v0 + h, n) - b(v0 - h, n)) / (2 * h))

    ad, fd = ad_fd(scene.steps_per_cycle // 20, 1e-4)
    assert ad == pytest.approx(fd, rel=TOL["float64"]["grad_fd"])
    ad, fd = ad_fd(scene.steps_per_cycle, 0.1)
    assert not (abs(ad) < 10 * abs(fd)), (ad, fd)
    growth = S.lyapunov_growth(scene, state, cycles=0.25)
    assert growth["efolds_per_cycle"] > 5 and growth["horizon_cycles"] < 2
