"""The experiment scripts, the notebook, the fits of the paper's laws and the figures.

The scripts' --quick runs (and one run at a point that is known to fail) are started
together, as subprocesses, by the first test that asks for them (the notebook test, so that
they run while the notebook executes); the script tests then wait for their own. Every test
that runs a script or the notebook is marked slow; the fits and the plots are the fast lane.
"""
import base64
import csv
import json
import math
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from granjax import fit
from granjax.constants import GRAVITY, PAPER_BOX

from conftest import HANG_TIMEOUT, TOL

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")
from experiments import common  # noqa: E402

L, G = PAPER_BOX, GRAVITY
SQRT_LG = math.sqrt(L * G)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
slow = pytest.mark.slow


# --- the scripts, run as a user runs them -----------------------------------------------------

RUNS = {
    "fig1": ["experiments/fig1.py", "--quick"],
    "fig2": ["experiments/fig2.py", "--quick"],
    # 1 + 1 cycles are far from steady (mismatch up to 150 %): fit every point here
    "fig3": ["experiments/fig3.py", "--quick", "--max-mismatch", "inf"],
    "fig4": ["experiments/fig4.py", "--quick"],
    # A omega = 2000 cm/s at 10 Hz: grains are crushed through each other in the first cycle
    # (README, "This material is soft") -> SimulationError; both protocols must record it.
    "failing": ["experiments/fig3.py", "--frequencies", "10", "--velocities", "2000", "--grains", "60",
                "--discard", "1", "--average", "1", "--n-boot", "10"],
}


class _Run:
    def __init__(self, name, args, out_dir):
        self.out_dir = out_dir
        self.log = open(out_dir / "log.txt", "w+")
        self.proc = subprocess.Popen([sys.executable, *args, "--out-dir", str(out_dir)], cwd=ROOT,
                                     stdout=self.log, stderr=subprocess.STDOUT, text=True)

    def wait(self):
        """Wait for the script; its output (stdout and stderr), asserting it exited 0."""
        rc = self.proc.wait(timeout=HANG_TIMEOUT)
        self.log.seek(0)
        output = self.log.read()
        assert rc == 0, f"exit {rc}:\n{output}"
        return output


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    started = {name: _Run(name, args, tmp_path_factory.mktemp(name)) for name, args in RUNS.items()}
    yield started
    for r in started.values():
        if r.proc.poll() is None:
            r.proc.kill()
            r.proc.wait()
        r.log.close()


def read_csv(path):
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


def check_table(out_dir, name, n_points):
    """The CSV and the HDF5 points table hold the same n_points rows with every column."""
    header, rows = read_csv(out_dir / f"{name}.csv")
    assert tuple(header) == common.COLUMNS
    assert len(rows) == n_points
    with h5py.File(out_dir / f"{name}.h5", "r") as f:
        assert f.attrs["schema"] == common.SCHEMA and f.attrs["script"] == name
        assert json.loads(f.attrs["parameters"])["quick"] in (True, False)
        points = f["points"]
        assert set(points) == set(common.COLUMNS)
        assert all(points[k].shape == (n_points,) for k in common.COLUMNS)
        np.testing.assert_allclose(points["damping"][()], [float(r["damping"]) for r in rows])
        status = [s.decode() if isinstance(s, bytes) else s for s in points["status"][()]]
    assert status == [r["status"] for r in rows]
    assert not [p for p in os.listdir(out_dir) if p.endswith(".partial")]
    return rows


def check_png(path):
    with open(path, "rb") as fh:
        assert fh.read(8) == PNG_SIGNATURE, path


def assert_ok(rows):
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert float(r["damping"]) > 0 and float(r["damping_lab_frame"]) > 0
        assert float(r["max_collective_velocity"]) > 0
        assert float(r["balance_error"]) < TOL["float64"]["balance_quick"]  # the ledger closes even in 2 cycles
        assert int(float(r["steps"])) > 0


@slow
def test_notebook_runs_on_a_small_scene(runs, tmp_path):
    """explore.ipynb executes top to bottom with 60 grains and 1 + 1 cycles, prints b, draws
    the velocity field and shows a GIF of the bed inline; the committed file carries no outputs."""
    import nbclient
    import nbformat

    nb = nbformat.read(os.path.join(ROOT, "notebooks", "explore.ipynb"), as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "commit the notebook without outputs"
    params = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1 and "N_GRAINS = 500" in params[0].source
    params[0].source = "N_GRAINS = 60\nFREQUENCY = 40.0\nVELOCITY = 300.0\nDISCARD = 1\nAVERAGE = 1\nSEED = 0\n"
    nbclient.NotebookClient(nb, timeout=HANG_TIMEOUT, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in code for o in c.outputs if o.output_type == "stream")
    assert "60 grains" in text and "b = " in text and "V = " in text
    b = float(text.split("b = ")[1].split()[0])
    assert b > 0
    images = [o for c in code for o in c.outputs if o.output_type == "display_data" and "image/png" in o.data]
    assert len(images) == 1
    gifs = [o for c in code for o in c.outputs if o.output_type == "display_data" and "image/gif" in o.data]
    assert len(gifs) == 1 and "21 frames" in text
    assert base64.b64decode(gifs[0].data["image/gif"])[:6] == b"GIF89a"


@slow
def test_fig1_quick(runs):
    run = runs["fig1"]
    output = run.wait()
    assert "fig1 [2/2]" in output
    rows = check_table(run.out_dir, "fig1", 2)
    assert_ok(rows)
    assert [float(r["velocity"]) for r in rows] == [1250.0, 100.0]
    assert {r["protocol"] for r in rows} == {"fast"} and {r["n_grains"] for r in rows} == {"60"}
    with h5py.File(run.out_dir / "fig1.h5", "r") as f:
        assert sorted(f["fields"]) == ["point_0", "point_1"]
        field = f["fields/point_0"]
        assert field["vx"].shape == field["vy"].shape == (20, 20)
        speed = np.hypot(field["vx"][()], field["vy"][()])
        assert np.nanmax(speed) == pytest.approx(field.attrs["max_collective_velocity"])
        assert np.nanmax(speed) == pytest.approx(float(rows[0]["max_collective_velocity"]))
    check_png(run.out_dir / "fig1.png")


@slow
def test_fig2_quick(runs):
    run = runs["fig2"]
    output = run.wait()
    assert "onset of convection" in output
    rows = check_table(run.out_dir, "fig2", 2)
    assert_ok(rows)
    assert {float(r["frequency"]) for r in rows} == {40.0}
    check_png(run.out_dir / "fig2.png")


@slow
def test_a_seed_ensemble_keeps_every_seed_and_writes_the_mean(tmp_path):
    """fig3 --seeds 2: the store keeps both seeds' records, the CSV one row per point with the
    mean b over the seeds, its standard error and n_seeds."""
    from granjax import sweep as sw

    out = subprocess.run([sys.executable, "experiments/fig3.py", "--quick", "--velocities", "400", "--protocols", "fast",
                          "--fit-protocols", "fast", "--max-mismatch", "inf", "--n-boot", "10", "--seeds", "2",
                          "--workers", "1", "--out-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 0, out.stdout + out.stderr
    rows = check_table(tmp_path, "fig3", 1)
    store = sw.read_store(str(tmp_path / "fig3-fast-sweep.h5"))
    b = [float(r["damping"]) for r in store.records]
    assert sorted(int(r["seed"]) for r in store.records) == [0, 1] and b[0] != b[1]
    assert float(rows[0]["n_seeds"]) == 2
    assert float(rows[0]["damping"]) == pytest.approx(np.mean(b), rel=1e-12)
    assert float(rows[0]["damping_stderr"]) == pytest.approx(np.std(b, ddof=1) / np.sqrt(2), rel=1e-9)


@slow
def test_fig3_quick(runs):
    run = runs["fig3"]
    run.wait()
    rows = check_table(run.out_dir, "fig3", 6)
    assert_ok(rows)
    fast = [r for r in rows if r["protocol"] == "fast"]
    slow = [r for r in rows if r["protocol"] == "slow"]
    assert len(fast) == len(slow) == 3
    # velocities divided by 1.2 per point, largest first
    v = np.array([float(r["velocity"]) for r in slow])
    np.testing.assert_allclose(v[:-1] / v[1:], 1.2)
    # the first slow-cooling point starts from the same fluidized state as fast cooling
    assert float(slow[0]["damping"]) == pytest.approx(float(fast[0]["damping"]), rel=TOL["float64"]["same_route"])
    assert [r["chain_start"] for r in slow] == ["True", "False", "False"]
    assert float(slow[1]["damping"]) != pytest.approx(float(fast[1]["damping"]), rel=1e-6)

    with open(run.out_dir / "fig3_fit.json") as fh:
        result = json.load(fh)
    assert {"C_g", "C_l", "minimum_velocity", "critical_velocity", "power_mismatch_max", "variants"} <= set(result)
    assert result["variants"] == {}
    assert result["critical_velocity"] is None  # no fig2.csv in this folder
    assert result["n_gas"] == 4 and result["n_liquid"] == 2  # 400, 333 cm/s twice; 278 cm/s twice
    assert result["C_g"] > 0 and result["C_l"] > 0
    assert result["minimum_velocity"] == pytest.approx(math.sqrt(result["C_l"] * G * L / result["C_g"]))
    mismatch = [float(r["power_mismatch"]) for r in rows if float(r["gamma"]) > 1]
    assert result["power_mismatch_max"] == pytest.approx(max(mismatch))
    check_png(run.out_dir / "fig3a.png")
    check_png(run.out_dir / "fig3b.png")


@slow
def test_fig4_quick(runs):
    """The phase diagram's quick run: a 2 x 2 scaled grid through the sweep engine."""
    from granjax import sweep as sw

    run = runs["fig4"]
    output = run.wait()
    assert "4 points ok, 0 failed" in output
    store = sw.read_store(run.out_dir / "fig4-sweep.h5")
    cols = sw.columns(store)
    # the points are the grid asked for, in scaled units
    np.testing.assert_allclose(sorted(set(np.round(cols["scaled_amplitude"], 12))), [0.01, 0.05], rtol=1e-9)
    np.testing.assert_allclose(sorted(set(np.round(cols["scaled_frequency"], 9))), [40.0, 80.0], rtol=1e-9)
    assert np.all(cols["damping"] > 0) and np.all(cols["balance_error"] < TOL["float64"]["balance_quick"])
    _, rows = read_csv(run.out_dir / "fig4.csv")
    assert len(rows) == 4
    check_png(run.out_dir / "fig4.png")


@slow
def test_failed_points_are_recorded_and_the_script_goes_on(runs):
    run = runs["failing"]
    output = run.wait()
    assert output.count("FAILED") == 2
    rows = check_table(run.out_dir, "fig3", 2)
    assert [r["protocol"] for r in rows] == ["fast", "slow"]
    for r in rows:
        assert r["status"] == "failed"
        assert "nearly passed through each other" in r["error"]
        assert int(float(r["error_step"])) > 0 and float(r["error_time"]) > 0
        assert math.isnan(float(r["damping"]))
        assert float(r["gamma"]) == pytest.approx(2000.0 * 2 * math.pi * 10.0 / G)
    with open(run.out_dir / "fig3_fit.json") as fh:
        result = json.load(fh)
    assert result["C_g"] is None and result["fit_error"] and result["n_failed"] == 2


def test_critical_velocity_is_read_from_fig2(tmp_path):
    """fig3 reads (A omega)_cr from fig2.csv: per frequency the first A omega with
    V >= threshold A omega above one below it, steady points only; the median over frequencies."""
    from experiments import fig3

    rows = []
    for f, onset in ((20.0, 60.0), (40.0, 80.0), (80.0, 100.0)):
        for v in (30.0, 50.0, 60.0, 80.0, 100.0, 200.0):
            rows.append({"frequency": f, "velocity": v, "max_collective_velocity": (0.3 if v >= onset else 0.01) * v,
                         "status": "ok", "power_mismatch": 0.02})
    # a bed still relaxing from its start (mismatch 50 %) moves fast: not taken for the onset
    rows.append({"frequency": 20.0, "velocity": 40.0, "max_collective_velocity": 100.0, "status": "ok",
                 "power_mismatch": 0.5})
    with open(tmp_path / "fig2.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    median, per_f, source = fig3.critical_from_fig2(str(tmp_path), 0.1)
    assert per_f == {"20": 60.0, "40": 80.0, "80": 100.0} and median == 80.0
    assert source.endswith("fig2.csv")
    assert fig3.critical_from_fig2(str(tmp_path / "nowhere"), 0.1) == (None, {}, None)


# --- the fits -----------------------------------------------------------------------------------


def synthetic_points(C_g, C_l, sigma, seed, frequency=20.0):
    """A omega on a 1.2-ratio grid from 2000 down to 5 cm/s at one frequency; b from eq. (6)
    above sqrt(L g), from eq. (7) between sqrt(R g) and sqrt(L g) (R = 1 cm), and a
    constant (a stand-in for the solid regime, which the fit must leave out) below; each
    times log-normal noise of width sigma."""
    rng = np.random.default_rng(seed)
    v = 2000.0 / 1.2 ** np.arange(40)
    v = v[v >= 5.0]
    gamma = v * 2 * np.pi * frequency / G
    gas = v > SQRT_LG
    liquid = (v > math.sqrt(G)) & (v <= SQRT_LG) & (gamma > 1)
    b = np.where(gas, C_g * v / L, np.where(liquid, C_l * G / v, 50.0))
    return v, gamma, b * np.exp(sigma * rng.standard_normal(v.size)), gas, liquid


def test_fit_recovers_the_prefactors_and_matches_least_squares():
    C_g, C_l, sigma = 0.1, 0.45, 0.15
    v, gamma, b, gas, liquid = synthetic_points(C_g, C_l, sigma, seed=3)
    r = fit.fit_laws(v, b, gamma=gamma, L=L, g=G, n_boot=200, seed=0)
    assert r["n_gas"] == gas.sum() >= 8 and r["n_liquid"] == liquid.sum() >= 8
    np.testing.assert_array_equal(r["gas"], gas)
    np.testing.assert_array_equal(r["liquid"], liquid)
    # Adam's optimum is the least-squares solution in log space: log C = mean(log b - log f(v))
    lsq_g = math.exp(np.mean(np.log(b[gas]) - np.log(v[gas] / L)))
    lsq_l = math.exp(np.mean(np.log(b[liquid]) - np.log(G / v[liquid])))
    assert r["C_g"] == pytest.approx(lsq_g, rel=1e-6)
    assert r["C_l"] == pytest.approx(lsq_l, rel=1e-6)
    # and the truth lies within 4 standard errors (sigma / sqrt(n) in log C)
    assert abs(math.log(r["C_g"] / C_g)) < 4 * sigma / math.sqrt(gas.sum())
    assert abs(math.log(r["C_l"] / C_l)) < 4 * sigma / math.sqrt(liquid.sum())
    assert r["minimum_velocity"] == pytest.approx(math.sqrt(r["C_l"] * G * L / r["C_g"]))


def test_bootstrap_uncertainties_are_finite_positive_and_the_right_size():
    sigma = 0.2
    v, gamma, b, gas, liquid = synthetic_points(0.1, 0.45, sigma, seed=5)
    r = fit.fit_laws(v, b, gamma=gamma, L=L, g=G, n_boot=200, seed=1)
    for key in ("C_g_err", "C_l_err", "minimum_velocity_err"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    # relative error of C from the bootstrap against the standard error of a mean of logs
    for name, mask in (("C_g", gas), ("C_l", liquid)):
        resid = np.log(b[mask]) - np.log(fit.gas_law(v[mask], 1.0, L) if name == "C_g" else fit.liquid_law(v[mask], 1.0, G))
        standard_error = resid.std(ddof=0) / math.sqrt(mask.sum())
        assert 0.6 < (r[name + "_err"] / r[name]) / standard_error < 1.5, name
    again = fit.fit_laws(v, b, gamma=gamma, L=L, g=G, n_boot=200, seed=1)
    other = fit.fit_laws(v, b, gamma=gamma, L=L, g=G, n_boot=200, seed=2)
    assert again["C_g_err"] == r["C_g_err"] and other["C_g_err"] != r["C_g_err"]


def test_minimum_of_the_combined_law_closed_form():
    from scipy.optimize import minimize_scalar

    for C_g, C_l in ((0.1, 0.45), (0.03, 2.0), (1.0, 0.01)):
        numeric = minimize_scalar(lambda lv: fit.combined_law(math.exp(lv), C_g, C_l, L, G),
                                  bounds=(0.0, 12.0), method="bounded", options={"xatol": 1e-10})
        assert math.exp(numeric.x) == pytest.approx(fit.minimum_velocity(C_g, C_l, L, G), rel=1e-5)
        assert numeric.fun == pytest.approx(fit.minimum_damping(C_g, C_l, L, G), rel=1e-9)
    # the paper: C_g = 0.1, C_l = 0.45 put the minimum at 2.1 sqrt(L g), about 660 cm/s
    assert fit.minimum_velocity(0.1, 0.45, L, G) / SQRT_LG == pytest.approx(2.1, abs=0.03)
    assert fit.minimum_velocity(0.1, 0.45, L, G) == pytest.approx(664.4, abs=0.1)


def test_joint_fit_of_the_sum_against_scipy():
    """Data that follow the sum of both laws: the joint fit matches scipy's least squares in
    log space; the branch-by-branch fits are biased high by the crossover."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(7)
    v = np.geomspace(40.0, 2000.0, 30)
    b = fit.combined_law(v, 0.1, 0.45, L, G) * np.exp(0.1 * rng.standard_normal(v.size))
    r = fit.fit_laws(v, b, L=L, g=G, n_boot=10)
    ref = least_squares(lambda t: np.log(b) - np.log(np.exp(t[0]) * v / L + np.exp(t[1]) * G / v), [0.0, 0.0],
                        xtol=1e-14, ftol=1e-14)
    assert r["joint"]["C_g"] == pytest.approx(math.exp(ref.x[0]), rel=1e-4)
    assert r["joint"]["C_l"] == pytest.approx(math.exp(ref.x[1]), rel=1e-4)
    assert r["C_g"] > r["joint"]["C_g"] and r["C_l"] > r["joint"]["C_l"]


def test_fit_edge_cases():
    v = np.array([400.0, 500.0, 800.0])
    r = fit.fit_laws(v, fit.gas_law(v, 0.2, L), L=L, g=G, n_boot=20)
    assert r["C_g"] == pytest.approx(0.2, rel=1e-6) and r["n_liquid"] == 0
    assert math.isnan(r["C_l"]) and math.isnan(r["minimum_velocity"])
    with pytest.raises(fit.FitError, match="point 1"):
        fit.fit_laws([400.0, 500.0], [1.0, -1.0])
    with pytest.raises(fit.FitError, match="same length"):
        fit.fit_laws([400.0, 500.0], [1.0])
    # overriding the split: everything above 450 cm/s is gas
    r = fit.fit_laws(v, [1.0, 1.0, 1.0], gas_min=450.0, liquid_max=450.0, n_boot=0)
    assert r["n_gas"] == 2 and r["n_liquid"] == 1


def test_critical_velocity_rule():
    v = np.array([10.0, 20.0, 40.0, 60.0, 100.0, 600.0])
    jump = np.where(v >= 60.0, 0.4 * v, 0.02 * v)
    assert fit.critical_velocity(v[::-1], jump[::-1], threshold=0.1) == 60.0  # order does not matter
    assert fit.critical_velocity(v, 0.4 * v, threshold=0.1) is None  # jump below the grid
    assert fit.critical_velocity(v, 0.02 * v, threshold=0.1) is None  # no convection
    assert fit.critical_velocity(v, jump, threshold=0.5) is None
    # the default (0.5): slow collective motion (V ~ 0.3 A omega, as measured at 20 Hz) is not the onset
    measured = np.where(v >= 40.0, 0.8 * v, 0.3 * v)
    assert fit.critical_velocity(v, measured) == 40.0
    # a noisy point on the slow side (10 cm/s) is not the onset; the gas end (600 cm/s, V small
    # against A omega: no organised flow) does not stop the walk down from the rolls
    noisy = np.where(v >= 40.0, 0.8 * v, 0.3 * v)
    noisy[v == 10.0] = 0.6 * 10.0
    noisy[v == 600.0] = 0.2 * 600.0
    assert fit.critical_velocity(v, noisy) == 40.0
    assert fit.critical_velocity([], []) is None
    from experiments import fig2

    assert fig2.THRESHOLD == fit.ONSET_THRESHOLD  # the script's default is the library's


# --- the figures ----------------------------------------------------------------------------------


def test_plots_draw_what_they_are_given(tmp_path):
    from granjax import plot

    x = (np.arange(4) + 0.5) * 25.0
    vx = np.array([[1.0, 2.0, np.nan, 0.0]] * 4)
    field = {"vx": vx, "vy": np.zeros((4, 4)), "x": x, "y": x, "max_collective_velocity": 2.0}
    fig = plot.velocity_field(field, tmp_path / "field.png")
    quiver = fig.axes[0].collections[0]
    assert len(quiver.U) == 12  # the NaN cells are left out
    check_png(tmp_path / "field.png")

    points = [{"frequency": f, "velocity": v, "gamma": v * 2 * math.pi * f / G, "damping": 0.45 * G / v,
               "max_collective_velocity": 0.3 * v, "protocol": p, "status": "ok"}
              for f in (20.0, 40.0) for v in (100.0, 200.0) for p in ("fast", "slow")]
    points.append(dict(points[0], status="failed", damping=float("nan")))
    fitted = {"C_g": 0.1, "C_l": 0.45, "minimum_velocity": 664.4}
    fig = plot.damping(points, tmp_path / "b.png", x="velocity", fit=fitted)
    ax = fig.axes[0]
    markers = [ln for ln in ax.lines if ln.get_linestyle() == "None"]
    assert len(markers) == 4  # 2 frequencies x 2 protocols; the failed point is not drawn
    assert {ln.get_markerfacecolor() == "none" for ln in markers} == {True, False}  # open and filled
    assert len(ax.lines) - len(markers) == 3  # gas, liquid and their sum
    fig = plot.damping(points, tmp_path / "g.png", x="gamma", fit=fitted)
    assert len([ln for ln in fig.axes[0].lines if ln.get_linestyle() != "None"]) >= 2
    plot.collective_velocity(points, tmp_path / "V.png", critical=60.0)
    for name in ("b.png", "g.png", "V.png"):
        check_png(tmp_path / name)


@slow
@pytest.mark.parametrize("script, args", [
    ("fig3.py", ["--batch-size", "0"]), ("fig3.py", ["--devices", "0"]),
    ("fig4.py", ["--batch-size", "0"]), ("fig4.py", ["--devices", "0"]),
])
def test_a_zero_batch_size_or_device_count_is_refused_before_compute(script, args, tmp_path):
    out = subprocess.run([sys.executable, f"experiments/{script}", "--quick", *args, "--out-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert (">= 1" in out.stderr or "at least 1" in out.stderr) and len(out.stderr.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == []


@slow
@pytest.mark.parametrize("args, needle", [
    (["--steps-per-contact", "0"], "positive"),
    (["--steps-per-contact", "1"], "stability bound"),  # dt = t_c: beyond what Verlet holds
    (["--integrator", "gear", "--steps-per-contact", "4"], "stability bound"),
])
def test_a_time_step_the_scene_rules_refuse_stops_fig3_before_compute(args, needle, tmp_path):
    out = subprocess.run([sys.executable, "experiments/fig3.py", "--quick", *args, "--out-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert needle in out.stderr and not [p for p in os.listdir(tmp_path) if not p.startswith(".")]


def _row(protocol, frequency, velocity, damping, *, mismatch=0.01, status="ok"):
    return dict(protocol=protocol, frequency=frequency, velocity=velocity, damping=damping,
                gamma=velocity * 2 * math.pi * frequency / G, power_mismatch=mismatch, status=status,
                max_overlap=0.1, steps=1000.0)


@slow
def test_fig3_table_reads_slopes_and_counts_from_points_with_known_laws(tmp_path):
    """Points on b = 0.3 A omega / L above sqrt(L g) and b = 0.2 g / A omega below: the table's
    least-squares slopes are +1 and -1; unsteady points are left out of both, and counted."""
    from experiments import fig3_table

    grid = common.velocity_grid(2000.0, 1.0)
    rows = []
    for v in grid:
        if v > 900:
            rows.append(_row("slow", 20.0, v, math.nan, mismatch=math.nan, status="failed"))
        elif v > SQRT_LG:
            rows.append(_row("slow", 20.0, v, 0.3 * v / L))
        else:
            rows.append(_row("slow", 20.0, v, 0.2 * G / v))
    rows.append(_row("slow", 20.0, 100.0, 50.0, mismatch=0.5))  # unsteady: off both lines
    (s,) = fig3_table.summarize(rows)
    assert s["gas_slope"] == pytest.approx(1.0, abs=1e-9)
    assert s["liquid_slope"] == pytest.approx(-1.0, abs=1e-9)
    assert s["gas_points"] == sum(SQRT_LG < v <= 900 for v in grid)
    assert s["liquid_points"] == sum(30 < v <= 150 for v in grid)
    assert s["stopped"] == sum(v > 900 for v in grid)
    assert s["stopped_from"] == min(v for v in grid if v > 900)
    assert s["ok"] == len(rows) - s["stopped"]
    assert s["mismatch_max"] == 0.5
    top_of_liquid = max(v for v in grid if v <= SQRT_LG)  # b = 0.73 there, 0.97 just above
    assert (s["lowest_damping"], s["lowest_at"]) == pytest.approx((0.2 * G / top_of_liquid, top_of_liquid))
    glass = [r for r in rows if r["status"] == "ok" and r["gamma"] < 1]
    assert s["glass_points"] == len(glass) and s["glass_steady"] == len(glass)
    # from the command line, and a file that is no fig3 CSV: one line, exit 2, no traceback
    path = tmp_path / "fig3.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    out = subprocess.run([sys.executable, os.path.join(EXPERIMENTS, "fig3_table.py"), str(path), "--json"],
                         capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)[0]["gas_slope"] == pytest.approx(1.0, abs=1e-9)
    bad = subprocess.run([sys.executable, os.path.join(EXPERIMENTS, "fig3_table.py"), os.path.join(ROOT, "README.md")],
                         capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "not a fig3 CSV" in bad.stderr


def test_fig3_table_compares_two_runs_point_by_point(tmp_path):
    """--against: b / b_ref over the points steady in both, fluid and glass apart; the points
    that stopped in one run only; each run's steps and wall time (a batch counted once)."""
    from experiments import fig3_table

    grid = common.velocity_grid(2000.0, 1.0)
    ref = [dict(_row("fast", 20.0, v, 0.2 * G / v), wall_seconds=10.0 + k) for k, v in enumerate(grid)]
    mine = []
    for k, r in enumerate(ref):
        scale = 1.1 if r["gamma"] >= 1 else 0.5
        mine.append(dict(r, damping=r["damping"] * scale, wall_seconds=float(k // 2), steps=400.0))
    mine[0] = dict(mine[0], status="failed", damping=math.nan, power_mismatch=math.nan)  # stopped here only
    mine[1] = dict(mine[1], power_mismatch=0.5)  # unsteady here: left out of the ratios
    (c,) = fig3_table.compare(mine, ref)
    n_fluid = sum(r["gamma"] >= 1 for r in ref)
    assert c["matched"] == len(grid) and c["stopped_here_only"] == [grid[0]] and c["stopped_there_only"] == []
    assert c["fluid"]["points"] == n_fluid - 2 and c["fluid"]["median"] == pytest.approx(1.1)
    assert c["glass"]["points"] == len(grid) - n_fluid and c["glass"]["high"] == pytest.approx(0.5)
    assert c["steps"] == 400.0 * len(grid) and c["steps_reference"] == 1000.0 * len(grid)
    assert c["wall_seconds"] == sum(range((len(grid) + 1) // 2))  # two points a batch, each batch once
    assert c["wall_seconds_reference"] == sum(10.0 + k for k in range(len(grid)))
    assert fig3_table.compare(mine, [dict(r, frequency=40.0) for r in ref]) == []


def test_the_reference_regression_recovers_a_known_slope():
    """sensitivity_check.slopes on synthetic runs: b = b0 (1 + e (theta / theta0 - 1)) plus
    seed noise; the mean per-seed slope and the quadratic fit recover d b / d theta = b0 e /
    theta0, with a standard error that covers the truth."""
    from experiments import sensitivity_check as sc

    rng = np.random.default_rng(3)
    theta = {"gamma_n": 700.0, "amplitude": 4.77, "box_side": 100.0}
    elasticity = {"gamma_n": 0.18, "amplitude": 0.56, "box_side": -1.6}
    b0, noise = 1.9, 0.02
    runs = []
    for seed in range(8):
        runs.append({"seed": seed, "param": None, "rel": 0.0, "damping": b0 + noise * rng.normal()})
        for name in sc.PARAMS:
            for d in sc.OFFSETS:
                if d:
                    rel = d * sc.WIDTH[name]
                    runs.append({"seed": seed, "param": name, "rel": rel,
                                 "damping": b0 * (1 + elasticity[name] * rel) + noise * rng.normal()})
    out = sc.slopes({"seeds": list(range(8)), "theta": theta, "runs": runs})
    for name in sc.PARAMS:
        truth = b0 * elasticity[name] / theta[name]
        assert abs(out[name]["value"] - truth) < 3 * out[name]["stderr"]
        assert out[name]["stderr"] < 0.2 * abs(truth)
        assert out[name]["quadratic_slope_at_theta"] == pytest.approx(truth, rel=0.2)


@slow
def test_box_side_quick(tmp_path):
    out = subprocess.run([sys.executable, "experiments/box_side.py", "--quick", "--workers", "1", "--no-progress",
                          "--out-dir", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 0, out.stdout + out.stderr
    r = json.loads((tmp_path / "box_side-quick.json").read_text())
    assert [b["box_side"] for b in r["boxes"]] == [25.0, 35.0]
    for b in r["boxes"]:
        u = sorted(p["u"] for p in b["points"])
        assert u and all(0.4 < x < 2.3 for x in u)  # the quick plan's u = 0.45 and 2.2
    assert (tmp_path / "box_side-quick.png").exists()
