"""The option and result objects of the studies: granjax.Ensemble (the runs behind an estimate),
granjax.LoopOptions (the design loop's), and the frozen results of granjax.damping_sensitivity
and granjax.design_damper with their JSON (as_dict). No simulation runs here."""
import dataclasses
import json

import numpy as np
import pytest

import granjax as gj
import granjax.design as D
import granjax.optimise as O
import granjax.sensitivity as S
from granjax.cavity_design import design_cavity


@pytest.mark.parametrize("kw, field", [
    (dict(seeds=1), "seeds"), (dict(seeds=(3, 3)), "seeds"), (dict(seeds=(0, -1)), "seeds"),
    (dict(seeds=(0, 1.5)), "seeds"), (dict(seeds="01"), "seeds"), (dict(seeds=True), "seeds"),
    (dict(settle=-1), "settle"), (dict(settle=1.5), "settle"), (dict(settle=True), "settle"),
    (dict(average=0), "average"), (dict(average=2.0), "average"), (dict(spinup=-3), "spinup"),
])
def test_a_bad_ensemble_is_refused_naming_its_field(kw, field):
    with pytest.raises(gj.SceneError, match=field) as err:
        gj.Ensemble(**{"seeds": 2, "settle": 1, "average": 1, **kw})
    assert err.value.field == field and "\n" not in str(err.value)


def test_an_ensemble_takes_a_count_or_seeds_and_round_trips():
    e = gj.Ensemble(np.int64(3), settle=np.int32(2), average=5, spinup=1)
    assert e.seeds == (0, 1, 2) and e.cycles == 7 and type(e.settle) is int
    assert gj.Ensemble([4, 9], 1, 1).seeds == (4, 9)
    with pytest.raises(TypeError):  # no defaults for the cycles: they depend on the scene
        gj.Ensemble(seeds=8)
    assert gj.Ensemble.from_dict(json.loads(json.dumps(e.as_dict()))) == e
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.settle = 3
    assert gj.Ensemble is __import__("granjax.cavity_design").cavity_design.Ensemble  # one class


@pytest.mark.parametrize("kw, field", [(dict(max_iterations=0), "max_iterations"),
                                       (dict(max_iterations=True), "max_iterations"),
                                       (dict(learning_rate=1.5), "learning_rate"), (dict(z_hold=0.0), "z_hold"),
                                       (dict(u_tol=float("nan")), "u_tol")])
def test_bad_loop_options_are_refused_naming_their_field(kw, field):
    with pytest.raises(gj.SceneError, match=field) as err:
        gj.LoopOptions(**kw)
    assert err.value.field == field


def test_loop_options_round_trip_in_the_order_a_problem_stores_them():
    loop = gj.LoopOptions(max_iterations=np.int64(7), learning_rate=0.2)
    assert list(loop.as_dict()) == ["max_iterations", "learning_rate", "z_hold", "u_tol"]
    assert type(loop.max_iterations) is int
    assert gj.LoopOptions.from_dict(json.loads(json.dumps(loop.as_dict()))) == loop
    with pytest.raises(gj.SceneError, match="LoopOptions") as err:
        O.optimise(lambda v: {}, ("x",), [0.0], [1.0], [0.5], loop={"max_iterations": 3})
    assert err.value.field == "loop"


@pytest.mark.parametrize("loose", ["seeds", "spinup", "discard", "average", "max_iterations", "iterations", "u_tol"])
def test_the_loose_keywords_are_refused_pointing_to_the_objects(loose):
    """A keyword an Ensemble or a LoopOptions replaced is refused by name before any scene is
    made (not passed on to the scene as an unknown option)."""
    with pytest.raises(gj.SceneError, match=loose) as err:
        D.design(80.0, 300.0, params=("gamma_n",), **{loose: 2})
    assert err.value.field == loose and ("Ensemble" in str(err.value) or "LoopOptions" in str(err.value))
    if loose in ("seeds", "spinup", "discard", "average"):
        with pytest.raises(gj.SceneError, match="ensemble=Ensemble") as err:
            S.sensitivity(80.0, 300.0, params=("mu",), **{loose: 2})
        assert err.value.field == loose


def test_an_estimate_refuses_starts_of_other_seeds_and_a_cavity_a_spinup():
    scene = gj.paper_scene(80.0, 300.0, n_grains=30, box_side=25.0, dtype="float64", seed=0)
    other = gj.paper_scene(80.0, 300.0, n_grains=30, box_side=25.0, dtype="float64", seed=5)
    with pytest.raises(gj.SceneError, match="ensemble's") as err:
        S.estimate([scene, other], ("mu",), ensemble=gj.Ensemble(2, 0, 1))
    assert err.value.field == "seeds"
    base = dict(frequency=40.0, gamma=3.0, length=1.5, width=1.0, n_grains=8, soften=1000.0)
    with pytest.raises(gj.SceneError, match="spinup") as err:
        design_cavity(base, ["length"], {"length": (1.25, 2.0)}, ensemble=gj.Ensemble(2, 1, 1, spinup=2))
    assert err.value.field == "spinup"
    with pytest.raises(gj.SceneError, match="confirm_seeds") as err:
        D.fresh_ensemble(gj.Ensemble(2, 1, 1), 1)
    assert err.value.field == "confirm_seeds"
    assert D.fresh_ensemble(gj.Ensemble(2, 3, 4, 5), 2) == gj.Ensemble((10_000, 10_001), 3, 4, 5)


# granjax sensitivity --json's keys, in order (docs/sensitivity.md)
SENSITIVITY_KEYS = ["damping", "damping_stderr", "sensitivity", "method", "seeds", "failed_seeds", "cycles",
                    "per_seed_damping", "wall_seconds", "frequency", "velocity"]


def test_a_sensitivity_result_is_the_json_of_the_command_and_round_trips():
    table = np.array([[3.0, 3.5, 2.4], [3.2, 3.6, 2.9], [2.9, 3.1, 2.6]])
    estimates = S.central_estimates(table, {"mu": 0.1}, ("mu",), {"mu": 0.5})
    r = S.SensitivityResult(
        damping=estimates["damping"], damping_stderr=estimates["damping_stderr"],
        parameters={"mu": S.ParameterSensitivity(**{**estimates["sensitivity"]["mu"],
                                                    "per_seed": tuple(estimates["sensitivity"]["mu"]["per_seed"])})},
        method="central differences", seeds=(0, 2, 3), failed_seeds=(1,), settle=12, average=4, spinup=10,
        per_seed_damping=(3.0, 3.2, 2.9), wall_seconds=1.5, frequency=20.0, velocity=600.0)
    d = r.as_dict()
    assert list(d) == SENSITIVITY_KEYS
    assert d["cycles"] == {"discard": 12, "average": 4, "spinup": 10}
    assert d["sensitivity"] == {"mu": estimates["sensitivity"]["mu"]}  # the estimates' own dict, key for key
    assert list(d["sensitivity"]["mu"]) == list(estimates["sensitivity"]["mu"])
    back = S.SensitivityResult.from_dict(json.loads(json.dumps(d)))
    assert back == r and back.as_dict() == d
    assert list(dataclasses.replace(r, frequency=None, velocity=None).as_dict()) == SENSITIVITY_KEYS[:-2]


# granjax design --json's keys, in order, for a 1-D design that converged in the interior
DESIGN_KEYS = ["frequency", "velocity", "params", "objective", "bounds", "cycles", "max_iterations",
               "learning_rate", "z_hold", "u_tol", "converged", "stopped_because", "optimum", "optimum_iteration",
               "optimum_objective", "optimum_stderr", "optimum_location_stderr", "path", "confirmation", "store",
               "seeds", "wall_seconds"]


def test_a_design_result_is_the_json_of_the_command_and_round_trips():
    """The loop on a noise-free parabola (no simulation), its result as design() makes it: the
    path by parameter name, the loop's options and the cycles as the command printed them."""
    def parabola(values):
        x = values["box_side"]
        return {"objective": 5 - (x - 3) ** 2, "objective_stderr": 0.01, "gradient": [-2 * (x - 3)],
                "gradient_stderr": [0.05], "damping": 2.0, "damping_stderr": 0.1}

    loop, ensemble = gj.LoopOptions(max_iterations=30), gj.Ensemble(2, 12, 4, 5)
    found = O.optimise(parabola, ("box_side",), [1.0], [6.0], [1.5], loop=loop)
    problem = O.problem_of(("box_side",), [1.0], [6.0], meta={"frequency": 20.0, "velocity": 300.0,
                                                              "objective": "damping"}, **loop.as_dict())
    confirmation = {"gain": 1.2, "gain_stderr": 0.1, "seeds": [10000, 10001], "per_seed": [[1.0, 1.2], [1.1, 1.3]]}
    r = D.DesignResult.of(found, problem, ensemble, loop, confirmation, "d.h5", 3.0)
    d = r.as_dict()
    assert found["converged"] and list(d) == DESIGN_KEYS
    assert d["cycles"] == {"spinup": 5, "discard": 12, "average": 4} and d["seeds"] == [0, 1]
    assert d["bounds"] == {"box_side": [1.0, 6.0]} and d["max_iterations"] == 30
    assert [p["theta"]["box_side"] for p in d["path"]] == [float(row["theta"][0]) for row in found["path"]]
    assert list(d["path"][0]) == ["theta", "objective", "objective_stderr", "damping", "damping_stderr", "gradient",
                                  "gradient_stderr", "step_size", "held"]
    back = D.DesignResult.from_dict(json.loads(json.dumps(d)))
    assert back == r and back.as_dict() == d
