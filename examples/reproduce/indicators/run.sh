#!/usr/bin/env bash
# Thesis §5.3.3 — viewpoint statistics as indicators of map quality (Table 5.3).
#
# The simulated runs of ../runs/make_runs.sh (RECT and TREES worlds; WAYPOINTS at noise
# levels 0/1/2 plus RANDOM, FRONT and LAT), then one-sided Mann-Whitney U tests per run and
# statistic (U_occ judged by AHD, U_empty by L1, split at the statistic's median), and the
# ratio of runs with p < 0.05, once on the WAYPOINTS runs (the thesis' 18-run set-up,
# reduced) and once on all runs; plus an ablation with the ground voxel layer inside the
# cuboids. make_results.py compares the ratios with Table 5.3.
# FRESH=1 starts over, the shared runs included (RUNS_FRESH=0 keeps them).
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

FRESH=${RUNS_FRESH:-${FRESH:-0}} bash ../runs/make_runs.sh
RUNS=../runs/out

step out/waypoints/ratios.csv \
    mapqual test-indicators --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --alpha 0.05 -o out/waypoints
step out/all/ratios.csv \
    mapqual test-indicators --pairs $RUNS/pairs.txt --occ-metric ahd@0.8 --empty-metric l1 --alpha 0.05 -o out/all

# ablation: the same WAYPOINTS recordings (noise 0) with the cuboid tiling from z = 0, so the
# ground voxel layer [0, 0.1) m is inside the first cuboid layer and every ground cuboid is U_occ
GROUND_PAIRS=out/ground_layer/pairs.txt
mkdir -p out/ground_layer
: >$GROUND_PAIRS.part
FIRST_SEED=$(echo ${WORLD_SEEDS:-1 2} | cut -d" " -f1)
for asset in ${ASSETS:-rect trees}; do   # the first world of each type of ../runs/make_runs.sh
    w=${asset}_s$FIRST_SEED
    g=out/ground_layer/${w}_waypoints_n0
    step $g/metrics/cuboids.csv \
        mapqual eval-metrics --map $RUNS/runs/${w}_waypoints_n0/map.npz --reference $RUNS/references/$w.npz --cuboid 1.0 \
            --z-offset 0 --metrics ahd,l1 --occ-threshold 0.8 --no-plots -o $g/metrics
    step $g/${w}_waypoints_n0.npz \
        mapqual stats $RUNS/bags/${w}_waypoints.mcap --cuboid 1.0 --z-offset 0 --max-range 20 --pose-noise-level 0 --seed 1 \
            --no-plots -o $g/${w}_waypoints_n0.npz
    echo "${w}_waypoints_n0/${w}_waypoints_n0.npz ${w}_waypoints_n0/metrics $asset" >>$GROUND_PAIRS.part
done
mv $GROUND_PAIRS.part $GROUND_PAIRS
step out/ground_layer/tests/ratios.csv \
    mapqual test-indicators --pairs $GROUND_PAIRS --occ-metric ahd@0.8 --empty-metric l1 --alpha 0.05 --no-plots -o out/ground_layer/tests

finish_experiment
"$PYTHON" make_results.py
