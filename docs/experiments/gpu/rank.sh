#!/bin/bash
# The tuning surrogate's rank agreement with the sweep's metric (docs/experiments/surrogate_rank.py) on one GPU:
# SETTINGS (default 50) random weight settings x 5 directions at the fine size, variable then fixed timing, into
# $OUT/surrogate_rank_<method>/. Logs go to /tmp.
source .gpurun/env.sh
for m in ${METHODS:-variable fixed}; do
  timeout ${SECS:-280} python3 docs/experiments/surrogate_rank.py --out $OUT/surrogate_rank_$m --size fine \
    --method $m --settings ${SETTINGS:-50} > /tmp/log_rank_$m.txt 2>&1
  echo "[rank $m] rc=$?"; tail -12 /tmp/log_rank_$m.txt
done
