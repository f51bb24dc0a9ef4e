"""Simulator speed: physics steps/s, real-time factor, render ms/frame, and two side-by-side ratios.

    python benchmarks/sim_speed.py [--episodes 3] [--frames 300] [--json]

Ratios against the obvious alternatives:
- field + gradient: our closed-form dipole (numpy) vs magpylib's exact cylinder field (one call per magnet,
  gradient by central differences, as a simulator without an analytic gradient would do);
- rendering: our cached background + pre-drawn noise tile vs redrawing the static scene and drawing fresh
  Gaussian noise every frame.
Rendering is measured on one core (``cv2.setNumThreads(1)``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import cv2
import numpy as np

from magvla_data.sim.episode import run_episode
from magvla_data.sim.magnets import MagnetConfig, field_and_gradient_at
from magvla_data.sim.rig import SimRig, SimRigConfig


def physics_steps_per_s(n_steps: int = 4800) -> float:
    rig = SimRig(SimRigConfig(task="B", seed=0))
    world = rig.world
    start = time.perf_counter()
    for _ in range(n_steps):
        p = np.array(world.robot.position)
        world.step(np.array([p - [5000.0, 0.0], p + [3500.0, 0.0]]))
    return n_steps / (time.perf_counter() - start)


def real_time_factor(episodes: int) -> tuple[float, float]:
    sim_s = wall_s = 0.0
    for i, task in zip(range(episodes), "ABCABC", strict=False):
        start = time.perf_counter()
        summary = run_episode(SimRigConfig(task=task, seed=i))
        wall_s += time.perf_counter() - start
        sim_s += summary.duration_s
    return sim_s / wall_s, sim_s


def field_ratio(n: int = 300) -> tuple[float, float]:
    import magpylib as magpy

    cfg = MagnetConfig()
    sources = np.array([[0.004, 0.0, 0.003], [-0.005, 0.0, 0.003]])
    moments = np.stack([cfg.moment_am2] * 2)
    point = np.array([0.0005, 0.0002, 0.0])
    start = time.perf_counter()
    for _ in range(n):
        field_and_gradient_at(point, sources, moments)
    ours = (time.perf_counter() - start) / n
    magnets = [
        magpy.magnet.Cylinder(
            polarization=(0, 0, -cfg.remanence_t), dimension=(cfg.diameter_mm * 1e-3, cfg.length_mm * 1e-3), position=s
        )
        for s in sources
    ]
    h = 1e-7
    probes = np.vstack([point] + [point + d * h * e for e in np.eye(3) for d in (1, -1)])  # (7, 3)
    start = time.perf_counter()
    for _ in range(n // 10):
        for m in magnets:
            m.getB(probes)
    exact = (time.perf_counter() - start) / (n // 10)
    return ours * 1e6, exact * 1e6


def render_ms(frames: int) -> tuple[float, float]:
    cv2.setNumThreads(1)
    rig = SimRig(SimRigConfig(task="C", seed=0))
    renderer = rig.renderer
    robot, cargo = np.array(rig.world.robot.position), np.array(rig.world.cargo.position)
    start = time.perf_counter()
    for i in range(frames):
        renderer.render(robot + i, 0.01 * i, cargo)
    ours = (time.perf_counter() - start) / frames * 1e3
    rng = np.random.default_rng(0)
    n = max(10, frames // 10)
    start = time.perf_counter()
    for i in range(n):  # the obvious way: redraw everything, fresh noise every frame
        img = renderer._draw_background(np.random.default_rng(0))
        renderer.draw_cargo(img, cargo)
        renderer.draw_robot(img, robot + i, 0.01 * i)
        noisy = img.astype(np.float32) + rng.normal(0.0, renderer.config.noise_sigma, img.shape).astype(np.float32)
        noisy.clip(0, 255).astype(np.uint8)
    naive = (time.perf_counter() - start) / n * 1e3
    return ours, naive


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    steps = physics_steps_per_s()
    rtf, sim_s = real_time_factor(args.episodes)
    ours_us, exact_us = field_ratio()
    ours_ms, naive_ms = render_ms(args.frames)
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {cv2.getNumberOfCPUs()} cores".strip(),
        "physics_steps_per_s": round(steps),
        "physics_hz": 240,
        "real_time_factor_no_render": round(rtf, 1),
        "episodes_simulated_s": round(sim_s, 1),
        "field_gradient_us": round(ours_us, 1),
        "magpylib_field_fd_gradient_us": round(exact_us, 1),
        "field_speedup": round(exact_us / ours_us, 1),
        "render_ms_per_frame_1280x960_one_core": round(ours_ms, 2),
        "naive_render_ms_per_frame": round(naive_ms, 1),
        "render_speedup": round(naive_ms / ours_ms, 1),
    }
    if args.json:
        print(json.dumps(result))
        return
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(f"{key:<{width}}  {value}")


if __name__ == "__main__":
    main()
