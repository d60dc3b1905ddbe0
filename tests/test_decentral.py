"""The decentralized certificate: each robot's half constraints from the math, the exact batched solver against
OSQP, the fallback, the neighbour search, and a dense 100-robot swap without a collision."""

import numpy as np
import osqp
import pytest
import qpsolvers
from scipy import sparse

from robotherd.testbed import physics
from robotherd.testbed.arena import ArenaGrid
from robotherd.testbed.barriers import (BarrierCertificate, BarrierConfig, neighbour_pairs, point_speed_limit,
                                        redundant_distance)
from robotherd.testbed.control import projected_points
from robotherd.testbed.decentral import DecentralCertificate, solve_projections
from test_barriers import _point_after  # the unicycle's exact arc, written once from the math

CONFIG = BarrierConfig(safety="decentral")


# ---- the motion of a robot's point, from the unicycle, independent of the code's matrices -----------------------

def point_after(pose, wheels, t, config=CONFIG):
    """The projected point after ``t`` s of constant wheel speeds (rad/s), by the exact arc of the unicycle."""
    return _point_after(pose, wheels, t, config)


def point_velocity(pose, wheels, config=CONFIG, dt=1e-6):
    return (point_after(pose, wheels, dt, config) - point_after(pose, wheels, -dt, config)) / (2 * dt)


def half_violations(poses, wheels, config=CONFIG, slack=1e-6):
    """Rows of the module docstring that the measured motion breaks: each robot's half of every pair in range,
    the walls, the wheel limits."""
    points = projected_points(poses)
    velocity = np.array([point_velocity(p, w, config) for p, w in zip(poses, wheels)])
    bad = []
    for i in range(len(poses)):
        for j in range(len(poses)):
            gap = points[i] - points[j]
            if i == j or np.linalg.norm(gap) >= config.sensing_radius:
                continue
            h = gap @ gap - config.safety_radius ** 2
            if 2 * gap @ velocity[i] < -config.gamma * h ** 3 / 2 - slack:
                bad.append(("half", i, j))
    x0, x1, y0, y1 = config.arena
    lo, hi = np.array([x0, y0]) + config.boundary_margin, np.array([x1, y1]) - config.boundary_margin
    kappa = config.boundary_gain
    for i in range(len(poses)):
        if np.any(velocity[i] < -kappa * (points[i] - lo) - slack) or np.any(velocity[i] > kappa * (hi - points[i])
                                                                            + slack):
            bad.append(("boundary", i))
    if np.abs(wheels).max() > config.wheel_limit + 1e-9:
        bad.append(("wheels",))
    return bad


def reference_wheels(poses, u, config=CONFIG):
    """Each robot's QP written from the math with the measured point motion, solved by Clarabel (rad/s)."""
    points = projected_points(poses)
    wheels = np.empty((len(poses), 2))
    for i, pose in enumerate(poses):
        J = np.column_stack([point_velocity(pose, e, config) for e in np.eye(2)])  # dp/dt = J w
        P = 2 * (J.T @ J + config.regularization * config.wheel_radius ** 2 * np.eye(2))
        G, h = [np.eye(2), -np.eye(2)], [np.full(2, config.wheel_limit)] * 2
        x0, x1, y0, y1 = config.arena
        lo, hi = np.array([x0, y0]) + config.boundary_margin, np.array([x1, y1]) - config.boundary_margin
        G += [J, -J]
        h += [config.boundary_gain * (hi - points[i]), config.boundary_gain * (points[i] - lo)]
        for j in range(len(poses)):
            gap = points[i] - points[j]
            if j != i and np.linalg.norm(gap) < config.sensing_radius:
                G.append(-2 * gap @ J)  # 2 gap' J w >= -gamma h^3 / 2
                h.append([config.gamma * (gap @ gap - config.safety_radius ** 2) ** 3 / 2])
        G, h = np.vstack(G), np.concatenate(h)
        # An interior-point solver, independent of OSQP and of the module's solver, at tight tolerances.
        wheels[i] = qpsolvers.solve_qp(sparse.csc_matrix(P), -2 * J.T @ u[i], sparse.csc_matrix(G), h, solver="clarabel",
                                       tol_gap_abs=1e-12,
                                       tol_gap_rel=1e-12, tol_feas=1e-12)
    return wheels


def crowd(rng, n=12, spacing=0.19):
    """Robots whose points lie on a jittered hexagonal patch (every inner robot has neighbours on every side) in a
    random corner, nominal velocities into each other and into the walls (m/s)."""
    columns = int(np.ceil(np.sqrt(n)))
    cells = np.array([(c + 0.5 * (r % 2), r * np.sqrt(3) / 2) for r in range(columns) for c in range(columns)][:n])
    corner = rng.choice([-1.0, 1.0], size=2)
    points = corner * (np.array([1.5, 0.9]) - cells * spacing + rng.uniform(-0.004, 0.004, size=(n, 2)))
    headings = rng.uniform(-np.pi, np.pi, n)
    poses = np.column_stack([points - CONFIG.projection_distance * np.column_stack([np.cos(headings),
                                                                                     np.sin(headings)]), headings])
    inward = points.mean(axis=0) - points
    u = 0.15 * inward / np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-9) + 0.4 * corner
    return poses, u


def test_every_robot_keeps_its_half_of_each_pair_and_is_the_optimum_of_its_own_qp():
    rng = np.random.default_rng(0)
    certificate = DecentralCertificate(12, CONFIG)
    surrounded = active = 0
    for _ in range(8):
        poses, u = crowd(rng)
        wheels = certificate.filter(poses, u)
        assert half_violations(poses, wheels) == []
        np.testing.assert_allclose(wheels, reference_wheels(poses, u), atol=1e-4, rtol=0)
        points = projected_points(poses)
        offsets = points[None] - points[:, None]
        close = np.linalg.norm(offsets, axis=2) < 0.3
        # A robot with neighbours in all four quadrants around it: the certificate had a crowd to handle.
        quadrants = [{(int(dx > 0), int(dy > 0)) for (dx, dy), c in zip(offsets[i], close[i]) if c}
                     for i in range(len(points))]
        surrounded += sum(len(q) == 4 for q in quadrants)
        active += int(np.count_nonzero(certificate.status > 0))
    assert certificate.failures == 0 and surrounded >= 8 and active >= 30, (surrounded, active)


def test_the_halves_add_up_to_the_central_constraint_of_every_pair():
    """Both robots of a pair keep their half, so the pair keeps dh/dt >= -gamma h^3, measured from the motion."""
    rng = np.random.default_rng(1)
    certificate = DecentralCertificate(12, CONFIG)
    for _ in range(10):
        poses, u = crowd(rng)
        wheels = certificate.filter(poses, u)
        points = projected_points(poses)
        velocity = np.array([point_velocity(p, w) for p, w in zip(poses, wheels)])
        for i, j in zip(*neighbour_pairs(points, CONFIG.sensing_radius)):
            gap = points[i] - points[j]
            h = gap @ gap - CONFIG.safety_radius ** 2
            assert 2 * gap @ (velocity[i] - velocity[j]) >= -CONFIG.gamma * h ** 3 - 1e-6


def test_a_pair_beyond_the_redundant_distance_can_never_bind():
    config = BarrierConfig()
    D = redundant_distance(config)
    r, v = config.safety_radius, point_speed_limit(config)
    assert 0.42 < D < 0.43 and v == pytest.approx(0.2)
    assert config.gamma * (D * D - r * r) ** 3 == pytest.approx(4 * v * D, rel=1e-6)
    rng = np.random.default_rng(2)
    # Over random wheel speeds within the limits the point never moves faster than v_max.
    wheels = rng.uniform(-config.wheel_limit, config.wheel_limit, size=(2000, 2))
    wheels[:4] = [[12.5, 12.5], [-12.5, 12.5], [12.5, -12.5], [-12.5, -12.5]]
    speeds = [np.linalg.norm(point_velocity((0.0, 0.0, theta), w, config))
              for theta, w in zip(rng.uniform(-np.pi, np.pi, 2000), wheels)]
    assert max(speeds) <= v + 1e-9 and max(speeds) > 0.99 * v


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning")
def test_the_central_qp_with_the_cut_off_is_the_qp_over_all_pairs(seed):
    rng = np.random.default_rng(seed)
    cut, full = BarrierCertificate(20), BarrierCertificate(20, BarrierConfig(sensing_radius=np.inf))
    for _ in range(5):
        poses, u = crowd(rng, n=20, spacing=0.2)
        # Every pair, solved by an interior-point method (OSQP's ADMM struggles with the far pairs' huge bounds:
        # a reason for the cut-off).
        reference = full.problem(poses, u).solve("clarabel", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        np.testing.assert_allclose(cut.filter(poses, u), reference, atol=2e-4)
    assert cut.n_pairs < full.n_pairs == 190 and cut.failures == 0


def random_programs(rng, n):
    """Random 2-variable QPs: an SPD Q (its Cholesky factor), q, and 4-12 random rows each (some infeasible)."""
    A = rng.normal(size=(2, 2))
    Q = A @ A.T + 0.1 * np.eye(2)
    counts = rng.integers(4, 13, size=n)
    start = np.concatenate([[0], np.cumsum(counts)])
    G = rng.normal(size=(start[-1], 2))
    h = rng.normal(loc=1.2, size=start[-1])
    q = rng.normal(scale=3.0, size=(n, 2))
    return Q, q, G, h, start


@pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning")
def test_the_batched_solver_matches_osqp_on_random_programs():
    rng = np.random.default_rng(3)
    Q, q, G, h, start = random_programs(rng, 400)
    z, status = np.empty((400, 2)), np.empty(400, dtype=np.int64)
    solve_projections(q, G, h, start, np.linalg.cholesky(Q), z, status)
    for i in range(400):
        rows = slice(start[i], start[i + 1])
        solver = osqp.OSQP()
        solver.setup(sparse.csc_matrix(2 * Q), q[i], sparse.csc_matrix(G[rows]), np.full(start[i + 1] - start[i], -1e30),
                     h[rows], eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=False, verbose=False)
        result = solver.solve()
        if result.info.status == "primal infeasible":
            assert status[i] == -1 and np.all(z[i] == 0)
        else:
            assert result.info.status == "solved" and status[i] >= 0
            np.testing.assert_allclose(z[i], result.x, atol=1e-6)
    assert np.bincount(status + 1, minlength=4).min() >= 10  # every case: infeasible, free, one row, a vertex


def test_a_robot_squeezed_between_two_too_close_neighbours_stops_and_is_counted():
    # Robot 1 in the middle, both neighbours 0.15 m (< r) away on either side: it must move away from both.
    poses = np.array([[-0.15, 0.0, 0.0], [0.0, 0.0, np.pi / 2], [0.15, 0.0, np.pi]]) - [[0.025, 0, 0], [0, 0.025, 0],
                                                                                        [-0.025, 0, 0]]
    certificate = DecentralCertificate(3, CONFIG)
    wheels = certificate.filter(poses, np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]]))
    assert certificate.status[1] == -1 and certificate.failures == 1
    np.testing.assert_array_equal(wheels[1], [0.0, 0.0])
    assert np.all(np.isfinite(wheels))


def test_neighbour_pairs_are_the_pairs_closer_than_the_radius():
    rng = np.random.default_rng(4)
    for n, radius in ((1, 0.5), (2, 0.5), (60, 0.3), (200, 0.5), (30, np.inf)):
        points = rng.uniform([-2.0, -1.0], [2.0, 1.0], size=(n, 2))
        i, j = np.triu_indices(n, k=1)
        close = np.linalg.norm(points[i] - points[j], axis=1) < radius
        found = neighbour_pairs(points, radius)
        np.testing.assert_array_equal(found[0], i[close])
        np.testing.assert_array_equal(found[1], j[close])


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="sensing radius 0.17 m must exceed the safety radius 0.17 m"):
        BarrierConfig(sensing_radius=0.17)
    with pytest.raises(ValueError, match="safety 'local' is not one of central, decentral"):
        BarrierConfig(safety="local")
    with pytest.raises(ValueError, match="own exact solver"):
        physics.Testbed(2, initial=np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]), barrier=CONFIG, solver="osqp")
    with pytest.raises(ValueError, match="finite"):
        DecentralCertificate(2).filter(np.full((2, 3), np.nan), np.zeros((2, 2)))


def test_a_dense_swap_of_100_robots_has_no_collision():
    """Two blocks of 50 robots (5 rows 0.3 m apart, 10 columns 0.6 m apart, the blocks' columns interleaved 0.3 m
    apart) trade places, every column streaming past its neighbours going the other way."""
    rows = np.linspace(0.2, 1.4, 5)
    top = np.array([(x, y, -np.pi / 2) for y in rows for x in -2.85 + 0.6 * np.arange(10)])
    bottom = np.array([(x, -y, np.pi / 2) for y in rows for x in -2.55 + 0.6 * np.arange(10)])
    testbed = physics.Testbed(100, initial=np.vstack([top, bottom]), grid=ArenaGrid(2, 2, 6.0, 3.2), barrier=CONFIG)
    report = testbed.drive_to(np.vstack([top[:, :2] - [0, 1.6], bottom[:, :2] + [0, 1.6]]), timeout=40.0)
    assert report.arrived.all(), report.time
    assert report.collisions == report.boundary_violations == report.qp_failures == 0
    assert CONFIG.safety_radius - 2 * CONFIG.projection_distance < report.min_distance < 0.29  # they met


def test_a_crossing_beside_a_parked_robot_does_not_stall():
    """Four robots from a 100-robot run (sarsa-robotherd-n100-d10, seed 7, iteration 5, in its 9.5 x 5.9375 m
    arena): robot 1 drives north and robot 2 west across its path, on its right, with robot 0 parked ahead of both.
    When every blocked robot turned to its right, 1 turned into 2 and 2 into the parked robot, and the two stood
    for the whole drive timeout (the decentral certificate gives away half of each pair's slack, so nobody
    yields); turning away from the blocker, 1 passes west of the others."""
    initial = np.array([[0.534, -0.531, 2.643], [0.406, -1.051, 1.595], [0.955, -0.624, -2.931],
                        [1.102, -1.475, -2.939]])
    goals = np.array([[0.528, -0.528], [0.371, 0.371], [-0.359, -0.922], [1.056, -1.484]])
    testbed = physics.Testbed(4, initial=initial, grid=ArenaGrid(2, 2, 9.5, 5.9375), barrier=CONFIG)
    report = testbed.drive_to(goals, timeout=30.0)
    assert report.arrived.all(), np.flatnonzero(~report.arrived)
    assert report.collisions == report.boundary_violations == report.qp_failures == 0


def test_the_stall_breaker_frees_a_crossing_that_the_right_hand_rule_holds():
    """Six robots from a 100-robot run (seed 2, iteration 2): robot 1 drives east, robot 2 south-west across it,
    robot 3 parked below them. Both turn to their right, into each other and the parked robot, and with the
    breaker off they stand for the whole drive (the supervisor's 60 s); the lower-numbered one backing off for a
    period frees them."""
    initial = np.array([[-4.379, 1.114, 2.42], [-3.734, 1.282, -0.856], [-3.513, 1.333, -1.561],
                        [-3.576, 1.111, -2.115], [-3.576, 1.855, -1.618], [-4.379, 1.855, -0.492]])
    goals = np.array([[-4.379, 1.113], [0.424, 1.696], [-4.333, -0.417], [-3.577, 1.113], [-3.577, 1.855],
                      [-4.379, 1.855]])
    grid = ArenaGrid(2, 2, 9.5, 5.9375)
    for drive, stuck in ((physics.DriveConfig(stall_time=1e9), [1, 2]), (physics.DriveConfig(), [])):
        testbed = physics.Testbed(6, initial=initial, grid=grid, barrier=CONFIG, drive=drive)
        report = testbed.drive_to(goals, timeout=60.0)
        assert np.flatnonzero(~report.arrived).tolist() == stuck
        assert report.collisions == report.boundary_violations == report.qp_failures == 0


def test_a_robot_passing_a_row_along_the_wall_is_not_sent_back_and_forth():
    """Ten robots from sarsa seed 82, iteration 13 (the 3.2 x 2.0 m arena): robot 5 drives east along the bottom
    wall past robots 6 and 7, which shift one slot west. Between the settling robot 7 and the wall there is no room,
    so robot 5 passes above it; when the stall breaker reversed that turn every 2 s too, robot 5 went back and
    forth and stood for the whole drive."""
    initial = np.array([[-1.2, 0.5, -2.562], [-0.4, 0.5, 2.361], [-0.8, -0.25, -1.177], [-1.35, -0.244, -1.597],
                        [0.8, 0.5, -1.223], [-1.35, -0.75, -1.527], [-0.8, -0.751, 0.314], [-0.247, -0.753, 0.945],
                        [0.798, -0.499, -1.825], [-0.25, -0.25, 0.234]])
    goals = np.array([[-1.2, 0.5], [-0.4, 0.5], [-0.8, -0.25], [-1.35, -0.25], [0.8, 0.5], [0.4, -0.5],
                      [-1.35, -0.75], [-0.8, -0.75], [1.2, -0.5], [-0.25, -0.25]])
    report = physics.Testbed(10, initial=initial, barrier=CONFIG).drive_to(goals, timeout=60.0)
    assert report.arrived.all(), np.flatnonzero(~report.arrived)
    assert report.collisions == report.boundary_violations == report.qp_failures == 0
