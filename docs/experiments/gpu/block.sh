#!/bin/bash
# The stages merged into blocks (SolverConfig.block) on the GPU, ~10 min: the Riccati QP bench (bench_qp.sh)
# at the paper size, batches 1 1024 4096, blocks 1 10 5 (SECS per block, default 90), and at the Herdt size,
# batches 1 16384, blocks 1 4; then one closed-loop sample of 1024 sweep trials per recursion
# (flexjax bench trials: sequential, block10, block5; TRIALS_SECS, default 100).
G="--grad-batch 8"
TAG=paper SIZES=paper BATCHES="1 1024 4096" SECS=${SECS:-90} VARIANTS="--block 1 $G;--block 10 $G;--block 5 $G" \
  bash .gpurun/bench_qp.sh
TAG=herdt SIZES=herdt BATCHES="1 16384" SECS=${SECS:-90} VARIANTS="--block 1 $G;--block 4 $G" bash .gpurun/bench_qp.sh
timeout -s INT ${TRIALS_SECS:-100} python3 -m flexjax.cli bench trials --recursions sequential block10 block5 \
  --slots 1024 --out $OUT/trials.json 2>&1 | tail -8
python3 -c "import json; [print(r) for r in json.load(open('$OUT/trials.json'))['results']]"; date -u
