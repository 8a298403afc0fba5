"""The step with granjax's rebuild of the jax-md list against jax-md's own ``update`` (README,
"Neighbour search"): one drive run for a few cycles, then the same state and capacities stepped
2000 times with each rebuild swapped in, in one process, four interleaved repeats.

    python experiments/rebuild_ab.py [--frequency 2.5] [--velocity 465] [--cycles 2]

Prints us a step and particle-steps per second for both, their ratio, and how far the two
trajectories are apart after 2000 steps (round-off: the slots of a row may come in another order).
"""
import argparse
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frequency", type=float, default=2.5)
    ap.add_argument("--velocity", type=float, default=465.0, help="A omega, cm/s")
    ap.add_argument("--cycles", type=float, default=2.0, help="drive cycles before the timing")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    from jax import lax

    jax.config.update("jax_enable_x64", True)  # the script's own setting: a float64 scene

    from granjax import neighbors as nbm
    from granjax.neighbors import jaxmd
    from granjax.build import paper_scene
    from granjax import run
    from granjax.simulate import step

    scene = paper_scene(dtype="float64", frequency=args.frequency, velocity=args.velocity, seed=0,
                        integrator="gear", steps_per_contact=20)
    cfg, params = scene.config, scene.params
    state = run(scene, cycles=args.cycles, progress=False).state
    ours = jaxmd.rebuilt

    def compiled():
        return jax.jit(lambda s: lax.scan(lambda s, _: (step(cfg, params, s), None), s, None, length=2000)[0])

    try:
        fns = {}
        for name, rebuild in (("granjax", ours), ("jax-md", jaxmd.jaxmd_rebuilt)):
            jaxmd.rebuilt = rebuild
            fns[name] = compiled()
            jax.block_until_ready(fns[name](state).position)
    finally:
        jaxmd.rebuilt = ours
    times = {name: [] for name in fns}
    for _ in range(4):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(state).position)
            times[name].append((time.perf_counter() - t0) / 2000)
    apart = float(jnp.max(jnp.abs(fns["granjax"](state).position - fns["jax-md"](state).position)))
    print(f"f = {args.frequency} Hz, A omega = {args.velocity} cm/s, after {args.cycles} cycles; "
          f"capacities {tuple(nbm.capacity_of(state.nbrs))}")
    for name, t in times.items():
        med = float(np.median(t))
        print(f"  {name:8s} rebuild: {med * 1e6:6.0f} us a step, {cfg.n_grains / med:.3g} particle-steps/s "
              f"(repeats {', '.join(f'{x * 1e6:.0f}' for x in t)})")
    print(f"  ratio {np.median(times['jax-md']) / np.median(times['granjax']):.2f}; "
          f"positions apart after 2000 steps: {apart:.2e} cm")


if __name__ == "__main__":
    main()
