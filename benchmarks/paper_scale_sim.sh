#!/usr/bin/env bash
# The simulated benchmark of docs/results.md: a paper-scale session (75 episodes, 60:9:6), the cpu preset with
# each of the four heads, their offline metrics side by side, and closed-loop success on A, B, C.
#   bash benchmarks/paper_scale_sim.sh OUT [TRIALS]      then: python benchmarks/results_tables.py OUT
# Sizes: TASKS, HEADS (rolled out), HEAD_STEPS (the four heads' steps; default the preset's), LONG_STEPS, LONG_HEADS;
# TRAIN_ARGS (default --preset cpu) and ROLLOUT_ARGS (e.g. --max-duration 2) are added to each train and rollout
# (the suite runs it at toy size, tests/test_benchmarks.py).
set -euo pipefail
OUT=${1:?usage: paper_scale_sim.sh OUT [TRIALS]}
TRIALS=${2:-20}
M=${MAGVLA:-.venv/bin/magvla}
mkdir -p "$OUT"
source "$(dirname "$0")/paper_session.sh"
for head in act mlp diffusion flow; do
  [ -f "$OUT/RUN_$head/policy/config.json" ] || $M train "$OUT/DS" --out "$OUT/RUN_$head" ${TRAIN_ARGS:---preset cpu} --head $head ${HEAD_STEPS:+--steps $HEAD_STEPS} --json > "$OUT/train_$head.json"
done
$M evaluate "$OUT"/RUN_act "$OUT"/RUN_mlp "$OUT"/RUN_diffusion "$OUT"/RUN_flow --name ACT --name MLP --name Diffusion \
  --name Flow --dataset "$OUT/DS/test" --out "$OUT/eval" > /dev/null
for head in ${HEADS-act mlp diffusion flow}; do
  for task in ${TASKS:-A B C}; do
    $M rollout "$OUT/RUN_$head" --task $task --trials "$TRIALS" ${ROLLOUT_ARGS:-} --out "$OUT/rollout_${head}_$task.json" > /dev/null
  done
done
# ACT trained longer (LONG_STEPS, default 2000 and the paper's 5000), offline beside the 400-step run, and the
# longest one in closed loop
LONG=${LONG_STEPS:-2000 5000}
runs=("$OUT/RUN_act")
names=(--name "ACT 400")
for steps in $LONG; do
  [ -f "$OUT/RUN_act$steps/policy/config.json" ] || $M train "$OUT/DS" --out "$OUT/RUN_act$steps" ${TRAIN_ARGS:---preset cpu} \
    --head act --steps "$steps" --eval-every 1000 --save-every 1000 --json > "$OUT/train_act$steps.json"
  runs+=("$OUT/RUN_act$steps")
  names+=(--name "ACT $steps")
done
$M evaluate "${runs[@]}" "${names[@]}" --dataset "$OUT/DS/test" --out "$OUT/eval_steps" > /dev/null
last=${LONG##* }
for task in ${TASKS:-A B C}; do
  $M rollout "$OUT/RUN_act$last" --task $task --trials "$TRIALS" ${ROLLOUT_ARGS:-} --out "$OUT/rollout_act${last}_$task.json" > /dev/null
done
# the other heads at the paper's 5000 steps too (docs/results.md, "All four heads at 5000 steps"), one core each
for head in ${LONG_HEADS-mlp diffusion flow}; do
  [ -f "$OUT/RUN_${head}5000/policy/config.json" ] || OMP_NUM_THREADS=1 $M train "$OUT/DS" --out "$OUT/RUN_${head}5000" \
    ${TRAIN_ARGS:---preset cpu} --head $head --steps 5000 --eval-every 1000 --save-every 1000 --json > "$OUT/train_${head}5000.json"
  for task in ${TASKS:-A B C}; do
    $M rollout "$OUT/RUN_${head}5000" --task $task --trials "$TRIALS" ${ROLLOUT_ARGS:-} --out "$OUT/rollout_${head}5000_$task.json" > /dev/null
  done
done
