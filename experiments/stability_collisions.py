"""stability.py's binary collisions: head-on impacts of the lightest pairs of the paper's scene
over a grid of dt / t_c, phases and impact speeds in one vmapped run (:func:`collision_batch`),
their symptoms (:func:`classify`), the map of the largest stable dt, and the float32 check of
the restitution where the pair meets."""
from __future__ import annotations

import math
import time

import numpy as np

INTEGRATORS = ("verlet", "gear", "euler")
PAIRS = {"grain-grain": (0.6, 0.6, False), "grain-wall": (0.6, 1.0, True)}  # R1, R2, R2 fixed
FAIL_RESTITUTION = 0.01  # |e - e_ref| above this fails
FAULT_OVERLAP = 0.9  # granjax.Config.fault_overlap
BOX = 100.0
X_CONTACT = 95.0  # where the disks meet (cm): float32 spacing there is 7.6e-6 cm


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


def collision_grid(speeds, ratios, phases, gammas, dt, fixed_dt, m_eff, r_eff):
    """The (speed, ratio, phase, gamma_n) grid, flattened: its shape, and per collision the impact
    speed, t_c, dt (``ratio * t_c``, or the given ``dt`` where ``fixed_dt``), phase and gamma_n."""
    from granjax.build import hertz_contact_time

    S, K, P, G = len(speeds), len(ratios), len(phases), len(gammas)
    speed = np.asarray(speeds, float)[:, None, None, None]
    t_c = np.vectorize(lambda v: hertz_contact_time(m_eff, r_eff, v, 7.5e7))(speed)
    dt = np.full((1, 1, 1, 1), float(dt)) if fixed_dt else np.asarray(ratios, float)[None, :, None, None] * t_c
    phase = np.asarray(phases, float)[None, None, :, None]
    gamma = np.asarray(gammas, float)[None, None, None, :]
    shape = (S, K, P, G)
    speed, t_c, dt, phase, gamma = (np.broadcast_to(a, shape).reshape(-1) for a in (speed, t_c, dt, phase, gamma))
    return shape, speed, t_c, dt, phase, gamma


def collision_starts(speed, gap, x2, contact, m1, m2, fixed):
    """The pairs' positions and velocities, one pair per impact ``speed`` and ``gap`` (the
    distance disk 1 covers before the first contact); disk 2's centre at ``x2``."""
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
    return position, velocity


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
    shape, speed, t_c, dt, phase, gamma = collision_grid(speeds, ratios, phases, gammas, dt, fixed_dt,
                                                        m_eff, r_eff)
    # first contact at (phase + 0.5) dt; then 3 contact times and two steps more
    gap = (phase + 0.5) * dt * speed
    n_steps = np.ceil((phase + 0.5 + 2.0) + 3.0 * t_c / dt).astype(np.int32)
    position, velocity = collision_starts(speed, gap, x2, contact, m1, m2, fixed)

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
