import math

import numpy as np
import pytest

from magvla_data.sim.magnets import MagnetConfig
from magvla_data.sim.phantom import build_phantom
from magvla_data.sim.physics import Calibration, World, WorldConfig, single_magnet_force_n

FAR_AWAY = np.array([[-1e6, -1e6], [1e6, 1e6]])  # magnets so far that nothing moves


def _world(task: str = "A", robot=(1500.0, 3300.0), angle=0.0, cargo=(5000.0, 3300.0)) -> World:
    magnet = MagnetConfig()
    return World(build_phantom(task), WorldConfig(), (magnet, magnet), np.array(robot), angle, np.array(cargo))


def test_calibrated_speeds_span_the_realistic_range() -> None:
    cfg, magnet = WorldConfig(), MagnetConfig()
    cal = Calibration.from_config(cfg, magnet)
    speeds = [cal.speed_um_s(single_magnet_force_n(d, magnet, cfg.robot_moment_am2)) for d in (2800, 4000, 6000)]
    assert speeds[0] == pytest.approx(cfg.calib_speed_um_s, rel=0.1)
    assert min(speeds) >= 50.0 and max(speeds) <= 1000.0
    assert speeds[0] > speeds[1] > speeds[2]
    # beyond the friction distance the robot does not move
    assert cal.speed_um_s(single_magnet_force_n(8000, magnet, cfg.robot_moment_am2)) == 0.0


def test_robot_moves_towards_the_pulling_magnet() -> None:
    world = _world()
    start = np.array(world.robot.position)
    for _ in range(120):
        p = np.array(world.robot.position)
        world.step(np.array([p - [6000.0, 0.0], p + [3500.0, 0.0]]))
    moved = np.array(world.robot.position) - start
    assert moved[0] > 50.0 and abs(moved[1]) < 0.1 * moved[0]


def test_orientation_aligns_with_the_in_plane_field() -> None:
    world = _world(angle=0.0)
    magnets = np.array([[1500.0 - 6000.0, 3300.0 - 6000.0], [1500.0 + 9000.0, 3300.0 + 9000.0]])
    for _ in range(60):
        world.step(magnets)
    b = world.field_t
    field_angle = math.atan2(b[1], b[0])
    assert abs(math.remainder(world.robot.angle - field_angle, math.tau)) < 0.02


def test_static_friction_holds_the_robot_when_the_magnets_are_far() -> None:
    world = _world()
    start = np.array(world.robot.position)
    for _ in range(240):
        world.step(FAR_AWAY)
    assert np.linalg.norm(np.array(world.robot.position) - start) < 1e-6


def test_pushing_moves_the_cargo_and_walls_stop_it() -> None:
    world = _world(task="A", robot=(1100.0, 3300.0), angle=0.0, cargo=(1500.0, 3300.0))
    cargo_start = np.array(world.cargo.position)
    for _ in range(240 * 4):  # 4 s of pulling along +x
        p = np.array(world.robot.position)
        world.step(np.array([p - [5000.0, 0.0], p + [3000.0, 0.0]]))
    cargo = np.array(world.cargo.position)
    assert cargo[0] - cargo_start[0] > 300.0  # pushed along the channel
    # pull the robot hard towards the lower wall: it stops at the wall instead of passing it
    for _ in range(240 * 2):
        p = np.array(world.robot.position)
        world.step(np.array([p - [0.0, 6000.0], p + [0.0, 2800.0]]))
    phantom = world.phantom
    wall_inner_y = 3300.0 + phantom.config.channel_width_um / 2
    half_len = world.config.robot_length_um / 2
    assert world.robot.position.y + half_len <= wall_inner_y + 5.0


def test_cargo_does_not_move_without_contact() -> None:
    world = _world(robot=(1000.0, 3300.0), cargo=(2500.0, 3300.0))
    for _ in range(240):
        p = np.array(world.robot.position)
        world.step(np.array([p - [0.0, 8000.0], p + [0.0, 8000.0]]))
    np.testing.assert_allclose(np.array(world.cargo.position), [2500.0, 3300.0])


def test_world_config_rejects_slow_physics() -> None:
    with pytest.raises(ValueError, match="physics_hz"):
        WorldConfig(physics_hz=100.0)
