"""speed_accuracy.py's output: the rows of the table (one per integrator, dtype and k) from the
measurements, the CSV, the Markdown table, and the chart (error against cost, Pareto fronts)."""
from __future__ import annotations

import csv
import math

import numpy as np

from experiments.speed_accuracy_runs import DEFAULT_K, DTYPES, INTEGRATORS, MAIN, REFERENCE

CSV_COLUMNS = (
    "integrator", "dtype", "steps_per_contact", "dt", "dt_gas", "seconds_per_step", "seconds_per_step_gas",
    "cost", "cost_model", "cost_gas",
    "restitution_error", "contact_time_error", "energy_drift", "balance_residual", "balance_residual_sd",
    "c_seeds_ok",
    "damping_conv", "damping_conv_sd", "damping_error_conv", "damping_error_conv_se", "d_seeds_ok_conv",
    "damping_gas", "damping_gas_sd", "damping_error_gas", "damping_error_gas_se", "d_seeds_ok_gas",
    "d_reference", "failures",
)
MEASURES = (  # (column, panel title, error-bar column)
    ("restitution_error", "(a) collision: |e - e_ref| (RMS over phases)", None),
    ("contact_time_error", "(a) collision: |t_c / t_ref - 1|", None),
    ("energy_drift", "(b) conservative paper scene, 1 period: max |E - E0| / E0", None),
    ("balance_residual", "(c) paper scene, 2 cycles: balance residual", None),
    ("damping_error_conv", "(d) b, convective point ({conv}): |b / b_ref - 1|", "damping_error_conv_se"),
    ("damping_error_gas", "(d) b, gas point ({gas}): |b / b_ref - 1|", "damping_error_gas_se"),
)



# --- the table ------------------------------------------------------------------------------


def seed_mean(x):
    """Mean over the seeds that ran (NaN marks a stopped seed); NaN when none did."""
    x = np.asarray(x, float)
    return float(np.nanmean(x)) if np.any(np.isfinite(x)) else math.nan


def seed_sd(x):
    """Sample standard deviation over the seeds that ran; NaN below two."""
    x = np.asarray(x, float)
    return float(np.nanstd(x, ddof=1)) if np.sum(np.isfinite(x)) > 1 else math.nan


def build_rows(cfg, results, scene_kw):
    import granjax as gj

    dts = {}
    for pt, (f, v) in cfg["points"].items():
        for k in cfg["ks"]:
            dts[k, pt] = float(gj.paper_scene(frequency=f, velocity=v, seed=0, steps_per_contact=float(k),
                                              **scene_kw).params.dt)
    runs = results.get("paper", {"runs": {}})["runs"]
    rows = []
    for name in INTEGRATORS:
        for dtype in DTYPES:
            for k in cfg["ks"]:
                key = f"{name}/{dtype}/{k}"
                per_step = results.get("cost", {}).get("per_step", {})
                sps = per_step.get(f"{key}/{MAIN}", math.nan)
                sps_50 = per_step.get(f"{name}/{dtype}/{DEFAULT_K:g}/{MAIN}", math.nan)
                sps_gas = per_step.get(f"{key}/gas", sps)
                row = dict(integrator=name, dtype=dtype, steps_per_contact=k, dt=dts[k, MAIN],
                           dt_gas=dts[k, "gas"], seconds_per_step=sps,
                           seconds_per_step_gas=sps_gas, cost=sps / dts[k, MAIN],
                           cost_model=sps_50 / dts[k, MAIN], cost_gas=sps_gas / dts[k, "gas"])
                a = results.get("a", {}).get("rows", {}).get(key, {})
                row["restitution_error"] = a.get("restitution_error", math.nan)
                row["contact_time_error"] = a.get("contact_time_error", math.nan)
                failures = [f"cost/{ck}: {msg}" for ck, msg in results.get("cost", {}).get("failures", {}).items()
                            if ck.startswith(key + "/")]
                for rk, run in runs.items():
                    if rk.split("/", 1)[1].startswith(key + "/") or rk.split("/", 1)[1] == key:
                        failures += [f"{rk}: {f}" for f in run["failures"] if f]
                drift = np.asarray(runs.get(f"b/{key}", {}).get("values", {}).get("energy_drift", []), float)
                row["energy_drift"] = seed_mean(drift)
                main = runs.get(f"d/{key}/{MAIN}") or runs.get(f"c/{key}/{MAIN}")
                bal = np.asarray((main or {}).get("values", {}).get("balance_2_cycles", [])[: cfg["c_seeds"]], float)
                row["balance_residual"], row["balance_residual_sd"] = seed_mean(bal), seed_sd(bal)
                row["c_seeds_ok"] = int(np.sum(np.isfinite(bal)))
                row["d_reference"] = int((name, dtype) == REFERENCE and k == cfg["ref_k"])
                for tag in cfg["points"]:
                    cols = {f"damping_{tag}": math.nan, f"damping_{tag}_sd": math.nan,
                            f"damping_error_{tag}": math.nan, f"damping_error_{tag}_se": math.nan,
                            f"d_seeds_ok_{tag}": 0}
                    run = runs.get(f"d/{key}/{tag}")
                    ref = runs.get(f"d/{REFERENCE[0]}/{REFERENCE[1]}/{cfg['ref_k']}/{tag}")
                    if run is not None and ref is not None:
                        b = np.asarray(run["values"].get("damping", [math.nan] * len(run["seeds"])), float)
                        b_ref = np.asarray(ref["values"].get("damping", [math.nan] * len(ref["seeds"])), float)
                        ok = np.isfinite(b) & np.isfinite(b_ref)
                        cols[f"damping_{tag}"], cols[f"damping_{tag}_sd"] = seed_mean(b), seed_sd(b)
                        cols[f"d_seeds_ok_{tag}"] = int(ok.sum())
                        if ok.any():
                            diff = b[ok] - b_ref[ok]
                            scale = float(np.mean(b_ref[ok]))
                            cols[f"damping_error_{tag}"] = float(np.mean(diff) / scale)
                            cols[f"damping_error_{tag}_se"] = (float(np.std(diff, ddof=1) / math.sqrt(ok.sum()) / scale)
                                                               if ok.sum() > 1 else math.nan)
                    row.update(cols)
                row["failures"] = "; ".join(failures)
                rows.append(row)
    return rows


def write_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def markdown_table(rows, points):
    def f(x, fmt=".1e"):
        return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)

    head = ["integrator", "dtype", "k", "dt (s)", "cost (s/s)", "(a) e", "(a) t_c", "(b) drift", "(c) balance"]
    head += [f"(d) b {pt} ({f:g} Hz, {v:g} cm/s)" for pt, (f, v) in points.items()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["integrator"], r["dtype"], str(r["steps_per_contact"]), f(r["dt"], ".3g"), f(r["cost"], ".3g"),
                 f(r["restitution_error"]), f(r["contact_time_error"]), f(r["energy_drift"]),
                 f(r["balance_residual"])]
        for tag in points:
            if r["d_reference"]:
                cells.append(f"reference: b = {f(r[f'damping_{tag}'], '.4f')}")
            elif math.isfinite(r.get(f"damping_error_{tag}", math.nan)):
                cells.append(f"{r[f'damping_error_{tag}']:+.2%} +- {f(r[f'damping_error_{tag}_se'] * 100, '.2f')}%")
            else:
                cells.append("")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- the chart ------------------------------------------------------------------------------


def pareto(points):
    """Indices of the points no other point beats in both cost and error (lower is better)."""
    keep = []
    for i, (c, e) in enumerate(points):
        if not (math.isfinite(c) and math.isfinite(e)):
            continue
        if not any(c2 <= c and e2 <= e and (c2 < c or e2 < e) for j, (c2, e2) in enumerate(points)
                   if j != i and math.isfinite(c2) and math.isfinite(e2)):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def label_panel(ax, label, cost_col, points):
    """One panel's log axes, title, cost label and grid."""
    from matplotlib.ticker import FuncFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(  # label 2, 3, 5 x 10^n only
        lambda x, _: f"{x:g}" if round(x / 10 ** math.floor(math.log10(x))) in (2, 3, 5) else ""))
    ax.set_title(label.format(**{pt: f"{f:g} Hz, {v:g} cm/s" for pt, (f, v) in points.items()}), fontsize=9)
    ax.set_xlabel("cost: wall s per simulated s (paper scene, " + ("gas point)" if cost_col == "cost_gas"
                                                                    else "convective point)"), fontsize=8)
    ax.grid(True, which="major", alpha=0.3)
    ax.tick_params(labelsize=7)


def plot(rows, path, title, points):
    from granjax.plot import add_legend, new_figure, save_figure

    colours = {"verlet": "C0", "gear": "C1", "euler": "C2"}
    fig = new_figure(15.0, 9.0)
    axes = fig.subplots(2, 3)
    for ax, (col, label, se_col) in zip(axes.ravel(), MEASURES):
        cost_col = "cost_gas" if col.endswith("_gas") else "cost"
        everything = []
        for name in INTEGRATORS:
            for dtype in DTYPES:
                sub = [r for r in rows if r["integrator"] == name and r["dtype"] == dtype]
                c = np.array([r[cost_col] for r in sub], float)
                e = np.abs(np.array([r[col] for r in sub], float))
                ks = [r["steps_per_contact"] for r in sub]
                ref = np.array([bool(r["d_reference"]) for r in sub]) if col.startswith("damping") else \
                    np.zeros(len(sub), bool)
                ok = np.isfinite(c) & np.isfinite(e) & ~ref & (e > 0)
                if not ok.any():
                    continue
                style = dict(color=colours[name], marker="o" if dtype == "float64" else "s",
                             mfc=colours[name] if dtype == "float64" else "white", ms=6, ls="none")
                if se_col:
                    se = np.array([r[se_col] for r in sub], float)
                    se = np.where(np.isfinite(se), se, 0.0)
                    lower = np.minimum(se, 0.95 * e)
                    ax.errorbar(c[ok], e[ok], yerr=[lower[ok], se[ok]], capsize=2, elinewidth=0.8, **style)
                else:
                    ax.plot(c[ok], e[ok], **style)
                front = pareto([(c[i], e[i]) if ok[i] else (math.nan, math.nan) for i in range(len(sub))])
                ax.plot(c[front], e[front], color=colours[name], ls="-" if dtype == "float64" else "--", lw=1.2,
                        label=f"{name} {dtype}")
                if name == "verlet" and dtype == "float64":
                    for i in np.flatnonzero(ok):
                        ax.annotate(f"{ks[i]}", (c[i], e[i]), textcoords="offset points", xytext=(4, 4),
                                    fontsize=7, color="0.3")
                everything += [(c[i], e[i]) for i in np.flatnonzero(ok)]
        front = pareto(everything)
        if front:
            ax.plot([everything[i][0] for i in front], [everything[i][1] for i in front], color="0.6", lw=5,
                    alpha=0.35, zorder=0, label="front of all")
        if se_col:
            se_all = np.array([r[se_col] for r in rows], float)
            if np.any(np.isfinite(se_all) & (se_all > 0)):
                ax.axhline(2 * np.nanmedian(se_all[se_all > 0]), color="0.4", ls=":", lw=1,
                           label="2 x median std. error")
        label_panel(ax, label, cost_col, points)
    add_legend(axes[0, 0], fontsize=7, loc="best")
    add_legend(axes[1, 1], fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


