"""The simulator as parts of a real rig: where rig.yaml says ``simulated``, ``HardwareRig`` opens these devices in
place of the uMp drivers, the Touch devices or the camera, and every loop on the rig (``record``, ``rollout
--backend hardware``, corrections, ``rig check``) runs its hardware code path unchanged over them.

    LiveSimulator thread (wall clock): physics at 240 Hz ◄── the arms' commands (SimulatedManipulator)
      └─ scripted operator at the Touch devices' place (when they are simulated), 120 Hz, through the rig's own
         teleop mappings (the inverse an operator has learnt). Its role:
           record    it presses the episode button to start an episode ``settle_s`` after a scene is laid out and
                     to end it ``hold_s`` after the cargo reached the goal; a new scene (the next seed) follows
           takeover  (a rollout with corrections) hands off, it watches the policy; when the task makes no
                     progress for ``takeover_stall_s`` (``TakeoverTrigger``) it presses both clutches, finishes the
                     task through mappings anchored as the clutch handover anchors its own, and lets go
    SimulatedCamera: the microscope rendered at 30 Hz on the wall clock, blocking like a camera (or, ``paced``
      False, the scene as it is now: for a caller that paces itself)

Without its thread the simulator is stepped by its caller (``catch_up``: the physics follows the master clock up to
now). On a ``SimulatedClock`` (``pacing.py``) the rig's own loops step it by their waits, in simulated time, and
read the camera when a frame is due (``due``). LeRobot's ``magvla_sim`` robot steps it from ``get_observation``,
through the same devices, and its ``magvla_scripted`` teleoperator is ``ScriptedHands`` (the scripted operator at
the caller's rate, through the rig's own teleop mappings); there a scene that ``next_scene_after_s`` has held the
cargo in the goal makes way for the next layout (one layout an episode).

Every reading is stamped with the master clock (``time.monotonic_ns``) as the real drivers stamp theirs. One lock
keeps the simulator's state whole between the physics thread and the rig's loops. A rig whose manipulators are
simulated and whose Touch devices are real lets an operator practise with their own hands on the simulated
phantom (or record simulated demonstrations); an all-simulated rig rehearses the whole chain unattended
(docs/hardware.md, "Rehearsing").
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.contract import ARMS, CAMERA_FPS
from magvla_data.errors import BadInput
from magvla_data.force import ForceFeedbackConfig, cap
from magvla_data.pacing import caller_dt_s
from magvla_data.record.corrections import CorrectionConfig, TakeoverTrigger, task_progress_um
from magvla_data.rig.config import CameraConfig, HapticConfig, ManipulatorConfig, RigConfig, SimulatorConfig
from magvla_data.rig.interfaces import CameraFrame, DeviceLostError, HapticSample, ManipulatorState
from magvla_data.rig.limits import arm_state_ticks
from magvla_data.rig.teleop import ArmMapping
from magvla_data.sim.devices import SimManipulatorConfig
from magvla_data.sim.episode import EpisodeSummary
from magvla_data.sim.operator import ScriptedOperator, style_for
from magvla_data.sim.rig import SimRig, SimRigConfig

MAX_CATCH_UP_S = 0.25  # a stalled simulator loses time rather than making the physics jump
SERVO_PERIOD_S = 0.002  # the simulated Touch servo samples at ~500 Hz (the real one at 1 kHz)
DUE_WITHIN_NS = 1_000_000  # a stepped loop reads a frame at the tick that reaches its time to within 1 ms
BUTTON_HOLD_S = 0.4  # how long the scripted operator holds a button (a loop starved for a moment still sees it)
ROLES = ("record", "takeover")


class LiveSimulator:
    """The simulator on the wall clock, in its own thread (module docstring).

    Args:
        config: The rig config (its ``simulator`` section, its mappings, ``um_per_tick``, ``episode_button``).
        operator: Whether the scripted operator holds the (simulated) Touch devices.
        role: ``record`` or ``takeover`` (module docstring).
        clock_ns: The master clock.
        next_scene_after_s: Without the scripted operator: lay out the next scene once the cargo has been in the
            goal this long, s (None: one scene, as long as the rig is open).
    """

    def __init__(
        self,
        config: RigConfig,
        operator: bool,
        role: str = "record",
        clock_ns: Callable[[], int] = time.monotonic_ns,
        next_scene_after_s: float | None = None,
    ) -> None:
        if role not in ROLES:
            raise BadInput(f"the scripted operator's role must be one of {', '.join(ROLES)}, got {role!r}")
        if next_scene_after_s is not None and not next_scene_after_s > 0:
            raise BadInput(f"next_scene_after_s must be > 0, got {next_scene_after_s!r}")
        self.config, self.operator_on, self.role, self.clock_ns = config, operator, role, clock_ns
        self.next_scene_after_s = next_scene_after_s
        self.takeovers = 0
        self.servos: list[Callable[[], None]] = []  # called after every advance (the simulated Touch servo loops)
        self.before_step: list[Callable[[SimRig], None]] = []  # called before every physics step (faults, progress)
        self.lock = threading.RLock()
        self.scene = 0
        self.mappings: Sequence[Any] | None = None  # the rig's teleop mappings, once the rig has made them
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="magvla-simulator", daemon=True)
        self._new_scene()

    # -- scenes ----------------------------------------------------------------------------------------------
    @property
    def seed(self) -> int:
        return self.config.simulator.seed + self.scene

    def _new_scene(self) -> None:
        sim = self.config.simulator
        arm = self.config.manipulators[0]  # the uMp's speed and acceleration as rig.yaml sets them
        manipulator = SimManipulatorConfig(
            um_per_tick=self.config.um_per_tick,
            max_speed_um_s=arm.max_speed_um_s,
            max_acceleration_um_s2=arm.max_acceleration_um_s2,
        )
        self.rig = SimRig(
            SimRigConfig(task=sim.task, seed=self.seed, mapping=self.config.mapping, manipulator=manipulator)
        )
        self.operator = ScriptedOperator(self.rig, self.seed, style_for(self.seed, sim.style))
        self._laid_out_s = self.rig.t_s
        self._pressed_at: float | None = None  # when the operator's button (or clutches) went down, s
        self._recording = False  # the operator's own idea: it pressed the button to start
        self._ended = False  # ... and again to end: the scene is done
        self._t0_ns = self.clock_ns() - self.rig.clock.now_ns
        self._watch = "watching"  # takeover role: watching -> pressing -> operating -> done
        self._trigger = TakeoverTrigger(
            CorrectionConfig(out=Path(), stall_s=sim.takeover_stall_s), np.zeros(4), np.full(4, np.inf)
        )
        self._mirror: list[ArmMapping | None] = [None, None]
        self._clutch_was = [False, False]
        self._watch_from_s: float | None = None
        if self.role == "takeover":  # hands off the clutches while the policy drives
            for haptic in self.rig.haptics:
                haptic.buttons = 0
        self._layout_ticks = arm_state_ticks(self.rig.manipulators)
        if self.mappings is not None:  # the arms are where the new layout put them: the mappings go on from there
            for mapping, device in zip(self.mappings, self.rig.manipulators, strict=True):
                mapping.restart(device.read().position_ticks)
            self.use_mappings(self.mappings)
            self._operate(self.rig)  # the control tick at the layout: the hands move before the first teleop tick

    def restart_clock(self) -> None:
        """The simulated time goes on from now (nothing happened while the simulator was held)."""
        self._t0_ns = self.clock_ns() - self.rig.clock.now_ns

    def use_mappings(self, mappings: Sequence[Any]) -> None:
        """The rig's teleop mappings drive the arms: the scripted operator plans its hands through them (and, on the
        first scene, makes its move of the layout's control tick)."""
        first = self.mappings is None
        self.mappings = mappings
        self.rig.mappings = tuple(mappings)
        if first:
            with self.lock:
                self._operate(self.rig)
                for servo in self.servos:  # the Touch devices read the hands where they moved them
                    servo()

    # -- the thread ------------------------------------------------------------------------------------------
    def start(self) -> LiveSimulator:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def catch_up(self) -> None:
        """Advance to the master clock's now, then sample the simulated Touch servos: what the thread does each
        servo period, for a caller that steps the simulator itself (a simulated clock, LeRobot's loop)."""
        with self.lock:
            self.advance_to(self.clock_ns())
            for servo in self.servos:
                servo()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.catch_up()
            time.sleep(SERVO_PERIOD_S)

    def advance_to(self, now_ns: int) -> None:
        """Physics (and the operator on control ticks) up to the master clock's ``now_ns``."""
        rig = self.rig
        target_ns = now_ns - self._t0_ns
        if target_ns - rig.clock.now_ns > MAX_CATCH_UP_S * 1e9:  # stalled: lose the time, do not jump
            self._t0_ns += target_ns - rig.clock.now_ns - round(MAX_CATCH_UP_S * 1e9)
            target_ns = rig.clock.now_ns + round(MAX_CATCH_UP_S * 1e9)
        step_ns = rig.world.dt_s * 1e9
        steps_left = round(MAX_CATCH_UP_S * 1e9) // round(step_ns)  # the steps' ns as the simulated clock counts them
        # to the physics step nearest to now (a stepped loop's tick lands on one), at most MAX_CATCH_UP_S of them
        while steps_left > 0 and rig.clock.now_ns + step_ns <= target_ns + step_ns / 2:
            steps_left -= 1
            for hook in self.before_step:
                hook(rig)
            rig.step()
            self._operate(rig)
        if self._scene_done(rig):
            self.scene += 1
            self._new_scene()

    def _operate(self, rig: SimRig) -> None:
        """The scripted operator at a control tick, after the physics step that reached it (so the rig's teleop
        loop reads the hands it just moved, as in ``sim.episode.EpisodeRunner``)."""
        if not (self.operator_on and rig.control_due):
            return
        dt_control = rig.steps_per_control * rig.world.dt_s
        if self.role == "record":
            self.operator.act(dt_control)
            self._episode_button(rig)
        else:
            self._take_over_when_stalled(rig, dt_control)

    def summary(self, frames: int) -> dict[str, Any]:
        """The scene so far as ``sim.episode.EpisodeSummary`` (the simulator's truth: engaged, delivered, when)."""
        rig, gt = self.rig, self.rig.ground_truth
        return EpisodeSummary(
            task=rig.config.task,
            seed=rig.config.seed,
            style=self.operator.style.name,
            approach_success=gt.approach_success,
            transport_success=gt.transport_success,
            approach_time_s=gt.approach_time_s,
            transport_time_s=gt.transport_time_s,
            duration_s=rig.t_s,
            frames=frames,
            physics_steps=rig.steps,
        ).to_dict()

    def master_ns(self, sim_ns: int) -> int:
        """A time of the current scene's simulated clock on the master clock."""
        return sim_ns + self._t0_ns

    def force_cue(self, arm: int, hand_mm: np.ndarray, engaged: bool) -> np.ndarray:
        """The haptic cue of ``simulator.force_cue_n_per_un`` (3,) N: the magnetic force on the robot (uN) felt in
        the hand, along the hand direction that drives the arm that way, while the clutch is held; capped at 0.5 N."""
        n_per_un = self.config.simulator.force_cue_n_per_un
        f_un = np.asarray(self.rig.world.force_n, dtype=float) * 1e6
        if not (n_per_un > 0 and engaged and np.linalg.norm(f_un) > 0):
            return np.zeros(3)
        direction = self.rig.mappings[arm].config.hand_per_tick @ f_un
        unit = direction / max(float(np.linalg.norm(direction)), 1e-12)
        return cap(unit * n_per_un * float(np.linalg.norm(f_un)), 0.5)

    def _episode_button(self, rig: SimRig) -> None:
        """Press the episode button to start (after ``settle_s``) and to end (``hold_s`` in the goal)."""
        button, sim, t = self.config.episode_button, self.config.simulator, rig.t_s
        if not button:
            return
        if self._pressed_at is not None and t - self._pressed_at >= BUTTON_HOLD_S:  # let go
            self._pressed_at = None
            self._ended = not self._recording
        if self._pressed_at is None and not self._ended:
            start = not self._recording and t - self._laid_out_s >= sim.settle_s
            end = self._recording and rig.ground_truth.held_in_goal(t, sim.hold_s)
            if start or end:
                self._pressed_at, self._recording = t, not self._recording
        for haptic in rig.haptics:
            down = self._pressed_at is not None
            haptic.buttons = (haptic.buttons | button) if down else (haptic.buttons & ~button)

    def _take_over_when_stalled(self, rig: SimRig, dt_s: float) -> None:
        """The takeover role at one control tick (module docstring)."""
        t = rig.t_s
        if self._watch == "watching":
            state = arm_state_ticks(rig.manipulators)
            if self._watch_from_s is None:  # the policy's time runs from its first move (not from the layout)
                if np.abs(state - self._layout_ticks).max() < 1.0:
                    return
                self._watch_from_s = t
            policy_s = t - self._watch_from_s
            if self._trigger.update(policy_s, rig.ground_truth.phase, task_progress_um(rig), state, False) is not None:
                self._watch, self._pressed_at = "pressing", t
                self.takeovers += 1
                self.operator = ScriptedOperator(rig, self.seed, style_for(self.seed, self.config.simulator.style))
            return
        if self._watch == "done":
            return
        if self._watch == "pressing":  # both clutches down, the hands still, until the handover has taken over
            for haptic in rig.haptics:
                haptic.buttons = 1
            if self._pressed_at is None or t - self._pressed_at >= BUTTON_HOLD_S:  # still at the press: anchor there
                self._watch = "operating"
                self._anchor_mirrors(rig, dt_s, pressed_only=False)
            return
        self.operator.act(dt_s)
        self._anchor_mirrors(rig, dt_s, pressed_only=True)  # a re-clutch re-anchors, as the handover does
        if rig.ground_truth.held_in_goal(t, self.config.simulator.hold_s):  # done: let go
            self._watch = "done"
            for haptic in rig.haptics:
                haptic.buttons = 0

    def _anchor_mirrors(self, rig: SimRig, dt_s: float, pressed_only: bool) -> None:
        """The operator plans through mappings anchored where the clutch handover anchors its own: at the press,
        from where the arm is and the hand is (``pressed_only``: only arms whose clutch just went down)."""
        for arm, haptic in enumerate(rig.haptics):
            clutch = self.config.mapping[arm].clutch_pressed(haptic.buttons)
            if clutch and (not pressed_only or not self._clutch_was[arm]):
                mirror = ArmMapping.start(self.config.mapping[arm], rig.manipulators[arm].read().position_ticks)
                mirror.update(haptic.position_mm, haptic.buttons, dt_s)
                self._mirror[arm] = mirror
            self._clutch_was[arm] = clutch
        rig.mappings = tuple(m if m is not None else rig.mappings[i] for i, m in enumerate(self._mirror))

    def _scene_done(self, rig: SimRig) -> bool:
        """Lay out the next scene: the scripted operator pressed the button to end its episode and let go, or, without
        it, the cargo has been in the goal for ``next_scene_after_s``."""
        if self.operator_on:
            return self.role == "record" and self._ended
        hold = self.next_scene_after_s
        return hold is not None and rig.ground_truth.held_in_goal(rig.t_s, hold)


class SimulatedManipulator:
    """One of the simulator's arms behind the ``Manipulator`` interface, clamped like the uMp driver clamps (the
    device's travel and speed from rig.yaml's ``manipulators`` section)."""

    def __init__(self, sim: LiveSimulator, arm: int) -> None:
        self.sim, self.arm = sim, arm
        self.name = f"{ARMS[arm]}_manipulator"
        self.config = config = sim.config.manipulators[arm]
        self.um_per_tick = sim.config.um_per_tick
        self.max_speed_um_s = config.max_speed_um_s
        self.max_acceleration_um_s2 = config.max_acceleration_um_s2
        self.limits = config.limits(self.um_per_tick)

    def _device(self) -> Any:
        return self.sim.rig.manipulators[self.arm]

    def read(self) -> ManipulatorState:
        with self.sim.lock:
            report = self._device().read()
            # a new scene starts its own sequence: keep ours increasing across scenes
            seq = report.seq + 1_000_000 * self.sim.scene
            made_ns = self.sim.master_ns(report.host_ns)  # when the simulated uMp made it
        return dataclasses.replace(report, host_ns=min(made_ns, self.sim.clock_ns()), seq=seq, device_time_s=None)

    def move_relative(self, delta_ticks: np.ndarray, speed_um_s: float) -> None:
        with self.sim.lock:
            device = self._device()
            delta = np.nan_to_num(np.asarray(delta_ticks, dtype=float)[:3], nan=0.0)
            device.move_absolute(self.limits.clamp(device.target_ticks + delta), min(speed_um_s, self.max_speed_um_s))

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        p = np.asarray(position_ticks, dtype=float)[:3]
        target = np.where(np.isnan(p), np.nan, self.limits.clamp(p))
        with self.sim.lock:
            self._device().move_absolute(target, min(speed_um_s, self.max_speed_um_s))

    def stop(self) -> None:
        with self.sim.lock:
            self._device().stop()

    def lose(self) -> None:
        """Pull the cable (tests)."""
        with self.sim.lock:
            self._device().lose()

    def close(self) -> None:
        pass


class SimulatedTouch:
    """The scripted operator's hand behind the Touch driver's interface: a servo loop (the simulator's thread) keeps
    every sample, ``read`` gives the newest, ``drain`` every one since the last drain."""

    def __init__(self, sim: LiveSimulator, arm: int, keep_samples: int = 4096) -> None:
        self.sim, self.arm = sim, arm
        self.name = f"{ARMS[arm]}_touch"
        self._samples: deque[HapticSample] = deque(maxlen=keep_samples)
        self._seq = 0
        self._newest: HapticSample | None = None
        self._lost: str | None = None
        self.force_n: np.ndarray = np.zeros(3)
        sim.servos.append(self._servo)
        with sim.lock:
            self._servo()

    def _servo(self) -> None:
        """One servo sample (under the simulator's lock)."""
        device = self.sim.rig.haptics[self.arm]
        try:
            device.read()  # DeviceLostError once the device is lost
        except DeviceLostError as exc:
            self._lost = str(exc)
            return
        self._seq += 1
        self._newest = HapticSample(self.sim.clock_ns(), self._seq, device.position_mm.copy(), int(device.buttons))
        self._samples.append(self._newest)

    def read(self) -> HapticSample:
        with self.sim.lock:
            if self._lost is not None:
                raise DeviceLostError(self._lost)
            assert self._newest is not None  # a sample was taken at construction
            return self._newest

    def drain(self) -> list[HapticSample]:
        with self.sim.lock:
            out = list(self._samples)
            self._samples.clear()
        return out

    def set_force(self, force_n: np.ndarray) -> np.ndarray:
        self.force_n = np.array(force_n, dtype=float)  # the scripted hand does not feel it
        return self.force_n.copy()

    def close(self) -> None:
        pass


class SimulatedTouchPair:
    """Both simulated hands, shaped like the Touch driver's ``TouchPair`` (``devices``, ``close``)."""

    def __init__(self, sim: LiveSimulator) -> None:
        self.devices = (SimulatedTouch(sim, 0), SimulatedTouch(sim, 1))

    def close(self) -> None:
        pass


class SimulatedCamera:
    """The simulator's microscope on the wall clock: ``read`` blocks until the next frame time (30 Hz), or, ``paced``
    False, draws the scene as it is now (a caller that paces itself, as LeRobot's loop does)."""

    def __init__(self, sim: LiveSimulator, fps: float = CAMERA_FPS, paced: bool = True) -> None:
        self.sim, self.fps, self.name, self.paced = sim, fps, "microscope", paced
        self._period_ns = round(1e9 / fps)
        self._next_ns = sim.clock_ns()
        self._seq = 0
        self._closed = False
        self.dropped_frames = 0  # frames whose time passed while the last one was drawn (the driver counts its own)

    def due(self) -> bool:
        """Whether the next frame's time has come (a loop on a stepped clock reads the camera when it has), to within
        ``DUE_WITHIN_NS``: a 120 Hz tick of whole nanoseconds lands 1 ns before every fourth 30 Hz frame time."""
        return self.sim.clock_ns() + DUE_WITHIN_NS >= self._next_ns

    def skip(self) -> None:
        """Lose the frame that is due (a camera that stalled)."""
        self._next_ns += self._period_ns

    def read(self) -> CameraFrame:
        if self._closed:
            raise DeviceLostError("camera 'microscope' closed")
        if self.paced:
            delay = (self._next_ns - self.sim.clock_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            late = (self.sim.clock_ns() - self._next_ns) // self._period_ns
            if late > 0:  # the frames of a stall are lost; the camera keeps its beat
                self.dropped_frames += int(late)
                self._next_ns += int(late) * self._period_ns
            self._next_ns += self._period_ns
        with self.sim.lock:
            self.sim.advance_to(self.sim.clock_ns())  # the frame shows the scene as it is now
            rig = self.sim.rig
            pose = (
                np.array(rig.world.robot.position),
                float(rig.world.robot.angle),
                np.array(rig.world.cargo.position),
            )
        # outside the lock: the physics goes on while the frame is drawn, and while a scene's first frame draws the
        # renderer's static layers (under the lock, the arms' reports stopped while they were drawn)
        image = rig.renderer.render(*pose)
        self._seq += 1
        return CameraFrame(host_ns=self.sim.clock_ns(), seq=self._seq, image=image)

    def close(self) -> None:
        self._closed = True


@dataclass
class SimulatedParts:
    """The simulator's devices of a rig config: each None where rig.yaml names a real one."""

    simulator: LiveSimulator
    manipulators: tuple[SimulatedManipulator, SimulatedManipulator] | None
    touch: SimulatedTouchPair | None
    camera: SimulatedCamera | None


def simulated_parts(
    config: RigConfig, haptics: bool = True, role: str = "record", clock_ns: Callable[[], int] = time.monotonic_ns
) -> SimulatedParts | None:
    """The simulated devices of ``config`` on the master clock ``clock_ns`` (None when it has none); the simulator
    is started (or stepped) by the caller."""
    if not config.simulated:
        return None
    operator = haptics and config.haptics[0].simulated
    sim = LiveSimulator(config, operator=operator, role=role, clock_ns=clock_ns)
    arms = (SimulatedManipulator(sim, 0), SimulatedManipulator(sim, 1)) if config.manipulators[0].simulated else None
    return SimulatedParts(
        sim,
        arms,
        SimulatedTouchPair(sim) if operator else None,
        SimulatedCamera(sim) if config.camera.simulated else None,
    )


class ScriptedHands:
    """The scripted operator as a teleoperator at its caller's rate (LeRobot's ``magvla_scripted``): the arms' move
    (4,) ticks per call.

    It moves the simulated Touch devices like the operator of ``magvla record``, and the rig's teleop mappings
    (clutch, gain, deadband, workspace and speed limits) turn the hands into the arms' moves. A new scene (new
    layout) gets a new operator. ``clock`` is in seconds.
    """

    def __init__(
        self, sim: LiveSimulator, style: str | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.sim, self.style_name, self.clock = sim, style, clock
        self._rig: SimRig | None = None
        self._operator: ScriptedOperator | None = None
        self._last: float | None = None

    def action(self) -> np.ndarray:
        with self.sim.lock:
            rig = self.sim.rig
            if rig is not self._rig:  # a new scene
                self._rig = rig
                self._operator = ScriptedOperator(rig, self.sim.seed, style_for(self.sim.seed, self.style_name))
                self._last = None
            now = self.clock()
            dt = caller_dt_s(now, self._last, first_s=1 / CAMERA_FPS)
            self._last = now
            assert self._operator is not None
            self._operator.act(dt)
            out = np.zeros((2, 2))
            for arm, (haptic, mapping) in enumerate(zip(rig.haptics, rig.mappings, strict=True)):
                sample = haptic.read()
                cmd = mapping.update(sample.position_mm, sample.buttons, dt)
                if cmd.engaged:
                    out[arm] = cmd.delta_ticks
        return out.reshape(4)


def simulated_rig_config(task: str, seed: int = 0, hold_s: float = 0.5) -> RigConfig:
    """A rig config whose every device is the simulator's, with the simulated rig's own defaults (``SimRigConfig``:
    its manipulators' speed and acceleration, its teleop mappings): the rig ``magvla record --backend sim``
    records, behind the hardware devices' interfaces."""
    sim = SimRigConfig()
    arm = ManipulatorConfig(
        simulated=True,
        max_speed_um_s=sim.manipulator.max_speed_um_s,
        max_acceleration_um_s2=sim.manipulator.max_acceleration_um_s2,
        workspace_max_ticks=(sim.manipulator.travel_ticks,) * 3,
    )
    hand = HapticConfig(simulated=True, force_feedback=ForceFeedbackConfig(walls=False, detent_n=0.0))  # no walls
    return RigConfig(
        manipulators=(arm, arm),
        haptics=(hand, hand),
        mapping=sim.mapping,
        camera=CameraConfig(simulated=True, width=sim.render.width_px, height=sim.render.height_px),
        um_per_tick=sim.manipulator.um_per_tick,
        simulator=SimulatorConfig(task=task, seed=seed, hold_s=hold_s),
    )
