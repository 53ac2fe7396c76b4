#!/bin/bash
# Train and export every shipped learned agent: a thin wrapper of the recipe runner
# (python -m pad_sim.train.recipes; the stages are data in pad_sim/train/recipes.toml).
#
#   scripts/train_agents.sh record            # expert logs -> data/logs-v4
#   scripts/train_agents.sh train             # the v4 cards restored, every agent's run -> runs/agents-v7
#   scripts/train_agents.sh train sa-nmp      # what sa-nmp needs, up to its run
#   scripts/train_agents.sh export [NAME ...] # the runs -> agents/, with validation
#   scripts/train_agents.sh list              # every stage, done or to do
#
# LOGS / RUNS override the logs and runs folders, RECIPE the recipe file; other arguments
# (--dry-run, --jobs N, --set VAR=VALUE) pass through. Done stages are skipped (run it again after
# an interruption to resume); a failing stage stops the chain, named with its exit status.
set -euo pipefail
cd "$(dirname "$0")/.."
args=()
if [ -n "${LOGS:-}" ]; then args+=(--set "logs=$LOGS"); fi
if [ -n "${RUNS:-}" ]; then args+=(--set "runs=$RUNS"); fi
if [ -n "${RECIPE:-}" ]; then args+=(--recipe "$RECIPE"); fi
exec python -m pad_sim.train.recipes "$@" "${args[@]}"
