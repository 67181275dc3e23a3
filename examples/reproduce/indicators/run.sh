#!/usr/bin/env bash
# Thesis §5.3.3 — viewpoint statistics as indicators of map quality (Table 5.3).
#
# The simulated runs of ../runs/make_runs.sh (RECT and TREES worlds; WAYPOINTS at noise
# levels 0/1/2 plus RANDOM, FRONT and LAT), then one-sided Mann-Whitney U tests per run and
# statistic (U_occ judged by AHD, U_empty by L1, split at the statistic's median), and the
# ratio of runs with p < 0.05, once on the WAYPOINTS runs (the thesis' 18-run set-up,
# reduced) and once on all runs. make_results.py compares the ratios with Table 5.3.
# FRESH=1 starts over, the shared runs included (RUNS_FRESH=0 keeps them).
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

FRESH=${RUNS_FRESH:-${FRESH:-0}} bash ../runs/make_runs.sh
RUNS=../runs/out

step out/waypoints/ratios.csv \
    mapqual test-indicators --pairs $RUNS/pairs_waypoints.txt --occ-metric ahd@0.8 --empty-metric l1 --alpha 0.05 -o out/waypoints
step out/all/ratios.csv \
    mapqual test-indicators --pairs $RUNS/pairs.txt --occ-metric ahd@0.8 --empty-metric l1 --alpha 0.05 -o out/all

finish_experiment
"$PYTHON" make_results.py
