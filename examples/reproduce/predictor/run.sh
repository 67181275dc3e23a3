#!/usr/bin/env bash
# Thesis §5.3.4 — learning map quality from viewpoint statistics (Fig. 5.4-5.7).
#
# Random forests (thesis hyper-parameters: 200 trees, max_features 3, no depth limit) on
# the cuboids at the lidar's height (the layer whose min corner is z = 0.1 m; the lidar is
# at 0.6 m) of the simulated runs of ../runs/make_runs.sh: U_occ -> AHD, U_empty -> L1,
# 90/10 split, min-max normalisation, R² on train and test, permutation importance on the
# test set, Spearman correlation of the statistics and the 10-class confusion matrix.
#   out/waypoints       WAYPOINTS runs, one model per set (the thesis' R² 0.92 / 0.42)
#   out/waypoints_world WAYPOINTS runs, one model per world type (Fig. 5.4, 5.5)
#   out/all             every run (WAYPOINTS, RANDOM, FRONT, LAT), one model per set
#   out/waypoints_block, out/waypoints_experiment  beyond the thesis: the same WAYPOINTS models
#                       tested on held-out 5 m squares of the plane (in every run) and on
#                       held-out runs, for how much of the random split's test R² is
#                       near-duplicates (--split, train-predictor)
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

FRESH=${RUNS_FRESH:-0} bash ../runs/make_runs.sh   # RUNS_FRESH=1 rebuilds the shared runs too
RUNS=../runs/out

step out/waypoints/report.json \
    mapqual train-predictor --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --z-layer 0.1 \
        --n-estimators 200 --max-features 3 --min-samples-leaf 1 --min-samples-split 2 --test-size 0.1 --seed 0 --jobs 2 \
        -o out/waypoints
step out/waypoints_world/report.json \
    mapqual train-predictor --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --z-layer 0.1 \
        --group-by world --n-estimators 200 --max-features 3 --test-size 0.1 --seed 0 --jobs 2 -o out/waypoints_world
step out/all/report.json \
    mapqual train-predictor --pairs $RUNS/pairs.txt --occ-metric ahd@0.8 --empty-metric l1 --z-layer 0.1 \
        --n-estimators 200 --max-features 3 --test-size 0.1 --seed 0 --jobs 2 -o out/all
step out/waypoints_block/report.json \
    mapqual train-predictor --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --z-layer 0.1 \
        --n-estimators 200 --max-features 3 --split block --block-size 5 --test-size 0.1 --seed 0 --jobs 2 --no-plots \
        -o out/waypoints_block
step out/waypoints_experiment/report.json \
    mapqual train-predictor --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --z-layer 0.1 \
        --n-estimators 200 --max-features 3 --split experiment --test-size 0.25 --seed 0 --jobs 2 --no-plots \
        -o out/waypoints_experiment

finish_experiment
"$PYTHON" make_results.py
