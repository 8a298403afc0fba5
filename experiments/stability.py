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

DEFAULT_OUT_DIR = results_path()
INTEGRATORS = ("verlet", "gear", "euler")
PAIRS = {"grain-grain": (0.6, 0.6, False), "grain-wall": (0.6, 1.0, True)}  # R1, R2, R2 fixed
FAIL_RESTITUTION = 0.01  # |e - e_ref| above this fails
FAULT_OVERLAP = 0.9  # granjax.Config.fault_overlap
BOX = 100.0
X_CONTACT = 95.0  # where the disks meet (cm): float32 spacing there is 7.6e-6 cm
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


# --- 2. binary collisions ----------------------------------------------------------------


def pair_constants(r1, r2, fixed, density=2.0, modulus=7.5e7):
    m1 = density * math.pi * r1**2
    m2 = density * math.pi * r2**2
    m_eff = m1 if fixed else m1 * m2 / (m1 + m2)
    r_eff = r1 * r2 / (r1 + r2)
    return m1, m2, m_eff, r_eff


def restitution_reference(m_eff, r_eff, speed, gamma_n, modulus=7.5e7):
    """The clipped-force restitution of a head-on viscoelastic Hertz impact (SPEC: Pade [1/4]
    of Mueller and Poeschel 2011, good to 5e-5 for e > 0.89)."""
    if gamma_n == 0:
        return 1.0
    k = (2.0 / 3.0) * modulus * math.sqrt(r_eff)
    d = 1.5 * gamma_n / modulus * (k / m_eff) ** 0.4 * speed**0.2
    x = math.sqrt(d)
    return (1 + 0.501086 * x) / (1 + 0.501086 * x + 1.15345 * x**2 + 0.577977 * x**3 + 0.532178 * x**4)


def collision_batch(integrator, dtype, pair, speeds, ratios, phases, gammas, *, x_contact=X_CONTACT, dt=None):
    """Every (speed, ratio, phase, gamma_n) collision in one vmapped run: dt = ratio * t_c(speed),
    or the given ``dt`` (s) for every speed when ``ratios`` is None; the disks meet near
    x = ``x_contact``.

    Returns a dict of arrays of shape (len(speeds), len(ratios), len(phases), len(gammas)):
    restitution, max_overlap (largest xi / (R1 + R2) at the force evaluations), finite,
    passed (the disks went through each other), separated (the contact ended)."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    import granjax as gj
    from granjax import simulate as sim
    from granjax.build import hertz_contact_time

    r1, r2, fixed = PAIRS[pair]
    m1, m2, m_eff, r_eff = pair_constants(r1, r2, fixed)
    if fixed:
        m2 = 1e12 * m1  # a wall disk: held in place
    contact = r1 + r2
    x2 = x_contact + r2
    pos = np.array([[x2 - contact - 1.0, 50.0], [x2, 50.0]])
    scene = gj.make_scene(pos, [r1, r2], np.zeros((2, 2)), mass=[m1, m2], box_side=BOX, walls=False,
                          gravity=False, friction=False, neighbors="all_pairs", dtype=dtype,
                          integrator=integrator, dt=1e-6, fault_overlap=FAULT_OVERLAP)
    state0 = sim.init_state(scene)
    f = np.dtype(dtype)

    fixed_dt = ratios is None
    if fixed_dt:
        ratios = [None]
    S, K, P, G = len(speeds), len(ratios), len(phases), len(gammas)
    speed = np.asarray(speeds, float)[:, None, None, None]
    t_c = np.vectorize(lambda v: hertz_contact_time(m_eff, r_eff, v, 7.5e7))(speed)
    dt = np.full((1, 1, 1, 1), float(dt)) if fixed_dt else np.asarray(ratios, float)[None, :, None, None] * t_c
    phase = np.asarray(phases, float)[None, None, :, None]
    gamma = np.asarray(gammas, float)[None, None, None, :]
    shape = (S, K, P, G)
    speed, t_c, dt, phase, gamma = (np.broadcast_to(a, shape).reshape(-1) for a in (speed, t_c, dt, phase, gamma))
    # first contact at (phase + 0.5) dt; then 3 contact times and two steps more
    gap = (phase + 0.5) * dt * speed
    n_steps = np.ceil((phase + 0.5 + 2.0) + 3.0 * t_c / dt).astype(np.int32)
    # disk 1 moves, disk 2 at rest (a wall disk, or a grain: the frame is irrelevant to e)
    x1 = x2 - contact - gap
    position = np.zeros((len(speed), 2, 2))
    position[:, 0, 0], position[:, 0, 1] = x1, 50.0
    position[:, 1, 0], position[:, 1, 1] = x2, 50.0
    velocity = np.zeros((len(speed), 2, 2))
    velocity[:, 0, 0] = speed
    if not fixed:  # centre-of-mass frame: both move, the pair meets near X_CONTACT
        velocity[:, 0, 0] = speed * m2 / (m1 + m2)
        velocity[:, 1, 0] = -speed * m1 / (m1 + m2)

    def one(dt_i, gamma_i, pos_i, vel_i, n_i):
        params = scene.params.replace(dt=dt_i, gamma_n=gamma_i)
        state = state0.replace(position=pos_i, velocity=vel_i)
        s = lax.fori_loop(0, n_i, lambda i, s: sim.step(scene.config, params, s), state)
        g = s.velocity[1, 0] - s.velocity[0, 0]
        d = s.position[1, 0] - s.position[0, 0]
        e = g / (vel_i[0, 0] - vel_i[1, 0])
        finite = jnp.all(jnp.isfinite(s.position)) & jnp.all(jnp.isfinite(s.velocity))
        return dict(restitution=e, max_overlap=s.max_overlap, finite=finite, passed=d < 0,
                    separated=d > contact)

    run = jax.jit(jax.vmap(one))
    out = run(jnp.asarray(dt, f), jnp.asarray(gamma, f), jnp.asarray(position, f), jnp.asarray(velocity, f),
              jnp.asarray(n_steps))
    return {k: np.asarray(v).reshape(shape) for k, v in out.items()}, t_c.reshape(shape)[:, 0, 0, 0]


def classify(out, e_ref):
    """Per (speed, ratio, gamma), over the phases: (hard, stability, accuracy) symptoms, "" when
    every phase is fine. Hard failures: "nan", "overlap" (within a tenth of the contact
    distance, or through). Stability fails on those or on "energy gain" (e > 1 +
    FAIL_RESTITUTION: the collision makes kinetic energy); accuracy on |e - e_ref| >
    FAIL_RESTITUTION ("energy gain" / "energy loss") or a contact that has not ended after
    3 t_c ("stuck"). ``e_ref``: (speeds, gammas)."""
    e = out["restitution"]
    ref = e_ref[:, None, None, :]
    nan = ~out["finite"]
    overlap = (out["max_overlap"] >= FAULT_OVERLAP) | out["passed"]
    gain = e > 1.0 + FAIL_RESTITUTION
    shape = e.shape[:2] + e.shape[3:]
    hard = np.full(shape, "", dtype=object)
    for name, flag in (("overlap", overlap), ("nan", nan)):
        hard = np.where(np.any(flag, axis=2), name, hard)  # the worst wins: nan > overlap
    stable = np.where(np.any(gain, axis=2) & (hard == ""), "energy gain", hard)
    accurate = np.full(shape, "", dtype=object)
    for name, flag in (("energy loss", e < ref - FAIL_RESTITUTION), ("energy gain", e > ref + FAIL_RESTITUTION),
                       ("stuck", ~out["separated"])):
        accurate = np.where(np.any(flag, axis=2), name, accurate)
    accurate = np.where(stable != "", stable, accurate)
    return hard, stable, accurate


def _largest_below_first(symptoms, ratios):
    """(largest ratio before the first failure, first failing ratio, its symptom)."""
    bad = np.where(symptoms != "")[0]
    if not len(bad):
        return float(ratios[-1]), math.nan, ""
    first = int(bad[0])
    return (float(ratios[first - 1]) if first else 0.0), float(ratios[first]), symptoms[first]


def collision_map(integrators, dtypes, speeds, n_ratios, n_phases, log=print):
    from granjax.integrators import STABILITY_LIMIT

    ratios = np.geomspace(0.02, 4.0, n_ratios)
    phases = np.arange(n_phases) / n_phases
    gammas = [700.0, 0.0]
    tc_omega = 2.943275 * math.sqrt(1.5 * 5.0 / 4.0)  # t_c omega_max of a Hertz impact (any pair, speed)
    rows = []
    for integrator in integrators:
        for dtype in dtypes:
            for pair, (r1, r2, fixed) in PAIRS.items():
                t0 = time.perf_counter()
                out, t_c = collision_batch(integrator, dtype, pair, speeds, ratios, phases, gammas)
                _, _, m_eff, r_eff = pair_constants(r1, r2, fixed)
                e_ref = np.array([[restitution_reference(m_eff, r_eff, v, g) for g in gammas] for v in speeds])
                hard, stable, accurate = classify(out, e_ref)
                auto = 1.0 / 50.0
                k_auto = int(np.argmin(np.abs(np.log(ratios / auto))))
                for i, v in enumerate(speeds):
                    for j, g in enumerate(gammas):
                        largest, first, symptom = _largest_below_first(stable[i, :, j], ratios)
                        survives, _, hard_symptom = _largest_below_first(hard[i, :, j], ratios)
                        accurate_ratio, _, accuracy_symptom = _largest_below_first(accurate[i, :, j], ratios)
                        err_auto = float(np.max(np.abs(out["restitution"][i, k_auto, :, j] - e_ref[i, j])))
                        rows.append(dict(
                            integrator=integrator, dtype=dtype, pair=pair, damping=int(g > 0), speed=float(v),
                            contact_time=float(t_c[i]), linear_bound_ratio=STABILITY_LIMIT[integrator] / tc_omega,
                            largest_stable_ratio=largest, first_failing_ratio=first, symptom=symptom,
                            largest_surviving_ratio=survives, hard_symptom=hard_symptom,
                            largest_accurate_ratio=accurate_ratio, accuracy_symptom=accuracy_symptom,
                            auto_ratio=auto, margin=largest / auto, accuracy_margin=accurate_ratio / auto,
                            restitution_reference=float(e_ref[i, j]),
                            restitution_error_at_auto=err_auto, auto_ratio_on_grid=float(ratios[k_auto]),
                        ))
                sub = [r for r in rows if r["integrator"] == integrator and r["dtype"] == dtype and r["pair"] == pair]
                worst = min(sub, key=lambda r: r["largest_stable_ratio"])
                acc = min(sub, key=lambda r: r["largest_accurate_ratio"])
                log(f"collisions {integrator:6s} {dtype} {pair:11s}: largest stable dt/t_c "
                    f"{worst['largest_stable_ratio']:.3g} to {max(r['largest_stable_ratio'] for r in sub):.3g} "
                    f"(worst at {worst['speed']:.4g} cm/s, damping {worst['damping']}, then {worst['symptom']!r}); "
                    f"accurate to 0.01 in e up to {acc['largest_accurate_ratio']:.3g} (at {acc['speed']:.4g} cm/s, "
                    f"then {acc['accuracy_symptom']!r}); linear bound {STABILITY_LIMIT[integrator] / tc_omega:.3g}; "
                    f"max |e - e_ref| at t_c/50: {max(r['restitution_error_at_auto'] for r in sub):.1e} "
                    f"({time.perf_counter() - t0:.1f} s)")
    return rows


def float32_collision_check(speeds=(1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0), positions=(5.0, 50.0, 95.0),
                            n_phases=16, log=print):
    """Restitution of head-on grain-grain collisions (R = 0.6, paper damping) at the automatic
    dt of the README's default point (f = 20 Hz, A omega = 600 cm/s), float32 and float64,
    with the pair meeting at x = 5, 50 and 95 cm: the error against the closed form, mean and
    largest over the phases of the first contact within a step."""
    import granjax as gj

    dt = float(gj.paper_scene(frequency=20.0, velocity=600.0, n_grains=1).params.dt)
    r1, r2, fixed = PAIRS["grain-grain"]
    _, _, m_eff, r_eff = pair_constants(r1, r2, fixed)
    phases = np.arange(n_phases) / n_phases
    rows = []
    for integrator in INTEGRATORS:
        for dtype in ("float32", "float64"):
            for x in positions:
                out, _ = collision_batch(integrator, dtype, "grain-grain", speeds, None, phases, [700.0],
                                         x_contact=x, dt=dt)
                for i, v in enumerate(speeds):
                    err = out["restitution"][i, 0, :, 0] - restitution_reference(m_eff, r_eff, v, 700.0)
                    rows.append(dict(integrator=integrator, dtype=dtype, x_contact=x, speed=v, dt=dt,
                                     step_displacement=v * dt, spacing=float(np.spacing(np.float32(x))),
                                     mean_error=float(np.mean(err)), max_abs_error=float(np.max(np.abs(err))),
                                     one_minus_e=1.0 - restitution_reference(m_eff, r_eff, v, 700.0)))
    for r in rows:
        if r["integrator"] == "verlet":
            log(f"float32 collisions {r['dtype']} x = {r['x_contact']:g}, v = {r['speed']:g} cm/s "
                f"({r['step_displacement'] / r['spacing']:.3g} spacings a step): "
                f"e - e_ref mean {r['mean_error']:+.1e}, "
                f"max |.| {r['max_abs_error']:.1e} (1 - e = {r['one_minus_e']:.3f})")
    return rows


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
