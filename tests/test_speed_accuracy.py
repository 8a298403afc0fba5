"""experiments/speed_accuracy.py --quick, run as a user runs it (a subprocess), and what its
table must hold.

The quick mode (20 grains in a box of 20 cm at f = 80 Hz, k = 25, 35, 50 steps per contact, 2
seeds, 1 + 1 cycles) took 59 s alone on the loaded 2-core CPU (load average 2 to 3), most of it
compiling the 24 programs (4 parts x 3 integrators x 2 dtypes): the whole module is slow. The
subprocess has only the hang guard (conftest.HANG_TIMEOUT) for a limit.
"""
import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import HANG_TIMEOUT, TOL

pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "experiments", "speed_accuracy.py")
INTEGRATORS = ("verlet", "gear", "euler")
DTYPES = ("float32", "float64")
QUICK_KS = (25, 35, 50)
QUICK_D_KS = (25, 35)
ERRORS = ("restitution_error", "contact_time_error", "energy_drift", "balance_residual")
D_ERRORS = ("damping_error_conv", "damping_error_gas")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("speed_accuracy")
    proc = subprocess.run([sys.executable, SCRIPT, "--quick", "--out-dir", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    with open(out / "speed_accuracy.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return out, rows


def number(row, key):
    return float(row[key]) if row[key] not in ("", None) else math.nan


def test_quick_table_is_complete(quick):
    """Every integrator x dtype x k of the quick grid, with a positive cost and finite errors;
    (d) at its grid and at the reference; nothing failed; the chart and the JSON are written."""
    out, rows = quick
    seen = {(r["integrator"], r["dtype"], int(r["steps_per_contact"])) for r in rows}
    assert seen == {(i, d, k) for i in INTEGRATORS for d in DTYPES for k in QUICK_KS}
    for r in rows:
        assert number(r, "cost") > 0 and number(r, "seconds_per_step") > 0, r
        for key in ERRORS:
            assert math.isfinite(number(r, key)), (key, r)
        k = int(r["steps_per_contact"])
        is_ref = (r["integrator"], r["dtype"], k) == ("gear", "float64", 50)
        assert int(r["d_reference"]) == int(is_ref)
        if k in QUICK_D_KS or is_ref:
            for key in D_ERRORS:
                assert math.isfinite(number(r, key)), (key, r)
            assert number(r, "damping_conv") > 0 and number(r, "damping_gas") > 0
        assert r["failures"] == "", r
    # cost = seconds per step / dt, with dt = t_c / k (timings themselves are not asserted:
    # a timed test fails on a busy machine; the benchmark is the place for them)
    for i in INTEGRATORS:
        for d in DTYPES:
            sub = sorted((r for r in rows if r["integrator"] == i and r["dtype"] == d),
                         key=lambda r: int(r["steps_per_contact"]))
            k_dt = [int(r["steps_per_contact"]) * number(r, "dt") for r in sub]
            assert np.allclose(k_dt, max(k_dt), rtol=0.05)  # dt rounded to whole steps per cycle
            for r in sub:
                assert number(r, "cost") == pytest.approx(number(r, "seconds_per_step") / number(r, "dt"), rel=1e-4)
    with open(out / "speed_accuracy.png", "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert (out / "speed_accuracy.json").stat().st_size > 0


def test_quick_collision_accuracy(quick):
    """The physics that must come out (a): Verlet in float64 against the independent scipy
    reference (tests/reference.py) is accurate to 1e-3 in the restitution at the quick grid's
    smallest dt (measured 1.6e-4 at t_c / 50), its restitution and contact-time errors fall as
    dt falls (measured 5.8e-4, 3.1e-4, 1.6e-4 and 7.7e-4, 3.9e-4, 1.9e-4 at k = 25, 35, 50),
    and Gear's contact time is closer than Verlet's at every k (measured 10 times)."""
    _, rows = quick

    def series(integrator, key):
        sub = sorted((r for r in rows if r["integrator"] == integrator and r["dtype"] == "float64"),
                     key=lambda r: int(r["steps_per_contact"]))
        return np.array([number(r, key) for r in sub])

    e = series("verlet", "restitution_error")
    t = series("verlet", "contact_time_error")
    assert e[-1] < TOL["float64"]["restitution"], e
    assert np.all(np.diff(e) < 0), e
    assert np.all(np.diff(t) < 0), t
    assert np.all(series("gear", "contact_time_error") < t), (series("gear", "contact_time_error"), t)
