"""A vision tower's patch embedding in bf16 on the CPU: PyTorch's own Conv2d against magvla's ``CpuFp32Conv2d``.

    python benchmarks/cpu_conv.py [--json]

The hub presets run their backbone in bf16; on the CPU, PyTorch's half-precision convolution is a slow fallback
wherever the image is wide. Times one patch embedding (kernel = stride = 14, 3 -> 1152 channels, the published
SigLIP width) on the inputs the backbones give it, one thread, median of 5, and the largest difference between the
two outputs (both bf16).
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch import nn

from magvla_model.backbones.base import CpuFp32Conv2d

# (what, input shape): MiniCPM-V packs each 448 px frame's patches into one 14-pixel-high row; Gemma 3 takes one
# 896 x 896 frame; the magvla presets' 448 px frame as an ordinary image
INPUTS = {
    "minicpm-v packed row (1, 3, 14, 14336)": (1, 3, 14, 14336),
    "gemma-3 frame (1, 3, 896, 896)": (1, 3, 896, 896),
    "a 448 px frame (1, 3, 448, 448)": (1, 3, 448, 448),
}


def _median_ms(conv: nn.Module, x: torch.Tensor, repeats: int = 5) -> float:
    conv(x)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        with torch.no_grad():
            conv(x)
        times.append(time.perf_counter() - start)
    return 1e3 * sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    parser.add_argument("--toy", action="store_true", help="inputs a tenth as wide, one repeat: the suite's run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    plain = nn.Conv2d(3, 1152, 14, stride=14).to(torch.bfloat16)
    fp32 = CpuFp32Conv2d(3, 1152, 14, stride=14).to(torch.bfloat16)
    fp32.load_state_dict(plain.state_dict())
    rows = []
    for what, shape in INPUTS.items():
        if args.toy:  # as many patch rows and columns / 10, whole patches
            shape = (*shape[:2], max(14, shape[2] // 140 * 14), max(14, shape[3] // 140 * 14))
        x = torch.rand(shape).to(torch.bfloat16)
        with torch.no_grad():
            diff = float((plain(x).float() - fp32(x).float()).abs().max())
        repeats = 1 if args.toy else 5
        torch_ms, ours_ms = _median_ms(plain, x, repeats), _median_ms(fp32, x, repeats)
        rows.append(
            {
                "input": what,
                "torch_bf16_ms": round(torch_ms, 2),
                "fp32_on_cpu_ms": round(ours_ms, 2),
                "speedup": float(f"{torch_ms / ours_ms:.3g}"),  # 3 significant digits: a slowdown is not 0.0
                "max_abs_diff": diff,
            }
        )
    if args.json:
        print(json.dumps({"threads": 1, "toy": args.toy, "rows": rows}))
        return
    print("| input | torch bf16 Conv2d | CpuFp32Conv2d | speedup | max abs. difference |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['input']} | {r['torch_bf16_ms']} ms | {r['fp32_on_cpu_ms']} ms | {r['speedup']}x | "
            f"{r['max_abs_diff']:.3g} |"
        )


if __name__ == "__main__":
    main()
