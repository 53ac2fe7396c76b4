#!/bin/bash
# issue 30 item 1: G0, G1, G2 fine-tunes of sa-nmp configuration 4 (docs/attention-study.md)
cd /work/main
FLAGS="--steps 3000 --seed 0 --logs data/logs-v4 --val-every-nth-seed 20 --batch-size 4 --workers 0 --threads 1 --checkpoint-every 200 --val-batches 40 --log-every 50 --no-progress --lr 1e-3 --loss lambda_plan=0.05 --loss num_negatives=256 --loss lambda_actor_cost=1.0 --loss lambda_offroad_cost=3.0 --model occupancy_head=true --loss lambda_occupancy=1.0 --loss occupancy_pos_weight=10 --model occupancy_context=4 --model occupancy_width=64 --model plan_upsample=resize --frame-cache data/frame-cache --model attention_init_logit=0.0 --attention-noise-end 0.0 --model attention_tile=4 --model attention_keep=0.05 --loss lambda_attention=0.0"
run() { name=$1; shift
  if [ -f runs/item1/$name/summary.json ]; then echo "$name done"; return; fi
  resume=""; [ -f runs/item1/$name/last.pt ] && resume="--resume"
  echo "START $name $(date -u +%FT%TZ)"
  .venv/bin/python -m pad_sim.train --agent sa-nmp --init runs/agents-v8/sa-nmp/last.pt --out runs/item1/$name $FLAGS "$@" $resume
  echo "END $name $(date -u +%FT%TZ) rc=$?"
}
run G0 --loss detach_reweight=true
run G1 --loss detach_reweight=false
run G2 --loss detach_reweight=false --loss gamma1=0.5
