#!/usr/bin/env bash
# The world model's datasets (agents.world_model.experiments.SuiteConfig: clean and noisy expert on the
# scenario tasks for training and validation, seeds < 10000; clean expert on held-out seeds from 10000 for
# test; held-noise sets where vehicles drive behind or beside the bus). Finished directories are skipped.
# `unicve-sim world-model experiments` records the same suite itself; this only collects.
# Usage: agents/data/collect_suite.sh OUT_DIR   (PARTS="0 1" EPISODES=5 TEST_EPISODES=3 by default)
set -euo pipefail
OUT=${1:?usage: collect_suite.sh OUT_DIR}
PY=${PY:-.venv/bin/python}
args=(--data-root "$OUT" --parts ${PARTS:-0 1} --episodes "${EPISODES:-5}" --test-episodes "${TEST_EPISODES:-3}")
[ -n "${HELD_TASKS+x}" ] && args+=(--held-tasks $HELD_TASKS)
exec nice -n 5 "$PY" -m agents.world_model.cli collect "${args[@]}"
