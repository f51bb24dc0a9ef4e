#!/usr/bin/env bash
# The GPU path, measured in one call: <= 8 minutes on one H100, no network, random bf16 weights of the published
# Qwen2.5-VL-7B architecture (nothing to download). Writes $OUT/gpu.json (and the parts it is made of):
#   control step at 448 px with a 4-frame history, with and without the frame-feature cache (benchmarks/inference.py)
#   training step at the paper's batch 64 (micro-batch x accumulation) with LoRA: time, peak memory, samples/s
#   (benchmarks/train_step.py; random samples of the loader's shapes: the GPU image has no dataset stack, so the
#   loader's own time per micro-batch is measured on the CPU machine and compared in docs/benchmarks.md)
# Run it through the device tool:  bash benchmarks/gpu.sh   (OUT defaults to benchmarks/gpu_out)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-benchmarks/gpu_out}"
PY="${PYTHON:-python3}"
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" HF_HUB_OFFLINE=1 TOKENIZERS_PARALLELISM=false
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$OUT/gpu.txt" 2>&1 || true
"$PY" -c 'import torch, transformers, peft; print(torch.__version__, transformers.__version__, peft.__version__)' \
  > "$OUT/versions.txt"
timeout 200 "$PY" benchmarks/inference.py --config 7b --device cuda --steps 20 --json > "$OUT/inference.json" \
  2> "$OUT/inference.log" || echo '{"error": "inference failed; see inference.log"}' > "$OUT/inference.json"
train='{"error": "train_step failed; see train_step.log"}'
for micro in 8 4 2; do  # the largest micro-batch that fits
  if timeout 240 "$PY" benchmarks/train_step.py --config 7b --device cuda --batch 64 --micro-batch "$micro" \
      --steps 2 --json > "$OUT/train_step.json" 2> "$OUT/train_step.log"; then
    train="$(cat "$OUT/train_step.json")"
    break
  fi
done
"$PY" - "$OUT" "$train" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
result = {
    "gpu": (out / "gpu.txt").read_text().strip(),
    "versions": (out / "versions.txt").read_text().strip(),
    "control_step": json.loads((out / "inference.json").read_text()),
    "train_step": json.loads(sys.argv[2]),
}
(out / "gpu.json").write_text(json.dumps(result, indent=1))
print(json.dumps(result))
PY
