"""Which reading of the paper reproduces its magnitudes? b(A omega) at f = 20 Hz for each
named scene variant (granjax.build.VARIANTS), fast cooling, and the paper's laws fitted to each.

Variants (scene options, never constants tuned to match): "literal" (eqs. 1-3 as printed),
"shear_without_meff" (F_S = gamma_S v_rel, gamma_S = 30 g/s), "smooth_walls" (flat walls, no
wall disks), "fill_20" (606 grains: the 20 % filling the paper quotes). The velocity frame and
the normalisation of eq. (4) are readings of the observable, not of the scene: every point
reports b in both frames (``damping``, ``damping_lab_frame``).

Writes <out-dir>/variants.csv (every point of every variant), variants.png (b against A omega,
one colour per variant, the paper's lines) and the "variants" entry of <out-dir>/fig3_fit.json
(C_g, C_l, minimum_velocity per variant, plus the same fit of the lab-frame b), keeping the
rest of that file.

    python experiments/variants.py --quick     # seconds
    python experiments/variants.py             # 500 grains, 10 + 10 cycles, 15 velocities per variant
"""
from __future__ import annotations

import json
import math
import os
import sys

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import common  # noqa: E402
from experiments import fig3  # noqa: E402

VARIANT_NAMES = ("literal", "shear_without_meff", "smooth_walls", "fill_20")
FULL = dict(frequencies=[20.0], velocities=[2000.0 / 1.44**k for k in range(15)], discard=10.0, average=10.0,
            grains=500)
QUICK = dict(frequencies=[40.0], velocities=[400.0, 278.0], discard=1.0, average=1.0, grains=40)


def main(argv=None):
    p = common.parser(__doc__.splitlines()[0], quick=QUICK, full=FULL)
    p.add_argument("--variants", nargs="+", choices=VARIANT_NAMES, default=list(VARIANT_NAMES))
    p.add_argument("--max-mismatch", type=float, default=fig3.MAX_MISMATCH,
                   help="fit only steady points (two dissipation estimates within this; default 0.1)")
    p.add_argument("--refit", action="store_true",
                   help="no simulation: refit and redraw from <out-dir>/variants.csv")
    args = common.resolve(p.parse_args(argv), quick=QUICK, full=FULL)
    total = len(args.variants) * len(args.frequencies) * len(args.velocities)
    rec = common.Recorder(args.out_dir, "variants", args, total)
    results = {}
    all_rows = []
    stored = common.read_csv(os.path.join(args.out_dir, "variants.csv")) if args.refit else None
    for variant in args.variants:
        args.variant = variant
        if stored is not None:
            rows = [r for r in stored if r["variant"] == variant]
        else:
            rows = common.run_points(rec, args, args.frequencies, args.velocities, "fast")
        for r in rows:
            r["variant"] = variant
        all_rows += rows
        fit, err = fig3.fit_points(rows, protocols=("fast",), n_boot=100, seed=args.seed,
                                   max_mismatch=args.max_mismatch)
        lab_rows = [dict(r, damping=r["damping_lab_frame"]) for r in rows]
        fit_lab, err_lab = fig3.fit_points(lab_rows, protocols=("fast",), n_boot=100, seed=args.seed,
                                           max_mismatch=args.max_mismatch)
        ok = [r for r in rows if r["status"] == "ok"]
        at600 = min(ok, key=lambda r: abs(math.log(r["velocity"] / 600.0)), default=None)
        results[variant] = {
            "C_g": (fit or {}).get("C_g"), "C_l": (fit or {}).get("C_l"),
            "minimum_velocity": (fit or {}).get("minimum_velocity"), "fit_error": err,
            "lab_frame": {"C_g": (fit_lab or {}).get("C_g"), "C_l": (fit_lab or {}).get("C_l"),
                          "minimum_velocity": (fit_lab or {}).get("minimum_velocity"), "fit_error": err_lab},
            "b_near_600": None if at600 is None else {"velocity": at600["velocity"], "damping": at600["damping"],
                                                       "damping_lab_frame": at600["damping_lab_frame"]},
            "n_ok": len(ok), "n_failed": len(rows) - len(ok),
            "n_fitted": sum(r["power_mismatch"] <= args.max_mismatch for r in ok),
        }
        print(f"variants: {variant}: C_g = {results[variant]['C_g']}, C_l = {results[variant]['C_l']}, "
              f"minimum at {results[variant]['minimum_velocity']} cm/s; {len(ok)} ok", flush=True)
    path = os.path.join(args.out_dir, "fig3_fit.json")
    data = {}
    if os.path.exists(path):
        with open(path) as fh:
            data = json.load(fh)
    data["variants"] = results
    data["variants_setup"] = {"frequencies": args.frequencies, "discard": args.discard, "average": args.average,
                              "grains": args.grains, "protocol": "fast", "mode": args.mode,
                              "fit_max_mismatch": args.max_mismatch}
    common.write_json(path, data)
    if stored is not None:
        rec.rows = all_rows
    from granjax import plot

    png = os.path.join(args.out_dir, "variants.png")
    plot.variants(all_rows, png)
    common.finish(rec, [path, png])
    return 0


if __name__ == "__main__":
    sys.exit(main())
