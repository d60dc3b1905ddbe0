"""The supervisor: runs the herding Markov chain on the MuJoCo testbed with a trained leader policy.

One iteration ``k`` (design.md, "One herding iteration on the testbed"):

1. the robots have settled; each robot is counted in the cell that contains its centre, read from MuJoCo;
2. the state ``(F_0..F_{M-1}, leader)`` is built from those counts and the policy picks an action (greedy, or
   epsilon-greedy with the random action marked);
3. a move glides the projected leader (blue) to the neighbouring cell's centre in ``leader_move_time`` simulated
   seconds; a move off the grid leaves it in place. On Stay the leader turns red, and each robot in its cell is
   sent, independently, to each neighbour cell ``u`` with probability ``beta`` (else it stays), which is the
   multinomial repulsion of the count model robot by robot; every cell whose robots changed parks its ``k`` robots
   (those that stay and those that arrive) on its spread slots for ``k`` (``ArenaGrid.layout``), shared by an
   optimal assignment (least sum of squared distances, so their paths do not cross);
4. the robots drive to their goal slots (``Testbed.drive_to``: position controller, OSQP barrier certificate,
   wheel saturation) until all have arrived and stopped, or the drive timeout passes (60 s in the Robotarium's
   arena, scaled by the diagonal in a bigger one: :func:`drive_timeout`).

After every iteration the counts from the poses are compared with the cells the supervisor assigned; a robot that
did not arrive, or a cell count that differs, is recorded in that iteration's record and in the summary, never
recounted silently. The run stops at the target (the policy's stop rule: exact counts ``N T``, ``MSE < mu`` or
``TV <= tv``; or ``MSE < mu``, ``TV <= tv`` when ``SupervisorConfig.mu``, ``.tv`` is given) or after ``max_iterations``.

All randomness (initial placement and headings, the leader's start vertex, epsilon-greedy draws and repulsion) comes
from the supervisor's one generator, seeded by ``SupervisorConfig.seed``, in a fixed order; a frame callback (the
video) reads the simulation and draws nothing, so it cannot change the run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

from robotherd.chain.task import HerdingTask, whole_at
from robotherd.learning.policy import Policy
from robotherd.testbed.arena import DEFAULT_SIZE, ArenaGrid
from robotherd.testbed.barriers import BarrierConfig
from robotherd.testbed.physics import CONTROL_PERIOD, DriveReport, Testbed

__all__ = ["ROBOTARIUM_DRIVE_TIMEOUT", "IterationRecord", "RunResult", "Status", "Supervisor", "SupervisorConfig",
           "drive_timeout", "optimal_assignment"]


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of one testbed experiment."""

    beta: float | None = None
    """Probability that a robot in the leader's cell is sent to each neighbour cell on Stay; None: the policy's."""
    epsilon: float = 0.0
    """Probability of a uniformly random action instead of the policy's greedy one."""
    max_iterations: int = 200
    """Iteration cap."""
    seed: int = 0
    """Seed of the supervisor's generator (placement, leader start, epsilon draws, repulsion)."""
    mu: float | None = None
    """None: the policy's stop rule (its exact target counts, or MSE below its mu); else stop when MSE < mu."""
    tv: float | None = None
    """None: as ``mu`` says; else stop when ``TV = 1/2 sum_v |S_v - T_v| <= tv`` (the rule that scales with M)."""
    drive_timeout: float | None = None
    """Simulated seconds a drive to the goal slots may take before its robots are reported as not arrived; None:
    :func:`drive_timeout` of the arena (60 s in the Robotarium's)."""
    leader_move_time: float = 1.0
    """Simulated seconds the leader disc takes to glide to a neighbouring cell."""
    stay_hold_time: float = 0.5
    """Simulated seconds the red leader is shown on Stay before the robots are sent."""


ROBOTARIUM_DRIVE_TIMEOUT = 60.0
"""Simulated seconds a drive may take in the Robotarium's 3.2 x 2.0 m arena (its diagonal: 21 s at 0.18 m/s)."""


def drive_timeout(grid: ArenaGrid) -> float:
    """The default drive timeout of ``grid``'s arena, s: :data:`ROBOTARIUM_DRIVE_TIMEOUT` scaled by the arena's
    diagonal over the Robotarium's (no less): the same time per metre a robot may have to cross. Fixed at 60 s, a
    robot could not even cross the 9.5 x 5.94 m arena of 100 robots (11.2 m, 62 s at the nominal 0.18 m/s), and
    two robots that untangled at 45 s of a drive were reported not arrived (seed 30)."""
    diagonal, robotarium = np.hypot(grid.width, grid.height), np.hypot(*DEFAULT_SIZE)
    return ROBOTARIUM_DRIVE_TIMEOUT * max(1.0, diagonal / robotarium)


@dataclass
class IterationRecord:
    """What happened in iteration ``k`` (counts and poses after it)."""

    k: int
    action: str
    random: bool
    leader: int
    counts: list[int]
    assigned: list[int]
    sim_time: float
    poses: list[list[float]]
    not_arrived: list[int]
    collisions: int = 0
    boundary_violations: int = 0
    saturations: int = 0
    qp_failures: int = 0
    min_distance: float | None = None
    """Closest distance between two robot centres during the iteration's drive, m (None: no drive, a move)."""

    @property
    def consistent(self) -> bool:
        """Counts from the poses equal the cells the supervisor assigned, and every robot arrived."""
        return self.counts == self.assigned and not self.not_arrived

    def to_dict(self) -> dict:
        return {"k": self.k, "action": self.action, "random": self.random, "leader": self.leader,
                "counts": self.counts, "assigned": self.assigned, "sim_time": self.sim_time, "poses": self.poses,
                "not_arrived": self.not_arrived, "collisions": self.collisions,
                "boundary_violations": self.boundary_violations, "saturations": self.saturations,
                "qp_failures": self.qp_failures, "min_distance": self.min_distance}


@dataclass
class RunResult:
    """The whole experiment."""

    reached: bool
    iterations: int
    initial_counts: list[int]
    final_counts: list[int]
    final_poses: list[list[float]]
    sim_time: float
    history: list[IterationRecord] = field(default_factory=list)

    def total(self, name: str) -> int:
        return int(sum(getattr(r, name) for r in self.history))

    @property
    def not_arrived(self) -> int:
        """Robot-iterations in which a robot did not reach its goal slot."""
        return sum(len(r.not_arrived) for r in self.history)

    @property
    def min_distance(self) -> float | None:
        """Closest distance between two robot centres over every drive of the run, m (None: no drive)."""
        seen = [r.min_distance for r in self.history if r.min_distance is not None]
        return min(seen) if seen else None

    @property
    def mismatches(self) -> int:
        """Iterations whose counts from poses differ from the assigned cells."""
        return sum(r.counts != r.assigned for r in self.history)


@dataclass
class Status:
    """What a frame callback may show: the iteration, the action under way and the live leader mode."""

    k: int = 0
    action: str = ""
    random: bool = False


def optimal_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, columns)`` of a least-cost assignment of the square ``cost`` (k, k): row ``rows[i]`` to column
    ``columns[i]``, minimising ``cost[rows, columns].sum()`` (``cost >= 0``). Scipy's sparse Jonker-Volgenant
    (``min_weight_full_bipartite_matching``) on ``cost + 1`` as a complete bipartite graph (its weights must not be
    zero; the shift adds k to every assignment's sum): the assignment of ``scipy.optimize.linear_sum_assignment``
    (a test says so), without importing scipy.optimize (0.1-0.2 s of CPU of the experiment's start-up: it imports
    scipy.special, scipy.fft and scipy.spatial)."""
    return min_weight_full_bipartite_matching(csr_array(cost + 1.0))


class Supervisor:
    """Runs ``policy`` on a :class:`Testbed` of ``sum(initial_counts)`` robots.

    Args:
        policy: a trained policy for this grid (its D and target are used; its own N need not be the robots').
        initial_counts: robots per cell at the start.
        config: the experiment's settings.
        grid: the arena and its cells (default: the 2x2 grid of the 3.2 m x 2.0 m arena); every cell must have a
            slot for each robot (ValueError naming the capacity otherwise).
        target: robots per cell to herd to (default: the policy's target); a goal-conditioned policy is given it at
            every iteration (``Policy.act(..., target=)``), any other herds to its own.
        barrier: the barrier certificate's settings (``safety``: central or decentral; ``sensing_radius``).
    """

    def __init__(self, policy: Policy, initial_counts, config: SupervisorConfig = SupervisorConfig(),
                 grid: ArenaGrid = ArenaGrid(), target=None, barrier: BarrierConfig = BarrierConfig()):
        if policy.task.graph != grid.graph():
            raise ValueError(f"policy is for graph {policy.task.graph!r}; the testbed's cells form "
                             f"{grid.graph()!r}")
        counts = np.asarray(initial_counts)
        n = int(counts.sum()) if counts.ndim == 1 else 0
        if counts.shape != (grid.n_cells,) or n < 1 or np.any(counts < 0):
            raise ValueError(f"initial counts {counts.tolist()} must be {grid.n_cells} whole numbers >= 0 "
                             f"with at least one robot")
        if not 0 <= config.epsilon <= 1:
            raise ValueError(f"epsilon is {config.epsilon!r}; it must be in [0, 1]")
        if not isinstance(config.max_iterations, int) or config.max_iterations < 1:
            raise ValueError(f"max_iterations is {config.max_iterations!r}; it must be an integer >= 1")
        base = policy.task
        fractions = base.target_fractions if target is None else np.asarray(target) / n
        # The task of the robots: N robots, the policy's D and graph; beta, target and the stop rule are ours.
        own = config.mu is None and config.tv is None  # the policy's own stop rule
        self.task = HerdingTask(base.graph, base.beta if config.beta is None else config.beta, n, tuple(counts / n),
                                tuple(fractions),
                                base.D, config.mu if config.mu is not None else base.mu,
                                base.exact if own else False, base.tv if own else config.tv)
        self._goal = {}  # what act() is given besides the state: a goal-conditioned policy, the target's counts
        if policy.goal_conditioned:
            if not whole_at(self.task.target_fractions, n):
                raise ValueError(f"target {self.task.target_fractions.tolist()} is not whole at N={n} robots; a "
                                 f"goal-conditioned policy is given the target as robot counts")
            self._goal["target"] = np.rint(self.task.target_fractions * n).astype(np.int64)
            policy.goal(self._goal["target"])  # a target the policy cannot express: ValueError naming it
        self.policy, self.config, self.grid = policy, config, grid
        self.drive_timeout = drive_timeout(grid) if config.drive_timeout is None else config.drive_timeout
        self.rng = np.random.default_rng(config.seed)
        grid.check_fleet(n)  # ValueError naming the capacity if a cell cannot hold the whole fleet
        self._layouts: dict[tuple[int, int], np.ndarray] = {}
        self.cell = np.repeat(np.arange(grid.n_cells), counts)  # assigned cell of each robot
        self.slot = np.empty(n, dtype=np.int64)  # its slot in the cell's layout for the cell's assigned count
        for v in range(grid.n_cells):
            robots = np.flatnonzero(self.cell == v)
            self.slot[robots] = self.rng.permutation(len(robots))
        headings = self.rng.uniform(-np.pi, np.pi, size=n)
        self.testbed = Testbed(n_robots=n, initial=np.column_stack([self._goals(), headings]), grid=grid,
                               barrier=barrier)
        self.leader = int(self.rng.integers(grid.n_cells))
        self.status = Status()

    def _layout(self, cell: int, k: int) -> np.ndarray:
        """The spread slots (k, 2) of ``cell`` for ``k`` robots, m (cached)."""
        if (cell, k) not in self._layouts:
            self._layouts[cell, k] = self.grid.layout(cell, k)
        return self._layouts[cell, k]

    def _goals(self) -> np.ndarray:
        """Each robot's goal slot (n, 2), m."""
        counts = self._assigned_counts()
        return np.array([self._layout(c, counts[c])[s] for c, s in zip(self.cell, self.slot)])

    def counts(self) -> np.ndarray:
        """Robots per cell from their MuJoCo poses."""
        return self.grid.counts(self.testbed.poses())

    def _assigned_counts(self) -> np.ndarray:
        return np.bincount(self.cell, minlength=self.grid.n_cells)

    def _hold(self, seconds: float, on_period, leader_path=None) -> None:
        """Advance the simulation ``seconds`` with the robots parked, optionally gliding the leader."""
        periods = max(1, int(round(seconds / CONTROL_PERIOD)))
        for p in range(1, periods + 1):
            if leader_path is not None:
                start, end = leader_path
                self.testbed.set_leader(*(start + (end - start) * p / periods))
            self.testbed.step()
            if on_period is not None:
                on_period(self.testbed, self.status)

    def _repel(self) -> None:
        """Send each robot in the leader's cell to a neighbour cell with probability beta each; re-park the cells.

        The cells are drawn first, robot by robot. Then every cell whose robots changed (the leader's, if a robot
        left, and each that received one) parks its ``k`` robots on its spread slots for ``k``, by an optimal
        assignment (:func:`optimal_assignment`) minimising the sum of squared distances from the robots'
        centres to the slots. With that cost no two straight paths cross (swapping the ends of two crossing
        segments would shorten the sum), and a parked robot shifts to make room rather than wait on a slot behind
        it: an arrival takes the slots near its side of the cell. The other cells' robots stay where they are.
        """
        v = self.leader
        rates = self.task.rates
        neighbours = [int(u) for u in rates.neighbours[v] if u >= 0]
        probabilities = [float(b) for b in rates.beta[v][: len(neighbours)]]
        choices = neighbours + [v]
        probabilities.append(1.0 - sum(probabilities))
        movers = np.flatnonzero(self.cell == v)
        destinations = np.array([choices[self.rng.choice(len(choices), p=probabilities)] for _ in movers],
                                dtype=np.int64)
        if np.all(destinations == v):
            return
        self.cell[movers] = destinations
        centres = self.testbed.poses()[:, :2]
        for u in [v] + sorted(set(destinations.tolist()) - {v}):
            robots = np.flatnonzero(self.cell == u)
            if robots.size == 0:
                continue
            slots = self._layout(u, robots.size)
            cost = ((centres[robots, None, :] - slots[None, :, :]) ** 2).sum(axis=2)
            rows, columns = optimal_assignment(cost)
            self.slot[robots[rows]] = columns

    def run(self, on_period: Callable[[Testbed, Status], None] | None = None,
            on_iteration: Callable[[IterationRecord], None] | None = None) -> RunResult:
        """Run the experiment.

        ``on_period(testbed, status)`` is called after every control period (and once at the start),
        ``on_iteration(record)`` after every iteration; neither may change the simulation.
        """
        tb, config, graph = self.testbed, self.config, self.task.graph
        tb.set_leader(*self.grid.centre(self.leader))
        tb.set_leader_mode("move")
        if on_period is not None:
            on_period(tb, self.status)
        initial = self.counts()
        history: list[IterationRecord] = []
        counts = initial
        for k in range(1, config.max_iterations + 1):
            if self.task.is_terminal(counts):
                break
            action, was_random = self.policy.act(counts, self.leader, rng=self.rng, epsilon=config.epsilon,
                                                 **self._goal)
            name = graph.action_names[action]
            self.status = Status(k, name, bool(was_random))
            report: DriveReport | None = None
            if action == graph.stay:
                tb.set_leader_mode("stay")
                self._hold(config.stay_hold_time, on_period)
                self._repel()
                report = tb.drive_to(self._goals(), self.drive_timeout,
                                     on_step=None if on_period is None else lambda t: on_period(t, self.status))
            else:
                tb.set_leader_mode("move")
                target = int(graph.move[self.leader, action])
                path = (self.grid.centre(self.leader), self.grid.centre(target)) if target != self.leader else None
                self._hold(config.leader_move_time, on_period, path)
                self.leader = target
            counts = self.counts()
            record = IterationRecord(
                k=k, action=name, random=bool(was_random), leader=self.leader, counts=counts.tolist(),
                assigned=self._assigned_counts().tolist(), sim_time=round(tb.time, 6),
                poses=np.round(tb.poses(), 6).tolist(),
                not_arrived=[] if report is None else np.flatnonzero(~report.arrived).tolist(),
                collisions=0 if report is None else report.collisions,
                boundary_violations=0 if report is None else report.boundary_violations,
                saturations=0 if report is None else report.saturations,
                qp_failures=0 if report is None else report.qp_failures,
                min_distance=None if report is None or self.task.n_agents < 2 else round(report.min_distance, 6),
            )
            history.append(record)
            if on_iteration is not None:
                on_iteration(record)
        poses = tb.poses()
        return RunResult(reached=self.task.is_terminal(counts), iterations=len(history),
                         initial_counts=initial.tolist(), final_counts=counts.tolist(),
                         final_poses=np.round(poses, 6).tolist(), sim_time=round(tb.time, 6), history=history)
