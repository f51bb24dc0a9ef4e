"""Corrections on the lab rig: a Touch clutch takes its arm from the policy at once, and the takeover is recorded.

The real ``sensapex`` and ``pyOpenHaptics`` over their C stand-ins, the camera fake at the OpenCV boundary, the
hardware rig object ``magvla record`` uses."""

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_data.record.clutch import ClutchHandover
from magvla_data.record.curation import Curation
from magvla_data.record.episode import EpisodeOrigin
from magvla_data.record.reader import read_checked
from magvla_data.record.session import Session
from magvla_data.rig.config import load_rig_config
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.limits import SafetyLimits
from magvla_model.evaluate import policy_dir
from magvla_model.hw_rollout import control_loop
from magvla_model.policy import MagVLAPolicy
from magvla_model.runtime import PolicyController

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


class Logged:
    """One of our manipulator drivers, with every motion call logged with its time (the SDK below stays real)."""

    def __init__(self, inner, arm: int, log: list) -> None:  # noqa: ANN001
        self.inner, self.arm, self.log = inner, arm, log

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self.inner, name)

    def move_absolute(self, position_ticks, speed_um_s) -> None:  # noqa: ANN001
        self.log.append((time.monotonic(), self.arm, "policy"))
        self.inner.move_absolute(position_ticks, speed_um_s)

    def move_relative(self, delta_ticks, speed_um_s) -> None:  # noqa: ANN001
        self.log.append((time.monotonic(), self.arm, "operator"))
        self.inner.move_relative(delta_ticks, speed_um_s)


class Keys:
    """SPACE held (one per poll, as a held key repeats), then ``q`` once ``done`` is set."""

    def __init__(self, done: threading.Event) -> None:
        self.done, self._space = done, False

    def poll(self) -> str | None:
        if self.done.is_set():
            return "q"
        self._space = not self._space
        return " " if self._space else None


@pytest.fixture(scope="module")
def policy(tiny_run: Path) -> MagVLAPolicy:
    return MagVLAPolicy.from_pretrained(policy_dir(tiny_run))


def test_a_clutch_press_hands_the_arm_to_the_operator_at_once_and_is_recorded(
    tmp_path: Path, policy: MagVLAPolicy, sensapex_sdk, openhaptics_sdk, fake_camera
) -> None:
    config = dataclasses.replace(load_rig_config(EXAMPLE), haptic_timeout_s=2.0)
    hw = HardwareRig(config)
    session = Session.open(tmp_path / "RAW2", backend="hardware", owner="test")
    log: list = []
    arms = [Logged(m, i, log) for i, m in enumerate(hw.manipulators)]
    origin = EpisodeOrigin.hardware(config, "B", "ana")
    handover = ClutchHandover(session, arms, hw.haptics.devices, config.mapping, hw.camera, origin, "tiny-run",
                              substeps=5, lead_in_s=0.5, release_s=0.5).start()  # fmt: skip
    times: dict[str, float] = {}
    stop, done = threading.Event(), threading.Event()

    def count(arm: int, who: str, after: float = 0.0) -> int:
        return sum(1 for t, a, w in list(log) if a == arm and w == who and t > after)

    def wait(condition, timeout_s: float = 20.0) -> None:  # noqa: ANN001
        end = time.monotonic() + timeout_s
        while not condition() and time.monotonic() < end and not stop.is_set():
            openhaptics_sdk.set("Right Touch", [0.0, 0.0, 0.0], 0)
            time.sleep(0.002)

    def hands() -> None:
        """Steps counted, not seconds: a loaded machine starves the loop, so each stage waits for what it needs.

        The policy drives both arms for >= 0.8 s and 6 commands; then the left clutch is held and the hand moves
        for >= 0.8 s, 5 operator commands and 2 policy commands to the right arm; released, the policy has the arm
        back; then ``q``."""
        openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], 0)
        t0 = time.monotonic()
        wait(lambda: time.monotonic() - t0 >= 0.8 and count(0, "policy") >= 6)
        times["press"] = press = time.monotonic()

        def moving() -> bool:  # and the policy's ticks go on for the other arm meanwhile (a starved loop runs few)
            openhaptics_sdk.set("Left Touch", [8.0 * (time.monotonic() - press), 0.0, 0.0], 1)
            return time.monotonic() - press >= 0.8 and count(0, "operator") >= 5 and count(1, "policy", press) >= 2

        wait(moving)
        openhaptics_sdk.set("Left Touch", [8.0 * (time.monotonic() - press), 0.0, 0.0], 0)
        times["release"] = release = time.monotonic()
        wait(lambda: bool(handover.episodes) and count(0, "policy", release) >= 3)
        done.set()

    mover = threading.Thread(target=hands, daemon=True)
    mover.start()
    try:
        result = control_loop(arms, hw.camera, PolicyController(policy, "go"), SafetyLimits.of_mappings(config.mapping),
                              Keys(done), max_duration_s=60.0, um_per_tick=1.0, handover=handover)  # fmt: skip
    finally:
        stop.set()
        mover.join()
        handover.close()
        hw.close()
        session.close()
    # A loaded 2-core machine starves this loop (the policy step, the camera, the Touch servo and the writer
    # threads share it), so the bounds below count on order, not on the 10 Hz rate.
    assert result.ended_by == "emergency_stop" and done.is_set()
    press, release = times["press"], times["release"]
    left = [(t, who) for t, arm, who in log if arm == 0]
    operator = [t for t, who in left if who == "operator"]
    assert operator and press <= operator[0] and operator[-1] <= release + 0.5  # the hand moved it
    # from the first tick that saw the press until the release: no policy command for that arm
    assert not [t for t, who in left if who == "policy" and operator[0] < t < release]
    assert [t for t, who in left if who == "policy" and t > release]  # handed back to the policy
    right = [t for t, arm, who in log if arm == 1 and who == "policy" and press < t < release]
    assert len(right) >= 1  # the other arm stayed the policy's
    assert all(who == "policy" for _, arm, who in log if arm == 1)

    session = Session.open(tmp_path / "RAW2")
    (entry,) = session.episodes
    assert entry.status == "complete" and entry.operator == "ana"
    episode = read_checked(session.path_of(entry), entry.frames, entry.status)
    takeover = episode.meta["takeover"]
    assert episode.meta["intervention"] is True and episode.meta["backend"] == "hardware"
    assert takeover["trigger"] == "clutch" and takeover["arms"] == ["left"] and takeover["policy"] == "tiny-run"
    assert 0.3 <= takeover["at_s"] <= 0.55  # the lead-in: the policy's last 0.5 s
    takeover_ns = episode.meta["start_host_ns"] + round(takeover["at_s"] * 1e9)
    assert press - 0.01 <= takeover_ns / 1e9 <= operator[0] + 0.01  # stamped at the tick that saw the press
    kinds = [e["kind"] for e in episode.topics["/events"]]
    assert kinds == ["episode_start", "takeover", "handback", "episode_end"]
    frames = [f.host_ns for f in episode.frames]
    assert sum(t < takeover_ns for t in frames) >= 5 and sum(t >= takeover_ns for t in frames) >= 10
    haptic = episode.topics["/haptic/left"]
    assert [h["seq"] for h in haptic] == list(range(haptic[0]["seq"], haptic[0]["seq"] + len(haptic)))
    assert episode.topics["/manipulator/left"] and episode.topics["/command/right"]
    # every recorded command of the operator passed the mapping's speed limit (ticks per 20 ms tick)
    handback_ns = next(e["host_ns"] for e in episode.topics["/events"] if e["kind"] == "handback")
    ops = [c for c in episode.topics["/command/left"] if takeover_ns <= c["host_ns"] < handback_ns]
    step = config.mapping[0].max_speed_ticks_s * 0.02 + 1e-6
    assert ops and all(np.linalg.norm(c["delta_ticks"]) <= step for c in ops)
    trim = Curation.load(tmp_path / "RAW2").state(0).trim
    assert trim is not None and trim[0] == pytest.approx(takeover["at_s"], abs=1e-3)
