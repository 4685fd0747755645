#!/bin/bash
# The Riccati QP bench (flexjax bench qp) on a GPU, float64, once per variant.
# VARIANTS: ';'-separated flag sets (default "--block 1;--block 10"); SIZES (default
# "paper"), BATCHES (default "1 1024 4096 16384"), SECS per variant (default 170): ~6 min with the defaults;
# SIZES=paper BATCHES=4096 SECS=90 for ~3 min. Writes $OUT/bench_${TAG:-qp}_<i>.json per variant (logs in /tmp).
source .gpurun/env.sh
IFS=';' read -ra variants <<< "${VARIANTS:---block 1;--block 10}"
for i in "${!variants[@]}"; do
  v=${variants[$i]}; tag=${TAG:-qp}_$i
  timeout ${SECS:-170} python3 -m benchmarks.qp --sizes ${SIZES:-paper} --backends riccati --dtypes float64 \
    --batches ${BATCHES:-1 1024 4096 16384} --repeats 3 --max-seconds 8 $v \
    --out $OUT/bench_$tag.json > /tmp/log_bench_$tag.txt 2>&1
  echo "[$v] rc=$? (bench_$tag.json)"; tail -4 /tmp/log_bench_$tag.txt
  # the throughput rows (the bench writes its file after every size, so a run cut short keeps them)
  python3 -c "
import json, sys
for res in json.load(open(sys.argv[1]))['results']:
    r = res['dtypes']['float64']['riccati']
    print(res['size'], 'single', r['single'], 'proxqp', res['reference']['proxqp'].get('median_s'))
    for b in r['batched']:
        print(res['size'], {k: b.get(k) for k in ('batch', 'median_s', 'solves_per_s', 'statuses', 'accuracy', 'skipped')})
" $OUT/bench_$tag.json
done
date -u
