"""Command line of a leader's evaluation: ``python -m robotherd.evaluate --policy sarsa`` (``--help`` for all).

``--leader heuristic`` evaluates the model-based heuristic leader (:mod:`robotherd.learning.heuristic`) instead of a
policy file, on the setting the flags give (``--grid``, ``--agents``, ``--beta``, ``--exact | --mu | --tv``,
``--initial``, ``--target``; defaults: 2x2, N = 100, beta 0.1, MSE < 0.0025, the paper's start and target on 2x2),
with the same methods: ``--method exact`` on its ``D = N`` table, ``--pairs`` over the targets of ``--D``.

``--method montecarlo`` (default) runs the paper's test protocol (:mod:`robotherd.judge.montecarlo`) on the leader's
table; a network leader whose one-target table does not fit (:func:`_tabulates`: 4x4 N=20 has 3.2 G count states)
acts itself instead, its runs batched in JAX (:func:`robotherd.learning.neural.rollouts.network_rollouts`); ``--method
exact`` evaluates the greedy policy on the exact chain (:mod:`robotherd.judge.exact`), ``--optimum`` beside the
optimum (:mod:`robotherd.judge.optimum`); ``--pairs`` judges a goal-conditioned policy over many start/target pairs
(:mod:`robotherd.judge.pairs`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence

from robotherd import cli
from robotherd.chain.compositions import level_codes_fit
from robotherd.chain.graph import grid
from robotherd.chain.task import PAPER_INITIAL, PAPER_TARGET, HerdingTask
from robotherd.judge.exact import MAX_STUCK_BYTES, check_exact_size, evaluate_exact, exact_bytes, stuck_states
from robotherd.judge.montecarlo import _CHUNK_RUNS, EvaluationResult, check_runs, check_table_fits, evaluate
from robotherd.judge.optimum import check_solve_size, solve
from robotherd.judge.pairs import evaluate_pairs, summary_line
from robotherd.learning.heuristic import DEFAULT_RULE, DEFAULT_TRAVEL_COST, RULES, HeuristicLeader
from robotherd.learning.policy import NeuralPolicy, Policy, load_policy

__all__ = ["main"]

PROG = "python -m robotherd.evaluate"


def _parser() -> cli.ArgumentParser:
    parser = cli.ArgumentParser(
        prog=PROG,
        description="Test a herding policy the paper's way: runs from the initial distribution with a uniformly "
                    "random leader start, greedy actions (ties at random), until the terminal set or the "
                    "iteration cap. Task settings default to the policy's own metadata.",
        epilog="Figures are over all runs; a run that did not terminate counts as --max-iterations. "
               "Bad values exit with status 2.",
    )
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="NAME|PATH",
                     help="a shipped policy name (sarsa, qlearning, sarsa-paper-n100-d10, ...) or a .npz file")
    who.add_argument("--leader", choices=("heuristic",),
                     help="heuristic: the model-based heuristic leader (robotherd.learning.heuristic) on the setting "
                          "of --grid, --agents, --beta, --exact/--mu/--tv, --initial, --target")
    parser.add_argument("--grid", type=cli.grid_shape, metavar="ROWSxCOLS",
                        help="--leader heuristic and a network leader: the grid graph (default 2x2, a network's "
                             "file's); a table keeps its own")
    parser.add_argument("--rule", choices=RULES, default=DEFAULT_RULE,
                        help="--leader heuristic: the gain it ranks the cells by")
    parser.add_argument("--travel-cost", type=cli.non_negative_float, default=DEFAULT_TRAVEL_COST,
                        help="--leader heuristic: one move's worth as a share of the best cell's gain")
    parser.add_argument("--greedy-walks", action="store_true",
                        help="a network leader: act as the greedy network does, its cycles of moves kept (by "
                             "default they are replaced by shortest walks to a cell where it Stays: "
                             "robotherd.learning.neural.walks)")
    parser.add_argument("--agents", type=cli.positive_int, metavar="N", help="number of followers N "
                        "(default: the policy's)")
    parser.add_argument("--beta", type=cli.positive_float, help="repulsion rate per edge (default: the policy's)")
    parser.add_argument("--D", type=cli.positive_int, help="discretization levels; must be the policy's")
    target = parser.add_mutually_exclusive_group()
    target.add_argument("--mu", type=cli.positive_float, help="terminate when MSE < MU (default: the policy's)")
    target.add_argument("--exact", action="store_true", help="terminate on the exact target counts N*T")
    target.add_argument("--tv", type=cli.positive_float,
                        help="terminate when TV = 1/2 sum_v |S_v - T_v| <= TV, in (0, 1) (the rule that scales "
                             "with the grid)")
    parser.add_argument("--initial", type=cli.fraction_list, metavar="F0,F1,...",
                        help="start fractions per vertex, whole at N, or robot counts summing to N (default: the "
                             "policy's)")
    parser.add_argument("--target", type=cli.fraction_list, metavar="T0,T1,...",
                        help="target fractions per vertex (or robot counts summing to N): any multiple of 1/D for a "
                             "goal-conditioned policy "
                             "(required there unless --pairs), else only the policy's own")
    parser.add_argument("--pairs", type=_pairs, metavar="all|K",
                        help="goal-conditioned policies: evaluate every start/target pair (all) or K pairs drawn "
                             "with --seed, against the optimum of each target; prints the mean, worst and "
                             "quantiles of the ratio (--method exact: one exact evaluation per target)")
    parser.add_argument("--targets", type=cli.positive_int, metavar="T",
                        help="with --pairs: keep to T targets drawn with --seed (all their starts with --pairs "
                             "all: one optimum and one exact evaluation per target, the cheap sample at N=100)")
    parser.add_argument("--runs", type=cli.positive_int, default=1000, help="number of test runs")
    parser.add_argument("--max-iterations", type=cli.positive_int, default=1000, help="iteration cap per run")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="seed of the test runs")
    parser.add_argument("--epsilon", type=cli.probability, default=0.0,
                        help="exploration probability (0: greedy)")
    parser.add_argument("--strict", action="store_true", help=cli.STRICT_HELP)
    parser.add_argument("--method", choices=("montecarlo", "exact"),
                        help="montecarlo: --runs sampled runs (a network whose one-target table does not fit, "
                             "such as 4x4 N=20, acts itself, its runs batched in JAX); exact: the absorbing chain "
                             "over (counts, leader) solved for E[min(T, cap)] and P(T <= cap), ties split evenly, no "
                             "noise (robotherd.judge.exact; count states must fit in memory: the 2x2 grid to N=100 "
                             "and beyond); default montecarlo, exact with --pairs")
    parser.add_argument("--optimum", action="store_true",
                        help="also solve the optimal leader for the task (robotherd.optimal) and print the ratio")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object last: {mean, std, median, p90, success_rate, runs, method, "
                             "stuck_states, mean_ci95 (half the 95%% interval of the mean)} (montecarlo) or {mean, "
                             "success_rate, method, cap, trapped_states, reachable_states, seconds} (exact), with "
                             "optimum and ratio under --optimum; with "
                             "--pairs {pairs, targets, mean_ratio, quantiles, worst, min_success, trapped_starts "
                             "(exact; null by montecarlo), start_states, ...}")
    return parser


def _pairs(text: str) -> int | str:
    """``all`` or a positive integer."""
    return "all" if text.strip().lower() == "all" else cli.positive_int(text)


def _heuristic(args) -> HeuristicLeader:
    """The heuristic leader on the setting of the flags (module docstring for the defaults)."""
    if args.epsilon > 0:
        raise ValueError(f"--epsilon is {args.epsilon:g}; the heuristic leader is evaluated greedy (epsilon 0)")
    rows, cols = args.grid or (2, 2)
    m = rows * cols
    for flag, paper in (("initial", PAPER_INITIAL), ("target", PAPER_TARGET)):
        if getattr(args, flag) is None and args.pairs is None:
            if m != 4:
                raise ValueError(f"--leader heuristic on the {rows}x{cols} grid needs --{flag} ({m} fractions)")
            setattr(args, flag, list(paper))
    corner = [1.0] + [0.0] * (m - 1)  # --pairs sets the starts and targets; this one is whole at every N
    n_agents = args.agents if args.agents is not None else 100
    initial = cli.as_fractions(args.initial, n_agents, "--initial") if args.initial is not None else corner
    target = cli.as_fractions(args.target, n_agents, "--target") if args.target is not None else corner
    end = {"exact": True} if args.exact else {"tv": args.tv} if args.tv is not None else \
        {"mu": args.mu if args.mu is not None else 0.0025}
    task = HerdingTask(grid(rows, cols), args.beta if args.beta is not None else 0.1, n_agents, tuple(initial),
                       tuple(target), args.D if args.D is not None else 10, **end)
    return HeuristicLeader(task, args.rule, args.travel_cost)


def _main_pairs(args, policy: Policy | HeuristicLeader) -> int:
    """``--pairs``: the pairs evaluation of a goal-conditioned policy on its own task, or of the heuristic on the
    setting of the flags (:mod:`robotherd.judge.pairs`)."""
    for flag in ("initial", "target") if args.leader else ("initial", "target", "agents", "beta", "D", "mu", "tv"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--pairs evaluates the policy's own task over its start/target pairs; leave out "
                             f"--{flag.replace('_', '-')}")
    if (args.exact and not args.leader) or args.optimum or args.epsilon > 0:
        raise ValueError("--pairs evaluates the greedy policy on its own task against the optimum of each target; "
                         "leave out --exact, --optimum and --epsilon")
    if not policy.goal_conditioned:
        raise ValueError(f"--pairs needs a goal-conditioned policy (trained with --target any); {args.policy!r} has "
                         f"one target")
    task = policy.task
    with cli.progress(unit="target", desc="targets", disable=False) as bar:
        result = evaluate_pairs(policy, args.pairs, seed=args.seed, method=args.method, cap=args.max_iterations,
                                runs=args.runs, progress=bar.update, targets=args.targets)
    figures = result.summary(task.D)
    end = "exact targets" if task.exact else task.rule()
    print(f"{policy.path or policy}: goal-conditioned {policy.algorithm}, {task.graph!r}, N={task.n_agents}, "
          f"beta={task.beta}, D={task.D}, {end}")
    print(summary_line(figures))
    if args.json:
        print(json.dumps(figures))
    return 0


def _network_setting(args, policy: NeuralPolicy) -> NeuralPolicy:
    """A network leader in the setting of ``--grid``, ``--agents``, ``--beta``, ``--mu``, ``--tv`` or ``--exact``
    and ``--D`` (the targets' resolution for ``--pairs``), each defaulting to the file's; the options are then used
    up, so that the rest reads the setting as the policy's own."""
    network = policy.in_setting(None if args.grid is None else grid(*args.grid), args.agents, args.beta, args.mu,
                                True if args.exact else None, args.D, args.tv).with_planning(not args.greedy_walks)
    args.grid = args.agents = args.beta = args.mu = args.D = args.tv = None
    args.exact = False
    return network


def _tabulates(task: HerdingTask) -> bool:
    """Whether a network's one-target table (its action at every count state at ``D = N`` and leader cell,
    :meth:`NeuralPolicy.for_target`) is built for the Monte Carlo runs: where its trapped states are counted too
    (:func:`robotherd.judge.exact.exact_bytes` with ``stuck``, at most :data:`MAX_STUCK_BYTES`) and the counts'
    level codes at ``D = N`` fit (:func:`robotherd.chain.compositions.level_codes_fit`); elsewhere the network acts
    itself (:func:`_network_runs`)."""
    return exact_bytes(task, stuck=True) <= MAX_STUCK_BYTES and level_codes_fit(task.n_agents, task.n_vertices)


def _network_runs(policy: NeuralPolicy, task: HerdingTask, args, progress: Callable[[int], object]) \
        -> EvaluationResult:
    """The test runs of a network whose table does not fit (:func:`_tabulates`), the network acting itself:
    greedy, its walks planned unless ``--greedy-walks``, batched in JAX. Every run starts from ``task``'s start
    with the leader uniform over the cells, as :mod:`robotherd.judge.montecarlo`'s do, but the draws are JAX's
    (:func:`robotherd.learning.neural.rollouts.network_rollouts`), so the same seed gives other runs than the table's
    would. ``progress(k)`` is called with the runs just finished."""
    if args.epsilon > 0:
        raise ValueError(f"--epsilon is {args.epsilon:g}; a network whose table does not fit (N={task.n_agents} on "
                         f"{task.n_vertices} cells) is evaluated greedy (epsilon 0)")
    check_runs(args.runs, "--runs")
    # the neural extra (JAX), imported where it is needed: the other leaders evaluate without it
    from robotherd.learning.neural.rollouts import network_rollouts

    reported = 0

    def finished(total: int) -> None:
        nonlocal reported
        progress(total - reported)
        reported = total

    start = time.perf_counter()
    iterations, terminated = network_rollouts(policy.network.with_task(task), task, args.runs, args.max_iterations,
                                              args.seed, progress=finished)
    return EvaluationResult.of(iterations, terminated, time.perf_counter() - start)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.targets is not None and args.pairs is None:
        raise ValueError("--targets chooses the targets of --pairs: give --pairs all or --pairs K too")
    policy = load_policy(args.policy) if args.leader is None else _heuristic(args)
    if isinstance(policy, NeuralPolicy):
        policy = _network_setting(args, policy)  # uses --grid up
    elif args.leader is None and args.grid is not None:
        raise ValueError("--grid sets the heuristic or a network leader's setting; a table keeps its own graph")
    if args.greedy_walks and not isinstance(policy, NeuralPolicy):
        raise ValueError(f"--greedy-walks is for a network leader; {args.policy or args.leader} is not one")
    if args.pairs is not None:
        args.method = args.method or "exact"
        return _main_pairs(args, policy)
    args.method = args.method or "montecarlo"
    if args.leader is not None:
        return _report(args, policy, policy.task)
    n_agents = args.agents or policy.task.n_agents
    if isinstance(policy, NeuralPolicy) and args.method == "exact":  # before the table is built
        check_exact_size(policy.task)
        if not level_codes_fit(n_agents, policy.task.n_vertices):
            raise ValueError(f"--method exact tabulates the network at every count state: N={n_agents} on "
                             f"{policy.task.n_vertices} cells gives (N+1)^M = {n_agents + 1}^{policy.task.n_vertices} "
                             f"level codes, over 62 bits; evaluate by Monte Carlo")
    acts_itself = isinstance(policy, NeuralPolicy) and args.method == "montecarlo" and not _tabulates(policy.task)
    if args.target is not None:
        fractions = cli.as_fractions(args.target, n_agents, "--target")
        policy = policy.with_target(fractions) if acts_itself else policy.for_target(fractions)
    elif policy.goal_conditioned:
        raise ValueError(f"{args.policy!r} is goal-conditioned: give --target T0,T1,... (fractions, multiples of "
                         f"1/{policy.task.D}) or --pairs")
    base = policy.task
    changes = {}
    if args.agents is not None:
        changes["n_agents"] = args.agents
    if args.beta is not None:
        changes["beta"] = args.beta
    if args.D is not None:
        changes["D"] = args.D
    if args.mu is not None:
        changes.update(mu=args.mu, exact=False, tv=None)
    if args.tv is not None:
        changes.update(tv=args.tv, exact=False)
    if args.exact:
        changes.update(exact=True, tv=None)
    if args.initial is not None:
        changes["initial"] = tuple(cli.as_fractions(args.initial, n_agents, "--initial"))
    task = dataclasses.replace(base, **changes) if changes else base
    if not acts_itself:
        check_table_fits(policy, task)  # an error before a warning
    if args.method == "exact":
        check_exact_size(task)  # every size before any of the work
    if args.optimum:
        check_solve_size(task)
    cli.check_task(PROG, policy, task, args.strict)
    return _report(args, policy, task)


def _report(args, policy: Policy | NeuralPolicy | HeuristicLeader, task: HerdingTask) -> int:
    """Evaluate ``policy`` on ``task`` by ``--method`` (and ``--optimum``) and print the figures (a
    :class:`NeuralPolicy` here is a network whose table does not fit: :func:`_network_runs`)."""
    heuristic = isinstance(policy, HeuristicLeader)
    end = task.rule()
    header = (f"{policy.path or policy}: {policy.algorithm}, {task.graph!r}, N={task.n_agents}, beta={task.beta}, "
              f"D={task.D}, {end}, from {task.initial_counts.tolist()} to "
              f"{[float(f'{x:.6g}') for x in task.target_fractions]}")
    if args.method == "exact":
        if args.epsilon > 0:
            raise ValueError(f"--epsilon is {args.epsilon:g}; --method exact evaluates the greedy policy (epsilon 0)")
        table = policy.table(task) if heuristic else policy  # the heuristic's action at every state (D = N)
        exact = evaluate_exact(table, table.task if heuristic else task, cap=args.max_iterations)
        figures = exact.to_dict()
        print(header)
        print(f"exact ({exact.seconds:.2f} s, {exact.pushes} steps pushed): E[min(T, {exact.cap})] = "
              f"{exact.mean:.4f} iterations, P(T <= {exact.cap}) = {exact.success_rate:.10f}; trapped: "
              f"{exact.trapped_states} of {exact.reachable_states} reachable states")
    else:
        with cli.progress(total=args.runs, unit="runs", desc="test runs",
                          disable=args.runs <= _CHUNK_RUNS) as bar:  # a bar only where it takes a while
            if isinstance(policy, NeuralPolicy):
                result = _network_runs(policy, task, args, bar.update)
            else:
                result = evaluate(policy, task, runs=args.runs, max_iterations=args.max_iterations, seed=args.seed,
                                  epsilon=args.epsilon, progress=bar.update)
        if heuristic:
            stuck = 0  # never (robotherd.learning.heuristic)
        elif isinstance(policy, NeuralPolicy):
            stuck = None  # its table does not fit (_tabulates)
        else:
            stuck = stuck_states(policy, task) if exact_bytes(task, stuck=True) <= MAX_STUCK_BYTES else None
        half = 1.96 * result.std / result.runs ** 0.5
        figures = result.to_dict() | {"method": "montecarlo", "stuck_states": stuck, "mean_ci95": half}
        print(header)
        print(f"{result.runs} runs ({result.seconds:.3f} s): mean {result.mean:.2f} +- {half:.2f} iterations (95%), "
              f"std {result.std:.2f}, median {result.median:g}, p90 {result.p90:g}, success "
              f"{100 * result.success_rate:.1f}%; " + (f"{stuck} states where the greedy policy never changes the "
                                                       f"counts" if stuck is not None else
                                                       f"stuck states not counted (too many count states at "
                                                       f"N={task.n_agents})"))
    if args.optimum:
        optimum = solve(task).expected_iterations
        figures |= {"optimum": optimum, "ratio": figures["mean"] / optimum}
        print(f"optimum {optimum:.4f} iterations; ratio {figures['ratio']:.4f}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    cli.finish(cli.run(main, PROG))
