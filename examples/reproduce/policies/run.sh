#!/usr/bin/env bash
# Thesis §6.3 — next-best-view policies compared by map quality Q against discovered space (Fig. 6.2).
#
# TELEPORT explorations (scan, map, plan, teleport) in generated worlds of the thesis' size
# (60 m × 60 m, 50 assets, poisson-cluster), one per asset type as in Fig. 6.2 (RECT, CROSS,
# HELICOID, TREES: increasing difficulty), with the four viewpoint-statistics policies and
# the three baselines, perfect localisation, RUNS runs each (different start poses), until
# 70 % of the ground plane is discovered or after MAX_GOALS goals.
# `mapqual compare-policies` writes the Q-vs-discovered bands (Fig. 6.2) and a per-policy
# table (Q at 30/50/70 % discovered, area under the curve); make_results.py writes RESULTS.md.
#
# Scale (environment): thesis = 12 worlds x 3 noise levels x 3 runs x 7 policies, 100 goals:
#   RUNS=3 NOISE_LEVELS=0,1,2 MAX_GOALS=100 ./run.sh   (x3 distributions for the 756 runs)
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

ASSETS=${ASSETS:-"rect cross helicoid trees"}
WORLD_SIZE=${WORLD_SIZE:-60}
WORLD_COUNT=${WORLD_COUNT:-50}
RUNS=${RUNS:-2}
NOISE_LEVELS=${NOISE_LEVELS:-0}
MAX_GOALS=${MAX_GOALS:-20}
WORKERS=${WORKERS:-2}

WORLDS=()
for asset in $ASSETS; do
    step out/worlds/$asset/world.json \
        mapqual gen-world --asset "$asset" --count "$WORLD_COUNT" --size "$WORLD_SIZE" --distribution poisson-cluster --seed 0 \
            --preview out/worlds/$asset/preview.png -o out/worlds/$asset
    WORLDS+=(--world out/worlds/$asset)
done

# the statistics policies at the default alpha only (--alpha-sweep '' : no sweep)
step out/study/summary.json \
    mapqual compare-policies "${WORLDS[@]}" --policies nobs,rmin,nomega,sigma,random-frontier,closest-frontier,random-free \
        --noise-levels "$NOISE_LEVELS" --runs "$RUNS" --alpha 0.5 --alpha-sweep '' --max-goals "$MAX_GOALS" --discovered 0.7 \
        --sensor os1-16 --res 0.1 --cuboid 1.0 --max-range 20 --q-metric cov --seed 0 --workers "$WORKERS" -o out/study

finish_experiment
"$PYTHON" make_results.py
