"""magvla's LeRobot plugins: every type in process (the hardware ones over the real SDK packages on their C
stand-ins), and LeRobot's own console scripts (lerobot-record, -teleoperate, -replay) driving the simulated rig."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magvla_data.rig.limits import arm_state_ticks
from tests import zygote

BIN = Path(sys.executable).parent
EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
DOC = Path(__file__).resolve().parents[2] / "docs" / "lerobot.md"
# the commands of lerobot.md's "Record, teleoperate, replay" block, as written there (tests/test_docs.py leaves
# them to this test, which runs them at their documented length)
TOOLS = ("lerobot-record", "lerobot-teleoperate", "lerobot-replay")


def documented_tool_commands() -> dict[str, list[str]]:
    """LeRobot tool name -> its documented arguments, from docs/lerobot.md's bash blocks as the docs test reads
    them (each tool shown once)."""
    import shlex

    from tests.test_docs import documented_commands

    shown: dict[str, list[str]] = {}
    for _, line in documented_commands(docs=[DOC]):
        tool, *args = shlex.split(line)
        name = Path(tool).name
        if name in TOOLS:
            assert name not in shown, f"docs/lerobot.md shows {name} twice"
            shown[name] = args
    assert set(shown) == set(TOOLS), f"docs/lerobot.md lacks {set(TOOLS) - set(shown)}"
    return shown


def _env(tmp_path: Path) -> dict[str, str]:
    return {
        **os.environ,  # offline, tests/conftest.py
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
        "HF_LEROBOT_CALIBRATION": str(tmp_path / "calibration"),
    }


def test_lerobot_discovers_the_plugins_and_builds_every_type() -> None:
    from lerobot.robots.config import RobotConfig
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.config import TeleoperatorConfig
    from lerobot.teleoperators.utils import make_teleoperator_from_config
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    assert {"magvla_sim", "magvla_rig"} <= set(RobotConfig.get_known_choices())
    assert {"magvla_scripted", "magvla_touch"} <= set(TeleoperatorConfig.get_known_choices())
    robot = make_robot_from_config(RobotConfig.get_choice_class("magvla_sim")(task="C", seed=4))
    assert type(robot).__name__ == "MagvlaSim" and robot.observation_features["microscope"] == (960, 1280, 3)
    assert list(robot.action_features) == ["x_left.vel", "y_left.vel", "x_right.vel", "y_right.vel"]
    teleop = make_teleoperator_from_config(TeleoperatorConfig.get_choice_class("magvla_scripted")())
    assert type(teleop).__name__ == "MagvlaScripted"


def test_sim_robot_and_scripted_operator_in_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_LEROBOT_CALIBRATION", str(tmp_path))
    from lerobot_robot_magvla import MagvlaSim, MagvlaSimConfig
    from lerobot_teleoperator_magvla import MagvlaScripted, MagvlaScriptedConfig

    teleop = MagvlaScripted(MagvlaScriptedConfig(calibration_dir=tmp_path))
    teleop.connect()
    with pytest.raises(RuntimeError, match="use it with --robot.type=magvla_sim"):
        teleop.get_action()  # no simulated rig in this process yet
    robot = MagvlaSim(MagvlaSimConfig(task="A", seed=1, calibration_dir=tmp_path))
    robot.connect()
    try:
        obs = robot.get_observation()
        assert obs["microscope"].shape == (960, 1280, 3) and obs["microscope"].dtype == np.uint8
        start = np.array([obs[k] for k in ("x_left.pos", "y_left.pos", "x_right.pos", "y_right.pos")])
        moved = 0.0
        for _ in range(30):
            action = teleop.get_action()
            sent = robot.send_action(action)
            moved += sum(abs(v) for v in sent.values())
            time.sleep(1 / 60)
            obs = robot.get_observation()
        assert moved > 0  # the scripted operator drives the arms through the plugin pair
        # every action passes the workspace and speed limits: a huge step is cut to max speed x dt
        sent = robot.send_action({"x_left.vel": 1e6, "y_left.vel": 0.0, "x_right.vel": -1e6, "y_right.vel": 0.0})
        assert 0 < sent["x_left.vel"] <= 1500 * 0.1 + 1e-6 and -1500 * 0.1 - 1e-6 <= sent["x_right.vel"] < 0
        with pytest.raises(ValueError, match="lacks y_right.vel"):
            robot.send_action({"x_left.vel": 0, "y_left.vel": 0, "x_right.vel": 0})
        assert np.isfinite(start).all()
    finally:
        robot.disconnect()
    with pytest.raises(RuntimeError, match="use it with"):
        teleop.get_action()  # the robot is gone


POS = ("x_left.pos", "y_left.pos", "x_right.pos", "y_right.pos")


def test_position_actions_on_the_sim_robot_hold_when_sent_again(tmp_path: Path) -> None:
    """``action=position``: targets through the same limits; the same target sent again holds the arms (what
    LeRobot's dagger sends while paused, and its return to the start pose), where a delta sent again keeps moving."""
    from lerobot_robot_magvla import MagvlaSim, MagvlaSimConfig
    from lerobot_teleoperator_magvla import MagvlaScripted, MagvlaScriptedConfig

    robot = MagvlaSim(MagvlaSimConfig(task="B", seed=2, action="position", calibration_dir=tmp_path))
    assert list(robot.action_features) == list(POS)
    teleop = MagvlaScripted(MagvlaScriptedConfig(action="position", calibration_dir=tmp_path))
    assert list(teleop.action_features) == list(POS)
    robot.connect()
    teleop.connect()
    try:
        sim = robot.simulator
        assert sim is not None and sim._thread.ident is None  # stepped from get_observation, no thread of its own
        now = [sim.clock_ns()]
        sim.clock_ns = lambda: now[0]  # the rig's master clock stepped: 0.1 s a control step

        def step(action: dict[str, float]) -> tuple[np.ndarray, dict[str, float]]:
            now[0] += 100_000_000
            obs = robot.get_observation()
            return np.array([obs[k] for k in POS]), robot.send_action(action)

        state, _ = step({k: 0.0 for k in ("x_left.vel", "y_left.vel", "x_right.vel", "y_right.vel")})
        target = {k: v + 120.0 for k, v in zip(POS, state, strict=True)}
        for _ in range(5):
            state, sent = step(target)
        for _ in range(20):  # the same target again and again: the arms stay where it put them
            held, sent = step(target)
        assert np.abs(held - state).max() < 1.0 and np.abs(held - np.array(list(target.values()))).max() < 2.0
        assert set(sent) == set(POS)
        # a far target is cut to max speed x dt like any delta (1500 ticks/s over 0.1 s), the workspace box holds it
        before, sent = step({k: v + 1e6 for k, v in zip(POS, held, strict=True)})
        assert 0 < sent["x_left.pos"] - before[0] <= 1500 * 0.1 + 1e-6
        # the other kind is taken as well (a delta teleoperator on a position robot); neither kind whole: one line
        before, sent = step({"x_left.vel": 10.0, "y_left.vel": 0.0, "x_right.vel": 0.0, "y_right.vel": 0.0})
        assert sent["x_left.pos"] - before[0] == pytest.approx(10.0)
        for _ in range(3):  # a delta sent again moves again: what made LeRobot's dagger unsafe on delta robots
            after, _ = step({"x_left.vel": 10.0, "y_left.vel": 0.0, "x_right.vel": 0.0, "y_right.vel": 0.0})
        assert after[0] - before[0] >= 25.0
        with pytest.raises(ValueError, match="lacks y_right.pos .*or x_left.pos"):
            robot.send_action({"x_left.pos": 0, "y_left.pos": 0, "x_right.pos": 0})
        # the scripted operator's target: where the arms are plus its hands' move
        action = teleop.get_action()
        assert set(action) == set(POS)
        here = arm_state_ticks(robot.manipulators)
        assert np.abs(np.array([action[k] for k in POS]) - here).max() <= 1500 * 0.1 + 1e-6
    finally:
        robot.disconnect()


def test_rig_robot_over_the_sdk_stand_ins(
    sensapex_sdk, fake_camera, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lerobot_robot_magvla import MagvlaRig, MagvlaRigConfig

    robot = MagvlaRig(MagvlaRigConfig(rig_config=str(EXAMPLE), calibration_dir=tmp_path))
    assert robot.observation_features["microscope"] == (960, 1280, 3)
    robot.connect()
    try:
        obs = robot.get_observation()
        assert obs["x_left.pos"] == pytest.approx(10000.0) and obs["microscope"].shape[2] == 3
        sent = robot.send_action({"x_left.vel": 5.0, "y_left.vel": -5.0, "x_right.vel": 0.0, "y_right.vel": 0.0})
        assert sent["x_left.vel"] == pytest.approx(5.0) and sent["y_left.vel"] == pytest.approx(-5.0)
        assert sensapex_sdk[1].commands(("goto_pos", "take_step")), "the uMp got the move"
        far = robot.send_action({"x_left.vel": 0.0, "y_left.vel": 0.0, "x_right.vel": 1e7, "y_right.vel": 0.0})
        assert far["x_right.vel"] <= 1500 * 0.1 + 1e-6  # speed-capped; the workspace box holds the target
        sensapex_sdk[2].lost = True
        from magvla_data.rig.interfaces import DeviceLostError

        with pytest.raises(DeviceLostError):
            for _ in range(50):
                robot.send_action({"x_left.vel": 1.0, "y_left.vel": 0.0, "x_right.vel": 1.0, "y_right.vel": 0.0})
                robot.get_observation()
                time.sleep(0.02)
    finally:
        robot.disconnect()
    assert not robot.is_connected


def test_rig_robot_over_a_simulated_rig_config_runs_the_same_code_path_on_the_simulators_devices(
    tmp_path: Path,
) -> None:
    """``magvla_rig`` over rig-simulated.yaml: the simulator's manipulators and microscope (in its own thread, on the
    wall clock) behind the rig's interfaces, the same limits; the scripted teleoperator finds that simulator too."""
    from lerobot_robot_magvla import MagvlaRig, MagvlaRigConfig
    from lerobot_teleoperator_magvla import MagvlaScripted, MagvlaScriptedConfig

    from magvla_data.rig.simulated import SimulatedCamera, SimulatedManipulator

    simulated = EXAMPLE.with_name("rig-simulated.yaml")
    robot = MagvlaRig(MagvlaRigConfig(rig_config=str(simulated), rig_name="rehearsal", calibration_dir=tmp_path))
    teleop = MagvlaScripted(MagvlaScriptedConfig(sim_name="rehearsal", calibration_dir=tmp_path))
    robot.connect()
    teleop.connect()
    try:
        assert all(isinstance(m, SimulatedManipulator) for m in robot.manipulators)
        assert isinstance(robot.camera, SimulatedCamera) and robot.camera.paced  # blocks like a camera
        assert robot.simulator is not None and robot.simulator._thread.is_alive()
        obs = robot.get_observation()
        assert obs["microscope"].shape == (960, 1280, 3)
        far = robot.send_action({"x_left.vel": 1e7, "y_left.vel": 0.0, "x_right.vel": 0.0, "y_right.vel": 0.0})
        assert 0 < far["x_left.vel"] <= 1500 * 0.1 + 1e-6  # speed-capped like the uMp's
        moved = np.zeros(4)
        for _ in range(30):  # 1 s: the scripted operator reaches for the cargo
            robot.get_observation()
            sent = robot.send_action(teleop.get_action())
            moved += np.abs([sent[k] for k in ("x_left.vel", "y_left.vel", "x_right.vel", "y_right.vel")])
        assert moved.sum() > 0
        thread = robot.simulator._thread
    finally:
        robot.disconnect()
        teleop.disconnect()
    assert not robot.is_connected and not thread.is_alive()  # the simulator closed with the robot


def test_rig_robot_takes_position_targets_over_the_sdk_stand_ins(sensapex_sdk, fake_camera, tmp_path: Path) -> None:
    from lerobot_robot_magvla import MagvlaRig, MagvlaRigConfig

    robot = MagvlaRig(MagvlaRigConfig(rig_config=str(EXAMPLE), action="position", calibration_dir=tmp_path))
    assert list(robot.action_features) == list(POS)
    robot.connect()
    try:
        obs = robot.get_observation()
        state = np.array([obs[k] for k in POS])
        target = state + np.array([5.0, -5.0, 0.0, 0.0])
        sent = robot.send_action(dict(zip(POS, target, strict=True)))
        assert np.array([sent[k] for k in POS]) == pytest.approx(target)  # the target actually commanded
        assert sensapex_sdk[1].commands(("goto_pos", "take_step")), "the uMp got the move"
        far = robot.send_action(dict(zip(POS, state + np.array([0.0, 0.0, 1e7, 0.0]), strict=True)))
        assert far["x_right.pos"] - state[2] <= 1500 * 0.1 + 1e-6  # speed-capped like a delta
    finally:
        robot.disconnect()


def test_touch_teleoperator_over_the_sdk_stand_ins(openhaptics_sdk, tmp_path: Path) -> None:
    from lerobot_teleoperator_magvla import MagvlaTouch, MagvlaTouchConfig

    from magvla_data.rig.config import load_rig_config

    config = load_rig_config(EXAMPLE)
    path = tmp_path / "rig.yaml"  # a starved stand-in servo must not read as a lost device (tests/rig/test_touch.py)
    path.write_text(EXAMPLE.read_text() + "haptic_timeout_s: 2.0\n")
    teleop = MagvlaTouch(MagvlaTouchConfig(rig_config=str(path), calibration_dir=tmp_path))
    assert set(teleop.feedback_features) == {f"force_{a}_{x}" for a in ("left", "right") for x in "xyz"}
    openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], 0)
    openhaptics_sdk.set("Right Touch", [0.0, 0.0, 0.0], 0)
    teleop.connect()
    try:
        openhaptics_sdk.wait_frames()
        assert all(v == 0 for v in teleop.get_action().values())  # clutch released: the arms stay
        openhaptics_sdk.set("Left Touch", [0.0, 0.0, 0.0], config.mapping[0].clutch_button)
        openhaptics_sdk.wait_frames()
        teleop.get_action()  # engaging re-centres on the hand
        openhaptics_sdk.set("Left Touch", [0.5, 0.0, 0.0], config.mapping[0].clutch_button)
        openhaptics_sdk.wait_frames()
        total = 0.0
        for _ in range(20):
            total += teleop.get_action()["x_left.vel"]
            time.sleep(0.01)  # >= 0.2 s in all: at the 1500 ticks/s limit the 100 ticks take 67 ms
        assert total == pytest.approx(0.5 * config.mapping[0].scale_ticks_per_mm, rel=0.05)  # 0.5 mm -> 100 ticks
        teleop.send_feedback({"force_right_y": 0.5})
        teleop.get_action()
        openhaptics_sdk.wait_frames()
        assert openhaptics_sdk.rendered_force("Right Touch")[1] == pytest.approx(0.5, abs=1e-6)
        with pytest.raises(ValueError, match="finite"):
            teleop.send_feedback({"force_left_x": float("nan")})
    finally:
        teleop.disconnect()


def test_touch_teleoperator_gives_position_targets(openhaptics_sdk, tmp_path: Path) -> None:
    """``action=position`` without a magvla_rig robot in the process: the mapping's own commanded position plus the
    hands' move (the middle of the workspace while the clutch is released)."""
    from lerobot_teleoperator_magvla import MagvlaTouch, MagvlaTouchConfig

    from magvla_data.rig.config import load_rig_config

    mapping = load_rig_config(EXAMPLE).mapping
    path = tmp_path / "rig.yaml"
    path.write_text(EXAMPLE.read_text() + "haptic_timeout_s: 2.0\n")
    teleop = MagvlaTouch(MagvlaTouchConfig(rig_config=str(path), action="position", calibration_dir=tmp_path))
    assert list(teleop.action_features) == list(POS)
    for name in ("Left Touch", "Right Touch"):
        openhaptics_sdk.set(name, [0.0, 0.0, 0.0], 0)
    teleop.connect()
    try:
        openhaptics_sdk.wait_frames()
        middle = [(np.asarray(m.workspace_min_ticks) + np.asarray(m.workspace_max_ticks)) / 2 for m in mapping]
        assert np.array([teleop.get_action()[k] for k in POS]) == pytest.approx(np.concatenate(middle))
    finally:
        teleop.disconnect()


def test_touch_position_targets_start_where_the_rig_robots_arms_are(
    sensapex_sdk, openhaptics_sdk, fake_camera, tmp_path: Path
) -> None:
    """``action=position`` beside a magvla_rig robot in the process (LeRobot's dagger on the lab rig): the target is
    where the robot's arms are (the policy may have moved them away from the mapping's last command), held while
    the clutch is released; both over the real SDK packages on their stand-ins."""
    from lerobot_robot_magvla import MagvlaRig, MagvlaRigConfig
    from lerobot_teleoperator_magvla import MagvlaTouch, MagvlaTouchConfig

    path = tmp_path / "rig.yaml"
    path.write_text(EXAMPLE.read_text() + "haptic_timeout_s: 2.0\n")
    robot = MagvlaRig(MagvlaRigConfig(rig_config=str(path), action="position", calibration_dir=tmp_path))
    teleop = MagvlaTouch(MagvlaTouchConfig(rig_config=str(path), action="position", calibration_dir=tmp_path))
    for name in ("Left Touch", "Right Touch"):
        openhaptics_sdk.set(name, [0.0, 0.0, 0.0], 0)
    robot.connect()
    try:
        teleop.connect()
        try:
            openhaptics_sdk.wait_frames()
            start = np.array([robot.get_observation()[k] for k in POS])
            robot.send_action({"x_left.vel": 50.0, "y_left.vel": 0.0, "x_right.vel": 0.0, "y_right.vel": 0.0})
            deadline = time.monotonic() + 5.0  # the policy moved the left arm; the mapping's command stayed
            while (arms := np.array([robot.get_observation()[k] for k in POS]))[0] < start[0] + 50:
                assert time.monotonic() < deadline, (start, arms)
                time.sleep(0.02)
            action = teleop.get_action()
            assert np.array([action[k] for k in POS]) == pytest.approx(arms)  # the clutch released: hold here
            sent = robot.send_action(action)
            assert np.array([sent[k] for k in POS]) == pytest.approx(arms)
        finally:
            teleop.disconnect()
    finally:
        robot.disconnect()


def _lerobot_recorded(computed_once, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, str, str]:
    """lerobot.md's record command as written (a 10 s episode), run once for the tests below: (its folder, the
    episode's length, s, LeRobot's stderr, the observation trace)."""
    commands = documented_tool_commands()
    [episode_s] = [
        float(a.split("=")[1]) for a in commands["lerobot-record"] if a.startswith("--dataset.episode_time_s=")
    ]

    def record() -> tuple[Path, float, str, str]:
        root = tmp_path_factory.mktemp("lerobot_record")
        trace = root / "observations.txt"  # the capture time of every observation (the robot's benchmark hook)
        env = {**_env(root), "MAGVLA_OBSERVATION_TRACE": str(trace)}
        done = zygote.run(
            [str(BIN / "lerobot-record"), *commands["lerobot-record"]],
            cwd=root,
            env=env,
            capture_output=True,
            text=True,
            timeout=400,
        )
        assert done.returncode == 0, done.stderr[-4000:]
        return root, episode_s, done.stderr, trace.read_text()

    return computed_once("lerobot-record", record)


@pytest.mark.slow
def test_lerobot_record_drives_the_simulated_rig_and_lerobot_loads_what_it_recorded(
    computed_once, tmp_path_factory: pytest.TempPathFactory
) -> None:
    root, episode_s, _, trace = _lerobot_recorded(computed_once, tmp_path_factory)
    assert episode_s >= 8  # long enough for the checks below (the first observation may wait 1.2 s)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/magvla_lr", root=root / "LR", video_backend="pyav")
    # Real time, whatever the machine's load: the observations span the episode on the wall clock (less the
    # first one's wait for the simulator's first frame: up to 1.2 s on a loaded CI machine), one frame per
    # observation, never faster than LeRobot's 30 fps. How many frames a second LeRobot's loop manages is the
    # machine's (its default PNG writer alone keeps more than one of two cores busy; benchmarks/lerobot_record.py
    # measures it): here only that the loop ran (4 fps or more; loaded 2-core CI machines gave 14.5 and less).
    seen_ns = np.array([int(line.split()[0]) for line in trace.splitlines()])
    assert episode_s - 3.0 <= (seen_ns[-1] - seen_ns[0]) / 1e9 <= episode_s + 0.5
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames == len(seen_ns)
    assert 4 * episode_s <= ds.meta.total_frames <= (episode_s + 0.5) * 30  # LeRobot paced the loop: 30 fps at most
    features = ds.meta.features
    assert features["observation.images.microscope"]["shape"][:2] in ([960, 1280], (960, 1280))
    assert features["observation.state"]["names"] == ["x_left.pos", "y_left.pos", "x_right.pos", "y_right.pos"]
    assert features["action"]["names"] == ["x_left.vel", "y_left.vel", "x_right.vel", "y_right.vel"]
    sample = ds[10]
    assert sample["observation.images.microscope"].shape[0] == 3 and sample["task"].startswith("push the cargo")
    actions = np.stack([ds.hf_dataset[i]["action"].numpy() for i in range(len(ds.hf_dataset))])
    assert np.abs(actions).sum() > 0  # the operator moved the arms


@pytest.mark.slow
@pytest.mark.parametrize("tool", ["lerobot-teleoperate", "lerobot-replay"])
def test_lerobot_teleoperate_and_replay_drive_the_simulated_rig(
    tool: str, tmp_path: Path, computed_once, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """lerobot.md's teleoperate command, and its replay of what its record command recorded, as written."""
    import shutil

    if tool == "lerobot-replay":
        root = _lerobot_recorded(computed_once, tmp_path_factory)[0]
        shutil.copytree(root / "LR", tmp_path / "LR")  # the shared recording stays as it was
    ran = zygote.run(
        [str(BIN / tool), *documented_tool_commands()[tool]],
        cwd=tmp_path,
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ran.returncode == 0, f"{tool}: {ran.stderr[-3000:]}"


@pytest.mark.slow
def test_lerobots_cli_prints_a_bad_plugin_option_in_one_line(tmp_path: Path) -> None:
    """A bad rig config in LeRobot's own CLI: one line naming the option and the cause. Every plugin config raises
    the same error (the next test, in this process: the task, the seed, a missing or bad rig config...), which
    LeRobot's parser prints in that one line, so one process shows it for all."""
    bad = tmp_path / "rig.yaml"
    bad.write_text(EXAMPLE.read_text().replace("um_per_tick: 1.0", "um_per_tick: -3", 1))
    says = "error: `robot.rig_config`: "
    done = zygote.run(
        [str(BIN / "lerobot-teleoperate"), "--robot.type=magvla_rig", f"--robot.rig_config={bad}"]
        + ["--teleop.type=magvla_scripted"],
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1 and lines[0].startswith(says), done.stderr[-2000:]


def test_every_plugin_config_names_its_bad_field(tmp_path: Path) -> None:
    """Each config checks its fields as it is built, in the error LeRobot's parser prints in one line."""
    from lerobot_robot_magvla import MagvlaRigConfig, MagvlaSimConfig
    from lerobot_teleoperator_magvla import MagvlaScriptedConfig, MagvlaTouchConfig

    from magvla_data.plugin_config import PluginConfigError

    bad = tmp_path / "rig.yaml"
    bad.write_text(EXAMPLE.read_text().replace("um_per_tick: 1.0", "um_per_tick: -3", 1))
    cases = [
        (lambda: MagvlaSimConfig(task="D"), "`robot.task`: must be one of A, B, C"),
        (lambda: MagvlaSimConfig(seed=-1), "`robot.seed`: must be an integer >= 0"),
        (lambda: MagvlaSimConfig(hold_s=float("nan")), "`robot.hold_s`: must be a finite number > 0"),
        (lambda: MagvlaSimConfig(sim_name=""), "`robot.sim_name`: must not be empty"),
        (lambda: MagvlaRigConfig(rig_config=str(tmp_path / "none.yaml")), "`robot.rig_config`: "),
        (lambda: MagvlaRigConfig(rig_config=str(bad)), "um_per_tick"),
        (lambda: MagvlaScriptedConfig(style="wild"), "`teleop.style`: must be one of steady"),
        (lambda: MagvlaTouchConfig(rig_config=str(bad)), "`teleop.rig_config`: "),
        (lambda: MagvlaSimConfig(action="velocity"), "`robot.action`: must be one of delta, position"),
        (lambda: MagvlaRigConfig(rig_config=str(EXAMPLE), action="pos"), "`robot.action`: must be one of delta"),
        (lambda: MagvlaScriptedConfig(action=""), "`teleop.action`: must be one of delta, position"),
        (lambda: MagvlaTouchConfig(rig_config=str(EXAMPLE), action="abs"), "`teleop.action`: must be one of"),
    ]
    for make, says in cases:
        with pytest.raises(PluginConfigError) as info:
            make()
        assert says in str(info.value) and "\n" not in str(info.value)
    assert MagvlaRigConfig(rig_config=str(EXAMPLE)).rig_config == str(EXAMPLE)
