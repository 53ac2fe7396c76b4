#!/bin/bash
# Train and export every shipped learned agent: a thin wrapper of the recipe runner
# (python -m pad_sim.train.recipes; the stages are data in pad_sim/train/recipes.toml).
#
#   scripts/train_agents.sh record            # expert logs -> data/logs-v4 (~40 min on 2 cores)
#   scripts/train_agents.sh train             # every agent -> runs/agents-v7 (the wider header over each v4 card)
#   scripts/train_agents.sh train sa-nmp      # what sa-nmp needs, up to its last stage
#   scripts/train_agents.sh export [NAME ...] # runs/agents -> agents/<name>, with validation
#   scripts/train_agents.sh ablation [NAME]   # the measured runs a chain did not keep (RECIPE v3)
#   scripts/train_agents.sh list              # every stage, done or to do
#
# LOGS / RUNS override the logs and runs folders, RECIPE the recipe (e.g.
# pad_sim/train/recipes_v6.toml, the v6 cards' chain; recipes_v4.toml, the v4 cards' chain and its
# ablations; recipes_v3.toml, v3's).
# Done stages are skipped (re-run after an interruption to resume); a failing stage stops the
# chain, named with its exit status.
set -euo pipefail
cd "$(dirname "$0")/.."
args=()
if [ -n "${LOGS:-}" ]; then args+=(--set "logs=$LOGS"); fi
if [ -n "${RUNS:-}" ]; then args+=(--set "runs=$RUNS"); fi
if [ -n "${RECIPE:-}" ]; then args+=(--recipe "$RECIPE"); fi
case "${1:-}" in
record|train|export|ablation|list) ;;
*) echo "usage: $0 record | train [NAME ...] | export [NAME ...] | ablation [NAME ...] | list" >&2; exit 2;;
esac
exec python -m pad_sim.train.recipes "$1" "${@:2}" "${args[@]}"
