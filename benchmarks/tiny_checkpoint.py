"""Write a tiny random checkpoint of a backbone family in the standard Hugging Face layout (offline).

    python benchmarks/tiny_checkpoint.py --family qwen2.5-vl --out /tmp/tiny-qwen
    magvla train DS --out RUN --preset magvla-7b --model-id /tmp/tiny-qwen --steps 2 --batch-size 2 --image-size 112

The model is the family's real class with random weights (``save_pretrained``), the processor its real processor
with an offline byte-level tokenizer (``save_pretrained``): ``AutoModelForImageTextToText.from_pretrained(OUT)`` and
``AutoProcessor.from_pretrained(OUT)`` load it with plain transformers, and magvla's hub presets run on it through
exactly the code path of the published weights.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from magvla_model.backbones.checkpoints import FAMILIES, PRESET_OF, write_tiny_checkpoint  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--family", choices=FAMILIES, required=True)
    parser.add_argument("--out", type=Path, required=True, help="folder to write (created)")
    parser.add_argument("--image-size", type=int, default=112, help="frame side the tiny vision tower expects")
    parser.add_argument("--json", action="store_true", help="(the summary line is JSON either way)")
    args = parser.parse_args()
    if args.out.exists() and any(args.out.iterdir()):
        parser.error(f"{args.out}: exists and is not empty")
    out = write_tiny_checkpoint(args.family, args.out, args.image_size)
    print(json.dumps({"family": args.family, "out": str(out), "preset": PRESET_OF[args.family]}))


if __name__ == "__main__":
    main()
