"""Training-sample loading: magvla's cached split loader vs plain ``LeRobotDataset(delta_timestamps=...)``.

    python benchmarks/loader.py --dataset DS [--samples 200] [--image-size 112] [--json]

Both produce the same training sample (4-frame history resized to S x S, state history, 5-step action chunk,
phase, prompt) for random rows of DS/train:
  lerobot  LeRobotDataset(delta_timestamps=...) with the PyAV backend: decodes the 4 history frames of every
           sample from the video at 1280x960, then resizes them (what a trainer on LeRobot's loader does)
  magvla   SplitData: every frame decoded once per dataset and stored resized (memory-mapped .npy cache);
           a sample is an index lookup. The one-off cache build is reported separately.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from magvla_data.dataset.build import load_split
from magvla_model.data import SplitData

DELTAS = {
    "observation.images.microscope": [-0.3, -0.2, -0.1, 0.0],
    "observation.state": [-0.3, -0.2, -0.1, 0.0],
    "action": [0.0, 0.1, 0.2, 0.3, 0.4],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--image-size", type=int, default=112)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    s = args.image_size
    rows = np.random.default_rng(0).integers(0, 10**9, args.samples)

    ds = load_split(args.dataset, "train", DELTAS)
    rows = rows % len(ds)
    ds[int(rows[0])]  # open the decoder once
    t0 = time.perf_counter()
    for r in rows:
        item = ds[int(r)]
        frames = (item["observation.images.microscope"].numpy().transpose(0, 2, 3, 1) * 255).astype(np.uint8)
        _ = [cv2.resize(f, (s, s), interpolation=cv2.INTER_AREA) for f in frames]
    lerobot_s = time.perf_counter() - t0

    cache = args.dataset / "train" / ".magvla_cache_bench"
    shutil.rmtree(cache, ignore_errors=True)
    t0 = time.perf_counter()
    data = SplitData(args.dataset / "train", s, cache_dir=cache)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    data = SplitData(args.dataset / "train", s, cache_dir=cache)
    reopen_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for r in rows:
        data.batch(np.array([int(r)]))
    magvla_s = time.perf_counter() - t0
    shutil.rmtree(cache, ignore_errors=True)

    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "train_frames": len(data),
        "samples": args.samples,
        "image_size": s,
        "lerobot_samples_per_s": args.samples / lerobot_s,
        "magvla_samples_per_s": args.samples / magvla_s,
        "speedup": lerobot_s / magvla_s,
        "magvla_cache_build_s": build_s,
        "magvla_cache_build_ms_per_frame": 1000 * build_s / len(data),
        "magvla_reopen_s": reopen_s,
        "break_even_samples": build_s / (lerobot_s / args.samples),
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"{result['machine']}; DS/train {len(data)} frames; {args.samples} random samples at {s} px")
    print(f"  LeRobotDataset(delta_timestamps) : {result['lerobot_samples_per_s']:8.1f} samples/s")
    print(
        f"  magvla SplitData (cached)        : {result['magvla_samples_per_s']:8.1f} samples/s "
        f"({result['speedup']:.0f}x)"
    )
    print(
        f"  one-off cache build              : {build_s:.1f} s ({result['magvla_cache_build_ms_per_frame']:.1f} "
        f"ms/frame), reopen {reopen_s:.2f} s; pays off after {result['break_even_samples']:.0f} samples"
    )


if __name__ == "__main__":
    main()
