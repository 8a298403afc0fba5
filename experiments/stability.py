"""Where each integrator fails: the largest stable dt against impact speed, and the symptom.

Four measurements (CGS units; t_c is the undamped Hertz contact time of the pair at the impact
speed, granjax.build.hertz_contact_time):

1. linear: the stability limit omega dt of each scheme on the linearised contact
   x'' = -omega^2 x - 2 zeta omega x' (the spectral radius of its one-step matrix, computed
   from the scheme's own predict/correct functions), for zeta = 0 to 0.1 (this material's grain
   contacts have zeta ~ 0.005 to 0.01 at the peak of a collision, the backstop's ~0.075).
2. collisions: head-on binary collisions of the lightest pairs of the paper's scene (grains of
   R = 0.6 against each other, and against a wall disk of R = 1 held fixed), at impact speeds
   from 1 to 4443 cm/s (the paper's strongest drive plans for 2 A omega + sqrt(2 g L) = 4443),
   for dt / t_c on a grid from 0.02 to 4 and 8 phases of the first contact within a step,
   with the paper's damping and without. A collision fails when a position or velocity is not
   finite ("nan"), the disks come within a tenth of their contact distance of each other or
   pass through ("overlap", granjax's fault_overlap = 0.9), or the restitution is off the
   closed form (Pade, SPEC) by more than 0.01 of the impact speed ("energy gain" above,
   "energy loss" below). The largest stable dt is the largest grid dt below which no phase of
   any grid dt fails. The pair sits near x = 95 cm in a box of 100 cm: float32 positions there
   are spaced 7.6e-6 cm.
3. float32 time and drive phase: time = step * dt (granjax.simulate.time_of) and sin(omega t) in
   float32 against float64, over the steps of the paper's runs (60 cycles) and of long runs.
4. float32 positions: a free grain at x = 95 cm moving at speed v for 2000 steps at the
   automatic dt of the paper's point with the longest step (f = 2.5 Hz, A omega = 1 cm/s): the
   displacement against v t; and head-on collisions of two R = 0.6 grains (paper damping) meeting
   at x = 5, 50 and 95 cm at the automatic dt of f = 20 Hz, A omega = 600 cm/s, float32 against
   float64: the restitution against the closed form.

Writes <out-dir>/stability.csv (one row per integrator, dtype, pair, damping and impact speed),
stability.png (the map), stability.json (everything, the linear limits and the float32 checks
too).

    python experiments/stability.py --quick      # CI-sized: 2 impact speeds (about 30 s, mostly compiling)
    python experiments/stability.py              # the full map (about 45 s to a minute on 2 cores)

This file holds measurements 1, 3 and 4, the output and the command; the collisions (2) are in
stability_collisions.py.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

import numpy as np

if not __package__:  # run as a file: the repository root on the path, for the experiments package
    sys.path.append(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments import results_path  # noqa: E402
from experiments.stability_collisions import BOX, INTEGRATORS, collision_map, float32_collision_check  # noqa: E402

DEFAULT_OUT_DIR = results_path()
# the strongest impact the automatic dt plans for at the paper's drives: 2 A omega + sqrt(2 g L)
# at A omega = 2000 cm/s. (Beyond ~5000 cm/s two R = 0.6 grains pass through each other in the
# exact solution: xi_max > R1 + R2.)
MAX_IMPACT = 2 * 2000.0 + math.sqrt(2 * 981.0 * 100.0)

FULL = dict(speeds=list(np.geomspace(1.0, MAX_IMPACT, 12)), ratios=40, phases=8, dtypes=["float64", "float32"])
QUICK = dict(speeds=[10.0, MAX_IMPACT], ratios=16, phases=4, dtypes=["float64", "float32"])

CSV_COLUMNS = (
    "integrator", "dtype", "pair", "damping", "speed", "contact_time", "linear_bound_ratio",
    "largest_stable_ratio", "first_failing_ratio", "symptom", "largest_surviving_ratio", "hard_symptom",
    "largest_accurate_ratio", "accuracy_symptom",
    "auto_ratio", "margin", "accuracy_margin", "restitution_reference", "restitution_error_at_auto",
)


# --- 1. linear stability ---------------------------------------------------------------


def one_step_matrices(name, hs, zeta):
    """The one-step matrices of scheme ``name`` on x'' = -x - 2 zeta x' at dt = h (omega = 1)
    for each h in ``hs``, on the state (x, v, a[, x''', x'''', x''''']); the damping read as
    the scheme reads it (at its evaluation point)."""
    import jax
    import jax.numpy as jnp

    from granjax.integrators import SCHEMES, Kinematics

    scheme = SCHEMES[name]
    zero = jnp.zeros(1)

    def step(y, h):
        k = Kinematics(position=y[0:1], velocity=y[1:2], spin=zero, accel=y[2:3], spin_accel=zero)
        extra = scheme.init(k)
        if extra != ():
            extra = extra._replace(jerk=y[3:4], snap=y[4:5], crackle=y[5:6])
        k_eval, _ = scheme.predict(k, extra, h)
        a_new = -k_eval.position - 2.0 * zeta * k_eval.velocity
        k1, extra1 = scheme.correct(k, extra, k_eval, a_new, zero, h)
        out = [k1.position, k1.velocity, a_new]
        if extra1 != ():
            out += [extra1.jerk, extra1.snap, extra1.crackle]
        return jnp.concatenate(out)

    n = 6 if name == "gear" else 3
    jac = jax.jit(jax.vmap(jax.jacfwd(step), in_axes=(None, 0)))
    return np.asarray(jac(jnp.zeros(n, jnp.float64), jnp.asarray(hs, jnp.float64)))


def spectral_radius(name, h, zeta):
    return float(np.max(np.abs(np.linalg.eigvals(one_step_matrices(name, [h], zeta)[0]))))


def linear_limits(zetas=(0.0, 0.005, 0.01, 0.05, 0.1), growth=1e-3):
    """Per scheme and zeta: the largest omega dt with |rho| <= 1 + 1e-9 from 0 up, and the
    largest with |rho| <= 1 + ``growth`` (a weak growth per step that a collision of a few
    tens of steps does not feel)."""
    hs = np.round(np.arange(0.005, 2.2, 0.005), 4)
    out = {}
    for name in INTEGRATORS:
        for zeta in zetas:
            rho = np.max(np.abs(np.linalg.eigvals(one_step_matrices(name, hs, zeta))), axis=-1)

            def last_below(limit):
                bad = np.where(rho > 1.0 + limit)[0]
                return float(hs[bad[0] - 1]) if len(bad) and bad[0] > 0 else float(hs[-1])

            out[f"{name}/{zeta:g}"] = dict(integrator=name, zeta=zeta, strict=last_below(1e-9),
                                           weak=last_below(growth))
    return out




# --- 3. float32 time and drive phase -------------------------------------------------------


def drive_phase_check(cycles_list=(60, 1_000, 10_000), frequencies=(2.5, 5.0, 10.0, 20.0, 40.0, 80.0)):
    """Error of the float32 drive, sin(omega t) with t = float32(step) * float32(dt), against
    float64, over the last cycle of runs of ``cycles`` cycles at the automatic dt of the paper's
    points with the most steps per cycle (A omega = 2000 cm/s) and the fewest (1 cm/s)."""
    import jax.numpy as jnp

    from granjax import paper_scene

    rows = []
    for f in frequencies:
        for velocity in (1.0, 2000.0):
            scene = paper_scene(frequency=f, velocity=velocity, n_grains=1, dtype="float32", allow_coarse_float32=True)
            spc = scene.steps_per_cycle
            omega = 2 * math.pi * f
            dt64 = (2 * math.pi / omega) / spc
            for cycles in cycles_list:
                n = cycles * spc
                steps = np.arange(max(0, n - spc), n + 1, max(1, spc // 2000), dtype=np.int64)
                t32 = jnp.asarray(steps.astype(np.int32)).astype(jnp.float32) * jnp.float32(dt64)
                s32 = np.asarray(jnp.sin(jnp.float32(omega) * t32), np.float64)
                t64 = steps * dt64
                s64 = np.sin(omega * t64)
                rows.append(dict(frequency=f, velocity=velocity, steps_per_cycle=spc, cycles=cycles,
                                 steps=int(n), max_time_error=float(np.max(np.abs(np.asarray(t32, np.float64) - t64))),
                                 max_phase_error=float(np.max(np.abs(np.asarray(t32, np.float64) - t64)) * omega),
                                 max_drive_error=float(np.max(np.abs(s32 - s64))),
                                 step_exact_in_float32=bool(n < 2**24)))
    return rows


# --- 4. float32 positions ------------------------------------------------------------------


def position_check(speeds=(0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0), x0=95.0, log=print):
    """A free grain (no gravity, no walls) at x0 moving at v for one cycle at the automatic dt of
    the paper's points with the largest dt (f = 2.5 Hz, A omega = 1 cm/s): the relative error of
    its displacement, float32 against the exact v t, for each integrator."""
    import jax
    import jax.numpy as jnp

    import granjax as gj
    from granjax import simulate as sim

    dt = float(gj.paper_scene(frequency=2.5, velocity=1.0, n_grains=1, dtype="float32",
                              allow_coarse_float32=True).params.dt)
    n = 2000
    rows = []
    for integrator in INTEGRATORS:
        for dtype in ("float32", "float64"):
            scene = gj.make_scene([[x0, 50.0]], [0.6], [[0.0, 0.0]], box_side=BOX, walls=False, gravity=False,
                                  friction=False, neighbors="all_pairs", dtype=dtype, integrator=integrator, dt=dt)
            s0 = sim.init_state(scene)
            def moved(v, scene=scene, s0=s0):
                s = s0.replace(velocity=s0.velocity.at[0, 0].set(v))
                return sim.rollout(scene.config, scene.params, s, n).position[0, 0]

            fn = jax.jit(jax.vmap(moved))
            x = np.asarray(fn(jnp.asarray(speeds, scene.config.jnp_dtype)), np.float64)
            x_start = float(np.asarray(s0.position[0, 0], np.float64))
            for v, xv in zip(speeds, x):
                exact = v * n * dt
                rows.append(dict(integrator=integrator, dtype=dtype, x0=x0, dt=dt, steps=n, speed=v,
                                 step_displacement=v * dt, spacing=float(np.spacing(np.float32(x0))),
                                 relative_error=float((xv - x_start) / exact - 1.0)))
    for r in rows:
        if r["integrator"] == "verlet":
            log(f"positions {r['dtype']} v = {r['speed']:g} cm/s: {r['step_displacement']:.3g} cm a step "
                f"({r['step_displacement'] / r['spacing']:.3g} spacings), "
                f"displacement error {r['relative_error']:+.2e}")
    return rows


# --- output ----------------------------------------------------------------------------------


def plot_map(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    integrators = sorted({r["integrator"] for r in rows}, key=INTEGRATORS.index)
    fig, axes = plt.subplots(2, len(integrators), figsize=(4.6 * len(integrators), 7.6), sharey=True, sharex=True,
                             squeeze=False)
    markers = {"": "o", "energy gain": "^", "overlap": "s", "nan": "x"}
    colors = {("float64", "grain-grain"): "C0", ("float64", "grain-wall"): "C1",
              ("float32", "grain-grain"): "C2", ("float32", "grain-wall"): "C3"}
    floor = 1e-3
    panels = (("largest_stable_ratio", "symptom", "largest stable dt / t_c\n(finite, no overlap, e <= 1.01)"),
              ("largest_surviving_ratio", "hard_symptom", "largest dt / t_c without\noverlap or NaN"))
    for row, (key, symptom_key, ylabel) in enumerate(panels):
        for ax, integrator in zip(axes[row], integrators):
            sub = []
            for (dtype, pair), color in colors.items():
                for damping, style in ((1, "-"), (0, ":")):
                    sub = [r for r in rows if (r["integrator"], r["dtype"], r["pair"], r["damping"]) ==
                           (integrator, dtype, pair, damping)]
                    if not sub:
                        continue
                    y = [max(r[key], floor) for r in sub]
                    ax.plot([r["speed"] for r in sub], y, style, color=color, lw=1,
                            label=f"{pair}, {dtype}" if damping else None)
                    for r, yy in zip(sub, y):
                        ax.plot(r["speed"], yy, markers.get(r[symptom_key], "o"), color=color, ms=4, mfc="none")
            bound = rows[[r["integrator"] for r in rows].index(integrator)]["linear_bound_ratio"]
            ax.axhline(bound, color="k", lw=0.8, ls="--", label="stability bound (refused above)")
            ax.axhline(1 / 50, color="k", lw=0.8, ls="-.", label="automatic dt = t_c / 50")
            ax.set_xscale("log")
            ax.set_yscale("log")
            if row == 0:
                ax.set_title(integrator)
            else:
                ax.set_xlabel("impact speed (cm/s)")
        axes[row][0].set_ylabel(ylabel)
    handles = [plt.Line2D([], [], ls="", marker=m, color="k", mfc="none", label=s or "(none within dt <= 4 t_c)")
               for s, m in markers.items()]
    axes[0][-1].legend(fontsize=7, loc="lower right")
    axes[1][0].legend(handles=handles, title="symptom at the next dt", fontsize=7, title_fontsize=7,
                      loc="lower left")
    fig.suptitle("Head-on impacts of the lightest pairs (R = 0.6 on 0.6, and on a fixed R = 1 wall disk) at x = 95 cm: "
                 "solid = paper damping, dotted = undamped; 1e-3 = fails at every dt", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(rows, path):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="CI-sized: 2 impact speeds, 16 dt ratios, 4 phases")
    p.add_argument("--integrators", nargs="+", choices=INTEGRATORS, default=list(INTEGRATORS))
    p.add_argument("--out-dir", default=DEFAULT_OUT_DIR)
    args = p.parse_args(argv)
    mode = QUICK if args.quick else FULL
    os.makedirs(args.out_dir, exist_ok=True)
    started = time.perf_counter()

    import jax

    jax.config.update("jax_enable_x64", True)  # the script's own setting: float64 scenes and ledgers

    linear = linear_limits() if not args.quick else {}
    for k, v in linear.items():
        print(f"linear {k}: stable for omega dt <= {v['strict']:.3g} (|rho| - 1 < 1e-3 up to {v['weak']:.3g})",
              flush=True)
    rows = collision_map(args.integrators, mode["dtypes"], mode["speeds"], mode["ratios"], mode["phases"],
                         log=lambda s: print(s, flush=True))
    phase_rows = drive_phase_check(cycles_list=(60,) if args.quick else (60, 1_000, 10_000),
                                   frequencies=(2.5, 80.0) if args.quick else (2.5, 5.0, 10.0, 20.0, 40.0, 80.0))
    for r in phase_rows:
        print(f"drive float32 f = {r['frequency']:g} Hz, A omega = {r['velocity']:g}, {r['cycles']} cycles "
              f"({r['steps']} steps): time error {r['max_time_error']:.2e} s, phase {r['max_phase_error']:.2e} rad, "
              f"sin {r['max_drive_error']:.2e}", flush=True)
    f32_speeds = (1.0, 10.0, 100.0) if args.quick else (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
    f32_rows = float32_collision_check(speeds=f32_speeds,
                                       positions=(50.0, 95.0) if args.quick else (5.0, 50.0, 95.0),
                                       log=lambda s: print(s, flush=True))
    pos_rows = position_check(speeds=(0.3, 3.0, 30.0) if args.quick else (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0),
                              log=lambda s: print(s, flush=True))

    csv_path = os.path.join(args.out_dir, "stability.csv")
    png_path = os.path.join(args.out_dir, "stability.png")
    json_path = os.path.join(args.out_dir, "stability.json")
    write_csv(rows, csv_path)
    plot_map(rows, png_path)
    with open(json_path, "w") as fh:
        json.dump(dict(mode="quick" if args.quick else "full", linear=linear, collisions=rows,
                       drive_phase=phase_rows, positions=pos_rows,
                       float32_collisions=f32_rows,
                       seconds=time.perf_counter() - started), fh, indent=1)
    print(f"stability: wrote {csv_path}, {png_path}, {json_path} in {time.perf_counter() - started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
