#!/bin/bash
# One call of ~6-7 min when too little device time is left for the sweep: bench_flags.sh (command buffers
# over while loops, closed-loop sample), then the paper-size Riccati QP bench at 1, 1024 and 4096,
# sequential recursions against --parallel-scan linear (issue 3).
bash .gpurun/bench_flags.sh
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 MPLBACKEND=Agg
for ps in none linear; do
  timeout 120 python3 -m flexjax.bench --sizes paper --backends riccati --dtypes float64 --batches 1 1024 4096 \
    --repeats 3 --max-seconds 8 --parallel-scan $ps --out $OUT/bench_paper_$ps.json > $OUT/log_bench_$ps.txt 2>&1
  echo "bench $ps rc=$?"; tail -12 $OUT/log_bench_$ps.txt
done
date -u
