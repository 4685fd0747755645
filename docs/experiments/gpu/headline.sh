#!/bin/bash
# The headline GPU benchmarks, ~9 min: the QP bench at the Herdt size (dense IPM and Riccati, batches 1 4096 16384;
# HERDT_SECS, default 200) to $OUT/bench_herdt.json, at the paper size (Riccati, stages in blocks of 1 and 10,
# batches 1 4096: bench_qp.sh with TAG=paper, PAPER_SECS per block, default 110), then breakdown.sh at batches
# 1 16384 (BREAKDOWN_SECS, default 120) to $OUT/breakdown.json. Logs go to /tmp.
source .gpurun/env.sh
G="--grad-batch 8"
timeout ${HERDT_SECS:-200} python3 -m benchmarks.qp --sizes herdt --backends ipm riccati --dtypes float64 \
  --batches 1 4096 16384 --repeats 3 --max-seconds 8 $G --out $OUT/bench_herdt.json > /tmp/log_herdt.txt 2>&1
echo "[herdt] rc=$?"; tail -3 /tmp/log_herdt.txt
python3 - $OUT/bench_herdt.json <<'PY'
import json, sys
for res in json.load(open(sys.argv[1]))["results"]:
    for name, r in res["dtypes"]["float64"].items():
        print(res["size"], name, "single", r["single"].get("median_s"), "proxqp", res["reference"]["proxqp"].get("median_s"))
        for b in r["batched"]:
            print(" ", {k: b.get(k) for k in ("batch", "median_s", "solves_per_s", "statuses", "accuracy", "skipped")})
PY
TAG=paper SIZES=paper BATCHES="1 4096" SECS=${PAPER_SECS:-110} VARIANTS="--block 1 $G;--block 10 $G" bash .gpurun/bench_qp.sh
SECS=${BREAKDOWN_SECS:-120} BATCHES="1 16384" bash .gpurun/breakdown.sh
