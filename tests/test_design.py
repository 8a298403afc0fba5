"""Damper design (granjax.design): the projected Adam ascent and its resumable store, on an
estimator with a known optimum (no simulation)."""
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
    full = D.optimise(quadratic, names, lo, hi, [1.0, 2.0], iterations=40, learning_rate=0.1, decay=0.9)
    assert full[-1]["theta"] == pytest.approx([3.0, 8.0], abs=0.1)
    assert all(np.all((r["u"] >= 0) & (r["u"] <= 1)) for r in full)
    part = D.optimise(quadratic, names, lo, hi, [1.0, 2.0], iterations=15, learning_rate=0.1, decay=0.9, store=store)
    resumed = D.optimise(quadratic, names, lo, hi, [1.0, 2.0], iterations=40, learning_rate=0.1, decay=0.9,
                         store=store)
    assert len(part) == 15 and len(resumed) == 40
    np.testing.assert_allclose(resumed[-1]["theta"], full[-1]["theta"], rtol=1e-12)
    with h5py.File(store) as f:
        assert f["path/objective"].shape == (40,) and f.attrs["schema"] == gj.io.DESIGN_SCHEMA
    with pytest.raises(gj.SceneError, match="another design"):
        D.optimise(quadratic, names, lo, [6.0, 9.0], [1.0, 2.0], iterations=41, store=store)
    before = open(store, "rb").read()
    for change, field in ((dict(learning_rate=0.2), "learning_rate 0.1 there, 0.2 here"),
                          (dict(decay=0.8), "decay 0.9 there, 0.8 here"),
                          (dict(meta={"seeds": "0,1"}), "seeds none there, 0,1 here")):
        kw = dict(dict(learning_rate=0.1, decay=0.9), **change)
        with pytest.raises(gj.SceneError, match=field):
            D.optimise(quadratic, names, lo, hi, [1.0, 2.0], iterations=41, store=store, **kw)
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
        return {"damping": b_of(current), "damping_stderr": 0.01,
                "sensitivity": {n: {"value": slope[n] * per[n], "stderr": 0.1} for n in names}}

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
    assert len(out["path"]) == 2 and (tmp_path / "design-quick.h5").exists()


@pytest.mark.slow
def test_design_command_writes_a_resumable_store_and_a_plot(tmp_path, capsys):
    """`granjax design`: one iteration, then --resume to two; the first row is kept as written,
    the confirmation is stored, the plot drawn."""
    from granjax import cli, io

    out, png = tmp_path / "d.h5", tmp_path / "d.png"
    argv = ["design", "--grains", "40", "--frequency", "80", "--velocity", "300", "--spinup", "0", "--discard", "0",
            "--average", "1", "--seeds", "2", "--confirm-seeds", "2", "--dtype", "float64", "--out", str(out)]
    assert cli.main(argv + ["--iterations", "1"]) == 0
    first = io.read_design(out)
    assert len(first["rows"]) == 1 and "confirmation" in first["attrs"]
    assert cli.main(argv + ["--iterations", "1"]) == 2  # exists, no --resume
    stored = out.read_bytes()
    for change, field in ((["--seeds", "3"], "seeds 0,1 there, 0,1,2 here"), (["--grains", "41"], "--grains 40 there, 41 here"),
                          (["--dtype", "float32"], "dtype float64 there, float32 here"), (["--learning-rate", "0.2"], "learning_rate"),
                          (["--average", "2"], "average 1 there, 2 here"), (["--frequency", "70"], "frequency")):
        capsys.readouterr()
        assert cli.main(argv + change + ["--iterations", "2", "--resume"]) == 2
        err = capsys.readouterr().err
        assert field in err and len(err.strip().splitlines()) == 1, err
    assert out.read_bytes() == stored  # refused before compute, the store untouched
    assert cli.main(argv + ["--iterations", "2", "--resume", "--plot", str(png), "--json"]) == 0
    again = io.read_design(out)
    assert len(again["rows"]) == 2
    np.testing.assert_array_equal(again["rows"][0]["theta"], first["rows"][0]["theta"])
    assert again["rows"][0]["objective"] == first["rows"][0]["objective"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import json

    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(r["path"]) == 2 and r["objective"] == "damping"


def test_the_command_line_settles_as_long_as_the_library():
    from granjax.cli.limits import SETTLE_CYCLES
    from granjax.sensitivity import DEFAULT_DISCARD

    assert SETTLE_CYCLES == DEFAULT_DISCARD
