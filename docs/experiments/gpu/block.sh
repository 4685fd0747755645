#!/bin/bash
# The stages merged into blocks (SolverConfig.block) on the GPU, ~8 min: the Riccati QP's throughput
# per block size (block_bench.py; paper size at batches 4096 and 1024 with blocks 1 10 5 15, Herdt size
# at 16384 with 1 4 8; SECS, default 300, then no new row), then one closed-loop sample of 1024 sweep
# trials per recursion (flexjax bench trials: sequential, block10, block5; TRIALS_SECS, default 200).
source .gpurun/env.sh
SECS=${SECS:-300} timeout -s INT $(( ${SECS:-300} + 60 )) python3 .gpurun/block_bench.py $OUT/block_bench.json 2>&1 \
  | grep -v Warning | tail -30
timeout -s INT ${TRIALS_SECS:-200} python3 -m flexjax.cli bench trials --recursions sequential block10 block5 \
  --slots 1024 --out $OUT/trials.json 2>&1 | tail -8
python3 -c "import json; [print(r) for r in json.load(open('$OUT/trials.json'))['results']]"; date -u
