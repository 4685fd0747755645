#!/bin/bash
# The full paper-size sweep on a GPU, stopped after SECS seconds and resumable: bash .gpurun/sweep.sh SECS [extra sweep flags]
# (the command of `bash docs/reproduce.sh paper`). Results in .gpurun/pf; writes $OUT/log.txt and the results folder
# as $OUT/pf.tgz (unpack it into .gpurun/ to resume elsewhere).
source .gpurun/env.sh
SECS=$1; shift
mkdir -p .gpurun/pf
# The sweep's compiled programs travel with its folder (.gpurun/pf/jaxcache, keyed by program and GPU), so a
# resumed run, also on a fresh machine, loads them instead of compiling them again.
export JAX_COMPILATION_CACHE_DIR=$PWD/.gpurun/pf/jaxcache
python3 -c "import jax; print(jax.__version__, jax.devices())"
start=$(date +%s)
timeout -s INT -k 20 $SECS python3 -m flexjax.cli sweep --size paper --backend riccati --dir-step 1 \
  --chunk-size 181 --slots 1024 --unroll 5 --block 10 --refine-width full --out .gpurun/pf \
  "$@" > $OUT/log.txt 2>&1
rc=$?
echo rc=$rc wall=$(( $(date +%s)-start ))
tr '\r' '\n' < $OUT/log.txt | grep -v '^\s*$' | tail -40
find .gpurun/pf -type f -not -path '*/jaxcache/*' | head -50; du -sh .gpurun/pf; du -sh .gpurun/pf/jaxcache
tar czf $OUT/pf.tgz -C .gpurun pf
if [ $(stat -c %s $OUT/pf.tgz) -gt 15000000 ]; then  # archives over 15 MB go without the compilation cache
  echo "pf.tgz over 15 MB with the compilation cache: sent without it"
  tar czf $OUT/pf.tgz -C .gpurun --exclude pf/jaxcache pf
fi
ls -la $OUT; date -u
