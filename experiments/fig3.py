"""Fig. 3 of Saluena, Poeschel and Esipov (1999): the damping b over A omega and over Gamma.

f = 2.5, 5, 10, 20, 40, 80 Hz; A omega from 2000 cm/s down to 1 cm/s, divided by 1.2 per
point; both protocols: fast cooling (every point from the same fluidized start) and slow
cooling (each point from the end of the last); 30 cycles discarded, 30 averaged. Then the
paper's laws are fitted (:func:`granjax.fit.fit_laws`): b = C_g A omega / L on the gas
branch, b = C_l g / (A omega) on the liquid branch, and the minimum of their sum.

Writes <out-dir>/fig3.h5, fig3.csv, fig3a.png (b over A omega, with the fitted lines),
fig3b.png (b over Gamma) and fig3_fit.json: C_g, C_l, minimum_velocity (cm/s),
critical_velocity (the onset of convection from <out-dir>/fig2.csv when it is there, else
null), power_mismatch_max (the largest |P_walls - P_diss| / P_diss over the points with
Gamma > 1), their bootstrap uncertainties, and "variants": {} for later model variants.

    python experiments/fig3.py --quick            # seconds: 60 grains, 1 + 1 cycles, 3 points x 2 protocols
    python experiments/fig3.py                    # the paper's grid (long: hundreds of points)
"""
from __future__ import annotations

import json
import math
import os
import statistics
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402
from experiments import fig2  # noqa: E402

from granjax.constants import GRAVITY, PAPER_BOX  # noqa: E402

FULL = dict(frequencies=[2.5, 5.0, 10.0, 20.0, 40.0, 80.0], velocities=None, discard=30.0, average=30.0,
            grains=500, start_velocity=2000.0, stop_velocity=1.0)
# 400 and 333 cm/s lie on the gas branch, 278 cm/s on the liquid branch (sqrt(L g) = 313 cm/s)
QUICK = dict(frequencies=[40.0], velocities=[400.0, 400.0 / 1.2, 400.0 / 1.44], discard=1.0, average=1.0,
             grains=60, start_velocity=400.0, stop_velocity=270.0)
BOX_SIDE = PAPER_BOX  # cm, the paper scene's L


MAX_MISMATCH = common.STEADY_MISMATCH  # a point enters the fit only when steady


def fit_points(rows, *, protocols=("fast", "slow"), n_boot=200, seed=0, max_mismatch=MAX_MISMATCH):
    """fit_laws over the ok points of the chosen protocols; the error message if it fails.

    Eq. (4) is a steady-state rate: where the power the walls put in and the power the contacts
    dissipate differ by more than ``max_mismatch`` the bed is still relaxing from its start
    (measured: slow drives after 10 cycles from the fluidized start), and b there measures that
    relaxation, not the damper; such points are left out of the fit (they stay in the tables).
    """
    from granjax.fit import FitError, fit_laws

    sel = [r for r in rows if r["status"] == "ok" and r["protocol"] in protocols and r["damping"] > 0
           and (max_mismatch is None or r["power_mismatch"] <= max_mismatch)]
    if not sel:
        return None, "no successful points to fit"
    try:
        fit = fit_laws([r["velocity"] for r in sel], [r["damping"] for r in sel],
                       gamma=[r["gamma"] for r in sel], L=BOX_SIDE, g=GRAVITY, n_boot=n_boot, seed=seed)
    except FitError as e:
        return None, str(e)
    return fit, None


def critical_from_fig2(out_dir, threshold):
    """(median over frequencies of (A omega)_cr, per-frequency dict, source path) from fig2.csv."""
    path = os.path.join(out_dir, "fig2.csv")
    if not os.path.exists(path):
        return None, {}, None
    per_f = fig2.critical_by_frequency(common.read_csv(path), threshold)
    found = [v for v in per_f.values() if v is not None]
    median = statistics.median(found) if found else None
    return median, {f"{f:g}": v for f, v in per_f.items()}, path


def power_mismatch_max(rows):
    values = [r["power_mismatch"] for r in rows
              if r["status"] == "ok" and r["gamma"] > 1 and math.isfinite(r["power_mismatch"])]
    return max(values) if values else None


def summary_json(rows, fit, fit_error, args):
    from granjax.fit import PAPER_C_G, PAPER_C_L, minimum_velocity

    critical, per_f, source = critical_from_fig2(args.out_dir, args.threshold)
    keys = ("C_g", "C_g_err", "C_l", "C_l_err", "minimum_velocity", "minimum_velocity_err", "minimum_damping",
            "n_gas", "n_liquid", "rule", "joint", "loss_gas", "loss_liquid")
    out = {k: (fit or {}).get(k) for k in keys}
    out.update(
        critical_velocity=critical,
        critical_velocity_by_frequency=per_f,
        critical_velocity_rule=f"walking down from the largest V / A omega, the last A omega with "
                               f"V >= {args.threshold:g} A omega, steady points "
                               f"(power mismatch <= {fig2.MAX_MISMATCH:g}; granjax.fit.critical_velocity)",
        critical_velocity_source=source,
        power_mismatch_max=power_mismatch_max(rows),
        power_mismatch_max_by_protocol={p: power_mismatch_max([r for r in rows if r["protocol"] == p])
                                        for p in args.protocols},
        fit_error=fit_error,
        fit_protocols=args.fit_protocols,
        fit_max_mismatch=args.max_mismatch,
        n_points=len(rows),
        n_failed=sum(r["status"] != "ok" for r in rows),
        mode=args.mode,
        frequencies=list(args.frequencies),
        protocols=list(args.protocols),
        cycles={"discard": args.discard, "average": args.average},
        units={"velocity": "cm/s", "damping": "1/s"},
        paper={"C_g": PAPER_C_G, "C_l": PAPER_C_L,
               "minimum_velocity": minimum_velocity(PAPER_C_G, PAPER_C_L, BOX_SIDE, GRAVITY)},
        variants={},
    )
    return out


def main(argv=None):
    p = common.parser(__doc__.splitlines()[0], quick=QUICK, full=FULL)
    p.add_argument("--start-velocity", type=float, help="largest A omega when --velocities is not given (full: 2000)")
    p.add_argument("--stop-velocity", type=float, help="smallest A omega, reached by dividing by --factor (full: 1)")
    p.add_argument("--factor", type=float, default=1.2, help="ratio of successive A omega (default 1.2)")
    p.add_argument("--protocols", nargs="+", choices=("fast", "slow"), default=["fast", "slow"],
                   help="which cooling protocols to run (default both)")
    p.add_argument("--fit-protocols", nargs="+", choices=("fast", "slow"), default=["fast", "slow"],
                   help="points of which protocols the fit uses (default both)")
    p.add_argument("--threshold", type=float, default=fig2.THRESHOLD,
                   help="onset of convection read from fig2.csv: V >= threshold * A omega, steady points "
                        f"(default {fig2.THRESHOLD:g})")
    p.add_argument("--n-boot", type=int, default=200, help="bootstrap resamples of the fit (default 200)")
    p.add_argument("--max-mismatch", type=float, default=MAX_MISMATCH,
                   help="fit only points whose two dissipation estimates agree within this (default 0.1: "
                        "steady state)")
    args = common.resolve(p.parse_args(argv), quick=QUICK, full=FULL)
    if args.velocities is None:
        args.velocities = common.velocity_grid(args.start_velocity, args.stop_velocity, args.factor)
    total = len(args.frequencies) * len(args.velocities) * len(args.protocols)
    rec = common.Recorder(args.out_dir, "fig3", args, total)
    print(f"fig3 ({args.mode}): {total} points ({', '.join(args.protocols)} cooling), {args.grains} grains, "
          f"{args.discard:g} + {args.average:g} cycles", flush=True)
    # both protocols in one pass of the sweep engine: the fast points keep a core busy while the
    # longest slow chain (2.5 Hz, about a quarter of the figure) runs
    common.run_protocols(rec, args, args.frequencies, args.velocities,
                         [p for p in ("fast", "slow") if p in args.protocols])

    fit, fit_error = fit_points(rec.rows, protocols=tuple(args.fit_protocols), n_boot=args.n_boot, seed=args.seed,
                                max_mismatch=args.max_mismatch)
    if fit is not None:
        print(f"fig3: fit C_g = {fit['C_g']:.3g} +- {fit['C_g_err']:.2g} ({fit['n_gas']} gas points), "
              f"C_l = {fit['C_l']:.3g} +- {fit['C_l_err']:.2g} ({fit['n_liquid']} liquid points), "
              f"minimum at A omega = {fit['minimum_velocity']:.4g} cm/s (paper: C_g = 0.1, C_l = 0.45, 664 cm/s)",
              flush=True)
    else:
        print(f"fig3: no fit: {fit_error}", flush=True)
    json_path = os.path.join(args.out_dir, "fig3_fit.json")
    summary = summary_json(rec.rows, fit, fit_error, args)
    if os.path.exists(json_path):  # keep what experiments/variants.py wrote there
        with open(json_path) as fh:
            previous = json.load(fh)
        for key in ("variants", "variants_setup"):
            if previous.get(key):
                summary[key] = previous[key]
    common.write_json(json_path, summary)

    from granjax import plot

    png_a = os.path.join(args.out_dir, "fig3a.png")
    png_b = os.path.join(args.out_dir, "fig3b.png")
    plot.damping(rec.rows, png_a, x="velocity", fit=fit, L=BOX_SIDE, g=GRAVITY)
    plot.damping(rec.rows, png_b, x="gamma", fit=fit, L=BOX_SIDE, g=GRAVITY)
    common.finish(rec, [json_path, png_a, png_b])
    return 0


if __name__ == "__main__":
    sys.exit(main())
