#!/bin/bash
# The full paper-size sweep (sweep.sh) with its recursion chosen first: one closed-loop sample of 1024
# sweep trials per candidate (flexjax bench trials; PROBE, default unroll10 against block10_unroll5), the
# fastest one's solver flags saved in .gpurun/pf/flags.txt (sweep.sh adds them on every later run, so the
# chunk key stays the same), then sweep.sh for the rest of SECS. Once flags.txt exists it only runs sweep.sh.
# Writes $OUT/trials_probe.json and what sweep.sh writes.
#   bash .gpurun/probe_sweep.sh SECS [extra sweep flags]
source .gpurun/env.sh
SECS=$1; shift
start=$(date +%s)
mkdir -p .gpurun/pf
if [ ! -f .gpurun/pf/flags.txt ]; then
  timeout -s INT ${PROBE_SECS:-150} python3 -m flexjax.cli bench trials --size ${PROBE_SIZE:-paper} \
    --recursions ${PROBE:-unroll10 block10_unroll5} --slots ${PROBE_SLOTS:-1024} --segment 10 --repeats 1 \
    --out $OUT/trials_probe.json 2>&1 | tail -5
  python3 - "$OUT/trials_probe.json" > .gpurun/pf/flags.txt <<'PY'
import json, sys
from flexjax.bench_trials import RECURSIONS
try:
    rows = [r for r in json.load(open(sys.argv[1]))["results"] if r["n_failed"] == 0]
except (OSError, ValueError, KeyError):
    rows = []
if rows:  # no row: nothing measured, the sweep's own flags stay
    d = RECURSIONS[min(rows, key=lambda r: float(r["step_ms"]))["recursion"]]  # float: "nan" strings
    ps = d.get("parallel_scan", False)
    print(f"--unroll {d.get('unroll', 1)} --block {d.get('block', 1)}"
          + ("" if ps is False else " --parallel-scan" + ("" if ps is True else f" {ps}")))
PY
  echo "chosen: [$(cat .gpurun/pf/flags.txt)]"
fi
bash .gpurun/sweep.sh $(( SECS - ($(date +%s) - start) )) "$@"
