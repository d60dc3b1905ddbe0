"""Position control of differential-drive robots, vectorised over robots (pure numpy).

Conventions and units: a pose is ``(x, y, theta)`` in m, m, rad; wheel speeds are ``(left, right)`` in rad/s;
a unicycle command is ``(v, omega)`` in m/s, rad/s. Every function takes arrays with a leading robot axis.

The chain from a goal to the wheels (the Robotarium's):

1. single-integrator controller, the velocity a point should have to reach its goal::

       u_i = k (g_i - c_i),   scaled down to |u_i| <= v_max      (m/s)

2. the point ``p_i = c_i + d (cos theta_i, sin theta_i)`` a projection distance ``d`` ahead of the axle moves
   with the unicycle as ``dp_i/dt = M(theta_i) (v_i, omega_i)``::

       M(theta) = [[cos theta, -d sin theta],
                   [sin theta,  d cos theta]]        so  (v, omega) = M(theta)^-1 u
                                                     v = cos theta u_x + sin theta u_y
                                                     omega = (-sin theta u_x + cos theta u_y) / d

3. unicycle to wheels, with wheel radius ``R`` and axle length ``L``::

       (v, omega) = D (w_left, w_right),   D = [[R/2, R/2], [-R/L, R/L]]
       w_left = (v - omega L/2) / R,  w_right = (v + omega L/2) / R

4. saturation that keeps the ratio of the two wheels (so the direction of travel is kept)::

       w_i <- w_i * min(1, w_max / max(|w_left|, |w_right|))

Deadlock: a barrier certificate stops two robots that meet head-on on the line between them (the QP's solution
is symmetric, so neither gives way). ``right_hand_rule`` is the deadlock breaker: it detects the configuration that
leads to such a stall from the state, and breaks its symmetry the way road traffic does, turning the nominal
velocity clockwise so that robots pass each other on the right. A robot ``i`` is *blocked* when another projected
point lies ahead of it (in the half-plane its nominal velocity ``u_i`` points into) closer than ``rho``, and it is
still on its way (its centre more than ``2 e`` from its goal, ``e`` the settle radius)::

       u_i <- Rot(-phi_i) u_i,   phi_i = phi_max * clip((rho - s_i) / (rho - r), 0, 1) * w_i
       w_i = clip((|g_i - c_i| - e) / e, 0, 1)                                   (on its way)

with ``s_i`` the distance from ``p_i`` to the nearest projected point ``p_j`` ahead of it, ``r`` the barrier's
safety radius and ``rho`` the distance where the turn starts. Two robots that are both on their way both turn to
their right, so they circle each other the same way and pass (and streams going opposite ways keep to their
right as traffic does). The exception is a *parked* blocker (``w_j = 0``, within ``e`` of its goal, so it does not
turn): ``i`` passes it on the side away from it, turning clockwise when ``p_j`` is on its left or dead ahead
(``u_i x (p_j - p_i) >= 0``, ``u x o = u_x o_y - u_y o_x``) and counter-clockwise (``-phi_i`` becomes ``+phi_i``)
when it is on its right. Turning to the right past a parked robot on the right steers into it, and two robots
beside one once stalled each other for whole drive timeouts (a northbound robot with a westbound one on its right
and a parked robot ahead of both, in a 100-robot fleet). Turning away only widens the parked robot's offset on its
side, so the side does not flip back and forth. The side is then checked against the boundary: when the room from
``p_j`` to the barrier's boundary along ``i``'s normal on that side is below ``wall_clearance`` (default ``2 r``:
``i``'s point would not fit between them), ``i`` turns the other way and passes on the open side. The room is
measured at the parked robot, which stands still, not at ``i``: measured at a moving robot the side would flip back
and forth as its own turn carried it across the threshold (two robots head-on 0.30 m from the bottom wall once
stalled that way for whole drive timeouts), and a robot on its way that flipped would meet one that did not on the
same side.

Stalls the rule does not prevent: two robots crossing (not head-on) beside a parked one can both turn to their
right into each other and the parked robot and stand there, each certificate holding its half of the pair (a
robot driving east and one driving south-west across it, in a 100-robot fleet, stood for whole drive timeouts).
``stall_senses`` is the stall breaker: every ``stall_time`` seconds of a drive (``DriveConfig``), a robot on its
way whose centre moved less than ``stall_distance`` is stalled, and the lowest-numbered stalled robot of each group
within ``2 rho`` of each other gives way for the next period: where its blocker is on its way too, it backs off
(``u_i <- -u_i``), so the other can pass; a robot that moves returns to the plain rule. The numbering breaks the
symmetry that the rule alone cannot, and a flow of robots that moves is never touched. Backing off, not turning the
other way: turned, the robot squeezed into the lane its partner blocked (seed 13 of the 100-robot runs). A parked
blocker is passed on its open side already, and is left to that rule: changing that turn every period sent a robot
creeping between a parked one and the wall back and forth for a whole drive (sarsa seed 82, 10 robots).

The rule is deterministic, identical for all robots, and vanishes when nobody is ahead or within ``e`` of the
goal. The last factor matters: a turned field around a goal with a neighbour parked nearby makes a unicycle, whose
point ``p = c + d e(theta)`` leads its centre, circle its goal for ever at about 1.5 cm and 0.011 m/s (never
"stopped"; the 11 robot-iterations not arrived of sarsa seed 27 were such orbits), so close to the goal the plain
position controller, which converges, takes over. As long as ``phi_max < 90 deg`` the turned field still has
positive inner product with ``g_i - c_i``, so a robot keeps approaching its goal.

The rule breaks stalls of passing robots; it cannot make room where there is none. That is the slot layout's part
(``robotherd.testbed.arena``: a cell's robots are spread over it, so parked robots leave lanes between them).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "WHEEL_RADIUS",
    "AXLE_LENGTH",
    "WHEEL_SPEED_LIMIT",
    "PROJECTION_DISTANCE",
    "position_controller",
    "projection_matrices",
    "projected_points",
    "si_to_unicycle",
    "unicycle_to_wheels",
    "wheels_to_unicycle",
    "saturate_wheels",
    "right_hand_rule",
    "stall_senses",
    "controller_kernel",
    "right_hand_kernel",
    "saturate_kernel",
]

WHEEL_RADIUS = 0.016
"""Wheel radius R of the GRITS robot, m."""
AXLE_LENGTH = 0.105
"""Distance L between the two wheels, m."""
WHEEL_SPEED_LIMIT = 12.5
"""Largest wheel speed w_max, rad/s (R w_max = 0.2 m/s at the rim)."""
PROJECTION_DISTANCE = 0.025
"""Distance d of the controlled point ahead of the axle, m (the collision rule's offset)."""


def position_controller(positions: np.ndarray, goals: np.ndarray, gain: float = 1.5,
                        speed_limit: float = 0.18) -> np.ndarray:
    """Single-integrator velocity toward the goals, ``u = k (g - c)`` with ``|u| <= v_max``.

    positions, goals: (n, 2) in m. gain: k in 1/s. speed_limit: v_max in m/s; a longer ``u`` is scaled down to
    ``v_max`` keeping its direction. Returns (n, 2) in m/s.
    """
    positions = np.ascontiguousarray(positions, dtype=float)
    u = np.empty_like(positions)
    controller_kernel(positions, np.ascontiguousarray(goals, dtype=float), gain, speed_limit, u)
    return u


@numba.njit(cache=True)
def controller_kernel(positions, goals, gain, speed_limit, u):
    """:func:`position_controller` into ``u`` (n, 2), compiled (the testbed's control step calls it directly)."""
    for k in range(positions.shape[0]):
        ux, uy = gain * (goals[k, 0] - positions[k, 0]), gain * (goals[k, 1] - positions[k, 1])
        scale = min(1.0, speed_limit / max(np.sqrt(ux * ux + uy * uy), 1e-12))
        u[k, 0], u[k, 1] = ux * scale, uy * scale


def projection_matrices(theta: np.ndarray, projection_distance: float = PROJECTION_DISTANCE) -> np.ndarray:
    """``M(theta)`` of every robot, (n, 2, 2): maps (v m/s, omega rad/s) to the projected point's velocity (m/s)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -projection_distance * s], axis=-1),
                     np.stack([s, projection_distance * c], axis=-1)], axis=-2)


def projected_points(poses: np.ndarray, projection_distance: float = PROJECTION_DISTANCE) -> np.ndarray:
    """Points ``p = (x, y) + d (cos theta, sin theta)`` ahead of the axles, (n, 2) in m, from poses (n, 3)."""
    poses = np.asarray(poses, dtype=float)
    heading = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
    return poses[:, :2] + projection_distance * heading


def si_to_unicycle(u: np.ndarray, theta: np.ndarray,
                   projection_distance: float = PROJECTION_DISTANCE) -> np.ndarray:
    """Unicycle command ``(v, omega) = M(theta)^-1 u`` that moves the projected point with velocity u.

    u: (n, 2) in m/s; theta: (n,) in rad. Returns (n, 2): v in m/s, omega in rad/s.
    """
    u = np.asarray(u, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    v = c * u[:, 0] + s * u[:, 1]
    omega = (-s * u[:, 0] + c * u[:, 1]) / projection_distance
    return np.stack([v, omega], axis=1)


def unicycle_to_wheels(unicycle: np.ndarray, wheel_radius: float = WHEEL_RADIUS,
                       axle_length: float = AXLE_LENGTH) -> np.ndarray:
    """Wheel speeds ``D^-1 (v, omega)``: (n, 2) of (v m/s, omega rad/s) to (n, 2) of (left, right) rad/s."""
    unicycle = np.asarray(unicycle, dtype=float)
    v, omega = unicycle[:, 0], unicycle[:, 1]
    half_turn = 0.5 * axle_length * omega
    return np.stack([(v - half_turn) / wheel_radius, (v + half_turn) / wheel_radius], axis=1)


def wheels_to_unicycle(wheels: np.ndarray, wheel_radius: float = WHEEL_RADIUS,
                       axle_length: float = AXLE_LENGTH) -> np.ndarray:
    """Unicycle command ``D w``: (n, 2) of (left, right) rad/s to (n, 2) of (v m/s, omega rad/s)."""
    wheels = np.asarray(wheels, dtype=float)
    left, right = wheels[:, 0], wheels[:, 1]
    return np.stack([0.5 * wheel_radius * (left + right), wheel_radius * (right - left) / axle_length], axis=1)


def saturate_wheels(wheels: np.ndarray, limit: float = WHEEL_SPEED_LIMIT) -> tuple[np.ndarray, np.ndarray]:
    """Scale each robot's wheel pair so that both wheels lie within ``+-limit`` rad/s, keeping their ratio.

    Returns the scaled (n, 2) wheel speeds and a boolean (n,) mask of the robots that were scaled.
    """
    scaled = np.array(wheels, dtype=float)
    saturated = np.empty(len(scaled), dtype=np.bool_)
    saturate_kernel(scaled, limit, saturated)
    return scaled, saturated


@numba.njit(cache=True)
def saturate_kernel(wheels, limit, saturated):
    """:func:`saturate_wheels` in place on ``wheels`` (n, 2), the mask into ``saturated`` (n,); returns how many
    were scaled."""
    count = 0
    for k in range(wheels.shape[0]):
        peak = max(abs(wheels[k, 0]), abs(wheels[k, 1]))
        saturated[k] = peak > limit
        if saturated[k]:
            wheels[k, 0] *= limit / peak
            wheels[k, 1] *= limit / peak
            count += 1
    return count


def right_hand_rule(u: np.ndarray, points: np.ndarray, goal_distance: np.ndarray,
                    max_angle: float = np.deg2rad(40.0), onset: float = 0.45, safety_radius: float = 0.17,
                    settle_radius: float = 0.05, bounds: tuple[float, float, float, float] | None = None,
                    wall_clearance: float | None = None, back_off: np.ndarray | None = None) -> np.ndarray:
    """Turn each blocked robot's nominal velocity by ``phi_i``: clockwise, or away from a parked blocker (see the
    module docstring).

    u: (n, 2) nominal velocities, m/s. points: (n, 2) projected points, m. goal_distance: (n,) distance from each
    centre to its goal, m. max_angle: phi_max, rad (< pi/2). onset: rho, m, the distance of the nearest point
    ahead where the turn starts; full turn at ``safety_radius`` r, m. settle_radius: e, m: no turn within e of the
    goal, the full turn beyond 2 e. bounds: ``(x_lo, x_hi, y_lo, y_hi)`` the points must stay in, m; a robot whose
    nearest point ahead is a parked robot (within e of its goal) with less than ``wall_clearance`` m (default
    ``2 r``) from that point to the bounds along the normal of the side it would turn to turns the other way.
    back_off: (n,) bool, the robots the stall breaker makes back off from a blocker on its way (default none).
    Returns the turned velocities (n, 2), m/s; their lengths are unchanged.
    """
    u = np.ascontiguousarray(u, dtype=float)
    turned = u.copy()
    clearance = 2 * safety_radius if wall_clearance is None else wall_clearance
    box = np.array(bounds if bounds is not None else (-np.inf, np.inf, -np.inf, np.inf), dtype=float)
    sense = np.ones(len(u)) if back_off is None else np.where(back_off, -1.0, 1.0)
    right_hand_kernel(u, np.ascontiguousarray(points, dtype=float),
                      np.ascontiguousarray(goal_distance, dtype=float), max_angle, onset, safety_radius,
                      settle_radius, box, clearance, sense, turned)
    return turned


def stall_senses(centres: np.ndarray, anchor: np.ndarray, goals: np.ndarray, sense: np.ndarray,
                 stall_distance: float, on_the_way: float, reach: float) -> np.ndarray:
    """The stall breaker: each robot's sense (+1: the right-hand rule, -1: back off) for the next period.

    centres, anchor, goals: (n, 2) the robots' centres now and a period ago, and their goals, m. sense: (n,) the
    senses of the period that ends. A robot is *stalled* when its centre moved less than ``stall_distance`` m in
    the period while farther than ``on_the_way`` m from its goal. Of the stalled robots within ``reach`` m of
    each other, the lowest-numbered one (the one with no stalled robot of a lower number within ``reach``)
    flips its sense, so it gives way and the symmetry that held them is broken; the other stalled robots keep
    theirs, and every robot that moved returns to +1. Deterministic: the same poses, the same
    senses.
    """
    stalled = np.flatnonzero((np.linalg.norm(centres - anchor, axis=1) < stall_distance)
                             & (np.linalg.norm(goals - centres, axis=1) > on_the_way))
    senses = np.ones(len(centres))
    if stalled.size:
        gaps = np.linalg.norm(centres[stalled, None, :] - centres[None, stalled, :], axis=2)
        lower_nearby = ((gaps < reach) & (stalled[None, :] < stalled[:, None])).any(axis=1)
        senses[stalled] = np.where(lower_nearby, sense[stalled], -sense[stalled])
    return senses


@numba.njit(cache=True)
def _on_the_way(goal_distance, settle_radius):
    return min(max((goal_distance - settle_radius) / settle_radius, 0.0), 1.0)


@numba.njit(cache=True)
def right_hand_kernel(u, points, goal_distance, max_angle, onset, safety_radius, settle_radius, bounds, clearance,
                      sense, turned):
    """:func:`right_hand_rule` into ``turned`` (n, 2), compiled; ``bounds`` infinite: no wall flip; ``sense`` (n,)
    +1, or -1 where the stall breaker makes the robot back off from a blocker on its way."""
    n = points.shape[0]
    for i in range(n):
        turned[i, 0], turned[i, 1] = u[i, 0], u[i, 1]
        nearest, blocker, lateral = np.inf, -1, 0.0
        for j in range(n):
            ox, oy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            if ox * u[i, 0] + oy * u[i, 1] > 0:
                gap = np.sqrt(ox * ox + oy * oy)
                if gap < nearest:
                    nearest, blocker, lateral = gap, j, u[i, 0] * oy - u[i, 1] * ox
        if blocker < 0:
            continue
        phi = (max_angle * min(max((onset - nearest) / (onset - safety_radius), 0.0), 1.0)
               * _on_the_way(goal_distance[i], settle_radius))
        if phi == 0.0:
            continue
        if _on_the_way(goal_distance[blocker], settle_radius) == 0.0:  # parked: pass it on its open side
            side = 1.0 if lateral >= 0.0 else -1.0  # +1: the blocker is on the left (or dead ahead), turn right
            room = _wall_distance(points[blocker, 0], points[blocker, 1], side * u[i, 1], -side * u[i, 0], bounds)
            phi *= side if room >= clearance else -side
        elif sense[i] < 0.0:  # on its way too, and the stall breaker picked i: it backs off, giving way
            turned[i, 0], turned[i, 1] = -u[i, 0], -u[i, 1]
            continue
        c, s = np.cos(phi), np.sin(phi)
        turned[i, 0], turned[i, 1] = c * u[i, 0] + s * u[i, 1], -s * u[i, 0] + c * u[i, 1]


@numba.njit(cache=True)
def _wall_distance(px, py, dx, dy, bounds):
    """Distance from (px, py) along the direction (dx, dy) (any length; zero: inf) to the box ``bounds``' edge."""
    norm = np.sqrt(dx * dx + dy * dy)
    if norm == 0.0:
        return np.inf
    dx, dy = dx / norm, dy / norm
    tx = (bounds[1] - px) / dx if dx > 0 else ((bounds[0] - px) / dx if dx < 0 else np.inf)
    ty = (bounds[3] - py) / dy if dy > 0 else ((bounds[2] - py) / dy if dy < 0 else np.inf)
    return min(tx, ty)
