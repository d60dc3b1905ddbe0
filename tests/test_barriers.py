"""The barrier QP: agrees with a reference solve, keeps its constraints, falls back in one documented way."""

import numpy as np
import pytest

from robotherd.barriers import BarrierCertificate, BarrierConfig
from robotherd.control import projected_points


def random_state(rng, n=10):
    """Poses with projected points at least r apart inside the shrunk arena, and nominal velocities."""
    while True:
        xy = rng.uniform([-1.4, -0.8], [1.4, 0.8], size=(n, 2))
        poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])
        points = projected_points(poses)
        gaps = np.linalg.norm(points[:, None] - points[None], axis=2) + np.eye(n) * 9
        if gaps.min() > 0.18:
            return poses, rng.normal(scale=0.15, size=(n, 2))


@pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning")
def test_osqp_matches_the_qpsolvers_clarabel_reference_on_100_random_states():
    rng = np.random.default_rng(0)
    barrier = BarrierCertificate(10)
    for _ in range(100):
        poses, u = random_state(rng)
        wheels = barrier.filter(poses, u)
        # An interior-point solver, independent of OSQP, at tolerances well below the 1e-4 compared.
        reference = barrier.problem(poses, u).solve("clarabel", tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                                                    tol_feas=1e-12)
        np.testing.assert_allclose(wheels, reference, atol=1e-4, rtol=0)
    assert barrier.failures == 0


def test_solution_respects_pairs_boundary_and_wheel_limits():
    rng = np.random.default_rng(1)
    config = BarrierConfig()
    barrier = BarrierCertificate(10, config)
    for _ in range(20):
        poses, u = random_state(rng)
        u *= 10.0  # far beyond what the wheels can do
        wheels = barrier.filter(poses, u)
        assert np.abs(wheels).max() <= config.wheel_limit
        qp = barrier.problem(poses, u)
        z = wheels.ravel() / config.wheel_limit
        row = qp.A @ z
        assert np.all(row >= qp.l - 1e-5) and np.all(row <= qp.u + 1e-5)


def test_head_on_pair_is_slowed_down():
    barrier = BarrierCertificate(2)
    poses = np.array([[-0.12, 0.0, 0.0], [0.12, 0.0, np.pi]])
    wheels = barrier.filter(poses, np.array([[0.2, 0.0], [-0.2, 0.0]]))
    assert np.abs(wheels).max() < 1.0  # nominal would be 12.5 rad/s straight at each other


def test_injected_failure_takes_the_fallback():
    poses, u = random_state(np.random.default_rng(2), n=4)
    barrier = BarrierCertificate(4, BarrierConfig(max_iter=1))  # OSQP stops unsolved: a genuine failure
    wheels = barrier.filter(poses, u)
    assert barrier.failures == 1
    np.testing.assert_array_equal(wheels, np.zeros((4, 2)))


def test_a_non_finite_solution_takes_the_fallback(monkeypatch):
    poses, u = random_state(np.random.default_rng(2), n=4)
    barrier = BarrierCertificate(4)
    monkeypatch.setattr(barrier, "_solve_osqp", lambda poses, u: np.full((4, 2), np.nan))
    np.testing.assert_array_equal(barrier.filter(poses, u), np.zeros((4, 2)))
    assert barrier.failures == 1
    monkeypatch.undo()
    assert np.all(np.isfinite(barrier.filter(poses, u))) and barrier.failures == 1


@pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning")
def test_qpsolvers_backend_gives_the_same_answer():
    poses, u = random_state(np.random.default_rng(3))
    direct = BarrierCertificate(10).filter(poses, u)
    options = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000}
    through_qpsolvers = BarrierCertificate(10, solver="osqp", solver_options=options).filter(poses, u)
    np.testing.assert_allclose(direct, through_qpsolvers, atol=1e-4)


def test_bad_input_is_rejected():
    barrier = BarrierCertificate(3)
    with pytest.raises(ValueError, match=r"poses must have shape \(3, 3\)"):
        barrier.filter(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        barrier.filter(np.full((3, 3), np.nan), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="not available"):
        BarrierCertificate(3, solver="no-such-solver")
    with pytest.raises(ValueError, match="n_robots"):
        BarrierCertificate(0)
