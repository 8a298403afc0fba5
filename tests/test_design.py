"""Damper design (granjax.design): the projected Adam ascent and its resumable store, on an
estimator with a known optimum (no simulation)."""
import importlib

import h5py
import numpy as np
import pytest

import granjax as gj

D = importlib.import_module("granjax.design")


def quadratic(values):
    """b = 5 - (x - 3)^2 - (y - 9)^2: the optimum (3, 9); y's bound 8 holds it at (3, 8)."""
    x, y = values["x"], values["y"]
    return 5 - (x - 3) ** 2 - (y - 9) ** 2, 0.01, [-2 * (x - 3), -2 * (y - 9)], [0.0, 0.0]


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
        assert f["path/damping"].shape == (40,) and f.attrs["schema"] == D.DESIGN_SCHEMA
    with pytest.raises(gj.SceneError, match="another design"):
        D.optimise(quadratic, names, lo, [6.0, 9.0], [1.0, 2.0], iterations=41, store=store)


def test_bad_bounds_are_refused():
    with pytest.raises(gj.SceneError, match="bound"):
        D.optimise(quadratic, ("x", "y"), [0.0, 0.0], [0.0, 8.0], [0.0, 1.0])
    with pytest.raises(gj.SceneError, match="outside"):
        D.optimise(quadratic, ("x", "y"), [0.0, 0.0], [6.0, 8.0], [7.0, 1.0])
    with pytest.raises(gj.SceneError, match="bounds"):
        D.design(params=("box_side",), bounds=None)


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
