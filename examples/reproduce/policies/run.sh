#!/usr/bin/env bash
# Thesis §6.3 — next-best-view policies compared by map quality Q against discovered space (Fig. 6.2),
# with paired statistics (STUDY/tests.csv) and Q against the travelled path length.
#
# TELEPORT explorations (scan, map, plan, teleport) in generated worlds of the thesis' size
# (60 m × 60 m, 50 assets, poisson-cluster), one per asset type as in Fig. 6.2 (RECT, CROSS,
# HELICOID, TREES: increasing difficulty), with the thesis' seven policies (the four
# viewpoint-statistics policies and the three baselines), `quality` when a model file from
# ../predictor is there, the gain policies with both gains (point = thesis, path = along the
# costmap path), SEEDS runs each (start pose and noise seeds, shared by all policies: the
# pairs of tests.csv), perfect localisation and noise level 2 (thesis Table 3.2), until 70 %
# of the ground plane is discovered or after 100 goals (thesis §6.3.1).
# Q is eq. 6.5 over U_occ ∪ U_empty of the reference, cuboids from one voxel above the
# ground, min–max bounds over the whole study (--q-norm thesis); α = 0 (the default, from
# compare-policies' α sweep).
# `mapqual compare-policies` writes the bands (Fig. 6.2, and against path length), the
# per-policy table and tests.csv; make_results.py writes RESULTS.md. The study runs on the
# Dask runner and resumes where it stopped (the same command again).
#
# SKIP_MISSED=0 adds --no-skip-missed (the thesis' literal gain, docs/nbv.md): with it the point-gain
# statistics policies can oscillate between two goals next to sky cuboids they never observe
# (a 60 m tree world: nobs stuck at 62 % discovered from goal 10 to 100).
#
# Smaller (a pipeline check): ASSETS=rect POLICIES=nobs,random-free SEEDS=2 NOISE_LEVELS=0 MAX_GOALS=5 ./run.sh
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

ASSETS=${ASSETS:-"rect cross helicoid trees"}
WORLD_SIZE=${WORLD_SIZE:-60}
WORLD_COUNT=${WORLD_COUNT:-50}
SEEDS=${SEEDS:-3}
NOISE_LEVELS=${NOISE_LEVELS:-0,2}
MAX_GOALS=${MAX_GOALS:-100}
GAINS=${GAINS:-point,path}
POLICIES=${POLICIES:-}  # empty: compare-policies' default (the thesis' seven, and quality with --model)
MODEL=${MODEL:-../predictor/out/waypoints/model.skops}
SKIP_MISSED=${SKIP_MISSED:-1}
WORKERS=${WORKERS:-2}

WORLDS=()
for asset in $ASSETS; do
    step out/worlds/$asset/world.json \
        mapqual gen-world --asset "$asset" --count "$WORLD_COUNT" --size "$WORLD_SIZE" --distribution poisson-cluster --seed 0 \
            --preview out/worlds/$asset/preview.png -o out/worlds/$asset
    WORLDS+=(--world out/worlds/$asset)
done

EXTRA=()
if [ -n "$POLICIES" ]; then EXTRA+=(--policies "$POLICIES"); fi
if [ -f "$MODEL" ]; then
    EXTRA+=(--model "$MODEL")
else
    echo "policies: no model file $MODEL (run ../predictor/run.sh first): the study runs without the quality policy" >&2
fi
if [ "$SKIP_MISSED" = "0" ]; then EXTRA+=(--no-skip-missed); fi

# the statistics policies at the default alpha only (--alpha-sweep '' : no sweep)
step out/study/summary.json \
    mapqual compare-policies "${WORLDS[@]}" ${EXTRA[@]+"${EXTRA[@]}"} --gains "$GAINS" \
        --noise-levels "$NOISE_LEVELS" --seeds "$SEEDS" --alpha-sweep '' --max-goals "$MAX_GOALS" --discovered 0.7 \
        --sensor os1-16 --res 0.1 --cuboid 1.0 --max-range 20 --q-metric cov --q-norm thesis --seed 0 \
        --workers "$WORKERS" -o out/study

finish_experiment
"$PYTHON" make_results.py
