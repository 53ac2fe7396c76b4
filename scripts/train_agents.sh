#!/bin/bash
# Train and export every shipped learned agent, exactly as agents/*.toml record it.
#
#   scripts/train_agents.sh record     # expert logs -> data/logs-v3 (~10 min on 2 cores)
#   scripts/train_agents.sh train      # all agents -> runs/agents (~2.5 h on 2 cores)
#   scripts/train_agents.sh train dense vehicle-seg   # named recipes, one after another
#   scripts/train_agents.sh train ego-dense           # one stage: ego-NAME is the last stage of NAME
#   scripts/train_agents.sh export     # runs/agents -> agents/<name>.{pt,toml}, with validation
#   scripts/train_agents.sh export sa-nmp   # one agent
#
# Two jobs run at a time (one torch thread each) on a 2-core machine. Seeds 1000:1040 of every
# family are disjoint from every benchmark suite's seeds (which start at 0 and 100); the
# training / validation split is by seed (seed % 5 == 4 is validation).
set -euo pipefail
cd "$(dirname "$0")/.."
LOGS=${LOGS:-data/logs-v3}
R=${RUNS:-runs/agents}
SEEDS=1000:1040
FAMILIES="highway merge roundabout intersection"
C="--logs $LOGS --batch-size 4 --workers 0 --threads 1 --checkpoint-every 200 --val-batches 40 \
--log-every 50 --no-progress --lr 1e-3 --loss lambda_plan=0.05"
DATA="for f in $FAMILIES; do python -m pad_sim.envs.record --scenario \$f --seeds $SEEDS --out $LOGS --set duration_s=20; done"
SA="--model attention_init_logit=0.0 --attention-noise-end 0.0"
NEG="--loss num_negatives=256"  # every run after the first dense stage (which used 64)
D12=$R/dense-12k/last.pt  # the dense pre-training every masked variant is fine-tuned from
OLD="--model plan_ego=false"  # the stages before the ego stage: the header without ego input
# The last stage of every agent: 1,200 steps with the planning header's ego-motion input
# (ModelConfig.plan_ego; its new layers start at zero, so each starts from its run's cost volume)
EGO="--steps 1200 $NEG"

train() {  # name, args...: one logged training run
  local name=$1; shift
  mkdir -p "$R/$name"
  echo "python -m pad_sim.train $* $C" >> "$R/commands.txt"  # export composes the card's chain
  echo "START $name $(date -u +%FT%TZ)" >> "$R/timing.txt"
  python -m pad_sim.train "$@" $C > "$R/$name/train.log" 2>&1
  echo "END $name $(date -u +%FT%TZ)" >> "$R/timing.txt"
}

best_sa_nmp() {  # the sa-nmp run with val sparsity >= 0.90 and the lowest validation L2 at 3 s
  python - "$R" <<'PY'
import json, sys
from pathlib import Path
runs = []
for p in sorted(Path(sys.argv[1]).glob("sa-nmp-*/summary.json")):
    m = json.loads(p.read_text())["metrics"]
    runs.append((m["val_sparsity"] < 0.90, m["val_plan_l2_3s_m"], p.parent.name))
print(min(runs)[2])
PY
}

proximity_radius() {  # disc radius [m] covering SA-NMP's active share of the 80 m x 48 m grid
  local source=agents/sa-nmp.toml  # the shipped sa-nmp (its card's whole-validation sparsity)
  if compgen -G "$R/sa-nmp-*/summary.json" > /dev/null; then
    source="$R/$(best_sa_nmp)/summary.json"  # this training's sa-nmp run (the one export picks)
  fi
  python - "$source" <<'PY'
import json, math, sys, tomllib
from pathlib import Path
path = Path(sys.argv[1])
text = path.read_text()
sparsity = (json.loads(text) if path.suffix == ".json" else tomllib.loads(text))["metrics"]["val_sparsity"]
print(round(math.sqrt(max(1 - sparsity, 0.01) * 80 * 48 / math.pi), 1))
print(f"proximity radius from {path}: sparsity {sparsity:.3f}", file=sys.stderr)
PY
}

recipe() {  # name: one agent's training run; needs what its --init / --seg-checkpoint names
  case $1 in
  # dense pre-training in two stages: 6,000 steps with the plain planning header and 64
  # negatives, then 6,000 more with the header's position / scene context (its new layers start
  # at zero, so the second stage starts from the first one's exact cost volume) and 256 negatives
  dense) train dense --agent dense --out $R/dense --steps 6000 --model plan_context=false $OLD
    train dense-12k --agent dense --out $R/dense-12k --init $R/dense/last.pt --steps 6000 $NEG $OLD
    recipe ego-dense;;
  ego-dense) train ego-dense --agent dense --out $R/ego-dense --init $D12 $EGO;;
  vehicle-seg) train vehicle-seg --agent vehicle-seg --out $R/vehicle-seg --steps 300;;
  nmp) train nmp --agent nmp --out $R/nmp --steps 6000 $NEG $OLD; recipe ego-nmp;;
  ego-nmp) train ego-nmp --agent nmp --out $R/ego-nmp --init $R/nmp/last.pt $EGO;;
  # lambda_attention 4.0: from this dense, 2.5 stopped at 89.3% validation sparsity (L2 2.54 m)
  sa-nmp) train sa-nmp-l40 --agent sa-nmp --out $R/sa-nmp-l40 --init $D12 \
    --steps 3000 $SA --loss lambda_attention=4.0 $NEG $OLD
    recipe ego-sa-nmp;;
  ego-sa-nmp) train ego-sa-nmp --agent sa-nmp --out $R/ego-sa-nmp \
    --init $R/sa-nmp-l40/last.pt $SA --loss lambda_attention=4.0 $EGO;;
  road-mask) train road-mask --agent road-mask --out $R/road-mask --init $D12 --steps 3000 \
    $NEG $OLD
    recipe ego-road-mask;;
  ego-road-mask) train ego-road-mask --agent road-mask --out $R/ego-road-mask \
    --init $R/road-mask/last.pt $EGO;;
  # vehicle mask dilated by 3 cells (3 m): its sparsity (~94%) then matches the paper's (93.6%)
  vehicle-mask) train vehicle-mask --agent vehicle-mask --out $R/vehicle-mask \
    --init $D12 --steps 3000 --seg-checkpoint $R/vehicle-seg/last.pt \
    --model vehicle_dilation_px=3 $NEG $OLD
    recipe ego-vehicle-mask;;
  ego-vehicle-mask) train ego-vehicle-mask --agent vehicle-mask --out $R/ego-vehicle-mask \
    --init $R/vehicle-mask/last.pt --seg-checkpoint $R/vehicle-seg/last.pt \
    --model vehicle_dilation_px=3 $EGO;;
  proximity-mask)
    local radius
    radius=$(proximity_radius 2>> "$R/timing.txt")
    train proximity-mask --agent proximity-mask --out $R/proximity-mask \
      --init $D12 --steps 3000 --model proximity_radius_m=$radius $NEG $OLD
    recipe ego-proximity-mask;;
  ego-proximity-mask)
    local radius
    radius=$(proximity_radius 2>> "$R/timing.txt")
    train ego-proximity-mask --agent proximity-mask --out $R/ego-proximity-mask \
      --init $R/proximity-mask/last.pt --model proximity_radius_m=$radius $EGO;;
  *) echo "unknown agent $1" >&2; exit 2;;
  esac
}

case "${1:-}" in
record)
  mkdir -p "$LOGS"
  (python -m pad_sim.envs.record --scenario highway --seeds $SEEDS --out $LOGS --set duration_s=20
   python -m pad_sim.envs.record --scenario merge --seeds $SEEDS --out $LOGS --set duration_s=20) &
  (python -m pad_sim.envs.record --scenario roundabout --seeds $SEEDS --out $LOGS --set duration_s=20
   python -m pad_sim.envs.record --scenario intersection --seeds $SEEDS --out $LOGS --set duration_s=20) &
  wait;;
train)  # train [NAME ...]: the named runs one after another; no name: all, two at a time
  mkdir -p "$R"
  shift
  if [ $# -gt 0 ]; then
    for name in "$@"; do recipe "$name"; done
    exit 0
  fi
  recipe dense &
  (recipe vehicle-seg; recipe nmp) &
  wait
  recipe sa-nmp & recipe road-mask &
  wait
  # proximity-mask sizes its disc from sa-nmp's sparsity, so it comes after it
  recipe vehicle-mask & recipe proximity-mask &
  wait
  echo "ALL DONE $(date -u +%FT%TZ)" >> "$R/timing.txt";;
export)  # export [NAME ...]: every agent by default
  ex() {  # name, run, description: export with the full command chain that made the run
    python -m pad_sim.train.export --checkpoint $R/$2/last.pt --name $1 --evaluate \
      --commands-file $R/commands.txt --data-command "$DATA" \
      --data-seeds "highway, merge, roundabout, intersection $SEEDS, 20 s; validation = seeds with seed % 5 == 4" \
      --description "$3"
  }
  shift
  for name in ${@:-dense nmp road-mask vehicle-mask sa-nmp proximity-mask}; do
    case $name in
    dense) ex dense ego-dense "SA-NMP backbone without a mask (dense pre-training of every masked variant)";;
    nmp) ex nmp ego-nmp "the original NMP backbone (5 blocks, multi-scale concatenation at 1/4), CPU-sized";;
    road-mask) ex road-mask ego-road-mask "SA-NMP backbone gated by the drivable-area mask, fine-tuned from dense";;
    vehicle-mask) ex vehicle-mask ego-vehicle-mask "SA-NMP backbone gated by a vehicle mask (dilated 3 m) from a separately trained LiDAR segmentation net, fine-tuned from dense";;
    sa-nmp) ex sa-nmp ego-sa-nmp "SA-NMP: learned Gumbel-sigmoid attention gating the backbone, fine-tuned from dense";;
    proximity-mask) ex proximity-mask ego-proximity-mask "SA-NMP backbone gated by a disc around the ego sized to SA-NMP's sparsity, fine-tuned from dense";;
    *) echo "unknown agent $name" >&2; exit 2;;
    esac
  done;;
*)
  echo "usage: $0 record | train [NAME ...] | export [NAME ...]" >&2; exit 2;;
esac
