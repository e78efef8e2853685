#!/usr/bin/env bash
# The world model's datasets: clean and noisy (sigma 0.1) expert on the scenario tasks for training and
# validation (seeds < 10000), and clean expert on held-out seeds from 10000 (test).
# Usage: agents/data/collect_suite.sh OUT_DIR   (PARTS="0 1" EPISODES=5 TEST_EPISODES=3 by default)
# Part p records EPISODES episodes from seed p*EPISODES (clean) and 500 + p*EPISODES (noisy) per task,
# and one bus_route episode of each kind (seeds p and 500 + p). Finished directories are skipped.
set -euo pipefail
OUT=${1:?usage: collect_suite.sh OUT_DIR}
PY=${PY:-.venv/bin/python}
TASKS="unprotected_left_turn bus_stop_pickup narrow_road_encounter crosswalk_yield overtake_lane_change car_following lane_change"
PARTS=${PARTS:-0 1}
EPISODES=${EPISODES:-5}
TEST_EPISODES=${TEST_EPISODES:-3}
run() { [ -e "$2/manifest.json" ] || nice -n 5 $PY -m unicve_sim.cli data collect --no-progress --out "$2" "${@:3}" --task "$1"; }
for p in $PARTS; do
  for t in $TASKS; do
    run "$t" "$OUT/train/$t-clean-p$p" --seed $((p * EPISODES)) --episodes "$EPISODES"
    run "$t" "$OUT/train/$t-noisy-p$p" --seed $((500 + p * EPISODES)) --episodes "$EPISODES" --action-noise 0.1
  done
  run bus_route "$OUT/train/bus_route-clean-p$p" --seed "$p" --episodes 1
  run bus_route "$OUT/train/bus_route-noisy-p$p" --seed $((500 + p)) --episodes 1 --action-noise 0.1
  [ "$p" = "0" ] && { for t in $TASKS; do run "$t" "$OUT/test/$t" --seed 10000 --episodes "$TEST_EPISODES"; done
                      run bus_route "$OUT/test/bus_route" --seed 10000 --episodes 1; }
done
# held noise (sigma 0.3, a new draw every 1 s) where other vehicles drive behind or beside the bus: its
# future departs from what its past implies, and the followers' reactions are in the data
for t in ${HELD_TASKS:-car_following overtake_lane_change lane_change}; do
  run "$t" "$OUT/train/$t-held" --seed 700 --episodes "$EPISODES" --action-noise 0.3 --noise-hold 10
done
run bus_route "$OUT/train/bus_route-held" --seed 700 --episodes 1 --action-noise 0.3 --noise-hold 10
