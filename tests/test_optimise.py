"""The design loop (granjax.optimise) on synthetic estimators: a closed-form objective plus
Gaussian noise of a known standard error, the noise drawn from a generator seeded by the
iterate itself (so a resumed run sees the same noise as an uninterrupted one). No simulation."""
import zlib

import numpy as np
import pytest

import granjax as gj
import granjax.design as D
import granjax.optimise as O
from granjax import io


def noisy(objective, gradient, stderr, salt=0):
    """An estimator of ``objective(theta)`` and ``gradient(theta)`` (arrays by parameter) with
    N(0, stderr^2) noise on each gradient component, seeded by the iterate's bytes and ``salt``."""
    stderr = np.asarray(stderr, np.float64)

    def estimator(values):
        theta = np.asarray(list(values.values()), np.float64)
        rng = np.random.default_rng([zlib.crc32(theta.tobytes()), salt])
        noise = rng.standard_normal(len(theta) + 1)
        return {"objective": float(objective(theta)) + 0.05 * noise[0], "objective_stderr": 0.05,
                "gradient": (np.asarray(gradient(theta)) + stderr * noise[1:]).tolist(),
                "gradient_stderr": stderr.tolist()}

    return estimator


# f = -(theta - 3.7)^2: g = -2 (theta - 3.7), d g / d theta = -2. With s_g = 0.3 the gradient's
# zero has a standard error s_g / 2 = 0.15 in theta.
PARABOLA = noisy(lambda t: -(t[0] - 3.7) ** 2, lambda t: [-2 * (t[0] - 3.7)], [0.3])


def test_a_noisy_parabola_stops_by_the_test_near_its_optimum():
    """From 9 on (1, 10) the loop stops when the gradient is within 2 standard errors of zero:
    then |g_true| < 2 s_g + |noise|, |theta - 3.7| < (2 + |noise z|) s_g / 2 = about 3 of the
    zero's standard errors 0.15 for a noise under 1 s_g; 0.6 (4 of them) leaves room for a
    2 s_g draw. Over 400 noise seeds the largest miss was 2.4 of them (docs/sensitivity.md)."""
    r = O.optimise(PARABOLA, ("x",), [1.0], [10.0], [9.0])
    assert r["converged"] and r["stopped_because"] == "every gradient within 2 standard errors of zero"
    assert r["optimum"]["x"] == pytest.approx(3.7, abs=0.6)
    assert len(r["path"]) < 12 and r["optimum_iteration"] == len(r["path"]) - 1
    assert r["path"][-1]["held"] == {"x": "gradient within 2 standard errors of zero"}
    assert all(row["held"] == {} for row in r["path"][:-1])
    assert r["optimum_stderr"] == 0.05
    # the fitted slope is -2 within its noise: the spread is sqrt(g^2 + s^2) / 2 at the optimum
    g = r["path"][-1]["gradient"][0]
    assert r["optimum_location_stderr"]["x"] == pytest.approx(np.hypot(g, 0.3) / 2, rel=0.15)
    # the path climbs: every step goes toward 3.7 until the hold
    xs = [row["theta"][0] for row in r["path"]]
    assert all(b < a for a, b in zip(xs, xs[1:]))


def test_exact_gradients_bisect_onto_the_optimum_halving_at_each_sign_change():
    """b = 5 - (x - 3)^2 on (0, 6) with exact gradients: never held for noise; the step size
    halves exactly where the gradient's sign changes, until it is below u_tol."""
    est = noisy(lambda t: 5 - (t[0] - 3) ** 2, lambda t: [-2 * (t[0] - 3)], [0.0])
    r = O.optimise(est, ("x",), [0.0], [6.0], [1.0], loop=O.LoopOptions(max_iterations=40))
    assert r["stopped_because"] == "step below 0.01 of the range" and r["converged"]
    sizes = [float(row["step_size"][0]) for row in r["path"]]
    signs = [np.sign(row["gradient"][0]) for row in r["path"]]
    for k in range(1, len(sizes)):
        assert sizes[k] == sizes[k - 1] / (2 if signs[k] != signs[k - 1] else 1)
    assert sizes[-1] < 0.01 <= sizes[-2]
    assert r["optimum"]["x"] == pytest.approx(3.0, abs=2 * 0.01 * 6)  # bracketed within 2 u_tol


def test_a_pure_noise_parameter_is_held_while_the_other_converges():
    """y's gradient is zero-mean noise (0 +- 0.02): it is held at every iterate and never
    moves, while x converges as on its own. Over 200 noise seeds the noise parameter moves
    in some runs (a |z| > 2 draw: 4.6 % an iterate, 22 % of these 5-iterate runs), but the
    step ramp keeps those moves small: the median of its largest displacement is 0 and 9 in
    10 stay under a third of the step size 0.15 a significant gradient takes (a sign step
    would move every one of them 0.15)."""
    def est(salt):
        return noisy(lambda t: -(t[0] - 3.7) ** 2, lambda t: [-2 * (t[0] - 3.7), 0.0], [0.3, 0.02], salt)

    r = O.optimise(est(0), ("x", "y"), [1.0, 0.0], [10.0, 1.0], [9.0, 0.5])
    assert r["converged"] and r["optimum"]["x"] == pytest.approx(3.7, abs=0.6)
    assert all(row["theta"][1] == 0.5 for row in r["path"])
    assert all(row["held"]["y"] == "gradient within 2 standard errors of zero" for row in r["path"])
    assert "optimum_location_stderr" not in r  # 2-D: not given
    moves = []
    for salt in range(200):
        path = O.optimise(est(salt), ("x", "y"), [1.0, 0.0], [10.0, 1.0], [9.0, 0.5])["path"]
        moves.append(max(abs(row["theta"][1] - 0.5) for row in path))
    assert np.median(moves) == 0.0 and np.quantile(moves, 0.9) < 0.05


def test_the_step_grows_with_significance_never_past_the_step_size():
    z = np.array([1.9, 2.0, 2.5, 3.0, 4.0, 10.0, -3.0, np.inf])
    codes = O.hold_codes(np.full(len(z), 0.5), z, 2.0)
    steps = O.step_of(np.full(len(z), 0.1), z, 2.0, codes)
    assert codes[0] == O.NOISE and steps[0] == 0.0
    assert list(np.abs(steps[:6])) == sorted(np.abs(steps[:6])) and steps[4] == steps[5] == 0.1
    assert steps[6] == -steps[3] and steps[7] == 0.1
    assert O.significance([1.0, 0.0, -2.0], [0.0, 0.0, 1.0]).tolist() == [np.inf, 0.0, -2.0]


def test_an_optimum_at_a_bound_stops_there_pointing_out():
    up = noisy(lambda t: 2 * t[0], lambda t: [2.0], [0.1])
    r = O.optimise(up, ("x",), [1.0], [10.0], [5.0])
    assert r["optimum"]["x"] == 10.0 and r["converged"]
    assert r["stopped_because"] == "x at its upper bound with the gradient pointing out"
    assert r["path"][-1]["held"] == {"x": "at its upper bound, gradient pointing out"}
    assert "optimum_location_stderr" not in r
    # one parameter at a bound, the other's gradient noise: both named
    two = noisy(lambda t: -t[0], lambda t: [-1.0, 0.0], [0.1, 1.0])
    r = O.optimise(two, ("box_side", "wall_radius"), [1.0, 0.0], [2.0, 1.0], [1.0, 0.5])
    assert len(r["path"]) == 1 and r["stopped_because"] == (
        "box_side at its lower bound with the gradient pointing out; wall_radius's gradient within 2 standard "
        "errors of zero")


def test_the_iteration_limit_is_reported_as_not_converged():
    climb = noisy(lambda t: t[0], lambda t: [1.0], [0.01])
    r = O.optimise(climb, ("x",), [0.0], [100.0], [0.0], loop=O.LoopOptions(learning_rate=0.01, max_iterations=3))
    assert len(r["path"]) == 3 and not r["converged"]
    assert r["stopped_because"] == "iteration limit 3 reached before the stopping test held"
    assert r["optimum"]["x"] == pytest.approx(2.0) and "optimum_location_stderr" not in r


def test_a_resumed_run_follows_the_uninterrupted_path_bit_for_bit(tmp_path):
    """A run killed after 2 iterations (the estimator raises on the third) resumes from its
    store, step sizes and signs included, to the same rows as a run never interrupted. y
    steps over its optimum 0.8 at once, so its step size is already halved when it is killed:
    a resume that restarted the step sizes or forgot the signs would take another path."""
    est = noisy(lambda t: -(t[0] - 3.7) ** 2 - (t[1] - 0.8) ** 2, lambda t: [-2 * (t[0] - 3.7), -2 * (t[1] - 0.8)],
                [0.3, 0.02])
    args = (("x", "y"), [1.0, 0.0], [10.0, 1.0], [9.0, 0.9])
    full = O.optimise(est, *args)
    assert len(full["path"]) > 3 and full["converged"]
    calls = []

    def killed(values):
        calls.append(values)
        if len(calls) > 2:
            raise KeyboardInterrupt
        return est(values)

    store = str(tmp_path / "d.h5")
    with pytest.raises(KeyboardInterrupt):
        O.optimise(killed, *args, store=store)
    killed_at = io.read_design(store)["rows"]
    assert len(killed_at) == 2 and killed_at[-1]["step_size"].tolist() == [0.15, 0.075]
    assert killed_at[-1]["sign"].tolist() == [-1.0, 1.0]
    resumed = O.optimise(est, *args, store=store)
    assert len(resumed["path"]) == len(full["path"])
    for a, b in zip(full["path"], resumed["path"]):
        for key in io.DESIGN_PATH_KEYS + io.DESIGN_LOOP_KEYS:
            np.testing.assert_array_equal(a[key], b[key])
        assert a["held"] == b["held"]
    assert {k: v for k, v in resumed.items() if k != "path"} == {k: v for k, v in full.items() if k != "path"}
    assert io.read_design(store)["attrs"]["stopped_because"] == full["stopped_because"]
    again = O.optimise(lambda v: pytest.fail("a finished design is not estimated again"), *args, store=store)
    assert again["optimum"] == full["optimum"]


def test_every_loop_option_and_the_meta_are_part_of_the_problem(tmp_path):
    store = str(tmp_path / "d.h5")
    args = (PARABOLA, ("x",), [1.0], [10.0], [9.0])
    O.optimise(*args, store=store, meta={"band": "20,40"})
    before = open(store, "rb").read()
    for change, words in ((dict(loop=O.LoopOptions(z_hold=3.0)), "z_hold 2 there, 3 here"),
                          (dict(loop=O.LoopOptions(u_tol=0.02)), "u_tol 0.01 there"),
                          (dict(loop=O.LoopOptions(max_iterations=20)), "max_iterations 12 there, 20 here"),
                          (dict(loop=O.LoopOptions(learning_rate=0.2)), "learning_rate 0.15 there, 0.2 here"),
                          (dict(meta={"band": "20,60"}), "band 20,40 there, 20,60 here")):
        kw = dict(dict(meta={"band": "20,40"}), **change)
        with pytest.raises(gj.SceneError, match=words):
            O.optimise(*args, store=store, **kw)
    assert open(store, "rb").read() == before


@pytest.mark.parametrize("options, words", [(dict(max_iterations=0), "max_iterations"),
                                            (dict(max_iterations=2.5), "max_iterations"),
                                            (dict(z_hold=-1.0), "z_hold"), (dict(u_tol=2.0), "u_tol"),
                                            (dict(learning_rate=0.0), "learning_rate")])
def test_bad_loop_options_are_refused(options, words):
    with pytest.raises(gj.SceneError, match=words) as err:
        O.optimise(PARABOLA, ("x",), [1.0], [10.0], [9.0], loop=O.LoopOptions(**options))
    assert err.value.field == next(iter(options))


def test_a_non_finite_estimate_is_refused_and_the_path_so_far_kept(tmp_path):
    store = str(tmp_path / "d.h5")

    def breaks(values):
        e = PARABOLA(values)
        return e if values["x"] == 9.0 else dict(e, gradient=[float("nan")])

    with pytest.raises(gj.SceneError, match="not finite"):
        O.optimise(breaks, ("x",), [1.0], [10.0], [9.0], store=store)
    assert len(io.read_design(store)["rows"]) == 1


def constant(objective, gradient, objective_err, gradient_err, damping=None):
    out = {"objective": objective, "objective_stderr": objective_err, "gradient": gradient,
           "gradient_stderr": gradient_err}
    return lambda values: dict(out, **({"damping": damping, "damping_stderr": 0.5} if damping is not None else {}))


def test_a_band_is_the_weighted_mean_with_errors_in_quadrature():
    a = constant(1.0, [2.0, -1.0], 0.1, [0.2, 0.4], damping=3.0)
    b = constant(4.0, [0.0, 5.0], 0.3, [0.6, 0.8])
    never = constant(1e9, [1e9, 1e9], 1.0, [1.0, 1.0])
    e = D.band_estimator([a, b, never], [1.0, 3.0, 0.0])({"x": 1.0, "y": 2.0})
    # weights 1/4, 3/4 (the zero weight not evaluated)
    assert e["objective"] == pytest.approx(0.25 * 1 + 0.75 * 4)
    assert e["objective_stderr"] == pytest.approx(np.sqrt((0.25 * 0.1) ** 2 + (0.75 * 0.3) ** 2))
    assert e["gradient"] == pytest.approx([0.5, 0.25 * -1 + 0.75 * 5])
    assert e["gradient_stderr"] == pytest.approx([np.hypot(0.05, 0.45), np.hypot(0.1, 0.6)])
    assert e["damping"] == pytest.approx(0.25 * 3 + 0.75 * 4)  # b's damping is its objective
    assert e["damping_stderr"] == pytest.approx(np.hypot(0.25 * 0.5, 0.75 * 0.3))


@pytest.mark.parametrize("weights, words", [([1.0, -1.0], ">= 0"), ([1.0, float("nan")], "finite"),
                                            ([0.0, 0.0], "not all zero"), ([1.0], "one weight per estimator"),
                                            ([1.0, 2.0, 3.0], "3 weights for 2"), (["a", 1.0], "numbers")])
def test_a_band_refuses_bad_weights(weights, words):
    a = constant(1.0, [2.0], 0.1, [0.2])
    with pytest.raises(gj.SceneError, match=words) as err:
        D.band_estimator([a, a], weights)
    assert "\n" not in str(err.value)
