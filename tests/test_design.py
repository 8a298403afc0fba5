"""Damper design (granjax.design): the design loop and its resumable store, on an estimator
with a known optimum (no simulation); the loop's own tests are tests/test_optimise.py."""
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

import granjax as gj
import granjax.design as D


def quadratic(values):
    """b = 5 - (x - 3)^2 - (y - 9)^2: the optimum (3, 9); y's bound 8 holds it at (3, 8)."""
    x, y = values["x"], values["y"]
    return {"objective": 5 - (x - 3) ** 2 - (y - 9) ** 2, "objective_stderr": 0.01,
            "gradient": [-2 * (x - 3), -2 * (y - 9)], "gradient_stderr": [0.0, 0.0]}


def test_ascent_reaches_the_optimum_within_bounds_and_resumes(tmp_path):
    store = str(tmp_path / "d.h5")
    names, lo, hi = ("x", "y"), [0.0, 0.0], [6.0, 8.0]
    loop = D.LoopOptions(max_iterations=40, learning_rate=0.1)
    full = D.optimise(quadratic, names, lo, hi, [1.0, 2.0], loop=loop)
    assert full["converged"] and len(full["path"]) < 40
    assert [full["optimum"][n] for n in names] == pytest.approx([3.0, 8.0], abs=0.1)
    assert full["path"][-1]["held"]["y"] == "at its upper bound, gradient pointing out"
    assert all(np.all((r["u"] >= 0) & (r["u"] <= 1)) for r in full["path"])
    calls = []

    def interrupted(values):  # a run killed after 4 iterations
        calls.append(values)
        if len(calls) > 4:
            raise KeyboardInterrupt
        return quadratic(values)

    with pytest.raises(KeyboardInterrupt):
        D.optimise(interrupted, names, lo, hi, [1.0, 2.0], loop=loop, store=store)
    assert len(gj.io.read_design(store)["rows"]) == 4
    resumed = D.optimise(quadratic, names, lo, hi, [1.0, 2.0], loop=loop, store=store)
    assert len(resumed["path"]) == len(full["path"])
    np.testing.assert_array_equal(resumed["path"][-1]["theta"], full["path"][-1]["theta"])
    assert resumed["optimum"] == full["optimum"]
    with h5py.File(store) as f:
        assert f["path/objective"].shape == (len(full["path"]),) and f.attrs["schema"] == gj.io.DESIGN_SCHEMA
    with pytest.raises(gj.SceneError, match="another design"):
        D.optimise(quadratic, names, lo, [6.0, 9.0], [1.0, 2.0], loop=loop, store=store)
    before = open(store, "rb").read()
    for change, field in ((dict(learning_rate=0.2), "learning_rate 0.1 there, 0.2 here"),
                          (dict(z_hold=3.0), "z_hold 2 there, 3 here"),
                          (dict(max_iterations=41), "max_iterations 40 there, 41 here"),
                          (dict(meta={"seeds": "0,1"}), "seeds none there, 0,1 here")):
        kw = dict(dict(learning_rate=0.1, max_iterations=40), **change)
        meta = kw.pop("meta", None)
        with pytest.raises(gj.SceneError, match=field):
            D.optimise(quadratic, names, lo, hi, [1.0, 2.0], store=store, meta=meta, loop=D.LoopOptions(**kw))
    assert open(store, "rb").read() == before


def test_per_mass_objective_follows_the_chain_rule(monkeypatch):
    """b / M by the estimator against a central difference of the closed form: b linear in
    (radius_scale, gamma_n) by a stubbed estimate, M = M0 s^2 exactly (areal density kept)."""
    scene = gj.paper_scene(20.0, 300.0, n_grains=30, box_side=25.0, dtype="float64")
    m0 = D.grain_mass(scene)
    slope = {"radius_scale": 0.8, "gamma_n": 1e-3}

    def b_of(values):
        return 2.0 + slope["radius_scale"] * (values["radius_scale"] - 1) + slope["gamma_n"] * (values["gamma_n"] - 700)

    def fake_estimate(starts, names, **kw):  # radius_scale's slope is per unit of the start's own scale
        per = {"radius_scale": current["radius_scale"], "gamma_n": 1.0}
        return SimpleNamespace(damping=b_of(current), damping_stderr=0.01,
                               parameters={n: SimpleNamespace(value=slope[n] * per[n], stderr=0.1) for n in names})

    monkeypatch.setattr(D, "estimate", fake_estimate)
    names = ("radius_scale", "gamma_n")
    est = D.objective_estimator([scene, scene], names, "damping_per_mass")
    current = {"radius_scale": 1.1, "gamma_n": 800.0}
    e = est(current)

    def obj(v):
        return b_of(v) / (m0 * v["radius_scale"] ** 2)

    assert e["objective"] == pytest.approx(obj(current), rel=1e-12)
    for k, n in enumerate(names):
        h = 1e-5 * current[n]
        up, dn = dict(current, **{n: current[n] + h}), dict(current, **{n: current[n] - h})
        assert e["gradient"][k] == pytest.approx((obj(up) - obj(dn)) / (2 * h), rel=1e-6)
    assert e["damping"] == pytest.approx(b_of(current))
    with pytest.raises(gj.SceneError, match="objective"):
        D.objective_estimator([scene], names, "mass")


def test_bad_bounds_are_refused():
    with pytest.raises(gj.SceneError, match="bound"):
        D.optimise(quadratic, ("x", "y"), [0.0, 0.0], [0.0, 8.0], [0.0, 1.0])
    with pytest.raises(gj.SceneError, match="outside"):
        D.optimise(quadratic, ("x", "y"), [0.0, 0.0], [6.0, 8.0], [7.0, 1.0])
    with pytest.raises(gj.SceneError, match="bounds"):
        D.design(params=("box_side",), bounds={"wall_radius": (0.5, 1.5)})
    with pytest.raises(gj.SceneError, match="max_iterations"):
        D.design(params=("box_side",), iterations=3)
    with pytest.raises(gj.SceneError, match="max_iterations"):
        D.design(params=("box_side",), loop=D.LoopOptions(max_iterations=0))


@pytest.mark.slow
def test_design_script_quick_writes_path_and_confirmation(tmp_path):
    import json
    import os
    import subprocess
    import sys

    from conftest import HANG_TIMEOUT

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    subprocess.run([sys.executable, os.path.join(root, "experiments", "design.py"), "--quick", "--out-dir",
                    str(tmp_path)], check=True, env=env, timeout=HANG_TIMEOUT, capture_output=True)
    out = json.loads((tmp_path / "design-quick.json").read_text())
    c = out["confirmation"]
    for key in ("baseline_damping", "baseline_stderr", "optimum_damping", "optimum_stderr", "gain", "gain_stderr"):
        assert key in c and c[key] == c[key]
    assert 1 <= len(out["path"]) <= 2 and out["stopped_because"] and (tmp_path / "design-quick.h5").exists()


@pytest.mark.slow
def test_design_command_writes_a_resumable_store_and_a_plot(tmp_path, capsys, monkeypatch):
    """`granjax design`: a run that goes unstable at its second estimate keeps its first row
    and exits 3; --resume with an option changed is refused, with the same ones it finishes
    (--iterations the alias of --max-iterations); the first row is kept as written, the
    confirmation is stored, the plot drawn."""
    from granjax import cli, io
    from granjax.simulate import SimulationError

    made = D.objective_estimator

    def unstable_second(*a, **k):
        estimator, calls = made(*a, **k), []

        def once(values):
            calls.append(values)
            if len(calls) > 1:
                raise SimulationError("unstable", step=1, time=0.0, state=None, fault_code=1)
            return estimator(values)
        return once

    out, png = tmp_path / "d.h5", tmp_path / "d.png"
    argv = ["design", "--grains", "40", "--frequency", "80", "--velocity", "300", "--spinup", "0", "--discard", "0",
            "--average", "1", "--seeds", "2", "--confirm-seeds", "2", "--dtype", "float64", "--out", str(out)]
    with monkeypatch.context() as m:
        m.setattr(D, "objective_estimator", unstable_second)
        code = cli.main(argv + ["--max-iterations", "2"])
    first = io.read_design(out)
    assert len(first["rows"]) == 1
    # a first iterate where every gradient is noise stops there, the design done; else it was cut off
    assert code == (0 if first["rows"][0]["stop"] else 3) and (code == 0) == ("confirmation" in first["attrs"])
    assert cli.main(argv + ["--max-iterations", "2"]) == 2  # exists, no --resume
    stored = out.read_bytes()
    for change, field in ((["--seeds", "3"], "seeds 0,1 there, 0,1,2 here"), (["--grains", "41"], "--grains 40 there, 41 here"),
                          (["--dtype", "float32"], "dtype float64 there, float32 here"), (["--learning-rate", "0.2"], "learning_rate"),
                          (["--average", "2"], "average 1 there, 2 here"), (["--frequency", "70"], "frequency"),
                          (["--z-hold", "3"], "z_hold 2 there, 3 here"), (["--u-tol", "0.02"], "u_tol 0.01 there"),
                          (["--max-iterations", "3"], "max_iterations 2 there, 3 here")):
        capsys.readouterr()
        assert cli.main(argv + ["--max-iterations", "2"] + change + ["--resume"]) == 2
        err = capsys.readouterr().err
        assert field in err and len(err.strip().splitlines()) == 1, err
    assert out.read_bytes() == stored  # refused before compute, the store untouched
    assert cli.main(argv + ["--iterations", "2", "--resume", "--plot", str(png), "--json"]) == 0
    again = io.read_design(out)
    assert 1 <= len(again["rows"]) <= 2 and "confirmation" in again["attrs"] and again["attrs"]["stopped_because"]
    np.testing.assert_array_equal(again["rows"][0]["theta"], first["rows"][0]["theta"])
    assert again["rows"][0]["objective"] == first["rows"][0]["objective"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import json

    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(r["path"]) == len(again["rows"]) and r["objective"] == "damping"
    assert r["stopped_because"] == again["attrs"]["stopped_because"] and r["max_iterations"] == 2


def test_the_command_line_settles_as_long_as_the_library():
    from granjax.cli.limits import SETTLE_CYCLES
    from granjax.sensitivity import DEFAULT_DISCARD

    assert SETTLE_CYCLES == DEFAULT_DISCARD
