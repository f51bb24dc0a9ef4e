"""The vascular phantom: one curved channel per task, its walls, the goal region and the seeded start layout.

Frame: micrometres in the phantom plane, origin at the top-left corner of the microscope's field of view, x to the
right, y DOWN (the image's own axes, so a position divides by ``um_per_px`` to give pixel coordinates).
Headings are measured in that frame (radians, atan2(dy, dx)), so a negative turn bends the channel upwards on screen.

Each task is one channel of constant width: an entry straight (where the robot and the cargo start), one circular
bend, and an exit straight whose last ``goal_length_um`` is the goal region, closed by an end wall.
The tasks share the style and differ in the bend: cumulative turning angle A 45 deg < B 90 deg < C 135 deg,
with tighter radii as the angle grows (see ``TASK_GEOMETRY`` and docs/simulator.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from magvla_data.errors import BadInput, ConfigError

FOV_UM = (6400.0, 4800.0)  # microscope field of view, (width, height) in um: 1280x960 px at 5 um/px


@dataclass(frozen=True)
class TaskGeometry:
    """Channel centreline of one task.

    Args:
        name: Task id ("A", "B" or "C").
        start_um: Channel entry point (x, y) in um.
        heading_deg: Entry heading in degrees (0 = +x).
        entry_um: Length of the entry straight in um.
        bend_radius_um: Radius of the bend's centreline in um.
        turn_deg: Signed turning angle of the bend in degrees (negative bends upwards on screen).
        exit_um: Length of the exit straight in um (the goal region is its end).
        target_description: Words for the goal region, used by the prompts.
    """

    name: str
    start_um: tuple[float, float]
    heading_deg: float
    entry_um: float
    bend_radius_um: float
    turn_deg: float
    exit_um: float
    target_description: str

    def __post_init__(self) -> None:
        for f in ("entry_um", "bend_radius_um", "exit_um"):
            if not getattr(self, f) > 0:
                raise ConfigError(f"TaskGeometry.{f} must be > 0, got {getattr(self, f)!r}")


TASK_GEOMETRY: dict[str, TaskGeometry] = {
    "A": TaskGeometry("A", (700.0, 3300.0), 0.0, 1900.0, 2000.0, -45.0, 1500.0, "the upper-right outlet"),
    "B": TaskGeometry("B", (700.0, 3900.0), 0.0, 1900.0, 1400.0, -90.0, 1700.0, "the top outlet"),
    "C": TaskGeometry("C", (700.0, 4000.0), 0.0, 2300.0, 1000.0, -135.0, 1900.0, "the upper-left pocket"),
}


@dataclass(frozen=True)
class PhantomConfig:
    """Channel dimensions shared by all tasks.

    Args:
        channel_width_um: Inner width of the channel in um.
        wall_thickness_um: Drawn and simulated wall thickness in um.
        goal_length_um: Length of the goal region at the channel's end, um.
        arc_step_deg: Angular resolution of the bend polyline, degrees.
    """

    channel_width_um: float = 450.0
    wall_thickness_um: float = 40.0
    goal_length_um: float = 650.0
    arc_step_deg: float = 3.0

    def __post_init__(self) -> None:
        for f in ("channel_width_um", "wall_thickness_um", "goal_length_um", "arc_step_deg"):
            if not getattr(self, f) > 0:
                raise ConfigError(f"PhantomConfig.{f} must be > 0, got {getattr(self, f)!r}")


@dataclass
class Path:
    """A polyline with arc-length parametrisation: points (N, 2) um."""

    points_um: np.ndarray
    seg_start: np.ndarray = field(init=False)  # (N-1, 2)
    seg_dir: np.ndarray = field(init=False)  # (N-1, 2) unit vectors
    seg_len: np.ndarray = field(init=False)  # (N-1,)
    s_at_point: np.ndarray = field(init=False)  # (N,) cumulative arc length

    def __post_init__(self) -> None:
        d = np.diff(self.points_um, axis=0)
        self.seg_len = np.linalg.norm(d, axis=1)
        self.seg_dir = d / self.seg_len[:, None]
        self.seg_start = self.points_um[:-1]
        self.s_at_point = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        # the same per axis, for ``project`` (a hot path: one call per physics step and per operator tick)
        self._start_x, self._start_y = self.seg_start[:, 0].copy(), self.seg_start[:, 1].copy()
        self._dir_x, self._dir_y = self.seg_dir[:, 0].copy(), self.seg_dir[:, 1].copy()

    @property
    def length_um(self) -> float:
        return float(self.s_at_point[-1])

    def point_at(self, s_um: float) -> np.ndarray:
        """Position (2,) at arc length s (clamped to the path)."""
        s = min(max(s_um, 0.0), self.length_um)
        i = min(int(np.searchsorted(self.s_at_point, s, side="right")) - 1, len(self.seg_len) - 1)
        return self.seg_start[i] + self.seg_dir[i] * (s - self.s_at_point[i])

    def tangent_at(self, s_um: float) -> np.ndarray:
        s = min(max(s_um, 0.0), self.length_um)
        i = min(int(np.searchsorted(self.s_at_point, s, side="right")) - 1, len(self.seg_len) - 1)
        return self.seg_dir[i]

    def project(self, p_um: np.ndarray) -> tuple[float, float]:
        """Closest point on the path to p: (arc length s, signed lateral offset; + is left of the heading)."""
        px, py = float(p_um[0]), float(p_um[1])
        along = (px - self._start_x) * self._dir_x + (py - self._start_y) * self._dir_y  # (N-1,) rel . dir
        t = np.minimum(np.maximum(along, 0.0), self.seg_len)  # = np.clip
        off_x = px - (self._start_x + self._dir_x * t)  # p - foot, per axis
        off_y = py - (self._start_y + self._dir_y * t)
        i = int(np.argmin(off_x * off_x + off_y * off_y))
        lateral = float(self._dir_x[i] * off_y[i] - self._dir_y[i] * off_x[i])  # z of d x r; y is down, + is right
        return float(self.s_at_point[i] + t[i]), -lateral

    def cumulative_turning_deg(self) -> float:
        """Sum of absolute heading changes along the polyline, degrees."""
        h = np.arctan2(self.seg_dir[:, 1], self.seg_dir[:, 0])
        dh = np.angle(np.exp(1j * np.diff(h)))
        return float(np.degrees(np.abs(dh).sum()))


@dataclass
class Phantom:
    """Geometry of one task's channel: centreline, the two walls as polylines, the goal region."""

    task: TaskGeometry
    config: PhantomConfig
    centreline: Path
    walls_um: list[np.ndarray]  # polylines (M, 2): left wall, right wall, entry cap, end cap

    @property
    def goal_start_s_um(self) -> float:
        return self.centreline.length_um - self.config.goal_length_um

    def in_goal(self, p_um: np.ndarray) -> bool:
        s, lat = self.centreline.project(p_um)
        return s >= self.goal_start_s_um and abs(lat) <= self.config.channel_width_um / 2.0

    def lumen_polygon_um(self) -> np.ndarray:
        """Outline (M, 2) of the channel's inside, for drawing."""
        return _offset_polygon(self.centreline.points_um, self.config.channel_width_um / 2.0)

    def goal_polygon_um(self) -> np.ndarray:
        """Outline (M, 2) of the goal region, for drawing."""
        s0 = self.goal_start_s_um
        pts = self.centreline.points_um
        s = self.centreline.s_at_point
        keep = [self.centreline.point_at(s0)] + [pts[i] for i in range(len(pts)) if s[i] > s0]
        return _offset_polygon(np.asarray(keep), self.config.channel_width_um / 2.0)


def _centreline_points(task: TaskGeometry, arc_step_deg: float) -> np.ndarray:
    heading = math.radians(task.heading_deg)
    p = np.asarray(task.start_um, dtype=float)
    pts = [p.copy()]
    p = p + task.entry_um * np.array([math.cos(heading), math.sin(heading)])
    pts.append(p.copy())
    turn = math.radians(task.turn_deg)
    n = max(2, int(math.ceil(abs(task.turn_deg) / arc_step_deg)))
    sign = 1.0 if turn > 0 else -1.0
    # centre of the bend: to the side the channel turns towards
    normal = np.array([-math.sin(heading), math.cos(heading)]) * sign
    centre = p + normal * task.bend_radius_um
    start_angle = math.atan2(p[1] - centre[1], p[0] - centre[0])
    for k in range(1, n + 1):
        a = start_angle + turn * k / n
        pts.append(centre + task.bend_radius_um * np.array([math.cos(a), math.sin(a)]))
    heading += turn
    pts.append(pts[-1] + task.exit_um * np.array([math.cos(heading), math.sin(heading)]))
    return np.asarray(pts)


def _offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """Offset a polyline sideways by ``offset`` (+ = left of the heading on screen), mitred at the joints."""
    d = np.diff(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n_seg = np.stack([d[:, 1], -d[:, 0]], axis=1)  # left normal in a y-down frame
    normals = np.vstack([n_seg[:1], n_seg[:-1] + n_seg[1:], n_seg[-1:]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # mitre length correction so the wall stays at constant distance
    cos_half = np.ones(len(points))
    cos_half[1:-1] = np.einsum("ni,ni->n", normals[1:-1], n_seg[:-1])
    return points + normals * (offset / cos_half)[:, None]


def _offset_polygon(points: np.ndarray, half_width: float) -> np.ndarray:
    left = _offset_polyline(points, half_width)
    right = _offset_polyline(points, -half_width)
    return np.vstack([left, right[::-1]])


def build_phantom(task: str, config: PhantomConfig | None = None) -> Phantom:
    """Geometry of task ``task`` ("A", "B" or "C")."""
    if task not in TASK_GEOMETRY:
        raise BadInput(f"unknown task {task!r}; choose one of {', '.join(TASK_GEOMETRY)}")
    cfg = config or PhantomConfig()
    geometry = TASK_GEOMETRY[task]
    centre = _centreline_points(geometry, cfg.arc_step_deg)
    half = cfg.channel_width_um / 2.0 + cfg.wall_thickness_um / 2.0
    left = _offset_polyline(centre, half)
    right = _offset_polyline(centre, -half)
    walls = [left, right, np.stack([left[0], right[0]]), np.stack([left[-1], right[-1]])]
    return Phantom(task=geometry, config=cfg, centreline=Path(centre), walls_um=walls)
