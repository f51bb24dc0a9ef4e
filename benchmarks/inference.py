"""Per-step inference latency of the policy with and without the frame-feature cache.

    python benchmarks/inference.py [--steps 20] [--json]              # CPU, a mid-size random Qwen2.5-VL
    python benchmarks/inference.py --config vision                    # CPU, vision-heavy (448 px, deep tower)
    python benchmarks/inference.py --config 7b --device cuda          # GPU, the real 7B architecture, bf16

Closed-loop control predicts once per 10 Hz step from the last 4 frames; with the cache only the newest frame
goes through the vision tower. Both paths give the same output (tests/model/test_cache.py).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from magvla_model.backbones.qwen import QwenVLBackbone
from magvla_model.cache import FrameFeatureCache
from magvla_model.config import BackboneConfig, HeadConfig, PolicyConfig
from magvla_model.policy import MagVLAPolicy

SIZES = {
    "tiny": ({"hidden": 64, "layers": 2, "vision_hidden": 32, "vision_depth": 2}, 56),  # a smoke test of the script
    "mid": ({"hidden": 256, "layers": 4, "vision_hidden": 128, "vision_depth": 4}, 224),
    # vision-heavy: the 7B's balance at CPU scale (its vision tower sees 448 px frames, 1,024 patches each, and
    # the language model reads only the merged tokens); a small language model, a deeper and wider vision tower
    "vision": ({"hidden": 128, "layers": 2, "vision_hidden": 256, "vision_depth": 8}, 448),
    "7b": ({}, 448),  # the published Qwen2.5-VL-7B architecture, random weights (no download)
}


def _backbone(name: str, size: dict[str, int], cfg: BackboneConfig, device: str) -> QwenVLBackbone:
    if name != "7b":
        return QwenVLBackbone(cfg, tiny_size=size)
    from transformers import Qwen2_5_VLForConditionalGeneration

    from magvla_model.backbones.qwen import qwen25_vl_7b_config, tiny_processor

    processor = tiny_processor(cfg.image_size)
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.bfloat16)
    try:
        with torch.device(device):
            model = Qwen2_5_VLForConditionalGeneration(qwen25_vl_7b_config(processor))
    finally:
        torch.set_default_dtype(previous)
    return QwenVLBackbone(cfg, prebuilt=(processor, model))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", choices=sorted(SIZES), default="mid")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    size, image = SIZES[args.config]
    cfg = PolicyConfig(
        backbone=BackboneConfig(image_size=image, bf16=args.device != "cpu"), head=HeadConfig(d_model=256, heads=8)
    )
    torch.manual_seed(0)
    backbone = _backbone(args.config, size, cfg.backbone, args.device)
    policy = MagVLAPolicy(cfg, backbone=backbone).to(args.device).eval()
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (args.steps + 4, 960, 1280, 3), dtype=np.uint8)
    state = torch.full((1, 4), 5000.0, device=args.device)
    history = torch.full((1, 4, 4), 5000.0, device=args.device)
    cache = FrameFeatureCache(policy.backbone, capacity=8)

    def sync() -> None:
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()

    vision_ms: list[float] = []  # of the cached step: the newest frame's preprocessing + vision tower

    def run(cached: bool) -> list[float]:
        times = []
        for t in range(3, args.steps + 3):
            window = frames[t - 3 : t + 1]
            start = time.perf_counter()
            if cached:
                feats = [f.to(args.device) for f in cache.window(list(range(t - 3, t + 1)), list(window))]
                sync()
                vision_ms.append((time.perf_counter() - start) * 1e3)
                policy.predict(None, ["Push the cargo."], state, history, frame_features=[feats])
            else:
                policy.predict(window[None], ["Push the cargo."], state, history)
            sync()
            times.append((time.perf_counter() - start) * 1e3)
        return times[2:]  # warm-up

    uncached, cached = run(False), run(True)
    vision_ms = vision_ms[2:]
    result = {
        "machine": f"{platform.machine()}, {args.device}",
        "config": args.config,
        "image_size": image,
        "params_m": round(sum(p.numel() for p in policy.parameters()) / 1e6, 1),
        "uncached_ms_median": round(float(np.median(uncached)), 1),
        "cached_ms_median": round(float(np.median(cached)), 1),
    }
    result["speedup"] = round(result["uncached_ms_median"] / result["cached_ms_median"], 2)
    # where the cached step goes: the one new frame (preprocessing + vision tower) and the rest (language model
    # over the 4 frames' tokens, the heads)
    result["cached_new_frame_ms_median"] = round(float(np.median(vision_ms)), 1)
    result["cached_rest_ms_median"] = round(float(np.median(np.array(cached) - np.array(vision_ms))), 1)
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
