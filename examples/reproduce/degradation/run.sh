#!/usr/bin/env bash
# Thesis §4.3.3 — metric sensitivity to controlled degradation (Table 4.5, Fig. 4.2-4.3).
#
# Reference grids of generated worlds (one per asset type, poisson-cluster distribution),
# U_occ cuboids sampled from them, each degraded voxel by voxel by the six models, every
# metric recorded at every state; `mapqual degrade-study` writes the curves, the
# precision-recall points and the sensitivity table, and make_results.py puts that table
# next to the thesis' Table 4.5 in RESULTS.md.
#
# Scale (environment overrides): thesis = 1500 cuboids, 12 worlds, 200+ iterations.
#   SAMPLES=1500 ITERATIONS=200 WORLD_SIZE=60 WORLD_COUNT=50 ./run.sh
# FRESH=1 starts over; otherwise an interrupted run resumes (degrade-study is resumable).
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

ASSETS=${ASSETS:-"rect cross helicoid trees"}
SAMPLES=${SAMPLES:-80}          # cuboids, split evenly between the world types
ITERATIONS=${ITERATIONS:-200}  # voxel edits per cuboid: states n = 0..ITERATIONS (thesis: 200)
WORLD_SIZE=${WORLD_SIZE:-30}    # m (thesis: 60)
WORLD_COUNT=${WORLD_COUNT:-15}  # assets per world (thesis: 50 or 100)
WORKERS=${WORKERS:-2}
HALF=$(( ${WORLD_SIZE%.*} / 2 - 1 ))   # crop 1 m inside the walls

for asset in $ASSETS; do
    step out/worlds/$asset/world.json \
        mapqual gen-world --asset "$asset" --count "$WORLD_COUNT" --size "$WORLD_SIZE" --distribution poisson-cluster --seed 1 \
            --preview out/worlds/$asset/preview.png -o out/worlds/$asset
    # the reference grid without the walls and without the ground voxel layer [0, 0.1) m:
    # sampled cuboids hold assets only (the cuboid tiling starts at 0.1 m, --ground-offset)
    step out/references/$asset.npz \
        mapqual build-reference out/worlds/$asset --res 0.1 --crop -$HALF -$HALF 0.1 $HALF $HALF 10 -o out/references/$asset.npz
done

REFS=()
for asset in $ASSETS; do REFS+=(out/references/$asset.npz); done

# --serial would give the same numbers; the local Dask cluster uses the cores
step out/study/summary.json \
    mapqual degrade-study -r "${REFS[@]}" --samples "$SAMPLES" --iterations "$ITERATIONS" --ground-offset 0.1 \
        --models occ,free,unknown,random,shift,flip --metrics dkl,wd_occ,cov,acc,ahd,kap --occ-threshold 0.8 --reg-dist 0.05 \
        --seed 0 --workers "$WORKERS" -o out/study

finish_experiment
"$PYTHON" make_results.py
