"""Cost against the number of grains: the paper scene grown at constant fill (N grains in a box
of side 100 sqrt(N / 500) cm), float32 on one device, particle-steps per second (compile
excluded: granjax.bench.ChunkTimer) and the peak memory of the process that built and ran it.

Each N runs in a process of its own, so that its peak resident memory is its own.

    python -m experiments.scaling                  # N = 500 ... 100000
    python -m experiments.scaling --sizes 500,2000,8000
    python -m experiments.scaling --quick          # two tiny scenes, a few steps (a test)

Writes experiments/results/scaling.csv and scaling.png (or the --out folder).
"""
from __future__ import annotations

import argparse
import csv
import json
import pathlib
import subprocess
import sys

SIZES = (500, 1000, 2000, 4000, 8000, 16000, 32000, 64000, 100000)
QUICK_SIZES = (60, 120)
RESULTS = pathlib.Path(__file__).resolve().parent / "results"
COLUMNS = ("n_grains", "box_side_cm", "build_s", "steps", "chunks", "seconds", "particle_steps_per_s", "peak_rss_mb")

# One size, in a child process: prints one JSON line.
CHILD = """
import json, resource, sys, time
import numpy as np
import granjax
from granjax.bench import ChunkTimer
n, steps, chunks = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
side = 100.0 * (n / 500.0) ** 0.5
t0 = time.perf_counter()
scene = granjax.paper_scene(20.0, 600.0, n_grains=n, box_side=side)
build = time.perf_counter() - t0
timer = ChunkTimer(scene, steps)
times = [timer.time_chunk() for _ in range(chunks)]
if any(t is None for t in times):
    sys.exit("a scene of %d grains faulted" % n)
seconds = float(np.median(times))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
print(json.dumps(dict(n_grains=n, box_side_cm=round(side, 3), build_s=round(build, 3), steps=steps,
                      chunks=chunks, seconds=seconds, particle_steps_per_s=n * steps / seconds,
                      peak_rss_mb=round(peak, 1))))
"""


def measure(n: int, steps: int, chunks: int) -> dict:
    """One size's row, from a fresh process."""
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(steps), str(chunks)],
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"scaling: N = {n} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def write_csv(rows, path: pathlib.Path):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def plot(rows, path: pathlib.Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["n_grains"] for r in rows]
    fig, (rate, memory) = plt.subplots(1, 2, figsize=(9, 3.5))
    rate.loglog(n, [r["particle_steps_per_s"] for r in rows], "o-")
    rate.set(xlabel="grains N", ylabel="particle-steps / s", title="throughput (float32, one device)")
    memory.loglog(n, [r["peak_rss_mb"] for r in rows], "s-")
    memory.set(xlabel="grains N", ylabel="peak resident memory (MB)", title="peak memory of the process")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", help="comma-separated grain counts (default: 500 ... 100000)")
    parser.add_argument("--steps", type=int, default=200, help="steps a timed chunk (default 200)")
    parser.add_argument("--chunks", type=int, default=3, help="timed chunks a size, median taken (default 3)")
    parser.add_argument("--quick", action="store_true", help="two tiny scenes, a few steps")
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS, help="folder for scaling.csv and .png")
    args = parser.parse_args(argv)
    sizes = QUICK_SIZES if args.quick else tuple(int(s) for s in args.sizes.split(",")) if args.sizes else SIZES
    steps, chunks = (20, 1) if args.quick else (args.steps, args.chunks)
    rows = []
    for n in sizes:
        rows.append(measure(n, steps, chunks))
        r = rows[-1]
        print(f"N = {n:6d}: {r['particle_steps_per_s']:.3g} particle-steps/s, peak {r['peak_rss_mb']:.0f} MB, "
              f"built in {r['build_s']:.2f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, args.out / "scaling.csv")
    plot(rows, args.out / "scaling.png")
    print(f"wrote {args.out / 'scaling.csv'} and {args.out / 'scaling.png'}")


if __name__ == "__main__":
    main()
