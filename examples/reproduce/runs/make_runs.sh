#!/usr/bin/env bash
# Simulated runs shared by indicators/ (thesis Table 5.3) and predictor/ (Fig. 5.4-5.5).
#
# RECT (rectangular cuboids) and TREES worlds, as the thesis' WAYPOINTS experiments, for
# each of WORLD_SEEDS (both types share the asset positions of a seed). Per world, one
# recording (simulate) of each of
#   waypoints  one tour, mapped with localisation noise levels 0, 1, 2 (Table 5.3 set-up),
#   random     (teleport stops), front and lat (straight lines toward / alongside the
#              asset nearest the centre), mapped without noise;
# per map: build-map -> eval-metrics (AHD for U_occ, L1 for U_empty) -> stats.
# The cuboid tiling starts at z = 0.1 m (--z-offset) in eval-metrics and stats alike, so
# the ground voxel layer is in no cuboid (with it, every ground cuboid joins U_occ: about half
# of U_occ here; indicators/ runs that ablation).
#
# Writes out/pairs.txt (all runs) and out/pairs_waypoints.txt ("STATS METRICS WORLD" lines)
# for `mapqual test-indicators --pairs` / `mapqual train-predictor --pairs`.
# Scale (environment): WORLD_SIZE=60 WORLD_COUNT=50 WORLD_SEEDS="1 2 3" TOUR_LENGTH=120 RANDOM_STOPS=100
# for the thesis' sizes.
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

ASSETS=${ASSETS:-"rect trees"}
WORLD_SIZE=${WORLD_SIZE:-30}
WORLD_COUNT=${WORLD_COUNT:-15}
WORLD_SEEDS=${WORLD_SEEDS:-"1 2"}  # worlds per asset type (thesis: 3)
NOISE_LEVELS=${NOISE_LEVELS:-"0 1 2"}
TOUR_LENGTH=${TOUR_LENGTH:-24}   # m of waypoint tour, driven at SPEED
SPEED=${SPEED:-1.0}              # m/s (one sweep every 0.1 m at 10 Hz)
RANDOM_STOPS=${RANDOM_STOPS:-30}
LINE_LENGTH=${LINE_LENGTH:-8}    # m, front/lat
# build-map threads (the maps are the same either way): with the mapper of 2026-12-13 16:00,
# 1 thread took 20 s and all (2) threads 84 s for one run at load 14 on 2 cores; with the
# lock-free mapper (commit edb9b31) on an idle machine 2 threads map 1.4x faster than 1.
# MAP_THREADS=0 gives build-map's default (all cores).
MAP_THREADS=${MAP_THREADS:-1}

# the parameters, for make_results.py of indicators/ and predictor/
printf '{"assets": "%s", "world_size": %s, "world_count": %s, "world_seeds": "%s", "noise_levels": "%s", "tour_length": %s, "speed": %s, "random_stops": %s, "line_length": %s}\n' \
    "$ASSETS" "$WORLD_SIZE" "$WORLD_COUNT" "$WORLD_SEEDS" "$NOISE_LEVELS" "$TOUR_LENGTH" "$SPEED" "$RANDOM_STOPS" "$LINE_LENGTH" >out/config.json

# world W = ASSET_sSEED: every asset type at the same positions for one seed
for seed in $WORLD_SEEDS; do
    PLACEMENTS=()
    for asset in $ASSETS; do
        w=${asset}_s$seed
        step out/worlds/$w/world.json \
            mapqual gen-world --asset "$asset" --count "$WORLD_COUNT" --size "$WORLD_SIZE" --distribution poisson-cluster \
                --seed "$seed" --preview out/worlds/$w/preview.png -o out/worlds/$w
        step out/references/$w.npz \
            mapqual build-reference out/worlds/$w --res 0.1 -o out/references/$w.npz
        PLACEMENTS+=(out/worlds/$w/placements.csv)
    done
    # one waypoint tour that every world of this seed accepts (same positions, widest footprint)
    step out/waypoints_s$seed.txt \
        "$PYTHON" waypoints.py --size "$WORLD_SIZE" --length "$TOUR_LENGTH" --seed "$seed" -o out/waypoints_s$seed.txt "${PLACEMENTS[@]}"
done

# record BAG WORLD SIMULATE-OPTIONS...: one simulated recording (perfect localisation in /tf)
record() {
    local bag=$1 world=$2
    shift 2
    step $bag \
        mapqual simulate --world out/worlds/$world --sensor os1-16 --seed 1 --pose-noise-level 0 "$@" -o $bag
}

# process NAME BAG WORLD TYPE LEVEL: map, metrics and statistics of one experiment; the map and
# the statistics see the same noisy poses (localisation noise LEVEL, same seed), as the
# thesis built the maps of each recording with three noise levels (§5.3.3)
process() {
    local name=$1 bag=$2 world=$3 type=$4 lvl=$5
    local r=out/runs/$name
    local threads=()
    if [ "$MAP_THREADS" != "0" ]; then threads=(--threads "$MAP_THREADS"); fi
    step $r/map.npz \
        mapqual build-map $bag --res 0.1 --max-range 20 --pose-noise-level "$lvl" --seed 1 "${threads[@]}" -o $r/map.npz
    step $r/metrics/cuboids.csv \
        mapqual eval-metrics --map $r/map.npz --reference out/references/$world.npz --cuboid 1.0 --z-offset 0.1 \
            --metrics ahd,l1 --occ-threshold 0.8 --no-plots -o $r/metrics
    step $r/$name.npz \
        mapqual stats $bag --cuboid 1.0 --z-offset 0.1 --max-range 20 --pose-noise-level "$lvl" --seed 1 --no-plots -o $r/$name.npz
    echo "runs/$name/$name.npz runs/$name/metrics $type" >>$PAIRS
}

PAIRS=out/pairs.txt.part
echo "# STATS METRICS WORLD  (written by runs/make_runs.sh)" >$PAIRS
for seed in $WORLD_SEEDS; do
    for asset in $ASSETS; do
        w=${asset}_s$seed
        record out/bags/${w}_waypoints.mcap $w --experiment waypoints out/waypoints_s$seed.txt --speed "$SPEED"
        for lvl in $NOISE_LEVELS; do
            process ${w}_waypoints_n$lvl out/bags/${w}_waypoints.mcap $w $asset $lvl
        done
    done
done
grep waypoints $PAIRS | sed '1i # STATS METRICS WORLD  (WAYPOINTS runs only: the thesis set-up of Table 5.3)' >out/pairs_waypoints.txt.part
for seed in $WORLD_SEEDS; do
    for asset in $ASSETS; do
        w=${asset}_s$seed
        record out/bags/${w}_random.mcap $w --experiment random --stops "$RANDOM_STOPS"
        process ${w}_random_n0 out/bags/${w}_random.mcap $w $asset 0
        for e in front lat; do
            record out/bags/${w}_$e.mcap $w --experiment $e --line-length "$LINE_LENGTH" --speed "$SPEED"
            process ${w}_${e}_n0 out/bags/${w}_$e.mcap $w $asset 0
        done
    done
done
mv $PAIRS out/pairs.txt
mv out/pairs_waypoints.txt.part out/pairs_waypoints.txt
finish_experiment
