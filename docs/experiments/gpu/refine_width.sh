#!/bin/bash
# One variant of --refine-width on the fine-size sweep over 181 directions (1 deg apart, one chunk, 1024 slots):
#   bash .gpurun/refine_width.sh TAG SECS [flags], e.g.
#   bash .gpurun/refine_width.sh 1 140 --refine-width 1
#   bash .gpurun/refine_width.sh full 140 --refine-width full
# Each compiles its own programs (no shared cache), so wall times compare on equal terms. Every finished round is
# stored with its compute time (.gpurun/rw_TAG/chunks/rounds/*.json: elapsed_s), so a variant stopped at SECS still
# tells how long its rounds took; $OUT/rw_TAG.tgz holds the folder (unpack it into .gpurun/ to go on), $OUT/log_TAG.txt
# the log with the progress bar, $OUT/sweep_TAG.csv the table once the sweep has finished.
source .gpurun/env.sh
unset JAX_COMPILATION_CACHE_DIR
TAG=$1; SECS=$2; shift 2
start=$(date +%s)
timeout -s INT -k 15 $SECS python3 -m flexjax.cli sweep --size fine --dir-step 1 --chunk-size 181 --slots 1024 \
  --out .gpurun/rw_$TAG "$@" > $OUT/log_$TAG.txt 2>&1
echo "[$TAG] rc=$? wall=$(( $(date +%s) - start )) s, flags: $*"
tr '\r' '\n' < $OUT/log_$TAG.txt | grep -v '^\s*$' | tail -3
python3 -c "import json, sys; j = json.load(open(sys.argv[1])); print('wall_time_s', j['wall_time_s'])" \
  .gpurun/rw_$TAG/sweep.json 2>/dev/null && cp .gpurun/rw_$TAG/sweep.csv $OUT/sweep_$TAG.csv
tar czf $OUT/rw_$TAG.tgz -C .gpurun --exclude jaxcache rw_$TAG
