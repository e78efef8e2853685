#!/usr/bin/env bash
# The world model's datasets: clean and noisy expert on the scenario tasks (train/val, seeds < 10000)
# and clean expert on held-out seeds from 10000 (test). Usage: agents/data/collect_suite.sh OUT_DIR
set -euo pipefail
OUT=${1:?usage: collect_suite.sh OUT_DIR}
PY=${PY:-.venv/bin/python}
TASKS="unprotected_left_turn bus_stop_pickup narrow_road_encounter crosswalk_yield overtake_lane_change car_following lane_change"
EPISODES=${EPISODES:-5}
TEST_EPISODES=${TEST_EPISODES:-3}
run() { [ -e "$2/manifest.json" ] || nice -n 5 $PY -m unicve_sim.cli data collect --no-progress --out "$2" "${@:3}" --task "$1"; }
for t in $TASKS; do
  run "$t" "$OUT/train/$t-clean" --seed 0 --episodes "$EPISODES"
  run "$t" "$OUT/train/$t-noisy" --seed 500 --episodes "$EPISODES" --action-noise 0.1
done
run bus_route "$OUT/train/bus_route-clean" --seed 0 --episodes 1
run bus_route "$OUT/train/bus_route-noisy" --seed 500 --episodes 1 --action-noise 0.1
for t in $TASKS; do run "$t" "$OUT/test/$t" --seed 10000 --episodes "$TEST_EPISODES"; done
run bus_route "$OUT/test/bus_route" --seed 10000 --episodes 1
