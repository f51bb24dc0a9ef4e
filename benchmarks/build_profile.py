"""Where a dataset build's time goes: each stage of ``build-dataset`` timed on its own, on the same raw session.

    python benchmarks/build_profile.py [--episodes 3] [--json]

Stages, per 10 Hz frame written: reading and checking the MCAP files (CRCs, frame count, whole JPEGs), the content
hash, labels + resampling, JPEG decoding (BGR, and straight to RGB), the colour conversion, the video encoding
alone (RGB -> yuv420p + the codec, through PyAV with the build's settings), LeRobot's bookkeeping (``add_frame`` +
``save_episode`` + ``finalize`` with a tiny image, so that no time goes to video), and the whole build.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np
from build_dataset import labelled_session  # benchmarks/ is on the path when a benchmark runs as a script

from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.dataset.resample import resample
from magvla_data.dataset.write import encoder_config, quiet_lerobot
from magvla_data.labels import read_sidecar
from magvla_data.record.curation import content_hash
from magvla_data.record.reader import read_checked
from magvla_data.record.session import Session


def _timed(fn):  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def profile(raw: Path, work: Path, config: BuildConfig) -> dict[str, float]:
    session = Session.open(raw)
    paths = [(session.path_of(e), e) for e in session.episodes]
    stages: dict[str, float] = {}
    episodes, t = _timed(lambda: [read_checked(p, e.frames, e.status) for p, e in paths])
    stages["read_and_check"] = t
    _, stages["content_hash"] = _timed(lambda: [content_hash(r) for r in episodes])

    def resample_all():  # type: ignore[no-untyped-def]
        return [
            resample(r, read_sidecar(p, frames=len(r.frames))["labels"], str(p), config.fps, config.tolerance_s)
            for r, (p, _) in zip(episodes, paths, strict=True)
        ]

    data, stages["labels_and_resample"] = _timed(resample_all)
    jpegs = [
        np.frombuffer(r.frames[int(i)].jpeg, np.uint8)
        for r, d in zip(episodes, data, strict=True)
        for i in d.frame_indices
    ]
    n = len(jpegs)
    stages |= _decode_and_encode(jpegs, work / "enc.mp4", config)
    stages["lerobot_bookkeeping"] = _bookkeeping(data, work / "LR")
    _, stages["whole_build"] = _timed(lambda: build_dataset([raw], work / "DS", config))
    return {"frames_10hz": n, **{f"{k}_ms_per_frame": round(v / n * 1e3, 2) for k, v in stages.items()}}


def _decode_and_encode(jpegs: list[np.ndarray], path: Path, config: BuildConfig) -> dict[str, float]:
    """Each frame decoded (BGR, then RGB directly), converted and encoded one at a time, as the build does."""
    enc = encoder_config(config)
    options = {k: str(v) for k, v in enc.get_codec_options().items()}
    t = dict.fromkeys(("jpeg_decode_bgr", "bgr_to_rgb", "jpeg_decode_rgb", "video_encode"), 0.0)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(enc.vcodec, rate=config.fps, options=options)
        stream.pix_fmt = enc.pix_fmt
        for k, jpeg in enumerate(jpegs):
            a = time.perf_counter()
            bgr = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
            b = time.perf_counter()
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            c = time.perf_counter()
            if hasattr(cv2, "IMREAD_COLOR_RGB"):
                cv2.imdecode(jpeg, cv2.IMREAD_COLOR_RGB)
            d = time.perf_counter()
            if k == 0:
                stream.height, stream.width = rgb.shape[:2]
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                container.mux(packet)
            e = time.perf_counter()
            for key, dt in zip(t, (b - a, c - b, d - c, e - d), strict=True):
                t[key] += dt
        a = time.perf_counter()
        for packet in stream.encode():
            container.mux(packet)
        t["video_encode"] += time.perf_counter() - a
    if not hasattr(cv2, "IMREAD_COLOR_RGB"):
        del t["jpeg_decode_rgb"]
    return t


def _bookkeeping(data: list, root: Path) -> float:  # type: ignore[type-arg]
    quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        "observation.state": {"dtype": "float32", "shape": [4], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
        "phase": {"dtype": "int64", "shape": [1], "names": None},
        "capture_time_s": {"dtype": "float64", "shape": [1], "names": None},
    }
    start = time.perf_counter()
    ds = LeRobotDataset.create("bench/bookkeeping", fps=10, features=feats, root=root, use_videos=False)
    for d in data:
        for k in range(len(d.phase)):
            ds.add_frame(
                {
                    "observation.state": d.state_ticks[k],
                    "action": d.action_ticks[k],
                    "phase": np.array([d.phase[k]], dtype=np.int64),
                    "capture_time_s": np.array([d.capture_time_s[k]], dtype=np.float64),
                    "task": "bench",
                }
            )
        ds.save_episode()
    ds.finalize()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--max-duration", type=float, default=60.0, help="longest episode, s (the suite's run: 2)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="magvla-profile-"))
    try:
        raw = labelled_session(work / "RAW", args.episodes, args.max_duration)  # what build_dataset.py measures
        result = {"machine": f"{platform.machine()}, {os.cpu_count()} cores", "episodes": args.episodes}
        result |= profile(raw, work, BuildConfig(include_timeout=True))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
