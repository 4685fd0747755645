#!/bin/bash
# combo.sh cut to ~6.5 min, for the last minutes of a session's device time: bench_flags.sh, then the
# paper-size Riccati QP bench at batch 4096 only, sequential against --parallel-scan linear.
bash .gpurun/bench_flags.sh
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 MPLBACKEND=Agg
for ps in none linear; do
  timeout 90 python3 -m flexjax.bench --sizes paper --backends riccati --dtypes float64 --batches 4096 \
    --repeats 2 --max-seconds 8 --grad-batch 1 --parallel-scan $ps --out $OUT/bench_paper_$ps.json > $OUT/log_bench_$ps.txt 2>&1
  echo "bench $ps rc=$?"; tail -4 $OUT/log_bench_$ps.txt
  python3 -c "import json,sys; r=json.load(open(sys.argv[1]))['results'][0]['dtypes']['float64']['riccati']; print('single', r['single']); [print({k: b.get(k) for k in ('batch','median_s','solves_per_s','statuses','accuracy','skipped')}) for b in r['batched']]" $OUT/bench_paper_$ps.json
done
date -u
