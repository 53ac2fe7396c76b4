#!/bin/bash
# issue 30 item 1: a fine-tune's card and its dev endpoints (docs/attention-study.md)
# usage: runs/item1/eval.sh GK
set -e
cd /work/main
K=$1; D=runs/item1/$K
eval "$(grep '^FLAGS=' runs/item1/run.sh)"
if [ "$K" = P1 ]; then INIT=runs/agents-v8/dense/last.pt; EXTRA="--loss detach_reweight=true --attention-keep-start 1.0"
else INIT=runs/agents-v8/sa-nmp/last.pt; EXTRA="$(grep "^run $K " runs/item1/run.sh | cut -d' ' -f3-)"; fi
test -f $D/summary.json
if [ ! -f $D/card/sa-nmp.toml ]; then
  .venv/bin/python -m pad_sim.train.export --checkpoint $D/last.pt --name sa-nmp --out-dir $D/card --version 8 \
    --train-command "python -m pad_sim.train --agent sa-nmp --init $INIT --out $D $FLAGS $EXTRA" \
    --data-command "python -m pad_sim.train.recipes record --recipe pad_sim/train/scratch.toml" \
    --description "issue 30 item 1 $K: sa-nmp, 3,000 steps from $INIT"
fi
cat > $D/spec.toml <<SPEC
# issue 30 item 1's $K, on its own learned cost
name = "sa-nmp-$(echo $K | tr A-Z a-z)"
network = "sa-nmp"
card = "/work/main/$D/card/sa-nmp.toml"
SPEC
[ -f $D/dev-coverage.jsonl ] || .venv/bin/python -m pad_sim.diagnostics.mask_coverage --logs data/dev-logs --card $D/card/sa-nmp.toml --out $D/dev-coverage.jsonl > $D/dev-coverage.txt 2>&1
.venv/bin/python -m pad_sim.bench --agent $D/spec.toml --suite dev --mode open --mode closed-reactive --out $D/dev $([ -d $D/dev ] && echo --resume) --no-progress > $D/dev.log 2>&1
echo "EVAL $K DONE $(date -u +%FT%TZ)"
