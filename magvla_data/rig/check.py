"""``magvla rig check``: bring-up of a real rig — open every device, read each for a few seconds, report.

    rig.yaml ──► Sensapex network ──► left / right uMp      (read at the control rate: position, report rate)
             ──► both Touch devices (one servo scheduler)  (every servo sample: rate, jitter, position, buttons)
             ──► microscope camera                          (mode, frame rate, jitter, drops, clock offset)
             ──► with ``jog``: each arm +step then back, after the user confirms (workspace and speed limits apply)

Nothing moves unless ``jog`` confirms it. Each device that cannot be opened is reported with the reason; the others
are still checked. Times are on the master clock (``time.monotonic_ns()``); the camera's clock offset is the median
of its timestamp minus the host receive time (both CLOCK_MONOTONIC on V4L2), and ``wall_minus_master_ns`` is what
every recorded episode stores.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from magvla_data.contract import ARMS
from magvla_data.pacing import FixedRate
from magvla_data.rig.config import RigConfig
from magvla_data.rig.interfaces import DeviceLostError

JOG_TICKS = 50.0
JOG_SPEED_UM_S = 100.0


@dataclass
class DeviceReport:
    """What the check found for one device: ``ok`` with measured ``stats``, or the ``error`` that stopped it."""

    name: str
    kind: str  # manipulator, haptic, camera
    ok: bool
    error: str | None = None
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass
class RigReport:
    devices: list[DeviceReport]
    seconds: float
    wall_minus_master_ns: int

    @property
    def ok(self) -> bool:
        return all(d.ok for d in self.devices)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "seconds": self.seconds, "wall_minus_master_ns": self.wall_minus_master_ns} | {
            "devices": [asdict(d) for d in self.devices]
        }


def _interval_stats(stamps_ns: list[int]) -> dict[str, Any]:
    """Rate (Hz) and interval jitter (ms) of a stream of receive times."""
    if len(stamps_ns) < 3:
        return {"samples": len(stamps_ns), "rate_hz": 0.0, "interval_ms_p50": 0.0, "jitter_ms_p99": 0.0}
    dt_ms = np.diff(np.asarray(stamps_ns, dtype=np.int64)) / 1e6
    span_s = (stamps_ns[-1] - stamps_ns[0]) / 1e9
    p50 = float(np.percentile(dt_ms, 50))
    return {
        "samples": len(stamps_ns),
        "rate_hz": round((len(stamps_ns) - 1) / span_s, 1) if span_s > 0 else 0.0,
        "interval_ms_p50": round(p50, 3),
        "jitter_ms_p99": round(float(np.percentile(np.abs(dt_ms - p50), 99)), 3),
    }


def _open(reports: list[DeviceReport], name: str, kind: str, opener: Callable[[], Any]) -> Any:
    from magvla_data.rig.sensapex_uMp import HardwareSDKMissing

    try:
        return opener()
    except (DeviceLostError, HardwareSDKMissing) as exc:
        reports.append(DeviceReport(name, kind, False, str(exc)))
    return None


def check_rig(
    config: RigConfig, seconds: float = 3.0, jog: Callable[[str], bool] | None = None, jog_ticks: float = JOG_TICKS
) -> RigReport:
    """Open every device of ``config``, read each for ``seconds`` and report; ``jog(arm)`` confirms a jog."""
    from magvla_data.rig.opencv_camera import OpenCVCamera
    from magvla_data.rig.sensapex_uMp import SensapexManipulator, open_ump
    from magvla_data.rig.simulated import simulated_parts
    from magvla_data.rig.touch import TouchPair

    failed: list[DeviceReport] = []
    opened: list[Any] = []
    parts = simulated_parts(config)  # the simulator's devices (rig.yaml "simulated"), checked like the real ones
    if parts is not None:
        parts.simulator.start()
    manipulators: list[Any] = [None, None]
    ump = None
    if parts is not None and parts.manipulators is not None:
        manipulators = list(parts.manipulators)
    else:
        ump = _open(failed, "sensapex", "manipulator", lambda: open_ump(config.sensapex_address, config.sensapex_group))
        if ump is None:
            failed[-1:] = [DeviceReport(f"{arm}_manipulator", "manipulator", False, failed[-1].error) for arm in ARMS]
    if ump is not None:
        for i, arm in enumerate(ARMS):
            name = f"{arm}_manipulator"
            opener = functools.partial(SensapexManipulator, name, ump, config.manipulators[i], config.um_per_tick)
            manipulators[i] = _open(failed, name, "manipulator", opener)
    names = (config.haptics[0].name, config.haptics[1].name)
    if parts is not None and parts.touch is not None:
        touch: Any = parts.touch
    else:
        touch = _open(failed, "haptics", "haptic", lambda: TouchPair(names, stale_s=config.haptic_timeout_s))
        if touch is None:
            error = failed.pop().error
            failed += [DeviceReport(f"{arm}_touch ({names[i]})", "haptic", False, error) for i, arm in enumerate(ARMS)]
    if parts is not None and parts.camera is not None:
        camera: Any = parts.camera
    else:
        camera = _open(failed, "camera", "camera", lambda: OpenCVCamera(config.camera))
    opened = [d for d in (*manipulators, touch, camera) if d is not None]
    try:  # nothing opened: nothing to read, so no waiting out ``seconds``
        reports = _measure(config, manipulators, touch, camera, seconds) if opened else []
        if jog is not None:
            _jog(manipulators, reports, jog, jog_ticks)
    finally:
        for device in opened:
            if jog is not None and device in manipulators:
                with contextlib.suppress(Exception):
                    device.stop()
            with contextlib.suppress(Exception):
                device.close()
        if parts is not None:
            parts.simulator.close()
    order = [f"{a}_manipulator" for a in ARMS]
    devices = sorted(reports + failed, key=lambda d: (order.index(d.name) if d.name in order else 9, d.kind, d.name))
    return RigReport(devices, seconds, time.time_ns() - time.monotonic_ns())


def _measure(config: RigConfig, manipulators: list[Any], touch: Any, camera: Any, seconds: float) -> list[DeviceReport]:
    frames: list[tuple[int, float | None, tuple[int, ...]]] = []
    camera_error: list[str] = []
    stop = threading.Event()

    def read_camera() -> None:
        while not stop.is_set():
            try:
                f = camera.read()
            except DeviceLostError as exc:
                camera_error.append(str(exc))
                return
            frames.append((f.host_ns, f.device_time_s, f.image.shape))

    thread = threading.Thread(target=read_camera, daemon=True, name="rig-check-camera")
    if camera is not None:
        thread.start()
    period_ns = int(1e9 / config.control_hz)
    reads: list[list[int]] = [[], []]
    changes: list[list[int]] = [[], []]
    last: list[Any] = [None, None]
    positions: list[Any] = [None, None]
    haptic: list[list[Any]] = [[], []]
    errors: dict[str, str] = {}
    end = time.monotonic_ns() + int(seconds * 1e9)
    rate = FixedRate(period_ns)
    while time.monotonic_ns() < end:
        for i, m in enumerate(manipulators):
            if m is None or f"m{i}" in errors:
                continue
            try:
                state = m.read()
            except DeviceLostError as exc:
                errors[f"m{i}"] = str(exc)
                continue
            reads[i].append(state.host_ns)
            if state.seq != last[i]:
                changes[i].append(state.host_ns)
                last[i] = state.seq
            positions[i] = state.position_ticks
        if touch is not None:
            for i in range(2):
                haptic[i] += touch.devices[i].drain()
        rate.wait()
    stop.set()
    if camera is not None:
        thread.join(timeout=3.0)
    out = []
    for i, arm in enumerate(ARMS):
        m = manipulators[i]
        if m is None:
            continue
        error = errors.get(f"m{i}")
        stats = {"read": _interval_stats(reads[i]), "position_reports": len(changes[i])}
        if positions[i] is not None:
            stats["position_ticks"] = [round(float(v), 1) for v in positions[i]]
        stats["limits"] = {
            "max_speed_um_s": m.max_speed_um_s,
            "workspace_ticks": [m.config.workspace_min_ticks, m.config.workspace_max_ticks],
        }
        out.append(DeviceReport(f"{arm}_manipulator", "manipulator", error is None, error, stats))
    if touch is not None:
        for i, arm in enumerate(ARMS):
            samples = haptic[i]
            error = None
            try:
                touch.devices[i].read()
            except DeviceLostError as exc:
                error = str(exc)
            stats = _interval_stats([s.host_ns for s in samples])
            if samples:
                stats["position_mm"] = [round(float(v), 2) for v in samples[-1].position_mm]
                stats["buttons_seen"] = sorted({int(s.buttons) for s in samples})
            if error is None and len(samples) < 3:
                error = f"haptic device {touch.devices[i].name!r}: no servo samples in {seconds:g} s"
            out.append(DeviceReport(f"{arm}_touch ({touch.devices[i].name})", "haptic", error is None, error, stats))
    if camera is not None:
        cfg = config.camera
        stats = _interval_stats([f[0] for f in frames])
        stats["mode"] = f"{cfg.width}x{cfg.height} @ {cfg.fps:g} Hz, {cfg.fourcc}, backend {cfg.backend}"
        stats["dropped_frames"] = int(camera.dropped_frames)
        offsets = [d * 1e9 - h for h, d, _ in frames if d is not None]
        stats["device_minus_host_ms"] = round(float(np.median(offsets)) / 1e6, 3) if offsets else None
        if frames:
            stats["frame_shape"] = list(frames[-1][2])
        error = camera_error[0] if camera_error else None
        if error is None and len(frames) < 2:
            error = f"camera: no frames in {seconds:g} s"
        out.append(DeviceReport("camera", "camera", error is None, error, stats))
    return out


def _jog(manipulators: list[Any], reports: list[DeviceReport], confirm: Callable[[str], bool], ticks: float) -> None:
    """Move each arm +ticks in x and back, slowly, after ``confirm(arm)``; the driver's limits clip every move."""
    for i, arm in enumerate(ARMS):
        m = manipulators[i]
        report = next((r for r in reports if r.name == f"{arm}_manipulator"), None)
        if m is None or report is None or not report.ok or not confirm(arm):
            continue
        try:
            start = m.read().position_ticks.copy()
            speed = min(JOG_SPEED_UM_S, m.max_speed_um_s)
            m.move_relative(np.array([ticks, 0.0, 0.0]), speed)
            time.sleep(min(2.0, abs(ticks) * m.um_per_tick / speed + 0.2))
            moved = m.read().position_ticks - start
            m.move_relative(-moved, speed)
            time.sleep(min(2.0, abs(float(moved[0])) * m.um_per_tick / speed + 0.2))
            back = m.read().position_ticks - start
            report.stats["jog"] = {
                "asked_ticks": ticks,
                "moved_ticks": [round(float(v), 2) for v in moved],
                "returned_within_ticks": round(float(np.nanmax(np.abs(back))), 2),
            }
        except DeviceLostError as exc:
            report.ok, report.error = False, str(exc)
