#!/bin/bash
# The step-decision modes on one GPU: each mode's cost per solve at the Herdt and fine sizes
# (docs/experiments/timing_cost.py, batch 4096), the paper-size walking push with the search, and the fine-size
# sweep of the search with the swing choice, into $OUT.
source .gpurun/env.sh
t0=$(date +%s)
timeout ${COST_SECS:-200} python3 docs/experiments/timing_cost.py --out $OUT/cost_gpu.json --sizes herdt fine \
  --batch 4096 --repeats 3 > $OUT/log_cost.txt 2>&1; echo "[cost] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 2500 $OUT/log_cost.txt
t0=$(date +%s)
timeout ${WALK_SECS:-120} python3 -m flexjax.cli walk --scenario walk_push_search --size paper --out $OUT/walk_paper \
  > $OUT/log_walk.txt 2>&1; echo "[walk] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 800 $OUT/log_walk.txt
t0=$(date +%s)
timeout ${SWEEP_SECS:-240} python3 -m flexjax.cli sweep --size fine --backend riccati --chunk-size 64 \
  --methods search_swing --weights search --out $OUT/swing_fine --quiet > $OUT/log_sweep.txt 2>&1
echo "[sweep] rc=$? $(( $(date +%s) - t0 )) s"; tail -c 1500 $OUT/log_sweep.txt
rm -rf $OUT/swing_fine/chunks/rounds
