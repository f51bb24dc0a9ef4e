import hashlib

import numpy as np
import pytest

from magvla_data.sim.episode import EpisodeSummary, run_episode
from magvla_data.sim.operator import STYLES, ScriptedOperator, style_for
from magvla_data.sim.rig import APPROACH, TRANSPORT, SimRig, SimRigConfig


def _trajectory_hash(config: SimRigConfig, seconds: float) -> str:
    digest = hashlib.sha256()

    def on_step(rig: SimRig) -> None:
        digest.update(np.array([*rig.world.robot.position, *rig.world.cargo.position, *rig.magnets_xy_um().ravel()]))

    run_episode(config, max_duration_s=seconds, on_step=on_step)
    return digest.hexdigest()


def test_same_seed_gives_the_same_episode() -> None:
    config = SimRigConfig(task="B", seed=5)
    assert _trajectory_hash(config, 6.0) == _trajectory_hash(config, 6.0)
    assert _trajectory_hash(config, 6.0) != _trajectory_hash(SimRigConfig(task="B", seed=6), 6.0)


def test_initial_layout_is_randomised_by_seed() -> None:
    a, b = SimRig(SimRigConfig(task="A", seed=0)), SimRig(SimRigConfig(task="A", seed=1))
    assert not np.allclose(a.world.robot.position, b.world.robot.position)
    assert not np.allclose(a.world.cargo.position, b.world.cargo.position)
    assert not np.allclose(a.magnets_xy_um(), b.magnets_xy_um())


def test_robot_starts_upstream_of_the_cargo_inside_the_channel() -> None:
    for seed in range(10):
        rig = SimRig(SimRigConfig(task="C", seed=seed))
        path = rig.phantom.centreline
        s_robot, lat_robot = path.project(np.array(rig.world.robot.position))
        s_cargo, lat_cargo = path.project(np.array(rig.world.cargo.position))
        assert s_robot < s_cargo
        half = rig.config.phantom.channel_width_um / 2
        assert abs(lat_robot) < half and abs(lat_cargo) + rig.config.world.cargo_radius_um < half


def test_operator_moves_only_the_haptic_devices() -> None:
    rig = SimRig(SimRigConfig(task="A", seed=0))
    operator = ScriptedOperator(rig, 0, STYLES["steady"])
    commanded = []
    original = rig.manipulators[0].move_relative

    def spy(delta, speed):
        commanded.append(delta)
        original(delta, speed)

    rig.manipulators[0].move_relative = spy  # type: ignore[method-assign]
    before = [h.position_mm.copy() for h in rig.haptics]
    dt = rig.steps_per_control * rig.world.dt_s
    for _ in range(60):
        operator.act(dt)
        rig.teleop.tick(dt)
        for _ in range(rig.steps_per_control):
            rig.step()
    assert any(not np.allclose(h.position_mm, b) for h, b in zip(rig.haptics, before, strict=True))
    assert commanded, "the teleop mapping, not the operator, commands the manipulators"


def test_ground_truth_phase_switches_once_and_times_are_consistent() -> None:
    phases = []
    summary = run_episode(SimRigConfig(task="A", seed=1), on_step=lambda rig: phases.append(rig.ground_truth.phase))
    assert summary.approach_success and summary.transport_success
    arr = np.array(phases)
    switches = np.flatnonzero(np.diff(arr) != 0)
    assert len(switches) == 1 and arr[0] == APPROACH and arr[-1] == TRANSPORT
    first_transport_step = switches[0] + 2  # phases[i] is recorded after physics step i + 1
    assert summary.approach_time_s == pytest.approx(first_transport_step / 240.0, abs=1e-3)
    assert summary.duration_s == pytest.approx(summary.approach_time_s + summary.transport_time_s + 0.5, abs=0.01)


def _operator_episode(computed_once, task: str, seed: int) -> EpisodeSummary:
    """The scripted operator's whole episode of ``task`` with ``seed``, simulated once per test run (the reduced
    and the 20-seed checks below share seeds 0-2; the simulation is deterministic, see the first test)."""
    return computed_once(f"operator-{task}-{seed}", lambda: run_episode(SimRigConfig(task=task, seed=seed)))


@pytest.mark.parametrize("task", "ABC")
def test_operator_succeeds_on_a_reduced_seed_set(task: str, computed_once) -> None:
    for seed in (0, 1, 2):
        s = _operator_episode(computed_once, task, seed)
        assert s.approach_success and s.transport_success, (task, seed, s)
        assert 12.0 <= s.duration_s <= 45.0


SEED_BLOCKS = [range(start, start + 5) for start in range(0, 20, 5)]  # 20 seeds in tests of ~12 s each


@pytest.mark.slow
@pytest.mark.parametrize("block", range(len(SEED_BLOCKS)), ids=lambda b: f"seeds{b * 5}-{b * 5 + 4}")
@pytest.mark.parametrize("task", "ABC")
def test_operator_success_is_at_least_95_percent_over_20_seeds(task: str, block: int, computed_once) -> None:
    """A quarter of the 20-seed pool: at most one of five fails, as >= 19 of 20 needs. The block that completes the
    pool (every block writes its episodes before it looks) checks the pool: >= 19 of 20, the median length."""
    results = [_operator_episode(computed_once, task, seed) for seed in SEED_BLOCKS[block]]
    assert sum(not r.transport_success for r in results) <= 1, [r for r in results if not r.transport_success]
    assert all(r.duration_s <= 60.0 + 0.5 for r in results)
    pool = [computed_once.peek(f"operator-{task}-{seed}") for b in SEED_BLOCKS for seed in b]
    if all(r is not None for r in pool):
        assert sum(r.transport_success for r in pool) >= 19
        assert 15.0 <= float(np.median([r.duration_s for r in pool if r.transport_success])) <= 45.0


def test_every_style_is_drawn_and_named_styles_are_checked() -> None:
    drawn = {style_for(seed).name for seed in range(40)}
    assert drawn == set(STYLES)
    with pytest.raises(ValueError, match="unknown operator style"):
        style_for(0, "sloppy")
