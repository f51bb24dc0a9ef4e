#!/usr/bin/env bash
# Closed-loop success against the policy's latency on the simulated rig (docs/results.md, "Latency"): the paper-scale
# session of benchmarks/paper_scale_sim.sh, ACT (cpu preset, STEPS steps), then every task with 0, 50, 100 and 200 ms
# of simulated latency under each execution (temporal ensembling, the newest chunk, plain chunks), and at 0 ms with
# uncompressed frames (the control path before frames went through the recorders' JPEG).
#   bash benchmarks/latency_sim.sh OUT [TRIALS]      then: python benchmarks/latency_tables.py OUT
# Sizes: STEPS, LATENCIES, EXECUTIONS, TASKS; TRAIN_ARGS (default --preset cpu) and ROLLOUT_ARGS (e.g. --max-duration 2)
# are added to each train and rollout (the suite runs it at toy size, tests/test_benchmarks.py).
set -euo pipefail
OUT=${1:?usage: latency_sim.sh OUT [TRIALS]}
TRIALS=${2:-10}
STEPS=${STEPS:-2000}
M=${MAGVLA:-.venv/bin/magvla}
mkdir -p "$OUT"
source "$(dirname "$0")/paper_session.sh"
RUN="$OUT/RUN_act$STEPS"
[ -f "$RUN/policy/config.json" ] || $M train "$OUT/DS" --out "$RUN" ${TRAIN_ARGS:---preset cpu} --head act \
  --steps "$STEPS" --eval-every 1000 --save-every 1000 --json > "$OUT/train_act$STEPS.json"
jobs=()
for latency in ${LATENCIES:-0 50 100 200}; do
  for execution in ${EXECUTIONS:-ensemble newest chunk}; do
    for task in ${TASKS:-A B C}; do
      jobs+=("$task --latency-ms $latency --execution $execution --out $OUT/latency_${latency}_${execution}_$task.json")
    done
  done
done
for task in ${TASKS:-A B C}; do jobs+=("$task --jpeg-quality 0 --out $OUT/uncompressed_$task.json"); done
# two rollouts at a time, one thread each (2 cores)
printf '%s\n' "${jobs[@]}" | OMP_NUM_THREADS=1 xargs -P 2 -I{} sh -c \
  "f=\$(echo '{}' | sed 's/.*--out //'); [ -f \"\$f\" ] || $M rollout '$RUN' --backend sim --trials $TRIALS ${ROLLOUT_ARGS:-} --task {} > /dev/null"
