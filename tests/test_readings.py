"""experiments/readings.py: the readings' mappings against their closed forms, the features on
synthetic data made from the paper's laws, and the script's quick mode."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import HANG_TIMEOUT, TOL

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
from experiments import readings  # noqa: E402

from granjax import fit  # noqa: E402

G, L = readings.G, readings.L_BOX
BY_NAME = {r.name: r for r in readings.READINGS}
FREQUENCIES = (2.5, 5.0, 10.0, 20.0)  # true; under the time base their labels (x pi) stay in 2.5-80 Hz
VELOCITIES = 2000.0 / 1.2 ** np.arange(42)


def synthetic(law, *, C_g=0.37, C_l=0.17, protocols=("fast", "slow"), stop_above=None):
    """Points at every (f, A omega, protocol), b = law(A omega, Gamma), all steady; points
    above ``stop_above`` cm/s stopped."""
    rows = []
    for protocol in protocols:
        for f in FREQUENCIES:
            for v in VELOCITIES:
                gamma = v * 2 * math.pi * f / G
                failed = stop_above is not None and v > stop_above
                rows.append(dict(frequency=f, velocity=v, gamma=gamma, protocol=protocol,
                                 damping=math.nan if failed else law(v, gamma, f), power_mismatch=0.0,
                                 max_collective_velocity=0.8 * v if v >= 50 else 0.1 * v,
                                 status="failed" if failed else "ok"))
    return readings.columns_of(rows)


def sum_of_laws(v, gamma, f):
    return fit.combined_law(v, 0.37, 0.17, L, G)


def test_the_readings_map_velocity_frequency_and_gamma_by_their_stated_factors():
    cols = synthetic(sum_of_laws)
    same = TOL["float64"]["same_route"]
    for name, k_v, k_f, k_g in (("literal", 1, 1, 1), ("velocity_axis", math.pi, 1, 1),
                                ("time_base", math.pi, math.pi, math.pi**2), ("peak_to_peak", 2, 1, 2)):
        p = BY_NAME[name].to_paper(cols)
        np.testing.assert_allclose(p["velocity"], k_v * cols["velocity"], rtol=same)
        np.testing.assert_allclose(p["frequency"], k_f * cols["frequency"], rtol=same)
        np.testing.assert_allclose(p["gamma"], k_g * cols["gamma"], rtol=same)
    # Fig. 4's axes follow A and omega: the velocity-axis slip leaves them as the drive's
    np.testing.assert_allclose(BY_NAME["velocity_axis"].to_paper(cols)["fig4_velocity"], cols["velocity"], rtol=same)
    np.testing.assert_allclose(BY_NAME["time_base"].to_paper(cols)["fig4_velocity"], math.pi * cols["velocity"],
                               rtol=same)


@pytest.mark.parametrize("name", ["velocity_axis", "time_base", "peak_to_peak"])
def test_a_relabelling_moves_the_fitted_laws_by_the_closed_form(name):
    cols = synthetic(sum_of_laws)
    lit_rows, lit_fit = readings.law_features(BY_NAME["literal"].to_paper(cols), BY_NAME["literal"], 20, 0)
    reading = BY_NAME[name]
    rows, got = readings.law_features(reading.to_paper(cols), reading, 20, 0)
    want = readings.closed_form(reading, lit_fit)
    rel = TOL["float64"]["fit_adam"]
    k = reading.velocity  # A omega_true / A omega_label
    assert got["n_gas"] == lit_fit["n_gas"] and got["n_liquid"] == lit_fit["n_liquid"]  # the same points
    assert got["C_g"] == pytest.approx(want["C_g"], rel=rel) == pytest.approx(k * lit_fit["C_g"], rel=rel)
    assert got["C_l"] == pytest.approx(lit_fit["C_l"] / k, rel=rel)
    assert got["minimum_velocity"] == pytest.approx(lit_fit["minimum_velocity"] / k, rel=rel)
    assert got["minimum_damping"] == pytest.approx(lit_fit["minimum_damping"], rel=rel)  # b is not relabelled
    # slopes are invariant under a change of scale
    for s in ("gas_slope", "liquid_slope"):
        assert rows[s]["value"] == pytest.approx(lit_rows[s]["value"], rel=rel)


def test_pure_laws_are_recovered_and_the_time_base_divides_c_g_and_multiplies_c_l_by_pi():
    def pure(v, gamma, f):  # each branch its own law exactly (the solid regime: a plateau)
        if v > readings.SQRT_LG:
            return fit.gas_law(v, 0.37, L)
        return fit.liquid_law(v, 0.17, G) if v > math.sqrt(G) and gamma > 1 else 5.0

    cols = synthetic(pure)
    rel = TOL["float64"]["fit_adam"]
    _, lit = readings.law_features(BY_NAME["literal"].to_paper(cols), BY_NAME["literal"], 20, 0)
    _, tb = readings.law_features(BY_NAME["time_base"].to_paper(cols), BY_NAME["time_base"], 20, 0)
    assert lit["C_g"] == pytest.approx(0.37, rel=rel) and lit["C_l"] == pytest.approx(0.17, rel=rel)
    assert tb["C_g"] == pytest.approx(0.37 / math.pi, rel=rel) and tb["C_l"] == pytest.approx(0.17 * math.pi, rel=rel)
    assert tb["minimum_velocity"] == pytest.approx(math.pi * math.sqrt(0.17 * G * L / 0.37), rel=rel)


def glass_at(gamma_c=None, velocity_c=None):
    """b on the liquid law above the change and flat below it, the change at a fixed Gamma or
    a fixed A omega."""
    def law(v, gamma, f):
        at = gamma_c * G / (2 * math.pi * f) if gamma_c else velocity_c  # A omega of the change
        return fit.liquid_law(max(v, at), 0.17, G)
    return law


def test_the_gamma_change_moves_by_pi_squared_under_the_time_base_and_its_line_has_the_right_slope():
    cols = synthetic(glass_at(gamma_c=1.0), protocols=("slow",))
    g_lit, s_lit, _ = readings.gamma_features(cols, BY_NAME["literal"], 20, 0)
    g_tb, s_tb, _ = readings.gamma_features(cols, BY_NAME["time_base"], 20, 0)
    # the knot lies at a grid point: within one grid step (factor 1.2) of Gamma = 1
    assert abs(math.log(g_lit["value"])) <= math.log(1.2) + 1e-9
    assert g_tb["value"] == pytest.approx(math.pi**2 * g_lit["value"], rel=TOL["float64"]["same_route"])
    assert abs(s_lit["value"]) < 0.1 and s_tb["value"] == pytest.approx(s_lit["value"], abs=1e-9)
    assert g_lit["agree"] and not g_tb["agree_rounded"]
    # a change at a fixed A omega instead: Gamma_c grows with f, slope 1
    _, s_v, _ = readings.gamma_features(synthetic(glass_at(velocity_c=20.0), protocols=("slow",)),
                                        BY_NAME["literal"], 20, 0)
    assert s_v["value"] == pytest.approx(1.0, abs=0.1)


def test_onset_and_strong_drives_move_with_the_velocity_axis():
    cols = synthetic(sum_of_laws, protocols=("slow",), stop_above=600.0)
    onset = {n: readings.onset_feature(cols, BY_NAME[n], 20, 0)["value"] for n in ("literal", "velocity_axis")}
    v50 = min(v for v in VELOCITIES if v >= 50)  # the last point with V >= 0.5 A omega
    assert onset["literal"] == pytest.approx(v50, rel=TOL["float64"]["same_route"])
    assert onset["velocity_axis"] == pytest.approx(math.pi * v50, rel=TOL["float64"]["same_route"])
    lit, axis = (readings.strong_feature(cols, BY_NAME[n]) for n in ("literal", "velocity_axis"))
    first = min(v for v in VELOCITIES if v > 600.0)
    assert lit["value"] == pytest.approx(first) and not lit["agree"]
    assert axis["value"] == pytest.approx(math.pi * first) and axis["agree"]  # 2180 cm/s on the paper's axis


def test_verdict_agrees_within_two_uncertainties_and_with_the_paper_rounding():
    assert readings.verdict(0.118, 0.003, 0.1)["agree"] is False
    row = readings.verdict(0.118, 0.003, 0.1, 0.05)
    assert row["agree_rounded"] is True and row["z"] == pytest.approx(6.0)
    assert readings.verdict(0.105, 0.003, 0.1)["agree"] is True
    assert readings.verdict(None, None, 0.1)["agree"] is None


@pytest.mark.slow
def test_quick_mode_writes_every_reading_and_feature(tmp_path):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "readings.py"), "--quick",
                           "--out-dir", str(tmp_path), "--data-dir", os.path.join(ROOT, "experiments", "results")],
                          cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT,
                          env={**os.environ, "PYTHONPATH": ROOT})
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    with open(tmp_path / "readings.json") as fh:
        out = json.load(fh)
    assert {"literal", "velocity_axis", "time_base", "peak_to_peak", "fill_20"} <= set(out["readings"])
    for entry in out["readings"].values():
        assert set(entry["features"]) == {k for k, _ in readings.FEATURES}
    lit = out["readings"]["literal"]["features"]
    assert lit["C_g"]["value"] > 0 and lit["C_g"]["err"] > 0 and lit["C_g"]["paper"] == fit.PAPER_C_G
    assert (tmp_path / "readings.md").read_text().startswith("# Which reading")
    assert (tmp_path / "readings-quick" / "fill_20-slow-sweep.h5").exists()


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_no_run_draws_fig3_under_each_relabelling_as_a_png(tmp_path):
    from PIL import Image

    proc = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "readings.py"), "--no-run", "--n-boot", "3",
                           "--out-dir", str(tmp_path), "--data-dir", os.path.join(ROOT, "experiments", "results")],
                          cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT,
                          env={**os.environ, "PYTHONPATH": ROOT})
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    path = tmp_path / "readings_fig3.png"
    with Image.open(path) as im:
        im.load()
        assert im.width > 0 and im.height > 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".partial")]  # written whole, renamed
