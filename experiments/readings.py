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

This file holds the verdict and the command; the new runs are in readings_runs.py, the readings
and their features in readings_features.py, the figures in readings_figures.py.
"""
from __future__ import annotations

import argparse
import os
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402  (switches on float64)

import numpy as np  # noqa: E402

from granjax.constants import GRAVITY as G  # noqa: E402,F401  (cm/s^2)
from granjax.constants import PAPER_BOX as L_BOX  # noqa: E402,F401  (cm)
from experiments.readings_features import (  # noqa: E402,F401  (the readings and their features)
    GRID_FACTOR, PAPER_FREQUENCIES, PAPER_TOP, READINGS, SQRT_LG, Reading, branch_slope, columns_of, direct_minima,
    fig4_features, gamma_breaks, gamma_features, hinge_break, in_paper_range, law_features, law_fit, log_bootstrap,
    lowest_b, onset_feature, per_frequency, steady, strong_feature, verdict)
from experiments.readings_figures import FIG3_READINGS, STIFF_PANELS, draw_fig3, draw_stiff  # noqa: E402,F401
from experiments.readings_runs import (  # noqa: E402,F401  (the new runs)
    LADDER, STRONGEST, RunSet, rows_of_store, run_set, run_sets, run_summary, spec_of, store_path)

N_BOOT = 200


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




# b of one scene over another's at matched points (matched_ratio): the filling and each stiffness
MATCHED_RATIOS = (("filling_effect", "fill_20", "literal"), ("stiffness_effect", "stiff_10", "literal"),
                    ("stiffness_effect_gamma_kept", "stiff_10_gamma_kept", "literal"),
                    ("stiffness_effect_100", "stiff_100", "literal"))




# --- the script -----------------------------------------------------------------------------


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
