#!/usr/bin/env bash
# Simulated runs shared by indicators/ (thesis Table 5.3) and predictor/ (Fig. 5.4-5.5).
#
# Two worlds with the same asset positions (seed 1): RECT (rectangular cuboids) and TREES,
# as the thesis' WAYPOINTS experiments. Per world, one recording (simulate) of each of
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
# Scale (environment): WORLD_SIZE=60 WORLD_COUNT=50 TOUR_LENGTH=120 RANDOM_STOPS=100 for the thesis' sizes.
source "$(dirname "$0")/../common.sh"
start_experiment "$(dirname "$0")"

ASSETS=${ASSETS:-"rect trees"}
WORLD_SIZE=${WORLD_SIZE:-30}
WORLD_COUNT=${WORLD_COUNT:-15}
NOISE_LEVELS=${NOISE_LEVELS:-"0 1 2"}
TOUR_LENGTH=${TOUR_LENGTH:-16}   # m of waypoint tour, driven at SPEED
SPEED=${SPEED:-1.0}              # m/s (one sweep every 0.1 m at 10 Hz)
RANDOM_STOPS=${RANDOM_STOPS:-20}
LINE_LENGTH=${LINE_LENGTH:-8}    # m, front/lat
# build-map threads: 1 is several times faster than "all cores" when the machine is
# oversubscribed (measured here: 20 s vs 84 s per run at load 14 on 2 cores); set
# MAP_THREADS=0 for build-map's default (all cores) on an idle machine.
MAP_THREADS=${MAP_THREADS:-1}

for asset in $ASSETS; do
    step out/worlds/$asset/world.json \
        mapqual gen-world --asset "$asset" --count "$WORLD_COUNT" --size "$WORLD_SIZE" --distribution poisson-cluster --seed 1 \
            --preview out/worlds/$asset/preview.png -o out/worlds/$asset
    step out/references/$asset.npz \
        mapqual build-reference out/worlds/$asset --res 0.1 -o out/references/$asset.npz
done

# one waypoint tour that every world accepts (same positions, widest footprint)
PLACEMENTS=()
for asset in $ASSETS; do PLACEMENTS+=(out/worlds/$asset/placements.csv); done
step out/waypoints.txt "$PYTHON" waypoints.py --size "$WORLD_SIZE" --length "$TOUR_LENGTH" --seed 0 -o out/waypoints.txt "${PLACEMENTS[@]}"

# record BAG ASSET SIMULATE-OPTIONS...: one simulated recording (perfect localisation in /tf)
record() {
    local bag=$1 asset=$2
    shift 2
    step $bag \
        mapqual simulate --world out/worlds/$asset --sensor os1-16 --seed 1 --pose-noise-level 0 "$@" -o $bag
}

# process NAME BAG ASSET LEVEL: map, metrics and statistics of one experiment; the map and
# the statistics see the same noisy poses (localisation noise LEVEL, same seed), as the
# thesis built the maps of each recording with three noise levels (§5.3.3)
process() {
    local name=$1 bag=$2 asset=$3 lvl=$4
    local r=out/runs/$name
    local threads=()
    if [ "$MAP_THREADS" != "0" ]; then threads=(--threads "$MAP_THREADS"); fi
    step $r/map.npz \
        mapqual build-map $bag --res 0.1 --max-range 20 --pose-noise-level "$lvl" --seed 1 "${threads[@]}" -o $r/map.npz
    step $r/metrics/cuboids.csv \
        mapqual eval-metrics --map $r/map.npz --reference out/references/$asset.npz --cuboid 1.0 --z-offset 0.1 \
            --metrics ahd,l1 --occ-threshold 0.8 --no-plots -o $r/metrics
    step $r/$name.npz \
        mapqual stats $bag --cuboid 1.0 --z-offset 0.1 --max-range 20 --pose-noise-level "$lvl" --seed 1 --no-plots -o $r/$name.npz
    echo "runs/$name/$name.npz runs/$name/metrics $asset" >>$PAIRS
}

PAIRS=out/pairs.txt.part
echo "# STATS METRICS WORLD  (written by runs/make_runs.sh)" >$PAIRS
for asset in $ASSETS; do
    record out/bags/${asset}_waypoints.mcap $asset --experiment waypoints out/waypoints.txt --speed "$SPEED"
    for lvl in $NOISE_LEVELS; do
        process ${asset}_waypoints_n$lvl out/bags/${asset}_waypoints.mcap $asset $lvl
    done
done
grep waypoints $PAIRS | sed '1i # STATS METRICS WORLD  (WAYPOINTS runs only: the thesis set-up of Table 5.3)' >out/pairs_waypoints.txt.part
for asset in $ASSETS; do
    record out/bags/${asset}_random.mcap $asset --experiment random --stops "$RANDOM_STOPS"
    process ${asset}_random_n0 out/bags/${asset}_random.mcap $asset 0
    for e in front lat; do
        record out/bags/${asset}_$e.mcap $asset --experiment $e --line-length "$LINE_LENGTH" --speed "$SPEED"
        process ${asset}_${e}_n0 out/bags/${asset}_$e.mcap $asset 0
    done
done
mv $PAIRS out/pairs.txt
mv out/pairs_waypoints.txt.part out/pairs_waypoints.txt
finish_experiment
