#!/bin/bash
# One variant of the sweep options under review, on the paper-size sweep over 19 directions (10 deg apart):
#   bash .gpurun/options.sh TAG SECS [flags], e.g.
#   bash .gpurun/options.sh A 540 --refine-width full --concurrent-methods
#   bash .gpurun/options.sh B 540 --refine-width full
#   bash .gpurun/options.sh C 540 --refine-width 1 --concurrent-methods
# Each compiles its own programs (no shared cache), so wall times compare on equal terms. Results in .gpurun/opt_TAG,
# resumable: $OUT/opt_TAG.tgz holds the folder (unpack it into .gpurun/ to go on), $OUT/log_TAG.txt the log with the
# progress bar. sweep.json's wall_time_s is the last run's; the table must be the same for every variant.
source .gpurun/env.sh
unset JAX_COMPILATION_CACHE_DIR
TAG=$1; SECS=$2; shift 2
start=$(date +%s)
timeout -s INT -k 20 $SECS python3 -m flexjax.cli sweep --size paper --backend riccati --dir-step 10 --chunk-size 19 \
  --slots 1024 --unroll 5 --block 10 --out .gpurun/opt_$TAG "$@" > $OUT/log_$TAG.txt 2>&1
echo "[$TAG] rc=$? wall=$(( $(date +%s) - start )) s, flags: $*"
tr '\r' '\n' < $OUT/log_$TAG.txt | grep -v '^\s*$' | tail -5
python3 -c "import json, sys; j = json.load(open(sys.argv[1])); print('wall_time_s', j['wall_time_s'])" \
  .gpurun/opt_$TAG/sweep.json 2>/dev/null && cp .gpurun/opt_$TAG/sweep.csv $OUT/sweep_$TAG.csv
tar czf $OUT/opt_$TAG.tgz -C .gpurun opt_$TAG
