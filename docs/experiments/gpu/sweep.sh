#!/bin/bash
# Full paper-size sweep on the GPU, resumable across calls: bash .gpurun/sweep.sh SECS [extra sweep flags]
# (with the solver flags in .gpurun/pf/flags.txt, which probe_sweep.sh writes, before the extra ones)
source .gpurun/env.sh
SECS=$1; shift
mkdir -p .gpurun/pf
FLAGS=$(cat .gpurun/pf/flags.txt 2>/dev/null)  # the recursion probe_sweep.sh chose, if it ran
python3 -c "import jax; print(jax.__version__, jax.devices())"
start=$(date +%s)
timeout -s INT -k 20 $SECS python3 -m flexjax.cli sweep --size paper --backend riccati --dir-step 1 \
  --chunk-size 181 --slots 1024 --unroll 10 --refine-width full --out .gpurun/pf $FLAGS "$@" > $OUT/log.txt 2>&1
rc=$?
echo rc=$rc wall=$(( $(date +%s)-start ))
tr '\r' '\n' < $OUT/log.txt | grep -v '^\s*$' | tail -40
find .gpurun/pf -type f | head -50; du -sh .gpurun/pf
tar czf $OUT/pf.tgz -C .gpurun pf; ls -la $OUT; date -u
