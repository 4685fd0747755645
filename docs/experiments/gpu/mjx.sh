#!/bin/bash
# The MJX biped on one GPU (docs/experiments/mjx_gpu.py): throughput with the planner against MJX alone at
# batch BATCH (default 4096), the paper's walking push on the robot and the LIP, and the push grid, into $OUT/mjx/.
source .gpurun/env.sh
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
timeout ${SECS:-560} python3 docs/experiments/mjx_gpu.py --out $OUT/mjx --batch ${BATCH:-4096} \
  --parts ${PARTS:-throughput,scenario,grid} > /tmp/log_mjx.txt 2>&1
echo "[mjx] rc=$?"; tail -c 6000 /tmp/log_mjx.txt
