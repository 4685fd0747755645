#!/bin/bash
# Does XLA's command buffer (CUDA graphs) over while loops cut the launch-bound closed-loop sample?
# Paper size, variable timing, unroll10, 256 and 1024 slots: default flags against WHILE/CONDITIONAL graphs (~4 min).
# SLOTS=1024 SECS=70 bash .gpurun/bench_flags.sh: one slot count, ~2.5 min.
source .gpurun/env.sh
run() {  # name, XLA_FLAGS
  XLA_FLAGS="$2" timeout ${SECS:-100} python3 -m flexjax.cli bench trials --size paper --recursions unroll10 --slots ${SLOTS:-256 1024} \
    --segment 10 --repeats 2 --out $OUT/trials_$1.json > $OUT/log_$1.txt 2>&1; echo "$1 rc=$?"; tail -8 $OUT/log_$1.txt | tr "\r" "\n" | tail -8
}
run default ""
run graphs "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
date -u
