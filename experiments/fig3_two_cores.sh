#!/usr/bin/env bash
# Fig. 3 (all six frequencies, fast and slow cooling) on a 2-core CPU at the fast setting
# (gear, dt = t_c / 20): two processes, one pinned to each core, split so that each takes
# about half the time, then one combine that fits and draws the figure from their CSVs.
#
#   experiments/fig3_two_cores.sh OUT_DIR [fig3.py options, e.g. --resume, or --quick to try it]
#
# Core 0: 2.5 Hz fast cooling, then 5-80 Hz slow cooling; core 1: 2.5 Hz slow cooling, then
# 5-80 Hz fast cooling (experiments/README.md, "Runs": about 1.8 hours on this project's CPU).
# Each part writes OUT_DIR/<part>/ (its sweep store, CSV, fit, figures) and its log
# OUT_DIR/<part>.log; the combine writes OUT_DIR/fig3.{csv,h5}, fig3_fit.json, fig3a.png,
# fig3b.png. After an interruption rerun the same command with --resume.
set -euo pipefail

if [ $# -lt 1 ] || [[ "$1" == -* ]]; then
    echo "usage: experiments/fig3_two_cores.sh OUT_DIR [fig3.py options]" >&2
    exit 2
fi
out=$1
shift
here=$(cd "$(dirname "$0")" && pwd)
py=${PYTHON:-python}
setting=(--integrator gear --steps-per-contact 20)
combine_opts=()  # the options for the combine: all but --resume (it reuses the parts' CSVs)
for a in "$@"; do
    [ "$a" == "--resume" ] || combine_opts+=("$a")
done
mkdir -p "$out"

pin() {  # pin a command to one core where taskset exists and there are two cores
    local core=$1
    shift
    if command -v taskset >/dev/null && [ "$(nproc 2>/dev/null || echo 1)" -ge 2 ]; then
        taskset -c "$core" "$@"
    else
        "$@"
    fi
}
part() {  # part CORE NAME FREQUENCIES PROTOCOL [options]
    local core=$1 name=$2 freqs=$3 protocol=$4
    shift 4
    echo "fig3_two_cores: core $core: $name (log $out/$name.log)"
    pin "$core" "$py" "$here/fig3.py" --frequencies "$freqs" --protocols "$protocol" "${setting[@]}" "$@" \
        --out-dir "$out/$name" >"$out/$name.log" 2>&1
}

start=$(date +%s)
( part 0 2p5hz_fast 2.5 fast "$@" && part 0 5to80hz_slow 5,10,20,40,80 slow "$@" ) &
core0=$!
( part 1 2p5hz_slow 2.5 slow "$@" && part 1 5to80hz_fast 5,10,20,40,80 fast "$@" ) &
core1=$!
status=0
wait "$core0" || { echo "fig3_two_cores: core 0 failed: see $out/2p5hz_fast.log, $out/5to80hz_slow.log" >&2; status=1; }
wait "$core1" || { echo "fig3_two_cores: core 1 failed: see $out/2p5hz_slow.log, $out/5to80hz_fast.log" >&2; status=1; }
[ "$status" -eq 0 ] || exit "$status"
echo "fig3_two_cores: both cores done in $(( $(date +%s) - start )) s; combining"

"$py" "$here/fig3.py" --frequencies 2.5,5,10,20,40,80 "${setting[@]}" "${combine_opts[@]}" \
    --reuse "$out/2p5hz_fast/fig3.csv" --reuse "$out/2p5hz_slow/fig3.csv" \
    --reuse "$out/5to80hz_slow/fig3.csv" --reuse "$out/5to80hz_fast/fig3.csv" --out-dir "$out"
