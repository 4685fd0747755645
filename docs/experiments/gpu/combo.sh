#!/bin/bash
# One call of ~6-7 min when too little device time is left for the sweep: bench_flags.sh, then the
# paper-size QP bench (bench_qp.sh) at batches 1, 1024 and 4096, QP_SECS (default 120) per setting
# (BATCHES=4096 QP_SECS=90: ~5 min in all).
bash .gpurun/bench_flags.sh
SIZES=paper BATCHES="${BATCHES:-1 1024 4096}" SECS=${QP_SECS:-120} bash .gpurun/bench_qp.sh
