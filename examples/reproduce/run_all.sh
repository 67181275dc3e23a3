#!/usr/bin/env bash
# Run every thesis-reproduction experiment in turn and report how long each took.
#   ./run_all.sh                 resume whatever is already done
#   FRESH=1 ./run_all.sh         start every experiment over
#   ./run_all.sh indicators      only the named experiments
# Order matters: indicators/ builds the runs that predictor/ reuses (../runs/make_runs.sh).
set -euo pipefail
cd "$(dirname "$0")"
EXPERIMENTS=("$@")
if [ ${#EXPERIMENTS[@]} -eq 0 ]; then EXPERIMENTS=(degradation indicators predictor policies); fi
if [ "${FRESH:-0}" = "1" ]; then rm -rf runs/out; fi
SUMMARY=()
for exp in "${EXPERIMENTS[@]}"; do
    [ -x "$exp/run.sh" ] || { echo "run_all.sh: no experiment '$exp' (expected degradation, indicators, predictor, policies)" >&2; exit 2; }
    echo "=== $exp"
    t0=$(date +%s)
    # the shared runs are removed once above, not again by indicators/ and predictor/
    FRESH=${FRESH:-0} RUNS_FRESH=0 bash "$exp/run.sh"
    t1=$(date +%s)
    SUMMARY+=("$exp: $(((t1 - t0) / 60)) min $(((t1 - t0) % 60)) s -> $exp/RESULTS.md")
done
echo "=== done"
printf '%s\n' "${SUMMARY[@]}"
