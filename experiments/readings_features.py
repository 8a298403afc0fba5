"""readings.py's readings and features: how the paper's labels stand for the simulated drive
(:class:`Reading`, :data:`READINGS`), and the feature functions that measure each feature of the
paper the same way in every reading (each row a :func:`verdict` against the paper's value)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from experiments import common
from granjax.constants import GRAVITY as G  # (cm/s^2)
from granjax.constants import PAPER_BOX as L_BOX  # (cm)

SQRT_LG = math.sqrt(L_BOX * G)  # 313 cm/s
PAPER_FREQUENCIES = (2.5, 80.0)  # Hz, the range of the paper's Fig. 3 labels
PAPER_TOP = 2000.0  # cm/s, the paper's strongest drive (Fig. 1(a): 1900 cm/s at 20 Hz)
GRID_FACTOR = 1.2  # the committed grid's step in A omega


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
