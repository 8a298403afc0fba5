"""The per-frequency figures that the table in experiments/README.md quotes, from a fig3 CSV.

For each frequency and protocol of the CSV (no simulation):

- the points run, ok and stopped (and the smallest A omega that stopped);
- the log-log slope of b over A omega on the gas branch (steady points above sqrt(L g) =
  313 cm/s) and on the liquid branch (steady points with 30 < A omega <= 150 cm/s), each a
  least-squares line through the points, with how many points it rests on;
- the lowest b and where it lies;
- the power mismatch (|P_walls - P_diss| / P_diss) over the ok points: largest and median;
- below Gamma = 1 (the glass): the points, the range of b and how many are steady;
- the deepest contact of the ok points; the steps of all points.

"Steady" is the fit's rule: power mismatch <= 10 % (``common.STEADY_MISMATCH``).

``--against REF.csv`` compares two runs of the figure point by point (another time stepping,
another code version): per frequency and protocol, b / b_REF over the points steady in both
(at Gamma >= 1, and apart below it), and the steps and wall seconds of each run.

    python experiments/fig3_table.py experiments/results/fig3.csv
    python experiments/fig3_table.py experiments/results/fig3.csv --json
    python experiments/fig3_table.py RUN/fig3.csv --against experiments/results/fig3.csv
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys

import numpy as np

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402
from experiments import fig3  # noqa: E402  (the paper scene's L and g, as the fit uses them)

SQRT_LG = math.sqrt(fig3.BOX_SIDE * fig3.GRAVITY)  # cm/s, the paper scene's sqrt(L g)
LIQUID = (30.0, 150.0)  # cm/s: the liquid-branch window of the table's slopes


def log_slope(rows):
    """(slope of log b over log A omega, number of points); slope None under two points."""
    if len(rows) < 2:
        return None, len(rows)
    v = np.log([r["velocity"] for r in rows])
    b = np.log([r["damping"] for r in rows])
    return float(np.polyfit(v, b, 1)[0]), len(rows)


def summarize(rows, *, max_mismatch=common.STEADY_MISMATCH):
    """One dict per (frequency, protocol) of ``rows`` (as :func:`common.read_csv` gives them)."""
    out = []
    for f in sorted({r["frequency"] for r in rows}):
        for protocol in ("slow", "fast"):
            sel = [r for r in rows if r["frequency"] == f and r["protocol"] == protocol]
            if not sel:
                continue
            ok = [r for r in sel if r["status"] == "ok"]
            stopped = [r for r in sel if r["status"] != "ok"]
            steady = [r for r in ok if r["power_mismatch"] <= max_mismatch]
            gas = [r for r in steady if r["velocity"] > SQRT_LG]
            liquid = [r for r in steady if LIQUID[0] < r["velocity"] <= LIQUID[1]]
            glass = [r for r in ok if r["gamma"] < 1.0]
            mismatch = [r["power_mismatch"] for r in ok]
            lowest = min(ok, key=lambda r: r["damping"]) if ok else None
            gas_slope, n_gas = log_slope(gas)
            liquid_slope, n_liquid = log_slope(liquid)
            out.append({
                "frequency": f, "protocol": protocol, "points": len(sel), "ok": len(ok),
                "stopped": len(stopped),
                "stopped_from": min((r["velocity"] for r in stopped), default=None),
                "gas_slope": gas_slope, "gas_points": n_gas,
                "gas_velocities": [r["velocity"] for r in gas], "gas_damping": [r["damping"] for r in gas],
                "liquid_slope": liquid_slope, "liquid_points": n_liquid,
                "lowest_damping": None if lowest is None else lowest["damping"],
                "lowest_at": None if lowest is None else lowest["velocity"],
                "mismatch_max": max(mismatch, default=None),
                "mismatch_median": float(np.median(mismatch)) if mismatch else None,
                "glass_points": len(glass),
                "glass_damping": [min((r["damping"] for r in glass), default=None),
                                  max((r["damping"] for r in glass), default=None)],
                "glass_steady": sum(r["power_mismatch"] <= max_mismatch for r in glass),
                "deepest_contact": max((r["max_overlap"] for r in ok), default=None),
                "steps": float(np.nansum([r["steps"] for r in sel])),
            })
    return out


def wall_seconds(rows):
    """The wall time of ``rows``: each batch once (its members share its ``wall_seconds``)."""
    return float(sum({r["wall_seconds"] for r in rows if math.isfinite(r.get("wall_seconds", math.nan))}))


def _ratios(pairs):
    x = np.asarray([a["damping"] / b["damping"] for a, b in pairs])
    if not len(x):
        return {"points": 0, "median": None, "low": None, "high": None}
    return {"points": len(x), "median": float(np.median(x)), "low": float(x.min()), "high": float(x.max())}


def compare(rows, reference, *, max_mismatch=common.STEADY_MISMATCH):
    """One dict per (frequency, protocol) that both runs hold: b / b_reference over the points
    (same velocity) ok and steady in both, at Gamma >= 1 (``fluid``) and below (``glass``);
    the points that stopped in one run only; the steps and wall seconds of each run."""
    out = []
    for f in sorted({r["frequency"] for r in rows}):
        for protocol in ("slow", "fast"):
            mine = [r for r in rows if r["frequency"] == f and r["protocol"] == protocol]
            ref = [r for r in reference if common.same(r["frequency"], f) and r["protocol"] == protocol]
            if not mine or not ref:
                continue
            by_v = {round(r["velocity"], 6): r for r in ref}
            pairs = [(a, by_v[round(a["velocity"], 6)]) for a in mine if round(a["velocity"], 6) in by_v]

            def steady(r):
                return r["status"] == "ok" and r["power_mismatch"] <= max_mismatch

            both = [(a, b) for a, b in pairs if steady(a) and steady(b)]
            out.append({
                "frequency": f, "protocol": protocol, "matched": len(pairs),
                "fluid": _ratios([(a, b) for a, b in both if b["gamma"] >= 1.0]),
                "glass": _ratios([(a, b) for a, b in both if b["gamma"] < 1.0]),
                "stopped_here_only": [a["velocity"] for a, b in pairs if a["status"] != "ok" and b["status"] == "ok"],
                "stopped_there_only": [a["velocity"] for a, b in pairs if a["status"] == "ok" and b["status"] != "ok"],
                "steps": float(np.nansum([r["steps"] for r in mine])),
                "steps_reference": float(np.nansum([r["steps"] for r in ref])),
                "wall_seconds": wall_seconds(mine), "wall_seconds_reference": wall_seconds(ref),
            })
    return out


def compare_line(c) -> str:
    def part(name):
        r = c[name]
        return (f"{name} b/b_ref median {_g(r['median'], 3)} ({_g(r['low'], 3)}-{_g(r['high'], 3)}) "
                f"over {r['points']}")

    def vs(xs):
        return ",".join(f"{v:.0f}" for v in xs) or "none"

    return (f"{c['frequency']:g} Hz {c['protocol']}: {c['matched']} points matched; {part('fluid')}; {part('glass')}"
            f"; stopped here only: {vs(c['stopped_here_only'])}, there only: {vs(c['stopped_there_only'])}"
            f"; steps {c['steps']:.3g} against {c['steps_reference']:.3g}"
            f"; wall {c['wall_seconds']:.0f} s against {c['wall_seconds_reference']:.0f} s")


def _g(x, digits=3):
    return "-" if x is None else f"{x:.{digits}g}"


def line(s) -> str:
    gas = ", ".join(f"{v:.0f}" for v in sorted(s["gas_velocities"]))
    return (f"{s['frequency']:g} Hz {s['protocol']}: {s['ok']}/{s['points']} ok"
            + (f", stopped from {s['stopped_from']:.0f} cm/s ({s['stopped']})" if s["stopped"] else "")
            + f"; gas slope {_g(s['gas_slope'], 2)} over {s['gas_points']} ({gas} cm/s)"
            + f"; liquid slope {_g(s['liquid_slope'], 2)} over {s['liquid_points']}"
            + f"; lowest b {_g(s['lowest_damping'])} at {_g(s['lowest_at'])} cm/s"
            + f"; mismatch max {_g(s['mismatch_max'], 2)}, median {_g(s['mismatch_median'], 2)}"
            + f"; Gamma < 1: {s['glass_points']} points, b {_g(s['glass_damping'][0])}-{_g(s['glass_damping'][1])}"
            + f" 1/s, {s['glass_steady']} steady"
            + f"; deepest contact {_g(s['deepest_contact'], 2)}"
            + f"; {s['steps']:.3g} steps")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("csv", help="a CSV written by experiments/fig3.py")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of lines")
    p.add_argument("--max-mismatch", type=float, default=common.STEADY_MISMATCH,
                   help="steady points: power mismatch at most this (default 0.1)")
    p.add_argument("--against", metavar="REF.csv", help="compare with another run's fig3 CSV, point by point")
    args = p.parse_args(argv)
    rows = _read(args.csv)
    if args.against:
        ref = _read(args.against)
        table = compare(rows, ref, max_mismatch=args.max_mismatch)
        if args.json:
            print(json.dumps(table, indent=1))
        else:
            for c in table:
                print(compare_line(c))
            if not table:
                print(f"{args.csv} and {args.against} share no frequency and protocol")
        return 0
    table = summarize(rows, max_mismatch=args.max_mismatch)
    if args.json:
        print(json.dumps(table, indent=1))
    else:
        for s in table:
            print(line(s))
    return 0


def _read(path):
    if not os.path.isfile(path):
        common.usage_error(f"no such file: {path}")
    try:
        rows = common.read_csv(path)
    except (TypeError, ValueError, UnicodeDecodeError, csv.Error) as e:
        common.usage_error(f"{path} is not a fig3 CSV ({e})")
    missing = {"frequency", "protocol", "velocity", "damping", "status", "power_mismatch", "gamma"} - set(
        rows[0] if rows else ())
    if missing:
        common.usage_error(f"{path} is not a fig3 CSV (missing columns: {', '.join(sorted(missing))})")
    return rows


if __name__ == "__main__":
    sys.exit(main())
