"""readings.py's new runs: the reduced sets of scenes (:class:`RunSet`), their sweep stores
under <out-dir>/readings/ (resumable), and their points as rows."""
from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from granjax.constants import GRAVITY as G  # (cm/s^2)
from granjax.constants import gamma as drive_gamma  # (Gamma = A omega^2 / g)


# --- the new runs: a reduced set per scene --------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunSet:
    """One sweep store: a scene variant, a protocol, its frequencies and velocities."""

    variant: str
    protocol: str
    frequencies: tuple
    velocities: tuple
    discard: int = 10
    average: int = 10
    grains: int = 500
    tag: str = ""  # tells apart two sets of one variant and protocol (their stores)

    @property
    def name(self):
        return f"{self.variant}-{self.protocol}" + (f"-{self.tag}" if self.tag else "")

    @property
    def folder(self):
        """The stores' folder under the output folder (the quick runs' apart from the full)."""
        return "readings" if self.grains in (500, 606) else "readings-quick"


LADDER = tuple(2000.0 / 1.44**k for k in range(15))  # 2000 .. 12.1 cm/s: every second point of fig3's grid
STRONGEST = LADDER[:3]  # 2000, 1389, 964 cm/s


def run_sets(quick=False):
    """The reduced set (10 + 10 cycles, float64, seed 0): slow cooling at 40 Hz for each scene
    (both branches, the onset, the Gamma change; 40 Hz costs half of 20 Hz a cycle); for the
    stiffer materials 20 Hz over the whole ladder, fast cooling (the three strongest drives, then
    the rest), and slow cooling for stiff_10 beside the literal scene's on the same ladder (the
    liquid branch). The literal and 20 % scenes at 20 Hz, fast cooling, with the same velocities
    and cycles are committed already (results/variants.csv)."""
    if quick:
        v = (400.0, 278.0)
        return [RunSet("literal", "slow", (40.0,), v, 1, 1, 40), RunSet("fill_20", "slow", (40.0,), v, 1, 1, 40),
                RunSet("stiff_10", "fast", (40.0,), v, 1, 1, 40)]
    rest = LADDER[len(STRONGEST):]
    return [RunSet("literal", "slow", (40.0,), LADDER), RunSet("fill_20", "slow", (40.0,), LADDER, grains=606),
            RunSet("stiff_10", "slow", (40.0,), LADDER), RunSet("stiff_10", "fast", (20.0,), STRONGEST),
            RunSet("stiff_100", "fast", (20.0,), STRONGEST), RunSet("stiff_10_gamma_kept", "fast", (20.0,), STRONGEST),
            RunSet("stiff_10", "fast", (20.0,), rest, tag="20hz"),
            RunSet("stiff_10_gamma_kept", "fast", (20.0,), rest, tag="20hz"),
            RunSet("stiff_100", "fast", (20.0,), rest, tag="20hz"),
            RunSet("literal", "slow", (20.0,), LADDER, tag="20hz"),
            RunSet("stiff_10", "slow", (20.0,), LADDER, tag="20hz")]


def store_path(rs: RunSet, out_dir):
    return os.path.join(out_dir, rs.folder, f"{rs.name}-sweep.h5")


def spec_of(rs: RunSet):
    from granjax import sweep as sw

    return sw.grid_spec(rs.frequencies, rs.velocities, protocol=rs.protocol, discard=rs.discard,
                        average=rs.average, seed=0, n_grains=rs.grains, dtype="float64", field_cells=20,
                        variant=rs.variant)


def rows_of_store(store, rs: RunSet):
    """The store's points as rows (frequency, velocity, gamma, damping, ...; status)."""
    keys = ("frequency", "velocity", "amplitude", "gamma", "damping", "damping_lab_frame", "power_mismatch",
            "max_collective_velocity", "max_overlap", "dt", "steps", "wall_seconds")
    rows = []
    for r in store.records:
        row = {k: float(r.get(k, math.nan)) if np.ndim(r.get(k, math.nan)) == 0 else math.nan for k in keys}
        row["gamma"] = drive_gamma(row["amplitude"], 2 * math.pi * row["frequency"], G)
        row.update(protocol=rs.protocol, variant=rs.variant, status=r["status"], message=r.get("message", ""),
                   n_grains=rs.grains, cycles=f"{rs.discard} + {rs.average}")
        rows.append(row)
    return rows


def run_set(rs: RunSet, out_dir, *, run=True, batch_size=1, progress=False):
    """The rows of one run set from its store, running its pending points first when ``run``."""
    from granjax import sweep as sw

    path = store_path(rs, out_dir)
    if not run:
        return rows_of_store(sw.read_store(path), rs) if os.path.exists(path) else []
    os.makedirs(os.path.dirname(path), exist_ok=True)
    spec = spec_of(rs)
    sw.check_spec(spec)
    t0 = time.perf_counter()
    with sw.SweepStore.open(path, spec, resume=True) as store:
        n = len(store.pending())
        sw.run_sweep(store, batch_size=batch_size, progress=progress)
        rows = rows_of_store(store, rs)
    print(f"readings: {rs.name} at {', '.join(f'{f:g}' for f in rs.frequencies)} Hz: {n} points run, "
          f"{sum(r['status'] == 'ok' for r in rows)} of {len(rows)} ok ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    return rows



def run_summary(rs: RunSet, rows, out_dir):
    ok = [r for r in rows if r["status"] == "ok"]
    cycles = rs.discard + rs.average
    return {"name": rs.name, "variant": rs.variant, "protocol": rs.protocol, "frequencies": list(rs.frequencies),
            "velocities": [round(v, 3) for v in rs.velocities], "cycles": f"{rs.discard} + {rs.average}",
            "grains": rs.grains, "n_points": len(rows), "n_ok": len(ok),
            "n_pending": sum(r["status"] == "pending" for r in rows),
            "stopped": [round(r["velocity"], 1) for r in rows if r["status"] == "failed"],
            "dt": float(np.median([r["dt"] for r in ok])) if ok else None,
            "steps_per_cycle": float(np.median([r["steps"] / cycles for r in ok])) if ok else None,
            "wall_seconds": float(np.nansum([r["wall_seconds"] for r in rows])) if rows else 0.0,
            "store": store_path(rs, out_dir)}

