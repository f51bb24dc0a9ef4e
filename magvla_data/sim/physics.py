"""Overdamped magnetic microrobot, passive cargo and channel walls (pymunk contacts).

    magnets (2, 3) um ──► B, dB/dr at the robot ──► orientation θ ← angle of the in-plane field
                                           └──► F = grad(m . B) in-plane ──► static friction ──► v = mu F
    pymunk: robot capsule + cargo disk + static wall segments, zero gravity, exact linear drag per step

Model (all in the phantom frame of ``phantom.py``; um, s):
- The robot is a capsule (``robot_length_um`` x ``robot_width_um``) with a hard-magnetic moment
  ``|m| = magnetisation_a_per_m * V`` along its axis. Its orientation follows the in-plane field (the real settling
  time is ~1e-5 s, far below a physics step, so it is tracked with a first-order lag of ``rotation_tau_s``).
- The in-plane magnetic force is grad(m . B) with the dipole model of ``magnets.py``. Motion is overdamped with an
  effective mobility (um/s per N) and a Coulomb static-friction threshold: ``v = mu * F * max(0, 1 - F_s / |F|)``.
  Free-fluid Stokes drag would predict m/s; real robots on a phantom floor move at um/s to mm/s, so the mobility is
  calibrated: a single magnet at ``calib_distance_um`` (in-plane, at its configured height) drives the robot at
  ``calib_speed_um_s``, and one at ``friction_distance_um`` exactly balances static friction.
- Velocity relaxes to the overdamped value with rate ``drag_rate_hz`` (exact exponential update), so contacts
  with the cargo and the walls are resolved by pymunk with finite forces: pushing the cargo slows the robot.
- The cargo is a non-magnetic disk: linear drag only, moved by contacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from magvla_data.errors import BadInput, ConfigError
from magvla_data.sim.magnets import MagnetConfig, field_and_gradient_at
from magvla_data.sim.phantom import Phantom
from magvla_data.vec import clamp

_ROBOT, _CARGO, _WALL = 1, 2, 3


@dataclass(frozen=True)
class WorldConfig:
    """Physical parameters of the microrobot, the cargo and the integrator.

    Args:
        physics_hz: Physics rate in Hz (>= 240).
        robot_length_um: Robot length along its magnetic axis, um.
        robot_width_um: Robot width (capsule diameter), um.
        robot_thickness_um: Robot thickness, um (sets its volume and moment).
        magnetisation_a_per_m: Remanent magnetisation of the robot's composite, A/m.
        cargo_radius_um: Cargo disk radius, um.
        calib_distance_um: In-plane distance of the single-magnet calibration point, um.
        calib_speed_um_s: Robot speed at the calibration point, um/s.
        friction_distance_um: In-plane distance at which one magnet's pull equals static friction, um.
        drag_rate_hz: Velocity relaxation rate of the robot, 1/s.
        cargo_drag_rate_hz: Velocity relaxation rate of the cargo, 1/s.
        cargo_mass_ratio: Cargo mass / robot mass (how much pushing the cargo slows the robot).
        rotation_tau_s: Time constant with which the orientation follows the field, s.
        wall_friction: Coulomb friction coefficient of robot/cargo against the walls and each other.
    """

    physics_hz: float = 240.0
    robot_length_um: float = 300.0
    robot_width_um: float = 100.0
    robot_thickness_um: float = 60.0
    magnetisation_a_per_m: float = 1.0e5
    cargo_radius_um: float = 195.0
    calib_distance_um: float = 3000.0
    calib_speed_um_s: float = 400.0
    friction_distance_um: float = 7500.0
    drag_rate_hz: float = 60.0
    cargo_drag_rate_hz: float = 40.0
    cargo_mass_ratio: float = 0.6
    rotation_tau_s: float = 0.02
    wall_friction: float = 0.15

    def __post_init__(self) -> None:
        if self.physics_hz < 240.0:
            raise ConfigError(f"WorldConfig.physics_hz must be >= 240, got {self.physics_hz!r}")
        for f in (
            "robot_length_um",
            "robot_width_um",
            "robot_thickness_um",
            "magnetisation_a_per_m",
            "cargo_radius_um",
            "calib_distance_um",
            "calib_speed_um_s",
            "drag_rate_hz",
            "cargo_drag_rate_hz",
            "cargo_mass_ratio",
            "rotation_tau_s",
        ):
            if not getattr(self, f) > 0:
                raise ConfigError(f"WorldConfig.{f} must be > 0, got {getattr(self, f)!r}")
        if self.robot_width_um >= self.robot_length_um:
            raise ConfigError("WorldConfig.robot_width_um must be smaller than robot_length_um (elongated robot)")
        if self.friction_distance_um <= self.calib_distance_um:
            raise ConfigError("WorldConfig.friction_distance_um must exceed calib_distance_um")
        if self.wall_friction < 0:
            raise ConfigError(f"WorldConfig.wall_friction must be >= 0, got {self.wall_friction!r}")

    @property
    def robot_moment_am2(self) -> float:
        volume_m3 = self.robot_length_um * self.robot_width_um * self.robot_thickness_um * 1e-18
        return self.magnetisation_a_per_m * volume_m3


def single_magnet_force_n(distance_um: float, magnet: MagnetConfig, robot_moment_am2: float) -> float:
    """In-plane force (N) on a field-aligned robot at in-plane distance ``distance_um`` from one magnet."""
    source = np.array([[0.0, 0.0, magnet.height_um * 1e-6]])
    moment = magnet.moment_am2[None, :]
    point = np.array([distance_um * 1e-6, 0.0, 0.0])
    b, grad = field_and_gradient_at(point, source, moment)
    b_plane = np.array([b[0], b[1], 0.0])
    m = robot_moment_am2 * b_plane / np.linalg.norm(b_plane)
    f = m @ grad
    return float(np.hypot(f[0], f[1]))


@dataclass(frozen=True)
class Calibration:
    """Derived effective mobility (um/s per N) and static friction threshold (N)."""

    mobility_um_s_per_n: float
    friction_n: float

    @staticmethod
    def from_config(world: WorldConfig, magnet: MagnetConfig) -> Calibration:
        f_cal = single_magnet_force_n(world.calib_distance_um, magnet, world.robot_moment_am2)
        f_fric = single_magnet_force_n(world.friction_distance_um, magnet, world.robot_moment_am2)
        if f_fric >= f_cal:
            raise BadInput("friction_distance_um gives a larger force than calib_distance_um; check the magnets")
        return Calibration(mobility_um_s_per_n=world.calib_speed_um_s / (f_cal - f_fric), friction_n=f_fric)

    def speed_um_s(self, force_n: float) -> float:
        return self.mobility_um_s_per_n * max(0.0, force_n - self.friction_n)


@dataclass
class BodyState:
    """Pose of the robot and the cargo at one physics step."""

    robot_xy_um: np.ndarray  # (2,)
    robot_angle_rad: float
    robot_velocity_um_s: np.ndarray  # (2,)
    cargo_xy_um: np.ndarray  # (2,)
    cargo_velocity_um_s: np.ndarray  # (2,)
    field_t: np.ndarray  # (3,) field at the robot
    force_n: np.ndarray  # (2,) in-plane magnetic force on the robot
    contact: bool  # robot touching the cargo


class World:
    """The pymunk world of one task: step it with the magnet positions."""

    def __init__(
        self,
        phantom: Phantom,
        config: WorldConfig,
        magnets: tuple[MagnetConfig, MagnetConfig],
        robot_xy_um: np.ndarray,
        robot_angle_rad: float,
        cargo_xy_um: np.ndarray,
    ) -> None:
        self.phantom = phantom
        self.config = config
        self.magnets = magnets
        self.calibration = Calibration.from_config(config, magnets[0])
        self.dt_s = 1.0 / config.physics_hz
        self._moments = np.stack([m.moment_am2 for m in magnets])  # (2, 3)
        self._heights_m = np.array([m.height_um * 1e-6 for m in magnets])
        self._robot_moment = config.robot_moment_am2

        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.iterations = 20
        self.space.collision_bias = 0.5**60  # correct half of any overlap every 1/60 s (stiff walls)
        half = (config.robot_length_um - config.robot_width_um) / 2.0
        radius = config.robot_width_um / 2.0
        mass = 1.0
        moment = pymunk.moment_for_segment(mass, (-half, 0), (half, 0), radius)
        self.robot = pymunk.Body(mass, moment)
        self.robot.position = (float(robot_xy_um[0]), float(robot_xy_um[1]))
        self.robot.angle = float(robot_angle_rad)
        self.robot_shape = pymunk.Segment(self.robot, (-half, 0), (half, 0), radius)
        self.robot_shape.friction = config.wall_friction
        self.robot_shape.collision_type = _ROBOT
        self._robot_half = half

        cmass = mass * config.cargo_mass_ratio
        self.cargo = pymunk.Body(cmass, pymunk.moment_for_circle(cmass, 0, config.cargo_radius_um))
        self.cargo.position = (float(cargo_xy_um[0]), float(cargo_xy_um[1]))
        self.cargo_shape = pymunk.Circle(self.cargo, config.cargo_radius_um)
        self.cargo_shape.friction = config.wall_friction
        self.cargo_shape.collision_type = _CARGO
        self.space.add(self.robot, self.robot_shape, self.cargo, self.cargo_shape)

        wall_r = phantom.config.wall_thickness_um / 2.0
        for line in phantom.walls_um:
            for a, b in zip(line[:-1], line[1:], strict=True):
                seg = pymunk.Segment(self.space.static_body, tuple(a), tuple(b), wall_r)
                seg.friction = config.wall_friction
                seg.collision_type = _WALL
                self.space.add(seg)
        self._decay = math.exp(-config.drag_rate_hz * self.dt_s)
        self._cargo_decay = math.exp(-config.cargo_drag_rate_hz * self.dt_s)
        self.field_t = np.zeros(3)
        self.force_n = np.zeros(2)

    # -- physics -----------------------------------------------------------------------------------------------
    def magnetics(self, magnets_xy_um: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field (3,) T and in-plane force (2,) N on the robot at its current pose, magnets at (2, 2) um."""
        sources = np.empty((2, 3))
        sources[:, :2] = magnets_xy_um * 1e-6
        sources[:, 2] = self._heights_m
        p = self.robot.position
        point = np.array([p.x * 1e-6, p.y * 1e-6, 0.0])
        b, grad = field_and_gradient_at(point, sources, self._moments)
        a = self.robot.angle
        m = self._robot_moment * np.array([math.cos(a), math.sin(a), 0.0])
        f = m @ grad
        return b, f[:2]

    def step(self, magnets_xy_um: np.ndarray) -> None:
        """Advance one physics step with the magnets' in-plane centres at (2, 2) um."""
        cfg = self.config
        b, f = self.magnetics(magnets_xy_um)
        self.field_t, self.force_n = b, f
        # orientation: first-order lag towards the in-plane field direction
        if b[0] * b[0] + b[1] * b[1] > 1e-18:
            target = math.atan2(b[1], b[0])
            err = math.remainder(target - self.robot.angle, math.tau)
            self.robot.angular_velocity = err / max(cfg.rotation_tau_s, 2.0 * self.dt_s)
        else:
            self.robot.angular_velocity = 0.0
        # translation: overdamped with static friction, exact exponential relaxation
        f_norm = math.hypot(f[0], f[1])
        cal = self.calibration
        scale = 0.0 if f_norm <= cal.friction_n else cal.mobility_um_s_per_n * (1.0 - cal.friction_n / f_norm)
        v_term = (f[0] * scale, f[1] * scale)
        v = self.robot.velocity
        k = self._decay
        self.robot.velocity = (v.x * k + v_term[0] * (1 - k), v.y * k + v_term[1] * (1 - k))
        cv = self.cargo.velocity
        self.cargo.velocity = (cv.x * self._cargo_decay, cv.y * self._cargo_decay)
        self.cargo.angular_velocity *= self._cargo_decay
        self.space.step(self.dt_s)

    # -- observation ---------------------------------------------------------------------------------------------
    def robot_cargo_gap_um(self) -> float:
        """Distance between the robot's and the cargo's surfaces (negative when overlapping), um."""
        a = self.robot.angle  # in scalars (a hot path): the same operations as with 2-vectors, value for value
        ux, uy = math.cos(a), math.sin(a)
        rx, ry = self.robot.position
        cx, cy = self.cargo.position
        t = clamp((cx - rx) * ux + (cy - ry) * uy, -self._robot_half, self._robot_half)
        dx, dy = cx - (rx + ux * t), cy - (ry + uy * t)
        return math.sqrt(dx * dx + dy * dy) - self.config.robot_width_um / 2.0 - self.config.cargo_radius_um

    def state(self, contact_tol_um: float = 6.0) -> BodyState:
        return BodyState(
            robot_xy_um=np.array(self.robot.position),
            robot_angle_rad=float(self.robot.angle),
            robot_velocity_um_s=np.array(self.robot.velocity),
            cargo_xy_um=np.array(self.cargo.position),
            cargo_velocity_um_s=np.array(self.cargo.velocity),
            field_t=self.field_t.copy(),
            force_n=self.force_n.copy(),
            contact=self.robot_cargo_gap_um() <= contact_tol_um,
        )
