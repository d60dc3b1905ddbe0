"""The MuJoCo testbed: ten GRITS-like robots in the Robotarium arena, a projected grid and leader.

The scene (``robotherd/models/scene.xml``, package data) holds the arena, the projections and the cameras;
``robotherd/models/robot.xml`` is loaded once and copies are attached with ``mujoco.MjSpec`` at the initial poses,
with the name prefixes ``robot0/`` ...
Everything is addressed by name (``robot3/chassis``, ``robot3/left``, ``leader``).

Timing: one control period is 0.033 s = 5 physics steps of 0.0066 s (implicitfast integrator). Poses are read from
the simulation (the free joint of each chassis), commands are held for one period.

``drive_to(goals, timeout)`` closes the loop every period::

    u = position_controller(c, g)          single-integrator velocity of the projected point, m/s
    u = right_hand_rule(u, p, |g - c|)     deadlock breaker: a blocked robot passes on the right (robotherd.testbed.control),
                                           and a robot the stall breaker picks every stall_time s backs off
    w = certificate.filter(pose, u)        safe wheel speeds within +-12.5 rad/s: BarrierConfig.safety picks the
                                           central QP (robotherd.testbed.barriers) or one per robot
                                           (robotherd.testbed.decentral)
    w = saturate_wheels(w)                 ratio-keeping saturation (a safety net: the QP bounds the wheels)

and measures, at every period, what the Robotarium judges:

| field | meaning |
| --- | --- |
| ``arrived`` | per robot: centre within ``position_tolerance`` of its goal and speed below ``speed_tolerance`` |
| ``time`` | simulated seconds the drive took |
| ``min_distance`` | closest distance between two robot centres seen, m |
| ``collisions`` | pairs whose centres moved 0.025 m forward along the heading are closer than 0.135 m, per period |
| ``boundary_violations`` | robots whose body (radius 0.055 m) is not wholly inside the arena, per period |
| ``saturations`` | robots whose wheel command had to be scaled down, per period |
| ``qp_failures`` | barrier solves that took the fallback (central: all wheels zero for that period; decentral: that
  robot's wheels zero, counted per robot) |

Cost: everything but MuJoCo's step and the central QP's OSQP solve runs in compiled kernels, one call for the poses
and the table's measures (pairs in O(n^2), cheap next to physics up to a few hundred robots) and one for the
nominal velocities.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import mujoco
import numba
import numpy as np

from robotherd.files import package_data
from robotherd.testbed.arena import DEFAULT_SIZE, ArenaGrid
from robotherd.testbed.barriers import BarrierCertificate, BarrierConfig
from robotherd.testbed.control import (
    PROJECTION_DISTANCE,
    WHEEL_SPEED_LIMIT,
    controller_kernel,
    right_hand_kernel,
    saturate_kernel,
    stall_senses,
)
from robotherd.testbed.decentral import DecentralCertificate
from robotherd.testbed.render import LEADER_COLORS

__all__ = [
    "MJCF_DIR",
    "CONTROL_PERIOD",
    "BODY_RADIUS",
    "DriveConfig",
    "DriveReport",
    "Testbed",
    "build_model",
]

MJCF_DIR = package_data("models")
"""Folder of the MJCF files robot.xml and scene.xml (package data)."""
CONTROL_PERIOD = 0.033
"""Control period, s."""
BODY_RADIUS = 0.055
"""Radius of a robot's round body, m."""
PLACEMENT_SPACING = 0.4
"""Spacing of the default placement's lattice, m (8 x 5 spots in the 3.2 m x 2.0 m arena, 0.2 m from its edges)."""
COLLISION_OFFSET = 0.025
"""The Robotarium's collision rule moves each centre this far forward along its heading, m ..."""
COLLISION_DISTANCE = 0.135
"""... and reports a collision when two such points are closer than this, m."""
MIN_START_SEPARATION = 0.12
"""Smallest allowed distance between two initial robot centres, m (the certificate's guarantee)."""


CELL_TINTS = ((0.95, 0.85, 0.65, 1.0), (0.7, 0.88, 0.72, 1.0), (0.7, 0.8, 0.95, 1.0), (0.9, 0.75, 0.85, 1.0))
"""RGBA of the projected cell tints: cell (r, c) gets ``CELL_TINTS[2 (r % 2) + c % 2]``, so neighbours differ."""
_WALL = 0.02
"""Half thickness of the walls, m (they stand just outside the arena)."""
_LINE = 0.006
"""Half width of the projected grid lines, m."""


def _add_arena(scene: mujoco.MjSpec, grid: ArenaGrid) -> None:
    """Walls, cell tints, grid lines, the visible floor and the cameras' height for ``grid``'s arena."""
    x0, x1, y0, y1 = grid.arena
    hw, hh = grid.width / 2, grid.height / 2
    body = scene.worldbody
    wall, cell, line = (scene.find_default(name) for name in ("wall", "cell", "line"))
    for name, pos, size in (("east", (x1 + _WALL, 0), (_WALL, hh + 2 * _WALL)),
                            ("west", (x0 - _WALL, 0), (_WALL, hh + 2 * _WALL)),
                            ("north", (0, y1 + _WALL), (hw, _WALL)), ("south", (0, y0 - _WALL), (hw, _WALL))):
        body.add_geom(wall, name=f"wall_{name}", pos=[*pos, 0.025], size=[*size, 0.025])
    cw, ch = grid.cell_size
    for v in range(grid.n_cells):
        r, c = divmod(v, grid.cols)
        body.add_geom(cell, name=f"cell{v}", pos=[*grid.centre(v), 0.0002], size=[cw / 2, ch / 2, 0.0002],
                      rgba=CELL_TINTS[2 * (r % 2) + c % 2])
    for c in range(1, grid.cols):
        body.add_geom(line, name=f"line_x{c}", pos=[x0 + c * cw, 0, 0.0004], size=[_LINE, hh, 0.0004])
    for r in range(1, grid.rows):
        body.add_geom(line, name=f"line_y{r}", pos=[0, y1 - r * ch, 0.0004], size=[hw, _LINE, 0.0004])
    for name, pos, size in (("east", (x1 - _LINE, 0), (_LINE, hh)), ("west", (x0 + _LINE, 0), (_LINE, hh)),
                            ("north", (0, y1 - _LINE), (hw, _LINE)), ("south", (0, y0 + _LINE), (hw, _LINE))):
        body.add_geom(line, name=f"line_{name}", pos=[*pos, 0.0004], size=[*size, 0.0004])
    floor = scene.geom("floor_visual")
    floor.size = [hw + 0.6, hh + 0.6, floor.size[2]]
    scale = max(grid.width / DEFAULT_SIZE[0], grid.height / DEFAULT_SIZE[1])
    for camera in ("top", "perspective"):
        scene.camera(camera).pos = np.asarray(scene.camera(camera).pos) * scale


def build_model(initial: np.ndarray, grid: ArenaGrid = ArenaGrid()) -> mujoco.MjModel:
    """Compile the scene for ``grid``'s arena with one robot attached per row of ``initial`` (x m, y m, heading
    rad)."""
    scene = mujoco.MjSpec.from_file(str(MJCF_DIR / "scene.xml"))
    _add_arena(scene, grid)
    robot = mujoco.MjSpec.from_file(str(MJCF_DIR / "robot.xml"))
    for i, (x, y, heading) in enumerate(initial):
        frame = scene.worldbody.add_frame(pos=[x, y, 0.0],
                                          quat=[np.cos(heading / 2), 0.0, 0.0, np.sin(heading / 2)])
        scene.attach(robot.copy(), prefix=f"robot{i}/", frame=frame)
    return scene.compile()


@dataclass(frozen=True)
class DriveConfig:
    """Parameters of ``Testbed.drive_to``."""

    gain: float = 1.5
    """k, 1/s: gain of the single-integrator position controller."""
    speed_limit: float = 0.18
    """m/s: largest nominal speed of a projected point."""
    position_tolerance: float = 0.02
    """m: a robot has arrived when its centre is this close to its goal ..."""
    speed_tolerance: float = 0.01
    """m/s: ... and its centre moves slower than this."""
    bias_angle: float = np.deg2rad(40.0)
    """rad: largest turn of the right-hand rule."""
    bias_onset: float = 0.45
    """m: distance of the nearest robot ahead where the right-hand rule starts to turn."""
    settle_radius: float = 0.05
    """m: the right-hand rule is off within this distance of the goal and full beyond twice it."""
    stall_time: float = 2.0
    """s: the stall breaker's period: a robot on its way whose centre moved less than ``stall_distance`` over it ..."""
    stall_distance: float = 0.02
    """m: ... is stalled (its nominal speed is 0.15-0.18 m/s on its way, 0.3 m or more in a period)."""


@dataclass
class DriveReport:
    """What one ``drive_to`` did (see the module docstring for the exact rules)."""

    arrived: np.ndarray
    """bool (n,): robot is at its goal and stopped at the end."""
    time: float
    """Simulated seconds the drive took."""
    min_distance: float
    """Closest distance between two robot centres seen, m."""
    collisions: int
    """Pair-periods breaking the Robotarium's collision rule."""
    boundary_violations: int
    """Robot-periods with the body not wholly inside the arena."""
    saturations: int
    """Robot-periods whose wheel command had to be scaled down."""
    qp_failures: int
    """Barrier solves that took the fallback."""
    steps: int = 0
    """Control periods run."""


class Testbed:
    """``n_robots`` simulated robots in the arena, driven by wheel speeds or by ``drive_to``.

    | argument | meaning |
    | --- | --- |
    | ``n_robots`` | >= 1 (with the default placement at most its lattice's spots: 40 in the default arena) |
    | ``seed`` | seeds the default placement (an ``int`` or a ``numpy.random.Generator``) |
    | ``initial`` | (n, 3) poses x m, y m, heading rad; None: seeded placement on a lattice, random headings |
    | ``grid`` | the arena and its cells (:class:`robotherd.testbed.arena.ArenaGrid`): walls, projections, and the region the
      barrier keeps the robots in (it replaces ``barrier.arena``) |
    | ``barrier`` | BarrierConfig of the certificate (its ``safety``: central or decentral) |
    | ``drive`` | DriveConfig of ``drive_to`` |
    | ``solver`` | None: warm-started OSQP; a qpsolvers solver name: that solver from scratch each period |

    ``model`` and ``data`` are the MuJoCo objects (for a renderer); ``time`` is the simulated time, s.
    """

    __test__ = False  # a library class, whatever pytest makes of its name

    def __init__(self, n_robots: int = 10, seed: int | np.random.Generator = 0, initial: np.ndarray | None = None,
                 barrier: BarrierConfig = BarrierConfig(), drive: DriveConfig = DriveConfig(),
                 solver: str | None = None, grid: ArenaGrid = ArenaGrid()):
        if not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
            raise ValueError(f"n_robots must be an integer >= 1, got {n_robots!r}")
        self.n_robots = int(n_robots)
        self.grid = grid
        self.arena = grid.arena
        self.drive_config = drive
        if initial is None:
            initial = self._default_placement(np.random.default_rng(seed))
        self.initial = self._check_initial(initial)
        self._model = build_model(self.initial, grid)
        self._data = mujoco.MjData(self._model)
        m = self._model
        self.substeps = int(round(CONTROL_PERIOD / m.opt.timestep))
        names = [f"robot{i}" for i in range(self.n_robots)]
        self._qpos = np.array([m.joint(f"{r}/root").qposadr[0] for r in names])
        self._qvel = np.array([m.joint(f"{r}/root").dofadr[0] for r in names])
        self._actuators = np.array([[m.actuator(f"{r}/left").id, m.actuator(f"{r}/right").id] for r in names])
        self._leader = m.body("leader").mocapid[0]
        self._leader_geom = m.geom("leader").id
        barrier = dataclasses.replace(barrier, arena=self.arena)
        if barrier.safety == "decentral":
            if solver is not None:
                raise ValueError(f"solver {solver!r}: the decentralized certificate has its own exact solver")
            self.barrier = DecentralCertificate(self.n_robots, barrier)
        else:
            self.barrier = BarrierCertificate(self.n_robots, barrier, solver)
        self._poses = np.empty((self.n_robots, 3))
        self.reset()

    # -- set-up and checks ------------------------------------------------------------------------------------

    def _default_placement(self, rng: np.random.Generator) -> np.ndarray:
        x0, x1, y0, y1 = self.arena
        columns, rows = (int(np.floor((size - PLACEMENT_SPACING) / PLACEMENT_SPACING + 1e-9)) + 1
                         for size in (x1 - x0, y1 - y0))
        spots = np.array([(x, y) for x in np.linspace(x0 + 0.2, x1 - 0.2, columns)
                          for y in np.linspace(y0 + 0.2, y1 - 0.2, rows)])
        if self.n_robots > len(spots):
            raise ValueError(f"n_robots={self.n_robots}: the default placement holds at most {len(spots)} robots in "
                             f"this arena; give initial poses")
        chosen = rng.choice(len(spots), size=self.n_robots, replace=False)
        headings = rng.uniform(-np.pi, np.pi, size=self.n_robots)
        return np.column_stack([spots[chosen], headings])

    def _check_initial(self, initial: np.ndarray) -> np.ndarray:
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (self.n_robots, 3):
            raise ValueError(f"initial must have shape ({self.n_robots}, 3) (x, y, heading), got {initial.shape}")
        if not np.all(np.isfinite(initial)):
            raise ValueError("initial poses must be finite")
        self._check_inside(initial[:, :2], BODY_RADIUS + 0.01, "initial")
        self._check_separation(initial[:, :2], MIN_START_SEPARATION, "initial")
        return initial

    def _check_inside(self, points: np.ndarray, margin: float, what: str) -> None:
        x_lo, x_hi, y_lo, y_hi = self.arena
        outside = ((points[:, 0] < x_lo + margin) | (points[:, 0] > x_hi - margin)
                   | (points[:, 1] < y_lo + margin) | (points[:, 1] > y_hi - margin))
        if outside.any():
            k = int(np.flatnonzero(outside)[0])
            raise ValueError(f"{what}[{k}] = {points[k].tolist()} is outside the allowed region x in "
                             f"[{x_lo + margin:.3f}, {x_hi - margin:.3f}], y in [{y_lo + margin:.3f}, "
                             f"{y_hi - margin:.3f}] m")

    @staticmethod
    def _check_separation(points: np.ndarray, spacing: float, what: str) -> None:
        if len(points) < 2:
            return
        gaps = np.linalg.norm(points[:, None] - points[None], axis=2) + np.diag(np.full(len(points), np.inf))
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        if gaps[i, j] < spacing:
            raise ValueError(f"{what}[{min(i, j)}] and {what}[{max(i, j)}] are {gaps[i, j]:.3f} m apart; at least "
                             f"{spacing} m is needed")

    def _check_goals(self, goals: np.ndarray) -> np.ndarray:
        goals = np.asarray(goals, dtype=float)
        if goals.shape != (self.n_robots, 2):
            raise ValueError(f"goals must have shape ({self.n_robots}, 2) (x, y), got {goals.shape}")
        if not np.all(np.isfinite(goals)):
            k = int(np.flatnonzero(~np.isfinite(goals).all(axis=1))[0])
            raise ValueError(f"goals must be finite, goals[{k}] = {goals[k].tolist()}")
        # A robot parked at its goal with any heading keeps its projected point inside the barrier's boundary.
        self._check_inside(goals, self.barrier.config.boundary_margin + PROJECTION_DISTANCE, "goals")
        c = self.barrier.config
        self._check_separation(goals, c.safety_radius + 2 * c.projection_distance, "goals")
        return goals

    # -- the simulation ---------------------------------------------------------------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (state) of the simulation."""
        return self._data

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return float(self._data.time)

    def reset(self) -> None:
        """Back to the initial poses at rest, wheels stopped, leader at the origin and blue, barrier cold."""
        mujoco.mj_resetData(self._model, self._data)
        self.set_leader(0.0, 0.0)
        self.set_leader_mode("move")
        self.barrier.reset()
        mujoco.mj_forward(self._model, self._data)

    def poses(self) -> np.ndarray:
        """Poses (n, 3): x m, y m, heading rad in (-pi, pi], read from each chassis' free joint."""
        poses = np.empty((self.n_robots, 3))
        _read_poses(self._data.qpos, self._qpos, poses)
        return poses

    def speeds(self) -> np.ndarray:
        """Planar speeds (n,) of the chassis origins, m/s."""
        v = self._data.qvel[self._qvel[:, None] + np.arange(2)]
        return np.hypot(v[:, 0], v[:, 1])

    def set_wheel_speeds(self, wheels: np.ndarray) -> None:
        """Command wheel speeds (n, 2), rad/s, (left, right), each within +-12.5 rad/s; held until changed."""
        wheels = np.asarray(wheels, dtype=float)
        if wheels.shape != (self.n_robots, 2):
            raise ValueError(f"wheel speeds must have shape ({self.n_robots}, 2) (left, right), got {wheels.shape}")
        if not np.all(np.isfinite(wheels)) or np.abs(wheels).max() > WHEEL_SPEED_LIMIT + 1e-9:
            raise ValueError(f"wheel speeds must be finite and within +-{WHEEL_SPEED_LIMIT} rad/s, got extremes "
                             f"{np.nanmin(wheels):.4g}, {np.nanmax(wheels):.4g}")
        self._data.ctrl[self._actuators] = wheels

    def step(self) -> None:
        """Advance the physics by one control period (``substeps`` steps of the model's timestep)."""
        mujoco.mj_step(self._model, self._data, nstep=self.substeps)

    def set_leader(self, x: float, y: float) -> None:
        """Move the projected leader disc to (x, y), m (kinematics are updated so a frame shows it at once)."""
        self._data.mocap_pos[self._leader] = (x, y, 0.0)
        mujoco.mj_kinematics(self._model, self._data)

    def set_leader_mode(self, mode: str) -> None:
        """Colour the leader for ``"stay"`` (red) or ``"move"`` (blue)."""
        if mode not in LEADER_COLORS:
            raise ValueError(f"leader mode must be one of {sorted(LEADER_COLORS)}, got {mode!r}")
        self._model.geom_rgba[self._leader_geom] = LEADER_COLORS[mode]

    # -- closed loop ------------------------------------------------------------------------------------------

    def command(self, goals: np.ndarray, poses: np.ndarray, sense: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Wheel speeds (n, 2) rad/s toward ``goals`` (n, 2) from ``poses`` (n, 3), and the saturated mask (n,);
        ``sense`` (n,): +1, or -1 for a robot the stall breaker makes back off (default all +1)."""
        c, b = self.drive_config, self.barrier.config
        u = np.empty((self.n_robots, 2))
        sense = np.ones(self.n_robots) if sense is None else sense
        _nominal(poses, np.ascontiguousarray(goals, dtype=float), c.gain, c.speed_limit, b.projection_distance,
                 c.bias_angle, c.bias_onset, b.safety_radius, c.settle_radius, self._bounds, sense, u)
        wheels = self.barrier.filter(poses, u)
        saturated = np.empty(self.n_robots, dtype=np.bool_)
        saturate_kernel(wheels, b.wheel_limit, saturated)
        return wheels, saturated

    def drive_to(self, goals: np.ndarray, timeout: float = 30.0,
                 on_step: Callable[["Testbed"], None] | None = None) -> DriveReport:
        """Drive every robot's centre to its goal (n, 2), m, for at most ``timeout`` simulated seconds.

        Stops when every robot has arrived (see DriveConfig) or at the timeout; wheels are stopped at the end.
        ``on_step(testbed)`` is called after every control period (for a renderer; it must not change the run).
        """
        goals = np.ascontiguousarray(self._check_goals(goals))
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        c = self.drive_config
        start, failures_before = self.time, self.barrier.failures
        arena = np.array(self.arena, dtype=float)
        min_distance, collisions, violations, saturations, steps = np.inf, 0, 0, 0, 0
        poses, arrived = self._poses, np.empty(self.n_robots, dtype=np.bool_)
        sense, anchor, since = np.ones(self.n_robots), None, start
        while True:
            closest, collided, outside, all_arrived = _observe(
                self._data.qpos, self._data.qvel, self._qpos, self._qvel, goals, arena, c.position_tolerance,
                c.speed_tolerance, poses, arrived)
            min_distance, collisions, violations = min(min_distance, closest), collisions + collided, violations + outside
            if all_arrived or self.time - start >= timeout - 1e-9:
                break
            if anchor is None or self.time - since >= c.stall_time - 1e-9:
                if anchor is not None:
                    sense = stall_senses(poses[:, :2], anchor, goals, sense, c.stall_distance, 2 * c.settle_radius,
                                         2 * c.bias_onset)
                anchor, since = poses[:, :2].copy(), self.time
            wheels, saturated = self.command(goals, poses, sense)
            saturations += int(saturated.sum())
            self._data.ctrl[self._actuators] = wheels
            self.step()
            steps += 1
            if on_step is not None:
                on_step(self)
        self._data.ctrl[self._actuators] = 0.0
        return DriveReport(arrived=arrived.copy(), time=self.time - start, min_distance=min_distance,
                           collisions=collisions, boundary_violations=violations, saturations=saturations,
                           qp_failures=self.barrier.failures - failures_before, steps=steps)

    @property
    def _bounds(self) -> np.ndarray:
        """The barrier's boundary box ``(x_lo, x_hi, y_lo, y_hi)``, m (the arena shrunk by its margin)."""
        x_lo, x_hi, y_lo, y_hi = self.arena
        m = self.barrier.config.boundary_margin
        return np.array([x_lo + m, x_hi - m, y_lo + m, y_hi - m])


@numba.njit(cache=True)
def _read_poses(qpos, addresses, poses):
    """Poses (n, 3) from the free joints at ``addresses``: x, y and the heading of the quaternion (w, x, y, z)."""
    for k in range(addresses.size):
        a = addresses[k]
        w, x, y, z = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
        poses[k, 0], poses[k, 1] = qpos[a], qpos[a + 1]
        poses[k, 2] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@numba.njit(cache=True)
def _observe(qpos, qvel, qpos_addresses, qvel_addresses, goals, arena, position_tolerance, speed_tolerance, poses,
             arrived):
    """Read the poses into ``poses`` and measure one period (module docstring's table): closest centres (m),
    colliding pairs, robots not wholly inside, whether all have arrived (``arrived`` (n,) per robot)."""
    _read_poses(qpos, qpos_addresses, poses)
    n = poses.shape[0]
    fronts = np.empty((n, 2))  # the centres moved COLLISION_OFFSET forward (the collision rule)
    for i in range(n):
        fronts[i, 0] = poses[i, 0] + COLLISION_OFFSET * np.cos(poses[i, 2])
        fronts[i, 1] = poses[i, 1] + COLLISION_OFFSET * np.sin(poses[i, 2])
    closest, collisions, outside, all_arrived = np.inf, 0, 0, True
    for i in range(n):
        x, y = poses[i, 0], poses[i, 1]
        if x - BODY_RADIUS < arena[0] or x + BODY_RADIUS > arena[1] or y - BODY_RADIUS < arena[2] \
                or y + BODY_RADIUS > arena[3]:
            outside += 1
        vx, vy = qvel[qvel_addresses[i]], qvel[qvel_addresses[i] + 1]
        ex, ey = x - goals[i, 0], y - goals[i, 1]
        arrived[i] = (np.sqrt(ex * ex + ey * ey) < position_tolerance) & (np.sqrt(vx * vx + vy * vy) < speed_tolerance)
        all_arrived &= arrived[i]
        for j in range(i + 1, n):
            dx, dy = x - poses[j, 0], y - poses[j, 1]
            closest = min(closest, dx * dx + dy * dy)
            gx, gy = fronts[i, 0] - fronts[j, 0], fronts[i, 1] - fronts[j, 1]
            if gx * gx + gy * gy < COLLISION_DISTANCE * COLLISION_DISTANCE:
                collisions += 1
    closest = np.sqrt(closest)
    return closest, collisions, outside, all_arrived


@numba.njit(cache=True)
def _nominal(poses, goals, gain, speed_limit, d, bias_angle, bias_onset, safety_radius, settle_radius, bounds, sense,
             u):
    """The nominal velocities (n, 2), m/s, into ``u``: the position controller, then the right-hand rule
    (``sense`` (n,): -1 where the stall breaker makes a robot back off)."""
    n = poses.shape[0]
    points = np.empty((n, 2))
    goal_distance = np.empty(n)
    for k in range(n):
        points[k, 0] = poses[k, 0] + d * np.cos(poses[k, 2])
        points[k, 1] = poses[k, 1] + d * np.sin(poses[k, 2])
        goal_distance[k] = np.sqrt((goals[k, 0] - poses[k, 0]) ** 2 + (goals[k, 1] - poses[k, 1]) ** 2)
    direct = np.empty((n, 2))
    controller_kernel(poses[:, :2], goals, gain, speed_limit, direct)
    right_hand_kernel(direct, points, goal_distance, bias_angle, bias_onset, safety_radius, settle_radius, bounds,
                      2 * safety_radius, sense, u)
