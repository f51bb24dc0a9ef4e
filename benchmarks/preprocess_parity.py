"""How far the pixels at control time are from the pixels training saw, per preprocessing path.

    python benchmarks/preprocess_parity.py [--frames 120] [--json]

Training frames: simulator frame ──► JPEG q85 (the recorder) ──► AV1 (the dataset: libsvtav1 crf 30, GOP 10,
preset 12, I420 by OpenCV, as magvla build-dataset encodes) ──► decoded ──► INTER_AREA to S x S.
Control frames, before issue 14: the raw simulator frame resized (Qwen) or the raw frame handed to the HF
processor (Gemma, MiniCPM); after: the same JPEG, then the same resize (``magvla_model/preprocess.py``).
For each model input size S (56: the cpu preset; 112: cpu-tiny; 448: the paper) the table gives the PSNR and the
mean / max absolute difference (0..255) of each control path against the training input of the same frame, the
cost per frame of the JPEG round trip, and what an AV1 round trip at control time would cost: the encoder's CPU
per frame and how many frames it holds back before the first one comes out (frames of latency at 10 Hz).
"""

from __future__ import annotations

import argparse
import json
import time

import av
import cv2
import numpy as np

from magvla_data.jpeg import as_recorded
from magvla_data.sim.episode import EpisodeRunner
from magvla_data.sim.rig import SimRigConfig
from magvla_model.preprocess import to_model_input

SIZES = (56, 112, 448)


def _frames(n: int) -> list[np.ndarray]:
    """n raw 10 Hz frames of a scripted task-B episode (the robot approaches and pushes the cargo)."""
    runner = EpisodeRunner(SimRigConfig(task="B", seed=0))
    out = []
    while len(out) < n and not runner.done:
        runner.advance()
        if runner.rig.steps % 24 == 0:
            out.append(runner.rig.render())
    return out


def _av1_round_trip(frames: list[np.ndarray]) -> tuple[list[np.ndarray], float, int]:
    """The frames through the dataset's codec; CPU ms per frame encoded; frames fed before the first packet."""
    import io
    import resource

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    buf = io.BytesIO()
    held_back = -1
    cpu0 = cpu()
    with av.open(buf, "w", format="mp4") as c:
        s = c.add_stream("libsvtav1", rate=10, options={"crf": "30", "g": "10", "preset": "12"})
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        for k, f in enumerate(frames):
            packets = s.encode(av.VideoFrame.from_ndarray(cv2.cvtColor(f, cv2.COLOR_RGB2YUV_I420), format="yuv420p"))
            if packets and held_back < 0:
                held_back = k
            for p in packets:
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    encode_cpu_ms = (cpu() - cpu0) / len(frames) * 1e3
    buf.seek(0)
    with av.open(buf) as c:
        decoded = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return decoded, encode_cpu_ms, held_back if held_back >= 0 else len(frames)


def _compare(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
    mse = float((diff**2).mean())
    return {
        "psnr_db": round(10 * np.log10(255.0**2 / mse), 2) if mse > 0 else float("inf"),
        "mean_abs": round(float(diff.mean()), 3),
        "max_abs": int(diff.max()),
    }


def measure(n_frames: int) -> dict[str, object]:
    raw = _frames(n_frames)
    start = time.perf_counter()
    jpeg = [as_recorded(f, 85) for f in raw]
    jpeg_ms = (time.perf_counter() - start) / len(raw) * 1e3
    trained, av1_cpu_ms, held_back = _av1_round_trip(jpeg)
    table: dict[str, dict[str, dict[str, float]]] = {}
    for size in SIZES:
        target = np.stack([to_model_input(f, size) for f in trained])
        paths = {
            "raw frame, resized (before)": np.stack([to_model_input(f, size) for f in raw]),
            "JPEG q85, resized (after)": np.stack([to_model_input(f, size) for f in jpeg]),
        }
        table[str(size)] = {name: _compare(x, target) for name, x in paths.items()}
    return {
        "frames": len(raw),
        "model_input_vs_training_input": table,
        "jpeg_round_trip_ms_per_frame": round(jpeg_ms, 2),
        "av1_round_trip": {"encode_cpu_ms_per_frame": round(av1_cpu_ms, 1), "frames_held_back": held_back},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = measure(args.frames)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['frames']} frames; JPEG round trip {result['jpeg_round_trip_ms_per_frame']} ms a frame; AV1 "
          f"round trip {result['av1_round_trip']}")  # fmt: skip
    for size, paths in result["model_input_vs_training_input"].items():  # type: ignore[attr-defined]
        for name, m in paths.items():
            stats = f"PSNR {m['psnr_db']:6.2f} dB  mean |d| {m['mean_abs']:.3f}  max {m['max_abs']}"
            print(f"S={size:>3}  {name:<30} {stats}")


if __name__ == "__main__":
    main()
