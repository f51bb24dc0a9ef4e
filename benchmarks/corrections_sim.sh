#!/usr/bin/env bash
# Learning from corrections on the simulated rig (docs/results.md, "Corrections"): the paper-scale session, ACT
# (cpu preset, STEPS steps) as the base policy, ROUNDS rounds of the DAgger-style loop (rollouts on layouts 20000+
# with --corrections, label, build with the demonstrations, train again), and the control: the same base data plus
# plain demonstrations of the same operator time per task (new seeds, train only), trained alike. Every policy is
# then evaluated on the unseen layouts 10000+ (TRIALS per task).
#   bash benchmarks/corrections_sim.sh OUT [TRIALS] [CORRECTION_TRIALS]      then: python benchmarks/corrections_tables.py OUT
# Sizes: STEPS, ROUNDS, TASKS; TRAIN_ARGS (default --preset cpu), ROLLOUT_ARGS, CORRECTION_ARGS and RECORD_ARGS are
# added to each train, evaluation rollout, correction rollout and demonstration, BUILD_ARGS to each build (the
# suite runs it at toy size).
set -euo pipefail
OUT=${1:?usage: corrections_sim.sh OUT [TRIALS] [CORRECTION_TRIALS]}
TRIALS=${2:-20}
CTRIALS=${3:-20}
STEPS=${STEPS:-2000}
ROUNDS=${ROUNDS:-1}
M=${MAGVLA:-.venv/bin/magvla}
PY=${PYTHON:-.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
mkdir -p "$OUT"
source "$(dirname "$0")/paper_session.sh"
train() {  # DS RUN
  [ -f "$2/policy/config.json" ] || $M train "$1" --out "$2" ${TRAIN_ARGS:---preset cpu} --head act --steps "$STEPS" \
    --eval-every 1000 --save-every 1000 --json > "$2.train.json"
}
train "$OUT/DS" "$OUT/RUN_act$STEPS"
policy="$OUT/RUN_act$STEPS"
sessions=("$OUT/RAW")
for round in $(seq 1 "$ROUNDS"); do
  corr="$OUT/CORR$round"
  for task in ${TASKS:-A B C}; do  # a task whose rollouts finished is not rolled out again (its takeovers are in)
    [ -f "$OUT/corrections_${round}_$task.json" ] || $M rollout "$policy" --task $task --trials "$CTRIALS" \
      --first-seed $((20000 + 1000 * round)) --corrections "$corr" ${CORRECTION_ARGS:-} \
      --out "$OUT/corrections_${round}_$task.json" > /dev/null
  done
  [ -f "$OUT/labels_corr$round.json" ] || $M label-phases "$corr" --json > "$OUT/labels_corr$round.json"
  sessions+=("$corr")
  [ -d "$OUT/DS_corr$round" ] || $M build-dataset "${sessions[@]}" --out "$OUT/DS_corr$round" --json ${BUILD_ARGS:-} > "$OUT/build_corr$round.json"
  train "$OUT/DS_corr$round" "$OUT/RUN_corr$round"
  policy="$OUT/RUN_corr$round"
done
# the control: plain demonstrations, as much operator time per task as all the rounds' corrections (kept spans)
if [ ! -d "$OUT/DS_demo" ]; then
  for task in ${TASKS:-A B C}; do
    need=$($PY - "$task" "${sessions[@]:1}" <<'PY'
import json, sys
from pathlib import Path
task, total = sys.argv[1], 0.0
for root in sys.argv[2:]:
    trims = {}
    curation = Path(root, "curation.json")
    if curation.exists():
        for d in json.loads(curation.read_text())["decisions"]:
            trims[d["episode"]] = (d["start_s"] or 0.0) if d["action"] == "trim" else 0.0
    for e in json.loads(Path(root, "session.json").read_text())["episodes"]:
        if e["task"] == task and e["status"] in ("complete", "timeout"):
            total += (e["duration_s"] or 0.0) - trims.get(e["index"], 0.0)
print(f"{total:.3f}")
PY
)
    seed=1000
    while $PY -c "import json,sys; from pathlib import Path; p=Path('$OUT/DEMO/session.json'); eps=[e for e in json.loads(p.read_text())['episodes'] if e['task']=='$task'] if p.exists() else []; sys.exit(0 if sum(e['duration_s'] or 0 for e in eps) < $need else 1)"; do
      $M record --backend sim --task $task --episodes 1 --seed $seed --out "$OUT/DEMO" ${RECORD_ARGS:-} > /dev/null
      seed=$((seed + 1))
    done
  done
  $M label-phases "$OUT/DEMO" --json > "$OUT/labels_demo.json"
  $M build-dataset "$OUT/RAW" "$OUT/DEMO" --train-only "$OUT/DEMO" --out "$OUT/DS_demo" --json ${BUILD_ARGS:-} > "$OUT/build_demo.json"
fi
train "$OUT/DS_demo" "$OUT/RUN_demo"
for run in "act$STEPS" $(seq -f "corr%g" 1 "$ROUNDS") demo; do
  for task in ${TASKS:-A B C}; do
    [ -f "$OUT/eval_${run}_$task.json" ] || $M rollout "$OUT/RUN_$run" --task $task --trials "$TRIALS" ${ROLLOUT_ARGS:-} \
      --out "$OUT/eval_${run}_$task.json" > /dev/null
  done
done
