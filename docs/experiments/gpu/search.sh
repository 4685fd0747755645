#!/bin/bash
# The searched step timing on one GPU: the fine-size sweep of all three timings, the paper-size walking push, and
# each timing's cost per solve (docs/experiments/timing_cost.py), into $OUT.
source .gpurun/env.sh
t0=$(date +%s)
timeout ${COST_SECS:-150} python3 docs/experiments/timing_cost.py --out $OUT/cost_gpu.json --sizes herdt fine paper \
  --batch 1024 --repeats 3 > /tmp/log_cost.txt 2>&1; echo "[cost] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 3000 /tmp/log_cost.txt
t0=$(date +%s)
timeout ${WALK_SECS:-100} python3 -m flexjax.cli walk --scenario walk_push_search --size paper --out $OUT/walk_paper \
  > /tmp/log_walk.txt 2>&1; echo "[walk] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 1500 /tmp/log_walk.txt
t0=$(date +%s)
timeout ${SWEEP_SECS:-300} python3 -m flexjax.cli sweep --size fine --backend riccati --methods variable,fixed,search \
  --weights search --refine-width full --slots 1024 --chunk-size 19 --out $OUT/fine_search --quiet > /tmp/log_sweep.txt 2>&1
echo "[sweep] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 3000 /tmp/log_sweep.txt
rm -rf $OUT/fine_search/chunks/rounds/*.npz
