"""Where a step's time goes: the cost of each phase of one step of the paper scene, and how
often each neighbour rebuild fires, at the default accuracy (t_c/50), the fast setting
(t_c/20) and in the 2.5 Hz gas.

    python experiments/profile_step.py                 # the three settings, float32, one core
    python experiments/profile_step.py --quick         # a tiny scene, one setting, a few steps (a test)
    python experiments/profile_step.py --json out.json

Each phase is compiled alone and timed in a ``lax.scan`` of ``--steps`` iterations over the
same warmed-up state (the median of ``--repeats`` calls; each iteration feeds a sum of its
result back into the carry, so that XLA cannot hoist it out of the loop: that feedback costs
under a microsecond). The phases:

- ``step``: the whole step as a run takes it (``granjax.simulate.step``: prediction, the list
  check and the rebuilds that fire, forces, correction, ledger, faults), over a real stretch
  of the trajectory;
- ``forces``: the contact forces of grains and walls with the list as it is
  (``simulate.contact_forces``);
- ``advance``: forces, the integrator's correction, the ledger and the fault checks, the list
  as it is (``simulate.advance``); ``advance - forces`` is the integrator and the ledger;
- ``predict``: the integrator's prediction (``simulate.evaluation_point``);
- ``check``: the list check when nothing needs rebuilding (``neighbors.update_one`` at the
  positions of the last build);
- ``pair build``: one compaction of the pair list from the jax-md list and the wall windows
  (``neighbors.pairs.build_pairs``);
- ``pair candidates``: the part of a pair build before its compaction: each grain's candidate
  partners (its jax-md row and its wall window) and which of them are within reach
  (``neighbors.pairs.kept_candidates``);
- ``coarse rebuild``: one rebuild of the jax-md list (``neighbors.jaxmd.rebuilt``).

The rebuild counts come from the same stretch as ``step`` (a pair build moves the list's
reference positions, a coarse rebuild the jax-md list's). Per step, a rebuild costs its time
times its rate; ``rest`` is what the step costs beyond the parts (the ``lax.cond``s, copies).
"""
from __future__ import annotations

import argparse
import json
import time

SETTINGS = (  # name, f (Hz), A omega (cm/s), steps per contact
    ("20 Hz, t_c/50", 20.0, 600.0, 50.0),
    ("20 Hz, t_c/20", 20.0, 600.0, 20.0),
    ("2.5 Hz gas, t_c/50", 2.5, 465.0, 50.0),
)
PARTS = ("predict", "check", "forces", "advance", "pair build", "pair candidates", "coarse rebuild")


def _timer(fn, carry, steps: int, repeats: int):
    """The median seconds per iteration of ``fn`` (carry -> carry) in a jitted scan."""
    import jax
    import numpy as np
    from jax import lax

    run = jax.jit(lambda c: lax.scan(lambda c, _: (fn(c), None), c, None, length=steps)[0])
    jax.block_until_ready(run(carry))  # compiles
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(carry))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / steps


def _feedback(state, *outputs):
    """The state with a zero that depends on ``outputs`` added to its positions: the part's
    result is used, so the scan must compute it every iteration."""
    import jax
    import jax.numpy as jnp

    leaves = [x for x in jax.tree_util.tree_leaves(outputs) if jnp.issubdtype(x.dtype, jnp.number)]
    tiny = sum(jnp.sum(x.astype(state.position.dtype)) for x in leaves) * 0.0
    return state.replace(position=state.position + tiny)


def _parts(scene, state):
    """{part: carry -> carry} over the warmed-up ``state`` of ``scene``."""
    from granjax import neighbors as nb
    from granjax import simulate
    from granjax.neighbors import jaxmd, pairs

    config, params = scene.config, scene.params
    window = state.nbrs.wall_window
    capacity = state.nbrs.i.shape[-1]
    radii = pairs.radii_all(config, params.radius, params.wall_radius)  # fixed: the same for every part

    def predict(s):
        ev = simulate.evaluation_point(config, params, s)
        return _feedback(s, ev.kinematics.position, ev.kinematics.velocity)

    def check(s):
        ev = simulate.evaluation_point(config, params, s)
        fixed = s.nbrs.replace(reference=ev.kinematics.position)  # nothing moved since the last build
        return _feedback(s, nb.update_one(config, params, fixed, simulate.neighbor_positions(config, params, ev)).i)

    def forces(s):
        a, alpha, aux = simulate.contact_forces(config, params, s.position, s.velocity, s.spin, 0.0, s.nbrs)
        return _feedback(s, a, alpha, aux["overlap"])

    def advance(s):
        ev = simulate.Evaluation(s.kinematics, simulate.time_of(s, params))
        new = simulate.advance(config, params, s, ev, s.nbrs)
        return _feedback(s, new.position, new.work.values, new.fault_code)

    def pair_build(s):
        x = simulate.all_particles(config, params, s.position)
        return _feedback(s, pairs.build_pairs(config, s.nbrs.coarse.idx, x, radii, capacity, params.box_side,
                                              window)[:2])

    def pair_candidates(s):
        import jax.numpy as jnp

        x = simulate.all_particles(config, params, s.position)
        found = pairs.candidates(config, s.nbrs.coarse.idx, s.position, params.box_side, window)
        return _feedback(s, pairs.kept_candidates(config, found, x, radii)[1].astype(jnp.int32))

    def coarse_rebuild(s):
        return _feedback(s, jaxmd.rebuilt(config, s.nbrs.coarse, jaxmd.shift(config, s.position)).idx)

    return dict(zip(PARTS, (predict, check, forces, advance, pair_build, pair_candidates, coarse_rebuild)))


def _rebuild_counts(scene, state, steps: int):
    """(pair builds, coarse rebuilds) in ``steps`` real steps from ``state``, and the end state."""
    import jax
    import jax.numpy as jnp
    from jax import lax
    from granjax import simulate

    config, params = scene.config, scene.params

    def body(s, _):
        new = simulate.step(config, params, s)
        pair = jnp.any(new.nbrs.reference != s.nbrs.reference)
        coarse = jnp.any(new.nbrs.coarse.reference != s.nbrs.coarse.reference)
        return new, (pair, coarse)

    end, (pair, coarse) = jax.jit(lambda s: lax.scan(body, s, None, length=steps))(state)
    return int(pair.sum()), int(coarse.sum()), end


def profile(name, frequency, velocity, steps_per_contact, *, n_grains, warm_cycles, steps, repeats, dtype):
    """One setting's table: {part: us per call}, rebuilds per 1000 steps, the step's us."""
    import granjax as gj
    from granjax import simulate

    scene = gj.paper_scene(frequency, velocity, n_grains=n_grains, dtype=dtype, steps_per_contact=steps_per_contact)
    state = gj.run(scene, cycles=warm_cycles).state
    state = simulate.init_state(scene.replace(position=state.position, velocity=state.velocity, spin=state.spin))
    count_steps = max(steps, 1000)
    pair_builds, coarse_builds, _ = _rebuild_counts(scene, state, count_steps)
    us = {part: 1e6 * _timer(fn, state, steps, repeats) for part, fn in _parts(scene, state).items()}
    us["step"] = 1e6 * _timer(lambda s: simulate.step(scene.config, scene.params, s), state, count_steps, repeats)
    steps_per_cycle = 1.0 / (float(scene.params.dt) * frequency)
    return dict(setting=name, n_grains=n_grains, dtype=dtype, dt=float(scene.params.dt),
                steps_per_cycle=steps_per_cycle, us=us,
                pair_builds_per_1000=1000.0 * pair_builds / count_steps,
                coarse_rebuilds_per_1000=1000.0 * coarse_builds / count_steps)


def per_step(row):
    """The step's cost split into phases (us a step): each rebuild at its rate."""
    us = row["us"]
    split = {
        "prediction": us["predict"],
        "list check": us["check"],
        "pair and wall forces": us["forces"],
        "integrator, ledger, faults": us["advance"] - us["forces"],
        "pair builds": us["pair build"] * row["pair_builds_per_1000"] / 1000.0,
        "coarse rebuilds": us["coarse rebuild"] * row["coarse_rebuilds_per_1000"] / 1000.0,
    }
    split["rest"] = us["step"] - sum(split.values())
    return split


def table(rows) -> str:
    """The per-phase cost table (markdown), one column per setting."""
    head = "| phase | " + " | ".join(r["setting"] for r in rows) + " |"
    lines = [head, "|---" * (len(rows) + 1) + "|"]
    splits = [per_step(r) for r in rows]
    for phase in splits[0]:
        cells = [f"{s[phase]:.1f} ({100 * s[phase] / r['us']['step']:.0f} %)" for s, r in zip(splits, rows)]
        lines.append(f"| {phase} | " + " | ".join(cells) + " |")
    lines.append("| **step (us)** | " + " | ".join(f"**{r['us']['step']:.1f}**" for r in rows) + " |")
    lines.append("| pair build (us each, per 1000 steps) | "
                 + " | ".join(f"{r['us']['pair build']:.0f}, {r['pair_builds_per_1000']:.0f}" for r in rows) + " |")
    lines.append("| of a pair build, its candidates' mask (us) | "
                 + " | ".join(f"{r['us']['pair candidates']:.0f}" for r in rows) + " |")
    lines.append("| coarse rebuild (us each, per 1000 steps) | "
                 + " | ".join(f"{r['us']['coarse rebuild']:.0f}, {r['coarse_rebuilds_per_1000']:.0f}" for r in rows)
                 + " |")
    lines.append("| steps per cycle | " + " | ".join(f"{r['steps_per_cycle']:.0f}" for r in rows) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a tiny scene and a few steps (checks the script runs)")
    ap.add_argument("--steps", type=int, default=2000, help="iterations of each timed scan")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warm-cycles", type=float, default=2.0, help="drive cycles before the profile")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 accumulators, as the command line runs
    n_grains, steps, warm = (60, 20, 0.2) if args.quick else (500, args.steps, args.warm_cycles)
    rows = [profile(*s, n_grains=n_grains, warm_cycles=warm, steps=steps, repeats=1 if args.quick else args.repeats,
                    dtype=args.dtype) for s in (SETTINGS[:1] if args.quick else SETTINGS)]
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
