"""What ``rollout --corrections`` adds to a simulated trial: the recording camera (its own renderer, 30 Hz).

    python benchmarks/extra_camera.py

Times a physics step with and without a 1280x960 frame of ``SimRig.extra_camera`` (one frame per 30 Hz tick),
and prints the camera's cost per frame and per simulated second.
"""

from __future__ import annotations

import json
import time


def main(frames: int = 120, repeats: int = 5) -> None:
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
    result = {"camera_ms_per_frame": round(per_frame_ms, 2), "camera_ms_per_sim_s": round(30 * per_frame_ms, 1)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
