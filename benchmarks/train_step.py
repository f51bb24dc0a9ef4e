"""One training step of the policy: time, peak memory, and whether the loader keeps the device fed.

    python benchmarks/train_step.py --dataset DS [--config tiny|mid|7b] [--device cpu|cuda] [--json]
    python benchmarks/train_step.py --config 7b --device cuda --batch 64 --micro-batch 8   # random samples

A step is ``batch / micro_batch`` micro-batches of the real loader (``SplitData.batch``: the cached 4-frame
histories, state windows, action chunks) through forward + backward, then AdamW on the trainable parameters (LoRA
on the language model, the phase head and the action head), as ``magvla train`` does. ``7b`` is the published
Qwen2.5-VL-7B architecture with random bf16 weights (no download), 448 px, LoRA r=16. Reported: the step's wall
time (median over ``--steps`` after one warm-up), the loader's share (batch assembly while the device waits),
peak device memory, and samples/s.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from inference import SIZES, _backbone  # noqa: E402 - the same model builders as the control-step benchmark

from magvla_model.config import BackboneConfig, HeadConfig, LoRAConfig, PolicyConfig  # noqa: E402
from magvla_model.data import SplitData, batch_to  # noqa: E402
from magvla_model.policy import MagVLAPolicy, NormStats  # noqa: E402


class SyntheticData:
    """Random samples with the loader's shapes (for a machine without the dataset stack, e.g. the GPU box)."""

    def __init__(self, cfg: PolicyConfig, n: int = 256) -> None:
        rng = np.random.default_rng(0)
        s, t = cfg.backbone.image_size, cfg.backbone.history
        self.frames = rng.integers(0, 255, (n, t, s, s, 3), dtype=np.uint8)
        self.state = rng.uniform(4000, 16000, (n, 4)).astype(np.float32)
        self.action = rng.normal(0, 20, (n, 4)).astype(np.float32)
        self.chunk, self.window = cfg.head.chunk, cfg.phase.motion_window

    def __len__(self) -> int:
        return len(self.state)

    def stats(self) -> dict[str, list[float]]:
        return {
            "state_mean": self.state.mean(0).tolist(),
            "state_std": self.state.std(0).tolist(),
            "action_mean": self.action.mean(0).tolist(),
            "action_std": self.action.std(0).tolist(),
        }

    def batch(self, rows: np.ndarray, _augment: object = None, _rng: object = None) -> dict[str, object]:
        b = len(rows)
        return {
            "rows": np.asarray(rows),
            "frames": self.frames[rows],
            "frame_ids": [[int(r) * 10 + k for k in range(self.frames.shape[1])] for r in rows],
            "prompts": ["Push the cargo through the channel into the goal."] * b,
            "state": torch.from_numpy(self.state[rows]),
            "state_history": torch.from_numpy(np.repeat(self.state[rows][:, None], self.window, axis=1)),
            "actions": torch.from_numpy(np.repeat(self.action[rows][:, None], self.chunk, axis=1)),
            "action_valid": torch.ones(b, self.chunk, dtype=torch.bool),
            "phase": torch.from_numpy((rows % 2).astype(np.int64)),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, help="A magvla dataset (its train split); random samples if omitted.")
    parser.add_argument("--config", choices=sorted(SIZES), default="mid")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--micro-batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.batch % args.micro_batch:
        parser.error("--batch must be a multiple of --micro-batch")
    size, image = SIZES[args.config]
    on_gpu = args.device.startswith("cuda")
    cfg = PolicyConfig(
        backbone=BackboneConfig(image_size=image, history=4, bf16=on_gpu, lora=LoRAConfig(r=16, alpha=32)),
        head=HeadConfig(d_model=256, heads=8),
    )
    data = SplitData.for_policy(args.dataset / "train", cfg) if args.dataset else SyntheticData(cfg)
    torch.manual_seed(0)
    backbone = _backbone(args.config, size, cfg.backbone, args.device)
    policy = MagVLAPolicy(cfg, NormStats(**data.stats()), backbone=backbone).to(args.device).train()
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=1e-4)
    accumulation = args.batch // args.micro_batch
    rng = np.random.default_rng(0)
    device = torch.device(args.device)

    def step() -> tuple[float, float]:
        loader_s = 0.0
        start = time.perf_counter()
        for _ in range(accumulation):
            t0 = time.perf_counter()
            rows = rng.integers(0, len(data), args.micro_batch)
            batch = batch_to(data.batch(rows, None, rng), device)
            loader_s += time.perf_counter() - t0
            out = policy(batch)
            (out["loss"] / accumulation).backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        if on_gpu:
            torch.cuda.synchronize()
        return time.perf_counter() - start, loader_s

    if on_gpu:
        torch.cuda.reset_peak_memory_stats()
    step()  # warm-up
    timings = [step() for _ in range(args.steps)]
    step_s = float(np.median([t for t, _ in timings]))
    loader_s = float(np.median([lo for _, lo in timings]))
    result = {
        "machine": f"{platform.machine()}, {torch.cuda.get_device_name() if on_gpu else 'cpu'}",
        "config": args.config,
        "data": str(args.dataset) if args.dataset else "synthetic",
        "image_size": image,
        "batch": args.batch,
        "micro_batch": args.micro_batch,
        "accumulation": accumulation,
        "trainable_m": round(sum(p.numel() for p in params) / 1e6, 2),
        "params_m": round(sum(p.numel() for p in policy.parameters()) / 1e6, 1),
        "step_s_median": round(step_s, 3),
        "loader_share": round(loader_s / step_s, 3),
        "samples_per_s": round(args.batch / step_s, 2),
        "peak_memory_gib": round(torch.cuda.max_memory_allocated() / 2**30, 2) if on_gpu else None,
    }
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
