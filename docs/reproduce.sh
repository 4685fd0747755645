#!/usr/bin/env bash
# Re-create one experiment of docs/results/ from scratch:
#
#     bash docs/reproduce.sh EXPERIMENT [OUT]      # OUT defaults to docs/results/EXPERIMENT
#     bash docs/reproduce.sh --list
#
# Each experiment runs into a fresh scratch folder, then copies its table, metadata and plots (not the
# resumable chunk files) into OUT, replacing what was there, and writes OUT/command.txt with the commands.
# Times are for a 2-core CPU unless marked GPU. Needs `pip install .` (the `flexjax` command).
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A ABOUT=(
  [default]="the default sweep: 19 directions, Herdt size (T = 0.1 s), both timings (1-3 min)"
  [fine]="the sweep at T = 0.05 s, N = 32 (~3-4 min)"
  [herdt181]="181 directions at 1 deg, Herdt size (~5 min)"
  [rotated]="the default sweep with the paper's rotated double-support box (~1-2 min)"
  [window_tolerance]="5 directions, Herdt size, 5 settings of the recovery window and tolerance (~5 min)"
  [search]="the default sweep with every step decision mode (fixed, the paper's rule, 'search' with and without the swing choice, 'exact'), their nominal walking and cost (~20 min)"
  [search_fine]="the same at T = 0.05 s, N = 32, without the swing choice (~35 min)"
  [search_swing_fine]="the search with the swing choice at T = 0.05 s, N = 32 (GPU: ~3 min on one H200; CPU: over 8 h)"
  [landing]="the default and fine sweeps with the foot landing on the sample grid and at the planned duration (--landing exact; ~12 min)"
  [push_phase]="the default sweep with the push 0, 0.1, 0.2, 0.3 and 0.4 s into the 0.5 s step (~6 min)"
  [window_tolerance_fine]="7 directions, T = 0.05 s, 5 settings of the recovery window and tolerance (~17 min)"
  [paper]="the full paper-size sweep: 181 directions, T = 0.01 s, N = 150 (GPU: ~18 min on one H100)"
  [paper_exact]="exact DCM timing at the paper size, 19 directions 10 deg apart (GPU: ~6 min on one H200)"
  [walks]="the paper's walking-push and push-recovery scenarios for every timing at the Herdt, fine and paper sizes (~10 min, and the search at the paper size: GPU, ~4 min on one H200)"
  [replay]="one fine-size sweep trial in full, 80 deg at 0.759 m/s, both timings (~3 min)"
  [tune]="flexjax tune: gradient tuning of a1..a5, fine size, variable timing, against CMA-ES and random search (~30 min)"
  [tune_landing]="flexjax tune with the foot landing at the planned duration (--landing exact), so that the gradient sees the landing times (~35 min)"
  [tune_fixed]="flexjax tune for fixed timing, against the same baselines (~25-40 min)"
  [tune_exact]="flexjax tune for exact DCM timing, against the same baselines (~30 min)"
  [surrogate_rank]="the tuning surrogate's v* against the sweep's for 50 random weight settings x 3 directions (~70 min)"
  [mjx_sweep]="the sweep on the MJX biped beside the LIP's, and the LIP from the robot's states: 5 directions, Herdt size, 0.02 m/s, 3 s window (~12 min)"
  [mjx_sweep_heldout]="the same at 22.5, 67.5, 112.5 and 157.5 deg, directions the controller's gain was not chosen on (~12 min)"
  [mjx_sweep_fine]="the MJX sweep beside the LIP's at the fine size (T = 0.05 s), 19 directions (GPU: ~5.5 min on one H100, ~4.5 of them compiling; then ~13 min of LIP sweep and comparison on a 2-core CPU)"
  [mjx_why]="what the LIP leaves out, measured on the robot's pushed walks at its largest recovered push and the next (~2 min)"
  [mjx_why_fine]="the same at T = 0.05 s at 80 and 90 deg, where variable timing keeps least of the LIP's push (GPU: ~3.5 min on one H200)"
  [mjx_dcm_gain]="the walking controller's DCM feedback gain against the robot's and the LIP's maximum push (~15 min)"
  [mjx_scenario]="the paper's walking push on the MJX biped against the LIP, and its picture (~5 min)"
  [bench_cpu]="flexjax bench qp on the CPU: latency, throughput and accuracy against the reference solvers (~10 min)"
)

if [ "${1:-}" = "--list" ] || [ $# -lt 1 ]; then
  for k in "${!ABOUT[@]}"; do printf '%-22s %s\n' "$k" "${ABOUT[$k]}"; done | sort
  [ $# -ge 1 ] || exit 2
  exit 0
fi
exp=$1
[ -n "${ABOUT[$exp]:-}" ] || { echo "unknown experiment '$exp' (bash docs/reproduce.sh --list)" >&2; exit 2; }
out=${2:-docs/results/$exp}
scratch=$(mktemp -d "${TMPDIR:-/tmp}/flexjax-$exp.XXXXXX")
trap 'rm -rf "$scratch"' EXIT
cmds=()

run() {  # run and record one command; $S stands for the scratch folder in the record
  cmds+=("${*//$scratch/\$S}")
  echo "+ ${*//$scratch/\$S}" >&2
  "$@"
}
sweep() {  # a sweep into $scratch/$1, its table, metadata and plots kept
  local d=$scratch/$1; shift
  run flexjax sweep "$@" --out "$d"
}

case $exp in
  default) sweep . ;;
  fine) sweep . --size fine --backend riccati --chunk-size 64 ;;
  herdt181) sweep . --dir-step 1 --backend riccati --chunk-size 362 ;;
  rotated) sweep . --ds-form rotated ;;
  window_tolerance|window_tolerance_fine)
    if [ "$exp" = window_tolerance ]; then opts=(--directions 0,45,90,135,180)
    else opts=(--size fine --backend riccati --directions 0,45,80,90,100,135,180); fi
    for wt in "4 0.05" "6 0.05" "10 0.05" "6 0.02" "6 0.1"; do
      set -- $wt
      sweep "w$1_t$2" "${opts[@]}" --window "$1" --tol "$2"
    done
    run python docs/experiments/summarise.py window-tolerance "$scratch" ;;
  search|search_fine)
    # the swing choice (search_swing) doubles the search's QPs: at the Herdt size only on a CPU
    if [ "$exp" = search ]; then size=herdt; opts=(--methods variable,fixed,search,search_swing,exact)
    else size=fine; opts=(--methods variable,fixed,search,exact --size fine --backend riccati --chunk-size 64); fi
    sweep . --weights search "${opts[@]}"
    run python docs/experiments/nominal_walking.py --out "$scratch/walking.csv" --sizes "$size"
    if [ "$exp" = search ]; then  # what each timing costs per solve, at both sizes
      run python docs/experiments/timing_cost.py --out "$scratch/cost_cpu.json" --sizes herdt fine --batch 64
    fi ;;
  search_swing_fine) sweep . --weights search --methods search_swing --size fine --backend riccati --chunk-size 64 ;;
  landing)
    for l in sample exact; do
      sweep "herdt_$l" --landing "$l"
      sweep "fine_$l" --size fine --backend riccati --chunk-size 64 --landing "$l"
    done
    run python docs/experiments/summarise.py landing "$scratch" ;;
  push_phase)
    for at in 0.0 0.1 0.2 0.3 0.4; do sweep "at$at" --push-at "$at"; done
    run python docs/experiments/summarise.py push-phase "$scratch" ;;
  paper)
    sweep . --size paper --backend riccati --dir-step 1 --chunk-size 181 --slots 1024 --unroll 5 --block 10 \
      --refine-width full ;;
  paper_exact) sweep . --size paper --methods exact --dir-step 10 --unroll 5 --refine-width full --slots 1024 --chunk-size 19 ;;
  walks)
    for sc in walk_push_variable walk_push_fixed walk_push_exact recover_one recover_multi recover_one_exact \
              recover_multi_exact; do
      for size in herdt fine paper; do run flexjax walk --scenario "$sc" --size "$size" --out "$scratch/${sc}_$size"; done
    done
    for sc in walk_push_search recover_one_search recover_multi_search; do
      for size in herdt fine paper; do run flexjax walk --scenario "$sc" --size "$size" --out "$scratch/${sc}_$size"; done
    done
    run python docs/experiments/summarise.py walks "$scratch" ;;
  replay)
    for m in variable fixed; do
      run flexjax replay --size fine --backend riccati --method "$m" --direction 80 --push 0.759375 --out "$scratch/$m"
    done ;;
  tune) run flexjax tune --out "$scratch" ;;
  tune_fixed) run flexjax tune --method fixed --out "$scratch" ;;
  tune_landing) run flexjax tune --landing exact --out "$scratch" ;;
  tune_exact) run flexjax tune --method exact --out "$scratch" ;;
  surrogate_rank)
    run python docs/experiments/surrogate_rank.py --out "$scratch" --size fine --method variable --settings 50 \
      --directions 0,90,135 ;;
  mjx_sweep)
    opts=(--directions 0,45,90,135,180 --resolution 0.02 --v-max 0.8 --window 3)
    sweep mjx --plant mjx "${opts[@]}"
    sweep lip "${opts[@]}"
    run python docs/experiments/mjx_vs_lip.py --mjx "$scratch/mjx" --lip "$scratch/lip" --out "$scratch" ;;
  mjx_sweep_heldout)
    opts=(--directions 22.5,67.5,112.5,157.5 --resolution 0.02 --v-max 0.8 --window 3)
    sweep mjx --plant mjx "${opts[@]}"
    sweep lip "${opts[@]}"
    run python docs/experiments/mjx_vs_lip.py --mjx "$scratch/mjx" --lip "$scratch/lip" --out "$scratch" ;;
  mjx_sweep_fine)
    opts=(--size fine --directions 0,10,20,30,40,50,60,70,80,90,100,110,120,130,140,150,160,170,180 --resolution 0.02
          --v-max 0.8 --window 3)
    sweep mjx --plant mjx "${opts[@]}" --chunk-size 19 --slots 190
    sweep lip "${opts[@]}"
    run python docs/experiments/mjx_vs_lip.py --mjx "$scratch/mjx" --lip "$scratch/lip" --out "$scratch" ;;
  mjx_why)
    run python docs/experiments/mjx_why.py --sweep docs/results/mjx_sweep/mjx --out "$scratch" \
      --cases fixed:0:0,fixed:0:0.32,fixed:0:0.34,variable:90:0.44,variable:90:0.46,fixed:180:0.22,fixed:180:0.24 ;;
  mjx_why_fine)
    run python docs/experiments/mjx_why.py --sweep docs/results/mjx_sweep_fine/mjx --out "$scratch" \
      --cases variable:90:0,variable:90:0.54,variable:90:0.56,fixed:90:0.5,fixed:90:0.52,variable:80:0.52,variable:80:0.54 ;;
  mjx_dcm_gain)
    run python docs/experiments/mjx_dcm_gain.py --sweep docs/results/mjx_sweep/mjx --gains 0.5,1,2,3 \
      --directions 0,90,180 --out "$scratch" ;;
  mjx_scenario)
    run python docs/experiments/mjx_gpu.py --out "$scratch" --parts scenario
    mv "$scratch/mjx_gpu.json" "$scratch/scenario.json"
    run flexjax sim render --scenario walk_push_variable --out "$scratch" ;;
  bench_cpu)
    run flexjax bench qp --sizes herdt --backends ipm riccati --dtypes float64 --batches 1 256 --out "$scratch/bench_herdt.json"
    run flexjax bench qp --sizes paper --backends ipm riccati --block 10 --dtypes float64 --batches 1 16 \
      --out "$scratch/bench_paper.json" ;;
esac

rm -rf "$out"; mkdir -p "$out"
# keep tables, metadata and plots; drop resumable chunks and raw trajectories
(cd "$scratch" && find . -path '*/chunks' -prune -o -type f \( -name '*.csv' -o -name '*.json' -o -name '*.png' \) -print) |
  while read -r f; do mkdir -p "$out/$(dirname "$f")"; cp "$scratch/$f" "$out/$f"; done
case $exp in  # keep the docs small: table.png summarises the settings, the paper-size walks show the scenarios
  window_tolerance*) rm -f "$out"/w*_t*/*.png ;;
  push_phase) rm -f "$out"/at*/*.png ;;
  landing) rm -f "$out"/*/*.png ;;
  walks)  # plots of the paper-size runs and of the searched timing's fine-size recoveries
    for d in "$out"/*_herdt "$out"/*_fine; do
      case $d in *recover_*_search_fine) ;; *) rm -f "$d"/*.png ;; esac
    done ;;
  replay) rm -f "$out"/*/walk_xy.png "$out"/*/walk_time.png ;;
  tune*) rm -f "$out"/checkpoint.json ;;  # the resume state (summary.json holds the results)
  mjx_sweep*) rm -f "$out"/*/*.png ;;  # polar.png compares the two
esac
{ echo "# bash docs/reproduce.sh $exp   (\$S: a scratch folder; its tables, metadata and plots are copied here)"
  printf '%s\n' "${cmds[@]}"; } > "$out/command.txt"
echo "wrote $out" >&2
