"""What ``rollout --corrections`` adds to a simulated trial: the recording camera (its own renderer, 30 Hz).

    python benchmarks/extra_camera.py [--frames 120] [--repeats 5] [--json]

Times a physics step with and without a 1280x960 frame of ``SimRig.extra_camera`` (one frame per 30 Hz tick),
and prints the camera's cost per frame and per simulated second.
"""

from __future__ import annotations

import argparse
import json
import time


def main(frames: int = 120, repeats: int = 5, as_json: bool = False) -> None:
    from magvla_data.sim.rig import SimRig, SimRigConfig

    rig = SimRig(SimRigConfig(task="B", seed=1))
    camera = rig.extra_camera()
    camera.read()  # draw the static scene once
    costs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(frames):
            rig.step()
            camera.read()
        with_camera = (time.perf_counter() - start) / frames
        start = time.perf_counter()
        for _ in range(frames):
            rig.step()
        costs.append(with_camera - (time.perf_counter() - start) / frames)
    per_frame_ms = 1e3 * sorted(costs)[len(costs) // 2]
    result = {
        "frames": frames,
        "repeats": repeats,
        "camera_ms_per_frame": round(per_frame_ms, 2),
        "camera_ms_per_sim_s": round(30 * per_frame_ms, 1),
    }
    if as_json:
        print(json.dumps(result))
        return
    frame_ms, sim_s_ms = result["camera_ms_per_frame"], result["camera_ms_per_sim_s"]
    print(f"recording camera: {frame_ms} ms a frame, {sim_s_ms} ms a simulated second")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120, help="physics steps timed per repeat")
    ap.add_argument("--repeats", type=int, default=5, help="repeats (the median is reported)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    main(args.frames, args.repeats, args.json)
