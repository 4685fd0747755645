#!/bin/bash
# Where the dense IPM's batched solve spends its time at the Herdt size (breakdown.py: the solve, the
# polish, one IPM iteration and its primitives, at batches 1 4096 16384; BATCHES to change): ~2-3 min.
# Writes $OUT/breakdown.json.
source .gpurun/env.sh
timeout -s INT ${SECS:-240} python3 docs/experiments/gpu/breakdown.py --out $OUT/breakdown.json \
  --batches ${BATCHES:-1 4096 16384} 2>&1 | tail -40; date -u
