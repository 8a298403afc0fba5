#!/usr/bin/env bash
# The GPU figures docs/performance.md asks for, in at most about 10 minutes, on a machine with
# an NVIDIA GPU and the CUDA build of jax (pip install -e ".[cuda]"):
#   1. granjax bench --batch 1,16,256,1024,4096 --json (float32, the paper scene);
#   2. float32 against float64 at the default dt: one fast-cooling point from the same start;
#   3. the wall time of a 64-point fast-cooling sweep in batches of 64 on the GPU.
# Usage: experiments/gpu_check.sh [OUT_DIR] [--quick] (default gpu_check); PYTHON=... picks the
# interpreter. --quick: the same three steps at tiny sizes (30 grains, a few steps), which run
# on a CPU in a minute or two (tests/test_experiment_scripts.py runs it so).
set -uo pipefail
PY=${PYTHON:-python}
OUT=${1:-gpu_check}
mkdir -p "$OUT"
status=0
if [ "${2:-}" = "--quick" ]; then
    BATCHES=1,2; BENCH_SIZE="--steps 20 --repeats 1"; GRAINS=30; CYCLES=1; FREQUENCIES=80; NV=2; BATCH=2
else
    BATCHES=1,16,256,1024,4096; BENCH_SIZE=""; GRAINS=500; CYCLES=3; FREQUENCIES=20,40,80,160; NV=16; BATCH=64
fi

echo "== the machine"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "no nvidia-smi"
"$PY" -c "import jax; print('jax', jax.__version__, jax.devices())" || exit 1

echo "== 1. granjax bench --batch $BATCHES --json"
timeout 300 "$PY" -m granjax bench --batch "$BATCHES" $BENCH_SIZE --json --chart "$OUT/bench_batch.png" \
    | tee "$OUT/bench_batch.json" || { echo "bench: failed or over 300 s" >&2; status=1; }

echo "== 2. float32 accuracy at the default dt (20 Hz, 600 cm/s, $GRAINS grains, $CYCLES + $CYCLES cycles, seed 0)"
timeout 150 env JAX_ENABLE_X64=1 "$PY" - "$GRAINS" "$CYCLES" <<'PYEOF' | tee "$OUT/float32_probe.json" || status=1
import json
import sys
import granjax as gj

grains, cycles = int(sys.argv[1]), int(sys.argv[2])
out = {}
for dtype in ("float32", "float64"):
    s, _ = gj.fast_cooling(20.0, 600.0, discard=cycles, average=cycles, dtype=dtype, field_cells=0, n_grains=grains)
    out[dtype] = {k: float(getattr(s, k)) for k in ("damping", "wall_power", "dissipation_power", "power_mismatch",
                                    "balance_error", "dt", "steps", "wall_seconds")}
out["damping_relative_difference"] = abs(out["float32"]["damping"] / out["float64"]["damping"] - 1)
print(json.dumps(out, indent=1))
PYEOF

echo "== 3. a sweep in one batch ($FREQUENCIES Hz x $NV velocities, $GRAINS grains, 2 + 2 cycles, float32)"
V=$("$PY" -c "import numpy as np; print(','.join(f'{v:.1f}' for v in np.geomspace(100, 1600, $NV)))")
rm -f "$OUT/sweep64.h5"
TIMEFORMAT="sweep64 wall seconds: %R"
time timeout 240 "$PY" -m granjax sweep --frequencies "$FREQUENCIES" --velocities "$V" --cycles 2 --grains "$GRAINS" \
    --dtype float32 --batch-size "$BATCH" --workers 1 --no-progress --json --out "$OUT/sweep64.h5" || status=1
exit $status
