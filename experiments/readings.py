"""Which reading of the paper reproduces its magnitudes? A verdict, feature by feature.

A reading is a way the paper's labels could stand for the drive it simulated. Three of them
are re-labellings of the literal model's committed runs (no new run): a drive written
x = A sin(2 f t) while labelled omega = 2 pi f (the time base: f_true = f_label / pi,
A omega_true = A omega_label / pi, Gamma_true = Gamma_label / pi^2, A kept), the velocity
axis of Figs. 2 and 3(a) alone pi times the drive's (the drive as stated), and an amplitude
given peak to peak (A_true = A_label / 2). Two are other scenes, run here on a reduced set:
the 20 % filling (``fill_20``, 606 grains) and a stiffer material (``stiff_10``: Y* and
gamma_n times 10, the paper's a = gamma_n / Y* kept; ``stiff_10_gamma_kept``; ``stiff_100``),
each beside the literal scene run on the same set (same cycles, seed, velocities).

Every reading maps the measured points into the paper's coordinates (:class:`Reading`) and the
same feature functions then measure C_g, C_l, the minimum of b and b there (granjax.fit.fit_laws,
its bootstrap), the slopes of the gas and liquid branches, the onset of convection, the
Gamma ~ 1 change of Fig. 3(b), the regime lines and the triple point of Fig. 4 and whether the
strong drives run; each is set against the paper's value.

Data: <data-dir>/fig3.csv (the literal model, 2.5-80 Hz, both protocols, 30 + 30 cycles),
fig2.csv (slow cooling, the onset); the new runs' sweep stores <out-dir>/readings/*.h5
(resumable; --quick's under <out-dir>/readings-quick/). Writes <out-dir>/readings.json and
readings.md and readings_fig3.png (Fig. 3(a) in each re-labelling, the paper's law over the
points).

    python experiments/readings.py --quick            # a minute: tiny runs, few resamples
    python experiments/readings.py                    # the reduced runs (resumed), the verdict
    python experiments/readings.py --no-run           # the verdict from the stores as they are
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402  (switches on float64)

import numpy as np  # noqa: E402

from granjax.constants import GRAVITY as G  # noqa: E402  (cm/s^2)
from granjax.constants import PAPER_BOX as L_BOX  # noqa: E402  (cm)
from granjax.constants import gamma as drive_gamma  # noqa: E402  (Gamma = A omega^2 / g)
SQRT_LG = math.sqrt(L_BOX * G)  # 313 cm/s
PAPER_FREQUENCIES = (2.5, 80.0)  # Hz, the range of the paper's Fig. 3 labels
PAPER_TOP = 2000.0  # cm/s, the paper's strongest drive (Fig. 1(a): 1900 cm/s at 20 Hz)
GRID_FACTOR = 1.2  # the committed grid's step in A omega
N_BOOT = 200


# --- the new runs: a reduced set per scene --------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunSet:
    """One sweep store: a scene variant, a protocol, its frequencies and velocities."""

    variant: str
    protocol: str
    frequencies: tuple
    velocities: tuple
    discard: int = 10
    average: int = 10
    grains: int = 500
    tag: str = ""  # tells apart two sets of one variant and protocol (their stores)

    @property
    def name(self):
        return f"{self.variant}-{self.protocol}" + (f"-{self.tag}" if self.tag else "")

    @property
    def folder(self):
        """The stores' folder under the output folder (the quick runs' apart from the full)."""
        return "readings" if self.grains in (500, 606) else "readings-quick"


LADDER = tuple(2000.0 / 1.44**k for k in range(15))  # 2000 .. 12.1 cm/s: every second point of fig3's grid
STRONGEST = LADDER[:3]  # 2000, 1389, 964 cm/s


def run_sets(quick=False):
    """The reduced set (10 + 10 cycles, float64, seed 0): slow cooling at 40 Hz for each scene
    (both branches, the onset, the Gamma change; 40 Hz costs half of 20 Hz a cycle); for the
    stiffer materials 20 Hz over the whole ladder, fast cooling (the three strongest drives, then
    the rest), and slow cooling for stiff_10 beside the literal scene's on the same ladder (the
    liquid branch). The literal and 20 % scenes at 20 Hz, fast cooling, with the same velocities
    and cycles are committed already (results/variants.csv)."""
    if quick:
        v = (400.0, 278.0)
        return [RunSet("literal", "slow", (40.0,), v, 1, 1, 40), RunSet("fill_20", "slow", (40.0,), v, 1, 1, 40),
                RunSet("stiff_10", "fast", (40.0,), v, 1, 1, 40)]
    rest = LADDER[len(STRONGEST):]
    return [RunSet("literal", "slow", (40.0,), LADDER), RunSet("fill_20", "slow", (40.0,), LADDER, grains=606),
            RunSet("stiff_10", "slow", (40.0,), LADDER), RunSet("stiff_10", "fast", (20.0,), STRONGEST),
            RunSet("stiff_100", "fast", (20.0,), STRONGEST), RunSet("stiff_10_gamma_kept", "fast", (20.0,), STRONGEST),
            RunSet("stiff_10", "fast", (20.0,), rest, tag="20hz"),
            RunSet("stiff_10_gamma_kept", "fast", (20.0,), rest, tag="20hz"),
            RunSet("stiff_100", "fast", (20.0,), rest, tag="20hz"),
            RunSet("literal", "slow", (20.0,), LADDER, tag="20hz"),
            RunSet("stiff_10", "slow", (20.0,), LADDER, tag="20hz")]


def store_path(rs: RunSet, out_dir):
    return os.path.join(out_dir, rs.folder, f"{rs.name}-sweep.h5")


def spec_of(rs: RunSet):
    from granjax import sweep as sw

    return sw.grid_spec(rs.frequencies, rs.velocities, protocol=rs.protocol, discard=rs.discard,
                        average=rs.average, seed=0, n_grains=rs.grains, dtype="float64", field_cells=20,
                        variant=rs.variant)


def rows_of_store(store, rs: RunSet):
    """The store's points as rows (frequency, velocity, gamma, damping, ...; status)."""
    keys = ("frequency", "velocity", "amplitude", "gamma", "damping", "damping_lab_frame", "power_mismatch",
            "max_collective_velocity", "max_overlap", "dt", "steps", "wall_seconds")
    rows = []
    for r in store.records:
        row = {k: float(r.get(k, math.nan)) if np.ndim(r.get(k, math.nan)) == 0 else math.nan for k in keys}
        row["gamma"] = drive_gamma(row["amplitude"], 2 * math.pi * row["frequency"], G)
        row.update(protocol=rs.protocol, variant=rs.variant, status=r["status"], message=r.get("message", ""),
                   n_grains=rs.grains, cycles=f"{rs.discard} + {rs.average}")
        rows.append(row)
    return rows


def run_set(rs: RunSet, out_dir, *, run=True, batch_size=1, progress=False):
    """The rows of one run set from its store, running its pending points first when ``run``."""
    from granjax import sweep as sw

    path = store_path(rs, out_dir)
    if not run:
        return rows_of_store(sw.read_store(path), rs) if os.path.exists(path) else []
    os.makedirs(os.path.dirname(path), exist_ok=True)
    spec = spec_of(rs)
    sw.check_spec(spec)
    t0 = time.perf_counter()
    with sw.SweepStore.open(path, spec, resume=True) as store:
        n = len(store.pending())
        sw.run_sweep(store, batch_size=batch_size, progress=progress)
        rows = rows_of_store(store, rs)
    print(f"readings: {rs.name} at {', '.join(f'{f:g}' for f in rs.frequencies)} Hz: {n} points run, "
          f"{sum(r['status'] == 'ok' for r in rows)} of {len(rows)} ok ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    return rows


# --- the readings: how the paper's labels stand for the simulated drive ---------------------


@dataclasses.dataclass(frozen=True)
class Reading:
    """A reading of the paper: true / label factors of its drive, and the data it stands on.

    ``amplitude`` = A_true / A_label and ``omega`` = omega_true / omega_label (and so f); the
    velocity axis of Figs. 2 and 3(a) is A omega_label unless ``velocity_axis`` gives its own
    factor (a slip in the plotted axis alone); Gamma = A omega^2 / g and Fig. 4's axes follow
    A and omega. ``data``: "fig3" (the committed literal-model runs) or a variant of the new runs.
    """

    name: str
    amplitude: float = 1.0
    omega: float = 1.0
    velocity_axis: float = 0.0  # 0: amplitude * omega
    data: str = "fig3"
    note: str = ""

    @property
    def velocity(self):
        return self.velocity_axis or self.amplitude * self.omega

    @property
    def gamma(self):
        return 1.0 if self.velocity_axis else self.amplitude * self.omega**2

    def to_paper(self, cols: dict) -> dict:
        """The points in the paper's coordinates: velocity (Figs. 2, 3a), frequency, gamma
        (Fig. 3b), fig4_velocity (A omega on Fig. 4's axes); the rest as measured."""
        out = dict(cols)
        out["velocity"] = np.asarray(cols["velocity"], float) / self.velocity
        out["frequency"] = np.asarray(cols["frequency"], float) / self.omega
        out["gamma"] = np.asarray(cols["gamma"], float) / self.gamma
        out["fig4_velocity"] = np.asarray(cols["velocity"], float) / (self.amplitude * self.omega)
        return out


READINGS = (
    Reading("literal", note="eqs. (1)-(3) as printed, 500 grains (16.5 % filling), the labels as the drive"),
    Reading("velocity_axis", velocity_axis=1 / math.pi,
            note="the A omega axis of Figs. 2 and 3(a) pi times the drive's; A, f, Gamma and Fig. 4 as stated"),
    Reading("time_base", omega=1 / math.pi,
            note="x = A sin(2 f t) labelled omega = 2 pi f: f_true = f/pi, A omega_true = A omega/pi, "
                 "Gamma_true = Gamma/pi^2, A kept"),
    Reading("peak_to_peak", amplitude=0.5, note="A given peak to peak: A_true = A/2, A omega and Gamma halved"),
    Reading("literal_reduced", data="literal",
            note="the literal scene on the reduced set of the new runs (the reference for the rows below)"),
    Reading("fill_20", data="fill_20", note="606 grains: the 20 % filling of the paper's note [3]"),
    Reading("stiff_10", data="stiff_10", note="Y* and gamma_n times 10 (the paper's a = gamma_n / Y* kept)"),
    Reading("stiff_10_gamma_kept", data="stiff_10_gamma_kept", note="Y* times 10, gamma_n kept (a / 10)"),
    Reading("stiff_100", data="stiff_100", note="Y* and gamma_n times 100 (a kept); 20 Hz, fast cooling only"),
)


def columns_of(rows) -> dict:
    """Rows (dicts) as numpy columns: the numbers as float, ok (bool), protocol (str)."""
    keys = ("frequency", "velocity", "gamma", "damping", "power_mismatch", "max_collective_velocity")
    cols = {k: np.array([float(r[k]) for r in rows], float) for k in keys}
    cols["ok"] = np.array([r["status"] == "ok" for r in rows], bool)
    cols["protocol"] = np.array([r["protocol"] for r in rows])
    return cols


def steady(cols, max_mismatch=common.STEADY_MISMATCH):
    """Ok points whose two dissipation estimates agree within ``max_mismatch`` (eq. 4 is a
    steady-state rate)."""
    with np.errstate(invalid="ignore"):
        return cols["ok"] & (cols["power_mismatch"] <= max_mismatch) & (cols["damping"] > 0)


def in_paper_range(p):
    lo, hi = PAPER_FREQUENCIES
    return (p["frequency"] >= lo * (1 - 1e-9)) & (p["frequency"] <= hi * (1 + 1e-9))


# --- the features ---------------------------------------------------------------------------


def verdict(value, err, paper, rounding=0.0, note="", unit=""):
    """One row: the measured value and its uncertainty against the paper's value.

    ``agree``: |value - paper| <= 2 err (the measured uncertainty alone); ``agree_rounded``:
    within 2 sqrt(err^2 + rounding^2), ``rounding`` being the paper's stated precision (half
    its last digit: C_g = 0.1 is 0.05-0.15). None where there is no measured value."""
    row = {"value": value, "err": err, "paper": paper, "paper_rounding": rounding, "unit": unit, "note": note,
           "z": None, "agree": None, "agree_rounded": None}
    if value is None or paper is None or not np.isfinite(value):
        row["value"] = None
        return row
    e = float(err) if err is not None and np.isfinite(err) else 0.0
    diff = float(value) - float(paper)
    row["z"] = diff / e if e > 0 else (0.0 if diff == 0 else math.copysign(math.inf, diff))
    row["agree"] = bool(abs(diff) <= 2 * e)
    row["agree_rounded"] = bool(abs(diff) <= 2 * math.hypot(e, rounding))
    return row


def law_fit(p, n_boot, seed, reading=None):
    """fit_laws over the steady points inside the paper's frequency range, in the paper's
    coordinates. With ``reading``, the branches are those of the simulated drive (granjax.fit's
    default bounds, sqrt(L g), sqrt(R g), Gamma = 1, on the true A omega and Gamma, moved to the
    paper's axis), so a re-labelling fits the same points; without, the default bounds on the
    paper's axis."""
    from granjax.fit import GRAIN_RADIUS, FitError, fit_laws

    sel = steady(p) & in_paper_range(p)
    if not sel.any():
        return None, sel, "no steady points"
    k = {} if reading is None else dict(gas_min=SQRT_LG / reading.velocity, liquid_max=SQRT_LG / reading.velocity,
                                        liquid_min=math.sqrt(GRAIN_RADIUS * G) / reading.velocity,
                                        gamma_min=1.0 / reading.gamma)
    try:
        fit = fit_laws(p["velocity"][sel], p["damping"][sel], gamma=p["gamma"][sel], L=L_BOX, g=G,
                       n_boot=n_boot, seed=seed, **k)
    except FitError as e:
        return None, sel, str(e)
    return fit, sel, ""


def branch_slope(v, b, groups, n_boot, seed):
    """Log-log slope of b over A omega with one intercept per group (frequency, protocol),
    and its bootstrap standard deviation (points resampled). (nan, nan) with < 3 points."""
    v, b, groups = np.asarray(v, float), np.asarray(b, float), np.asarray(groups)
    if v.size < 3:
        return math.nan, math.nan
    names, gi = np.unique(groups, return_inverse=True)

    def slope(idx):
        x, y = np.log(v[idx]), np.log(b[idx])
        X = np.column_stack([x] + [(gi[idx] == k).astype(float) for k in range(len(names))])
        coef = np.linalg.lstsq(X, y, rcond=None)[0]
        return coef[0]

    rng = np.random.default_rng(seed)
    boots = [slope(rng.integers(0, v.size, v.size)) for _ in range(n_boot)]
    return float(slope(np.arange(v.size))), float(np.std(boots, ddof=1)) if n_boot > 1 else math.nan


def lowest_b(p, sel):
    """(frequency, lowest steady b) per frequency on the paper's axis."""
    return [(f, float(p["damping"][sel & (p["frequency"] == f)].min())) for f in np.unique(p["frequency"][sel])]


def law_features(p, reading, n_boot, seed):
    """C_g, C_l, the minimum and b there, the two slopes: rows, and the fit itself."""
    from granjax.fit import PAPER_C_G, PAPER_C_L, minimum_damping, minimum_velocity

    fit, sel, err = law_fit(p, n_boot, seed, reading)
    if fit is None:
        none = verdict(None, None, None, note=err)
        return {k: none for k in ("C_g", "C_l", "minimum_velocity", "minimum_damping", "gas_slope",
                                  "liquid_slope")}, None
    b_min, rel = fit["minimum_damping"], 0.5 * math.hypot(fit["C_g_err"] / fit["C_g"], fit["C_l_err"] / fit["C_l"])
    paper_min = minimum_velocity(PAPER_C_G, PAPER_C_L, L_BOX, G)
    paper_bmin = minimum_damping(PAPER_C_G, PAPER_C_L, L_BOX, G)
    n = f"{fit['n_gas']} gas, {fit['n_liquid']} liquid points"
    few = lambda k, e: e if fit[k] >= 3 else None  # noqa: E731  (a bootstrap of < 3 points says nothing)
    n += "" if min(fit["n_gas"], fit["n_liquid"]) >= 3 else "; fewer than 3 on a branch: no uncertainty"
    rows = {
        "C_g": verdict(fit["C_g"], few("n_gas", fit["C_g_err"]), PAPER_C_G, 0.05, n),
        "C_l": verdict(fit["C_l"], few("n_liquid", fit["C_l_err"]), PAPER_C_L, 0.005, n),
        "minimum_velocity": verdict(fit["minimum_velocity"], few("n_liquid", few("n_gas", fit["minimum_velocity_err"])),
                                    paper_min,
                                    0.05 * SQRT_LG, "sqrt(C_l g L / C_g); paper 2.1 sqrt(L g)", "cm/s"),
        "minimum_damping": verdict(b_min, few("n_liquid", few("n_gas", b_min * rel)), paper_bmin, paper_bmin * 0.5 * math.hypot(0.5, 0.005 / 0.45),
                                   "2 sqrt(C_l C_g g / L) on the fitted laws; the lowest measured b per frequency: "
                                   + ", ".join(f"{f:.3g} Hz {b:.3g}" for f, b in lowest_b(p, sel)), "1/s"),
    }
    groups = np.char.add(p["frequency"][sel].astype(str), p["protocol"][sel])
    for name, mask, paper in (("gas_slope", fit["gas"], 1.0), ("liquid_slope", fit["liquid"], -1.0)):
        s, e = branch_slope(p["velocity"][sel][mask], p["damping"][sel][mask], groups[mask], n_boot, seed)
        rows[name] = verdict(s if np.isfinite(s) else None, e, paper, 0.0,
                             f"{int(mask.sum())} points, one intercept per frequency and protocol")
    return rows, fit


def per_frequency(cols, protocol="slow"):
    """{true frequency: indices} of the steady points of ``protocol`` (all protocols if None)."""
    sel = steady(cols) & ((cols["protocol"] == protocol) if protocol else True)
    return {f: np.flatnonzero(sel & (cols["frequency"] == f)) for f in np.unique(cols["frequency"][sel])}


def log_bootstrap(values, n_boot, seed, extra_log_sd=0.0):
    """Median of positive ``values`` and a standard deviation: the values resampled (the median
    of each resample), in log, with ``extra_log_sd`` added in quadrature. (None, None) if none."""
    x = np.log(np.asarray([v for v in values if v is not None and np.isfinite(v) and v > 0], float))
    if x.size == 0:
        return None, None
    med = float(np.exp(np.median(x)))
    rng = np.random.default_rng(seed)
    sd = np.std([np.median(rng.choice(x, x.size)) for _ in range(n_boot)], ddof=1) if x.size > 1 else 0.0
    return med, med * math.hypot(float(sd), extra_log_sd)


def onset_feature(cols, reading, n_boot, seed):
    """(A omega)_cr (Fig. 2): granjax.fit.critical_velocity per frequency on the measured
    points (slow cooling, steady), mapped to the paper's axis; the median over the frequencies
    whose labels lie in the paper's range. Uncertainty: the frequencies resampled, and half a
    grid step (the jump lies between two points) in quadrature."""
    from granjax.fit import critical_velocity

    found, where = [], {}
    for f, idx in per_frequency(cols).items():
        if not in_paper_range({"frequency": np.array([f / reading.omega])})[0]:
            continue
        c = critical_velocity(cols["velocity"][idx], cols["max_collective_velocity"][idx])
        where[f"{f / reading.omega:.4g}"] = None if c is None else c / reading.velocity
        found.append(None if c is None else c / reading.velocity)
    step = float(np.median(np.diff(np.log(np.unique(cols["velocity"]))))) if cols["velocity"].size > 1 else 0.0
    value, err = log_bootstrap(found, n_boot, seed, extra_log_sd=step / 2)
    note = "per frequency (paper's Hz: cm/s): " + (", ".join(f"{k}: {'none' if v is None else f'{v:.3g}'}"
                                                            for k, v in where.items()) or "no slow-cooling data")
    return verdict(value, err, 60.0, 5.0, note, "cm/s")


def hinge_break(log_x, log_y, min_side=3):
    """The x of a continuous two-segment fit (least squares; the knot at a data point with
    ``min_side`` points on each side), and the slopes below and above it. None if too few."""
    order = np.argsort(log_x)
    x, y = np.asarray(log_x, float)[order], np.asarray(log_y, float)[order]
    best = None
    for k in range(min_side - 1, x.size - min_side + 1):
        X = np.column_stack([np.ones_like(x), np.minimum(x - x[k], 0), np.maximum(x - x[k], 0)])
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        sse = float(np.sum((X @ coef - y) ** 2))
        if best is None or sse < best[0]:
            best = (sse, x[k], coef[1], coef[2])
    return None if best is None else best[1:]


def gamma_breaks(cols, rng=None):
    """{true frequency: Gamma_c (true)}: where b of the slow-cooling steady points below
    sqrt(L g) stops following the A omega law and flattens (Fig. 3(b)'s change), by
    :func:`hinge_break` in log b over log Gamma. ``rng``: resample each frequency's points."""
    out = {}
    for f, idx in per_frequency(cols).items():
        idx = idx[cols["velocity"][idx] <= SQRT_LG]
        if rng is not None:
            idx = rng.choice(idx, idx.size)
        r = hinge_break(np.log(cols["gamma"][idx]), np.log(cols["damping"][idx]))
        if r is not None:
            out[f] = float(np.exp(r[0]))
    return out


def gamma_features(cols, reading, n_boot, seed):
    """The Gamma ~ 1 change (median Gamma_c over the frequencies, paper's axis) and the line it
    draws on Fig. 4: the log-log slope of Gamma_c over f (0 for A omega^2 = const g, 1 for a
    line of constant A omega). Bootstrap: points within, then frequencies, resampled."""
    keep = lambda d: {f: g for f, g in d.items() if in_paper_range({"frequency": np.array([f / reading.omega])})[0]}
    base = keep(gamma_breaks(cols))
    if not base:
        none = verdict(None, None, 1.0, 0.5, "no slow-cooling data below sqrt(L g)")
        return none, dict(none, paper=0.0, paper_rounding=0.0), None

    def summary(d):
        f = np.array(sorted(d))
        g = np.array([d[k] for k in f]) / reading.gamma
        slope = float(np.polyfit(np.log(f), np.log(g), 1)[0]) if f.size > 1 else math.nan
        return float(np.median(g)), slope

    rng = np.random.default_rng(seed)
    med, slope = summary(base)
    boots = []
    for _ in range(n_boot):
        d = keep(gamma_breaks(cols, rng))
        if d:  # the median over resampled frequencies, the slope over all of them
            pick = rng.choice(sorted(d), len(d))
            boots.append((float(np.median([d[k] for k in pick])) / reading.gamma, summary(d)[1]))
    b = np.array(boots)
    per_f = ", ".join(f"{f / reading.omega:.3g} Hz: {g / reading.gamma:.3g}" for f, g in sorted(base.items()))
    g_row = verdict(med, float(np.std(b[:, 0], ddof=1)) if len(b) > 1 else None, 1.0, 0.5,
                    f"median over the frequencies of Gamma_c ({per_f})")
    s_row = verdict(slope if np.isfinite(slope) else None,
                    float(np.nanstd(b[:, 1], ddof=1)) if len(b) > 1 else None, 0.0, 0.0,
                    "d log Gamma_c / d log f: 0 for the line A omega^2 = g, 1 for constant A omega")
    return g_row, s_row, med


def direct_minima(cols):
    """{true frequency: A omega (true) of the lowest b}, slow cooling where it ran (else fast),
    steady points; refined by a parabola in log b over log A omega through the lowest point
    and its two neighbours; a frequency whose lowest b is its first or last point is left out."""
    out = {}
    for protocol in ("fast", "slow"):  # slow last: it wins where both ran
        for f, idx in per_frequency(cols, protocol).items():
            idx = idx[np.argsort(cols["velocity"][idx])]
            x, y = np.log(cols["velocity"][idx]), np.log(cols["damping"][idx])
            if x.size < 3:
                continue
            k = int(np.argmin(y))
            if not 0 < k < x.size - 1:  # not bracketed: the minimum lies outside these points
                continue
            a, b, _ = np.polyfit(x[k - 1:k + 2], y[k - 1:k + 2], 2)
            out[f] = float(np.exp(-b / (2 * a) if a > 0 else x[k]))
    return out


def fig4_features(cols, reading, gamma_c, n_boot, seed):
    """Fig. 4's fluid-gas line: the lowest b's A omega on Fig. 4's axes in units of sqrt(L g)
    (the paper: the minimum, 2.1, "consistent with the upper curve of Fig. 4(a)") and its
    slope over f (0: a line of constant A omega); the triple point where that line, moved to
    the paper's A omega = sqrt(L g) (divided by 2.1), crosses Gamma = Gamma_c."""
    mins = {f: v for f, v in direct_minima(cols).items()
            if in_paper_range({"frequency": np.array([f / reading.omega])})[0]}
    if not mins:
        none = verdict(None, None, 2.1, 0.05, "no data")
        return {"fluid_gas_line": none, "fluid_gas_line_slope": none, "triple_amplitude": none,
                "triple_frequency": none}
    f = np.array(sorted(mins))
    u = np.array([mins[k] for k in f]) / (reading.amplitude * reading.omega) / SQRT_LG
    value, err = log_bootstrap(u, n_boot, seed, extra_log_sd=math.log(GRID_FACTOR) / 2)
    slope = float(np.polyfit(np.log(f), np.log(u), 1)[0]) if f.size > 1 else None
    # its uncertainty: each minimum moved by half a grid step, independently (Monte Carlo)
    rng = np.random.default_rng(seed)
    sl = [np.polyfit(np.log(f), np.log(u) + rng.normal(0, math.log(GRID_FACTOR) / 2, u.size), 1)[0]
          for _ in range(n_boot)] if f.size > 1 else []
    per_f = ", ".join(f"{k / reading.omega:.3g} Hz: {x:.3g}" for k, x in zip(f, u))
    rows = {"fluid_gas_line": verdict(value, err, 2.1, 0.05, f"median over the frequencies ({per_f})"),
            "fluid_gas_line_slope": verdict(slope, float(np.std(sl, ddof=1)) if len(sl) > 1 else None, 0.0, 0.0,
                                            "d log (A omega)_min / d log f")}
    g_c = gamma_c[0] if gamma_c else None
    if g_c is None or g_c.get("value") is None:
        rows["triple_amplitude"] = rows["triple_frequency"] = verdict(None, None, 1.0, 0.5, "no Gamma_c")
        return rows
    line = value / 2.1
    rel = math.hypot(err / value, (g_c["err"] or 0.0) / g_c["value"])
    a_t, w_t = line**2 / g_c["value"], g_c["value"] / line
    note = ("derived: the measured lines crossed (no run reaches A = L); the measured Gamma_c line "
            "runs at slope {:.2g} in f".format(gamma_c[1]["value"]) if gamma_c[1]["value"] is not None else "derived")
    rows["triple_amplitude"] = verdict(a_t, a_t * rel, 1.0, 0.5, note + "; A_t / L")
    rows["triple_frequency"] = verdict(w_t, w_t * rel, 1.0, 0.5, note + "; omega_t sqrt(L / g)")
    return rows


def strong_feature(cols, reading):
    """Do the paper's strong drives (up to 2000 cm/s on its axis) run? Per frequency in the
    paper's range, the lowest drive that stopped (either protocol), on the paper's axis; the
    value is the lowest over the frequencies, its uncertainty the gap to the ok point below it
    (the limit lies between). Agrees when nothing stops up to 2000 cm/s."""
    per, top = {}, 0.0
    for f in np.unique(cols["frequency"]):
        fl = f / reading.omega
        if not in_paper_range({"frequency": np.array([fl])})[0]:
            continue
        at = cols["frequency"] == f
        v = cols["velocity"][at] / reading.velocity
        ok, failed = v[cols["ok"][at]], v[~cols["ok"][at]]
        top = max(top, float(v.max()))
        if failed.size:
            stop = float(failed.min())
            below = ok[ok < stop]
            per[fl] = (stop, float(below.max()) if below.size else math.nan)
    desc = ", ".join(f"{k:.3g} Hz: {s:.0f} (ok {b:.0f})" for k, (s, b) in sorted(per.items()))
    if not per:
        row = verdict(top, 0.0, PAPER_TOP, 0.0, f"nothing stopped, drives up to {top:.0f} cm/s on the paper's axis",
                      "cm/s")
        row["agree"] = row["agree_rounded"] = top >= PAPER_TOP * (1 - 1e-9)
        return row
    stop, below = min(per.values())
    row = verdict(stop, stop - below if np.isfinite(below) else None, PAPER_TOP, 0.0,
                  f"lowest stopped drive per frequency (paper's axis): {desc}", "cm/s")
    row["agree"] = row["agree_rounded"] = bool(stop > PAPER_TOP * (1 + 1e-9))
    row["z"] = None
    return row


# --- the verdict ----------------------------------------------------------------------------

FEATURES = (
    ("C_g", "C_g (eq. 6)"),
    ("C_l", "C_l (eq. 7)"),
    ("minimum_velocity", "minimum of b, (A omega)_G (cm/s)"),
    ("minimum_damping", "b at the minimum (1/s)"),
    ("gas_slope", "slope of the gas branch"),
    ("liquid_slope", "slope of the liquid branch"),
    ("onset", "onset of convection (A omega)_cr (cm/s)"),
    ("gamma_change", "Gamma of the Fig. 3(b) change"),
    ("glass_line_slope", "Fig. 4, A omega^2 ~ g: d log Gamma_c / d log f"),
    ("fluid_gas_line", "Fig. 4, A omega ~ sqrt(L g): (A omega)_min / sqrt(L g)"),
    ("fluid_gas_line_slope", "Fig. 4, that line: d log (A omega)_min / d log f"),
    ("triple_amplitude", "triple point, A / L"),
    ("triple_frequency", "triple point, omega sqrt(L / g)"),
    ("strong_drives", "lowest drive that stops (cm/s; paper: none up to 2000)"),
)


def evaluate(reading: Reading, cols, onset_cols, n_boot, seed):
    """Every feature of one reading: {feature: verdict row}."""
    p = reading.to_paper(cols)
    rows, fit = law_features(p, reading, n_boot, seed)
    rows["onset"] = onset_feature(onset_cols, reading, n_boot, seed)
    g_row, s_row, _ = gamma_features(cols, reading, n_boot, seed)
    rows["gamma_change"], rows["glass_line_slope"] = g_row, s_row
    rows.update(fig4_features(cols, reading, (g_row, s_row), n_boot, seed))
    rows["strong_drives"] = strong_feature(cols, reading)
    return rows, fit


def closed_form(reading: Reading, literal_fit):
    """What a re-labelling does to the literal fit on the same points: C_g times k, C_l and the
    minimum divided by k (k = A omega_true / A omega_label), b unchanged."""
    k = reading.velocity
    return {"C_g": literal_fit["C_g"] * k, "C_l": literal_fit["C_l"] / k,
            "minimum_velocity": literal_fit["minimum_velocity"] / k, "minimum_damping": literal_fit["minimum_damping"],
            "velocity_factor": 1 / k, "gamma_factor": 1 / reading.gamma, "frequency_factor": 1 / reading.omega}


def matched_ratio(a, b, n_boot, seed):
    """b of scene a over b of scene b at the same (frequency, A omega, protocol), both ok:
    {branch: {median, err (bootstrap), n, n_steady}} for the gas (A omega > sqrt(L g)), near
    the minimum (sqrt(L g) / 2 < A omega <= 3 sqrt(L g) / 2), the liquid (sqrt(R g) < A omega
    <= sqrt(L g), Gamma > 1) and all points; ``steady``: the same over the points steady in both."""
    def table(c):
        st = steady(c)
        return {(c["frequency"][i], round(c["velocity"][i], 6), c["protocol"][i]): (c["damping"][i], c["gamma"][i],
                                                                                   bool(st[i]))
                for i in np.flatnonzero(c["ok"])}

    ta, tb = table(a), table(b)
    keys = sorted(set(ta) & set(tb))
    out = {}
    rng = np.random.default_rng(seed)
    tests = (("gas", lambda v, g: v > SQRT_LG), ("near_minimum", lambda v, g: SQRT_LG / 2 < v <= 1.5 * SQRT_LG),
             ("liquid", lambda v, g: 31.3 < v <= SQRT_LG and g > 1), ("all", lambda v, g: True))
    for only_steady in (False, True):
        for name, test in tests:
            r = np.array([ta[k][0] / tb[k][0] for k in keys if test(k[1], ta[k][1])
                          and (ta[k][2] and tb[k][2] or not only_steady)])
            key = name + ("_steady" if only_steady else "")
            if r.size == 0:
                out[key] = {"median": None, "err": None, "n": 0}
                continue
            boots = [np.median(rng.choice(r, r.size)) for _ in range(n_boot)]
            out[key] = {"median": float(np.median(r)), "err": float(np.std(boots, ddof=1)) if r.size > 1 else None,
                        "n": int(r.size), "min": float(r.min()), "max": float(r.max())}
    return out


# --- Fig. 3 under each re-labelling ---------------------------------------------------------

FIG3_READINGS = ("literal", "velocity_axis", "time_base", "peak_to_peak")


def marker_of(frequency, k):
    """The paper's symbol of a frequency label (granjax.plot.FREQUENCY_MARKERS), another one else."""
    from granjax.plot import FREQUENCY_MARKERS, OTHER_MARKERS

    for f, m in FREQUENCY_MARKERS.items():
        if math.isclose(frequency, f, rel_tol=1e-6):
            return m
    return OTHER_MARKERS[k % len(OTHER_MARKERS)]


def fig3_panel(ax, reading: Reading, cols, fit):
    """One reading's Fig. 3(a): b over A omega on the paper's axis, log-log, the steady points
    inside the paper's frequency range (those the fit sees) by frequency label, open = fast and
    filled = slow cooling; the paper's law (eqs. 6 + 7, C_g = 0.1, C_l = 0.45) solid, granjax's
    fit under this reading dashed."""
    import matplotlib
    from granjax.fit import PAPER_C_G, PAPER_C_L, combined_law

    p = reading.to_paper(cols)
    sel = steady(p) & in_paper_range(p)
    labels = sorted(set(np.round(p["frequency"][sel], 9).tolist()))
    cmap = matplotlib.colormaps["viridis"]
    for k, f in enumerate(labels):
        colour = cmap(k / max(len(labels) - 1, 1) * 0.9)
        at_f = sel & np.isclose(p["frequency"], f)
        for protocol, fill in (("fast", "none"), ("slow", colour)):
            s = at_f & (p["protocol"] == protocol)
            if s.any():
                ax.plot(p["velocity"][s], p["damping"][s], ls="none", marker=marker_of(f, k), ms=4,
                        color=colour, mfc=fill, label=f"{f:.3g} Hz, {protocol}")
    v = np.geomspace(*(np.array([p["velocity"][sel].min(), p["velocity"][sel].max()]) if sel.any()
                       else np.array([10.0, 2000.0])), 200)
    ax.plot(v, combined_law(v, PAPER_C_G, PAPER_C_L, L_BOX, G), "k-", lw=1.5,
            label=f"paper: $C_g$ = {PAPER_C_G:g}, $C_l$ = {PAPER_C_L:g}")
    title = reading.name
    if fit is not None:
        ax.plot(v, combined_law(v, fit["C_g"], fit["C_l"], L_BOX, G), color="C3", ls="--", lw=1.5,
                label=f"granjax fit: $C_g$ = {fit['C_g']:.3g}, $C_l$ = {fit['C_l']:.3g}")
        paper_min = math.sqrt(PAPER_C_L * G * L_BOX / PAPER_C_G)
        title += f" (min at {fit['minimum_velocity']:.3g} cm/s; paper {paper_min:.3g})"
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(r"$A\omega$ on the paper's axis (cm/s)")
    ax.set_ylabel("b (1/s)")


def draw_fig3(out, fig3_cols, path):
    """Fig. 3(a) in each re-labelling of the committed literal runs (:data:`FIG3_READINGS`), one
    panel each, the same axes throughout, to ``path`` (PNG, written atomically)."""
    from granjax import plot

    fig = plot.new_figure(11.0, 8.5)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    by_name = {r.name: r for r in READINGS}
    for ax, name in zip(axes, FIG3_READINGS):
        fit = out["readings"].get(name, {}).get("fit")
        fig3_panel(ax, by_name[name], fig3_cols, fit)
        plot.add_legend(ax, fontsize=6, ncol=3, loc="upper right")
    b = fig3_cols["damping"][steady(fig3_cols)]
    if b.size:  # the points' range: the laws' steep ends leave the panel rather than squeeze the points
        axes[0].set_ylim(b.min() / 2, b.max() * 8)  # room above for the legends
    for ax in axes:
        ax.label_outer()
    fig.suptitle("Fig. 3(a) under each reading: the paper's law (solid) over the literal model's points", fontsize=10)
    return plot.save_figure(fig, path)


# b of one scene over another's at matched points (matched_ratio): the filling and each stiffness
MATCHED_RATIOS = (("filling_effect", "fill_20", "literal"), ("stiffness_effect", "stiff_10", "literal"),
                    ("stiffness_effect_gamma_kept", "stiff_10_gamma_kept", "literal"),
                    ("stiffness_effect_100", "stiff_100", "literal"))
STIFF_PANELS = ("literal_reduced", "stiff_10", "stiff_10_gamma_kept", "stiff_100")


def draw_stiff(out, data, path):
    """Fig. 3(a) of the new runs, one panel per scene (:data:`STIFF_PANELS`): the literal scene
    and the stiffer materials on the same reduced set, the paper's law (solid) and the scene's
    own fit (dashed) over the points."""
    from granjax import plot

    fig = plot.new_figure(11.0, 8.5)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    by_name = {r.name: r for r in READINGS}
    for ax, name in zip(axes, STIFF_PANELS):
        reading = by_name[name]
        cols = data.get(reading.data, (None,))[0]
        if cols is None:
            ax.set_title(f"{name}: no data", fontsize=9)
            continue
        fig3_panel(ax, reading, cols, out["readings"].get(name, {}).get("fit"))
        plot.add_legend(ax, fontsize=6, ncol=2, loc="upper right")
    for ax in axes:
        ax.label_outer()
    fig.suptitle("The stiffer materials against the literal scene (10 + 10 cycles, 20 and 40 Hz): the paper's law "
                 "(solid), each scene's fit (dashed)", fontsize=10)
    return plot.save_figure(fig, path)


# --- the script -----------------------------------------------------------------------------


def run_summary(rs: RunSet, rows, out_dir):
    ok = [r for r in rows if r["status"] == "ok"]
    cycles = rs.discard + rs.average
    return {"name": rs.name, "variant": rs.variant, "protocol": rs.protocol, "frequencies": list(rs.frequencies),
            "velocities": [round(v, 3) for v in rs.velocities], "cycles": f"{rs.discard} + {rs.average}",
            "grains": rs.grains, "n_points": len(rows), "n_ok": len(ok),
            "n_pending": sum(r["status"] == "pending" for r in rows),
            "stopped": [round(r["velocity"], 1) for r in rows if r["status"] == "failed"],
            "dt": float(np.median([r["dt"] for r in ok])) if ok else None,
            "steps_per_cycle": float(np.median([r["steps"] / cycles for r in ok])) if ok else None,
            "wall_seconds": float(np.nansum([r["wall_seconds"] for r in rows])) if rows else 0.0,
            "store": store_path(rs, out_dir)}


def load(args):
    """The data of every reading: {data name: (cols, onset cols, sources)}; the runs' summaries."""
    d = args.data_dir
    fig3_rows = common.read_csv(os.path.join(d, "fig3.csv"))
    fig2_rows = [r for r in common.read_csv(os.path.join(d, "fig2.csv")) if r["protocol"] == "slow"]
    data = {"fig3": (columns_of(fig3_rows), columns_of(fig2_rows), ["results/fig3.csv", "results/fig2.csv"])}
    by_variant, runs = {}, []
    for rs in run_sets(args.quick):
        rows = run_set(rs, args.out_dir, run=not args.no_run)
        runs.append(run_summary(rs, rows, args.out_dir))
        by_variant.setdefault(rs.variant, ([], []))
        by_variant[rs.variant][0].extend(r for r in rows if r["status"] != "pending")
        by_variant[rs.variant][1].append(f"results/{rs.folder}/{rs.name}-sweep.h5")
    if not args.quick:  # the committed 20 Hz fast-cooling points, same cycles and velocities
        for r in common.read_csv(os.path.join(d, "variants.csv")):
            if r["variant"] in by_variant and r["variant"] in ("literal", "fill_20"):
                by_variant[r["variant"]][0].append(r)
        for v in ("literal", "fill_20"):
            by_variant[v][1].append("results/variants.csv (20 Hz, fast)")
    for v, (rows, sources) in by_variant.items():
        cols = columns_of(rows) if rows else None
        data[v] = (cols, cols, sources)
    return data, runs


def verdict_table(args, data=None, runs=None):
    if data is None:
        data, runs = load(args)
    out = {"command": "python experiments/readings.py" + (" --quick" if args.quick else ""),
           "criterion": "agree: |measured - paper| <= 2 err (the measured uncertainty); agree_rounded: within "
                        "2 sqrt(err^2 + paper_rounding^2), paper_rounding half the paper's last stated digit",
           "features": dict(FEATURES), "readings": {}, "runs": runs}
    fits = {}
    for reading in READINGS:
        if reading.data not in data or data[reading.data][0] is None:
            continue
        cols, onset_cols, sources = data[reading.data]
        rows, fit = evaluate(reading, cols, onset_cols, args.n_boot, args.seed)
        fits[reading.name] = fit
        entry = {"note": reading.note, "data": sources,
                 "mapping": {"velocity": 1 / reading.velocity, "frequency": 1 / reading.omega,
                             "gamma": 1 / reading.gamma, "fig4_velocity": 1 / (reading.amplitude * reading.omega)},
                 "features": rows,
                 "fit": None if fit is None else {k: fit[k] for k in ("C_g", "C_g_err", "C_l", "C_l_err",
                                                                      "minimum_velocity", "minimum_velocity_err",
                                                                      "minimum_damping", "n_gas", "n_liquid", "joint")}}
        if reading.data == "fig3" and reading.name != "literal" and fits.get("literal"):
            entry["closed_form"] = closed_form(reading, fits["literal"])
            alt, _, err = law_fit(reading.to_paper(cols), args.n_boot, args.seed)
            entry["fit_branches_on_paper_axis"] = {"error": err} if alt is None else {
                k: alt[k] for k in ("C_g", "C_g_err", "C_l", "C_l_err", "minimum_velocity", "n_gas", "n_liquid")}
        out["readings"][reading.name] = entry
    cols = {k: v[0] for k, v in data.items()}
    for name, a, b in MATCHED_RATIOS:
        if cols.get(a) is not None and cols.get(b) is not None:
            out[name] = {"of": f"b({a}) / b({b})", **matched_ratio(cols[a], cols[b], args.n_boot, args.seed)}
    return out


def fmt(row):
    if row is None or row.get("value") is None:
        return "no data"
    v, e = row["value"], row["err"]
    mark = "yes" if row["agree"] else ("(yes)" if row["agree_rounded"] else "no")
    return f"{v:.3g} +- {e:.2g} {mark}" if e is not None and np.isfinite(e) and e > 0 else f"{v:.3g} {mark}"


def markdown(out):
    names = list(out["readings"])
    paper = {k: next((r["readings"][n]["features"][k]["paper"] for n in names
                      for r in [out] if r["readings"][n]["features"][k].get("paper") is not None), None)
             for k, _ in FEATURES}
    lines = ["# Which reading reproduces the paper's magnitudes", "",
             f"`{out['command']}`. A cell: measured value +- its uncertainty, then yes (within 2 "
             "uncertainties of the paper's value), (yes) (only with the paper's rounding: half its last "
             "digit) or no. Readings and features: experiments/readings.py; data per reading in readings.json.", "",
             "| feature | paper | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
    for k, label in FEATURES:
        p = paper[k]
        cells = [fmt(out["readings"][n]["features"].get(k)) for n in names]
        lines.append(f"| {label} | {'' if p is None else f'{p:.3g}'} | " + " | ".join(cells) + " |")
    for name, _, _ in MATCHED_RATIOS:
        if name in out:
            e = out[name]
            parts = [f"{br}: {e[br]['median']:.3g} +- {(e[br]['err'] or 0):.2g} ({e[br]['n']} points)"
                     for br in ("gas", "near_minimum", "liquid", "all", "all_steady") if e[br]["median"] is not None]
            lines += ["", f"{name.replace('_', ' ')}, {e['of']} at matched points: " + "; ".join(parts)]
    lines += ["", "| run | cycles | grains | points ok | stopped (cm/s) | dt (s) | steps a cycle | wall (s) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in out["runs"]:
        f = ", ".join(f"{x:g}" for x in r["frequencies"])
        dt = "" if r["dt"] is None else f"{r['dt']:.3g}"
        spc = "" if r["steps_per_cycle"] is None else f"{r['steps_per_cycle']:.0f}"
        lines.append(f"| {r['name']} at {f} Hz | {r['cycles']} | {r['grains']} | {r['n_ok']} of {r['n_points']} | "
                     f"{', '.join(f'{v:g}' for v in r['stopped']) or 'none'} | {dt} | {spc} | {r['wall_seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny runs (40 grains, 1 + 1 cycles), 20 resamples")
    p.add_argument("--no-run", action="store_true", help="no simulation: the stores as they are")
    p.add_argument("--data-dir", default=common.DEFAULT_OUT_DIR, help="the committed results (fig3.csv, ...)")
    p.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR, help="readings.json, readings.md, readings/")
    p.add_argument("--n-boot", type=int, default=None, help=f"bootstrap resamples (default {N_BOOT}; quick 20)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    args.n_boot = args.n_boot or (20 if args.quick else N_BOOT)
    common.default_batch_size()
    os.makedirs(args.out_dir, exist_ok=True)
    data, runs = load(args)
    out = verdict_table(args, data, runs)
    common.write_json(os.path.join(args.out_dir, "readings.json"), out)
    text = markdown(out)
    from granjax.files import atomic_text

    atomic_text(os.path.join(args.out_dir, "readings.md"), lambda fh: fh.write(text))
    fig3_rows = common.read_csv(os.path.join(args.data_dir, "fig3.csv"))
    draw_fig3(out, columns_of(fig3_rows), os.path.join(args.out_dir, "readings_fig3.png"))
    if not args.quick:
        draw_stiff(out, data, os.path.join(args.out_dir, "readings_stiff_fig3.png"))
    print(text)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--run-only":
        pr = argparse.ArgumentParser()
        pr.add_argument("--out-dir", default=common.DEFAULT_OUT_DIR)
        pr.add_argument("sets", nargs="+")
        a = pr.parse_args(sys.argv[2:])
        common.default_batch_size()
        for rs in run_sets():
            if rs.name in a.sets:
                run_set(rs, a.out_dir)
        sys.exit(0)
    sys.exit(main())
