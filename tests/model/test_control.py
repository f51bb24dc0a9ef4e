"""The one closed loop (magvla_model/control.py): the same ControlLoop on the simulator's clock and on the wall
clock, the executor and the limits passed in, every arm stopped on every way out."""

from types import SimpleNamespace

import numpy as np
import pytest

from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.limits import ArmLimits, SafetyLimits
from magvla_model.control import ControlLoop, ControlStep, SimulatedTime, StopMotion, WallTime
from magvla_model.rollout_config import Execution
from magvla_model.runtime import ChunkExecutor


class Arm:
    def __init__(self, x: float) -> None:
        self.position = np.array([x, 5000.0, 5000.0])
        self.moves: list[list[float]] = []
        self.stops = 0

    def read(self):  # noqa: ANN201
        return SimpleNamespace(position_ticks=self.position.copy())

    def move_absolute(self, position_ticks: np.ndarray, speed_um_s: float) -> None:
        self.moves.append([float(v) for v in position_ticks[:2]])
        self.position[:2] = position_ticks[:2]  # lands at once

    def stop(self) -> None:
        self.stops += 1


class Rig:
    """Two arms and a frame; on the simulator's clock also its physics steps (240 Hz)."""

    um_per_tick = 1.0

    def __init__(self) -> None:
        self.manipulators = (Arm(4000.0), Arm(6000.0))
        self.steps = 0
        self.world = SimpleNamespace(config=SimpleNamespace(physics_hz=240.0))

    def step(self) -> None:
        self.steps += 1

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        state = np.concatenate([m.position[:2] for m in self.manipulators])
        return np.zeros((8, 8, 3), np.uint8), state


class Controller:
    """Chunks (5, 4) of +10 ticks x per step for the left arm, whatever it sees; counts what it did."""

    def __init__(self) -> None:
        self.observed, self.inferred = 0, 0

    def observe(self, frame: np.ndarray, state: np.ndarray) -> None:
        self.observed += 1

    def infer(self) -> np.ndarray:
        self.inferred += 1
        return np.tile([10.0, 0.0, 0.0, 0.0], (5, 1))


def _wall(steps: int, on_tick=None) -> WallTime:  # noqa: ANN001
    t = [0]

    def clock_ns() -> int:
        return t[0]

    def sleep(s: float) -> None:
        t[0] += round(s * 1e9)

    return WallTime(10.0, steps * 0.1 - 1e-6, on_tick=on_tick, clock_ns=clock_ns, sleep=sleep)


def _run(clock_of, execution: Execution = Execution.ensemble, **kw):  # noqa: ANN001, ANN003, ANN202
    rig, controller = Rig(), Controller()
    loop = ControlLoop(controller, ChunkExecutor(execution), SafetyLimits(), rig, clock_of(rig), **kw)  # type: ignore[arg-type]
    return loop.run(), rig, controller


@pytest.mark.parametrize("execution", list(Execution))
def test_the_simulators_clock_and_the_wall_clock_run_the_same_loop(execution: Execution) -> None:
    """Ten steps on each clock: the same observations, inferences and commands (the latency 0 on both)."""
    sim, sim_rig, sim_ctl = _run(lambda rig: SimulatedTime(rig, 0.0, lambda: rig.steps >= 240), execution)
    wall, wall_rig, wall_ctl = _run(lambda rig: _wall(10), execution)
    assert sim.steps == wall.steps == 10 and sim_ctl.observed == wall_ctl.observed == 10
    assert sim_ctl.inferred == wall_ctl.inferred == (2 if execution is Execution.chunk else 10)
    assert sim_rig.manipulators[0].moves == wall_rig.manipulators[0].moves
    assert wall_rig.manipulators[0].moves[-1] == [4100.0, 5000.0]  # 10 steps of +10 ticks
    assert sim.ended_by == wall.ended_by == "time"


def test_every_action_passes_the_limits_passed_in() -> None:
    slow = SafetyLimits((ArmLimits(max_speed_ticks_s=50.0),) * 2)  # 5 ticks per 0.1 s step
    rig, controller = Rig(), Controller()
    result = ControlLoop(controller, ChunkExecutor(), slow, rig, _wall(6)).run()  # type: ignore[arg-type]
    assert result.clipped_steps == result.steps == 6
    assert rig.manipulators[0].moves[-1] == [4030.0, 5000.0]


def test_a_chunk_that_arrives_between_two_steps_moves_the_arms_at_once() -> None:
    """50 ms of simulated latency: each chunk lands half-way through its step (physics step 12 of 24), and the arms
    get the step's new action then, besides the command at each step's start from the chunk before."""
    moves_at: list[int] = []
    rig, controller = Rig(), Controller()

    def on_command(state, targets, arms) -> None:  # noqa: ANN001
        moves_at.append(rig.steps)

    clock = SimulatedTime(rig, 50.0, lambda: rig.steps >= 72)
    ControlLoop(controller, ChunkExecutor(), SafetyLimits(), rig, clock, on_command=on_command).run()  # type: ignore[arg-type]
    assert moves_at[:5] == [12, 24, 36, 48, 60]


def test_an_emergency_stop_or_a_lost_device_stops_every_arm() -> None:
    def stop_at_third_tick(dt_s: float, ticks=[0]) -> None:  # noqa: B006
        ticks[0] += 1
        if ticks[0] == 3:
            raise StopMotion("emergency_stop")

    result, rig, _ = _run(lambda rig: _wall(10, on_tick=stop_at_third_tick))
    assert result.ended_by == "emergency_stop" and result.steps == 2
    assert all(arm.stops == 1 for arm in rig.manipulators)

    def lost(dt_s: float) -> None:
        raise DeviceLostError("right_manipulator: no reply")

    result, rig, _ = _run(lambda rig: _wall(10, on_tick=lost))
    assert result.ended_by == "device_lost" and "no reply" in result.reason
    assert all(arm.stops == 1 for arm in rig.manipulators)


def test_the_gate_decides_which_arms_are_the_policys_and_a_release_stops_them() -> None:
    class Gate:
        def __init__(self) -> None:
            self.k = 0

        def policy_arms(self) -> list[int]:
            return [1]  # the left arm is the operator's

        def active(self) -> bool:
            self.k += 1
            return self.k <= 3  # the dead-man key released after three steps

    result, rig, _ = _run(lambda rig: _wall(6), gate=Gate())
    left, right = rig.manipulators
    assert left.moves == [] and len(right.moves) == 3 and result.commanded_steps == 3
    assert right.stops == 2 and left.stops == 1  # stopped at the release, and every arm at the end


def test_on_step_ends_the_run_with_its_reason() -> None:
    def done_at_4(step: ControlStep) -> str | None:
        return "transport" if step.k == 4 else None

    result, _, controller = _run(lambda rig: _wall(20), on_step=done_at_4)
    assert result.ended_by == "transport" and result.steps == 5 and controller.observed == 5
