"""Dataset build: magvla's path vs LeRobot's default path on the same raw session, and the codec choice.

    python benchmarks/build_dataset.py [--episodes 6] [--json]
    python benchmarks/build_dataset.py --episodes 3 --max-duration 2 --codec-frames 6 --json      (toy size, CI)

magvla: ``build_dataset`` (the whole build: reading and checking the raw files, hashing, resampling, each episode's
video encoded ahead on threads of their own, two episodes at a time, decoding its JPEGs as it goes, OpenCV's colour
conversion, libsvtav1 with a key frame every 10 frames; LeRobot's ``add_frame`` / ``save_episode`` for the rest).
LeRobot default: the same 10 Hz frames through ``LeRobotDataset.add_frame`` with its defaults — frames written as
PNG by the image writer (4 threads, as lerobot-record uses) and encoded with libsvtav1 at ``save_episode``.
Both write the same features. Then random-access decoding of single frames (what training does) for both
videos, and an estimate for the paper-scale simulated session (75 episodes, 20,004 frames at 10 Hz).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import shutil
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np

from magvla_data.contract import RECORD_QUALITY
from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.dataset.collect import collect
from magvla_data.dataset.write import features, frame_values, quiet_lerobot
from magvla_data.labels import label_file
from magvla_data.record.session import Session
from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session

PAPER_FRAMES = 20004  # the simulated paper-scale session of docs/results.md (the paper's has 20,724)


def labelled_session(raw: Path, episodes: int, max_duration_s: float = 60.0) -> Path:
    """A simulated session of ``episodes`` full episodes over tasks A, B, C (seeds 200...), JPEG q85, labelled."""
    for k in range(episodes):
        config = SimRecordConfig(task="ABC"[k % 3], episodes=1, seed=200 + k, max_duration_s=max_duration_s)
        record_sim_session(raw, config)
    session = Session.open(raw)
    for entry in session.episodes:
        label_file(session.path_of(entry))
    return raw


def _lerobot_default(raw: Path, out: Path) -> tuple[float, int]:
    quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    sources, _ = collect([raw], BuildConfig(include_timeout=True))
    start = time.monotonic()
    ds = LeRobotDataset.create(
        "bench/default",
        fps=10,
        features=features(sources[0].frame_shape),
        root=out,
        use_videos=True,
        image_writer_threads=4,
    )
    frames = 0
    for src in sources:
        for k, idx in enumerate(src.data.frame_indices):
            bgr = cv2.imdecode(np.frombuffer(src.raw.frames[int(idx)].jpeg, np.uint8), cv2.IMREAD_COLOR)
            ds.add_frame(frame_values(src.data, k, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "bench"))
            frames += 1
        ds.save_episode()
    ds.finalize()
    return time.monotonic() - start, frames


def _ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM of two RGB frames on their luma (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5)."""
    x, y = (cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float64) for f in (a, b))
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(img: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(img, (11, 11), 1.5)

    mx, my = blur(x), blur(y)
    sxx, syy, sxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    ssim = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(ssim.mean())


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 10 * np.log10(255**2 / max(mse, 1e-12))


CODECS = (
    ("libsvtav1 crf 30, GOP 2 (LeRobot's default)", "libsvtav1", {"crf": "30", "g": "2", "preset": "12"}),
    ("libsvtav1 crf 30, GOP 10 (magvla's default)", "libsvtav1", {"crf": "30", "g": "10", "preset": "12"}),
    ("libsvtav1 crf 30, GOP 20 (--gop 20)", "libsvtav1", {"crf": "30", "g": "20", "preset": "12"}),
    ("h264 x264 ultrafast crf 23, GOP 2", "libx264", {"crf": "23", "g": "2", "preset": "ultrafast"}),
    ("h264 x264 veryfast crf 23, GOP 2", "libx264", {"crf": "23", "g": "2", "preset": "veryfast"}),
)


def codec_table(n_frames: int = 150) -> dict[str, dict[str, float]]:
    """Encode the same simulated 10 Hz frames (JPEG q85 round trip, as recorded) with each setting and measure
    encoding (wall and CPU per frame, OpenCV's I420 conversion included), random-access decoding of single frames
    (seek to the key frame, decode to the target), size, and quality against the source frames (PSNR, SSIM)."""
    import resource

    from magvla_data.sim.episode import EpisodeRunner
    from magvla_data.sim.rig import SimRigConfig

    runner = EpisodeRunner(SimRigConfig(task="B", seed=0))
    frames = []
    while len(frames) < n_frames and not runner.done:
        runner.advance()
        if runner.rig.steps % 24 == 0:  # 10 Hz
            jpeg = cv2.imencode(".jpg", runner.rig.render(), [cv2.IMWRITE_JPEG_QUALITY, RECORD_QUALITY])[1]
            frames.append(cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    out: dict[str, dict[str, float]] = {}
    work = Path(tempfile.mkdtemp(prefix="magvla-codec-"))
    try:
        for name, codec, options in CODECS:
            path = work / f"{len(out)}.mp4"
            start, cpu0 = time.perf_counter(), cpu()
            with av.open(str(path), "w") as c:
                s = c.add_stream(codec, rate=10, options=options)
                s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
                for f in frames:
                    yuv = av.VideoFrame.from_ndarray(cv2.cvtColor(f, cv2.COLOR_RGB2YUV_I420), format="yuv420p")
                    for p in s.encode(yuv):
                        c.mux(p)
                for p in s.encode():
                    c.mux(p)
            encode_s, encode_cpu_s = time.perf_counter() - start, cpu() - cpu0
            with av.open(str(path)) as c:
                decoded = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
            rng = random.Random(0)
            targets = [rng.randrange(len(frames)) / 10 for _ in range(40)]
            with av.open(str(path)) as c:
                stream = c.streams.video[0]
                start = time.perf_counter()
                for t in targets:
                    c.seek(int(t / stream.time_base), stream=stream, backward=True)
                    for frame in c.decode(stream):
                        if frame.time is not None and frame.time >= t - 1e-3:
                            frame.to_ndarray(format="rgb24")
                            break
                decode_ms = (time.perf_counter() - start) / len(targets) * 1e3
            out[name] = {
                "encode_ms_per_frame": round(encode_s / len(frames) * 1e3, 1),
                "encode_cpu_ms_per_frame": round(encode_cpu_s / len(frames) * 1e3, 1),
                "random_access_decode_ms": round(decode_ms, 1),
                "kb_per_frame": round(path.stat().st_size / len(frames) / 1e3, 1),
                "psnr_db": round(float(np.mean([_psnr(a, b) for a, b in zip(frames, decoded, strict=True)])), 2),
                "ssim": round(float(np.mean([_ssim(a, b) for a, b in zip(frames, decoded, strict=True)])), 4),
            }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--max-duration", type=float, default=60.0, help="longest recorded episode, s")
    parser.add_argument("--codec-frames", type=int, default=150, help="frames of the codec comparison")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--codecs-only", action="store_true", help="only the codec table")
    args = parser.parse_args()
    if args.codecs_only:
        print(json.dumps(codec_table(args.codec_frames), indent=None if args.json else 2))
        return
    work = Path(tempfile.mkdtemp(prefix="magvla-build-"))
    try:
        raw = labelled_session(work / "RAW", args.episodes, args.max_duration)
        quiet_lerobot()
        import lerobot.datasets.lerobot_dataset  # noqa: F401  (both paths timed after LeRobot's 5 s import)

        start = time.monotonic()
        summary = build_dataset([raw], work / "DS", BuildConfig(include_timeout=True))
        ours_s = time.monotonic() - start
        frames = sum(summary["frames"].values())
        theirs_s, theirs_frames = _lerobot_default(raw, work / "LR")
        result = {
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "episodes": args.episodes,
            "frames_10hz": frames,
            "magvla_build_s": round(ours_s, 1),
            "lerobot_default_build_s": round(theirs_s, 1),
            "magvla_ms_per_frame": round(ours_s / frames * 1e3, 1),
            "lerobot_default_ms_per_frame": round(theirs_s / theirs_frames * 1e3, 1),
            "speedup": round((theirs_s / theirs_frames) / (ours_s / frames), 2),
            "codecs": codec_table(args.codec_frames),
            "paper_scale_estimate_min_magvla": round(PAPER_FRAMES * ours_s / frames / 60, 1),
            "paper_scale_estimate_min_lerobot_default": round(PAPER_FRAMES * theirs_s / theirs_frames / 60, 1),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(result, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
