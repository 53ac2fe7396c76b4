#!/bin/bash
cd /work/main
eval "$(grep '^FLAGS=' runs/item1/run.sh)"
resume=""; [ -f runs/item1/P1/last.pt ] && resume="--resume"
echo "START P1 $(date -u +%FT%TZ)"
.venv/bin/python -m pad_sim.train --agent sa-nmp --init runs/agents-v8/dense/last.pt --out runs/item1/P1 $FLAGS --loss detach_reweight=true --attention-keep-start 1.0 $resume
echo "END P1 $(date -u +%FT%TZ) rc=$?"
