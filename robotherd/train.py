"""Train a herding policy with SARSA or Q-learning and write it as a policy file.

``python -m robotherd.train --algo sarsa --agents 100 --beta 0.1 --D 10 --mu 0.0025 --out policies/x.npz``

``--recipe robotherd`` takes the recommended settings (:data:`robotherd.learning.tabular.config.RECIPES`: the time reward, an
optimistic table written pessimistic where untried, no Stay in an empty cell, planned moves, random starts,
decaying epsilon and alpha over 5,000,000 episodes; near the optimum by exact evaluation and never trapped by a
move cycle), ``--recipe paper`` (the default) the paper's; any option given explicitly overrides the recipe's
value.

``--curve FILE.csv`` evaluates the greedy policy every ``--curve-every`` episodes (batched Monte Carlo,
``--curve-runs`` runs of the paper's protocol, capped at 1000 iterations, seed 0) and writes one row per point:
episodes, TD steps, training seconds, mean iterations, success rate; ``--plot`` also draws it as FILE.png, with the
optimum (:mod:`robotherd.judge.optimum`) as a line for N <= 30 (where it takes seconds). The curve does not change the
trained table.

``--target any`` trains one goal-conditioned table for every target the discretization expresses (fractions in
multiples of 1/D; :mod:`robotherd.learning.goal`: Q-learning with all-goals updates, episodes from uniformly random starts
and targets, with the settings of :data:`robotherd.learning.goal.GOAL_SETTINGS` in place of the recipe's unless given);
the policy file records ``goal_conditioned`` and ``python -m robotherd.evaluate --pairs`` measures it. It needs
``--algo qlearning`` and the time reward (``--recipe robotherd``); ``--curve`` is for one target.

``--algo ppo`` trains a network leader instead (:mod:`robotherd.learning.neural`: a graph network for any graph,
N and target, PPO with action masks on the count chain in JAX; the optional extra ``neural``): it needs
``--target any``; ``--D`` is then the resolution of the targets drawn (``g / D``), ``--max-iterations`` the
iterations per episode at most, ``--mix 3x3:10`` adds settings trained on by the same network, and ``--envs``,
``--rollout``, ``--updates``, ``--epochs``, ``--minibatches``, ``--hidden``, ``--rounds``, ``--fields``,
``--destinations``,
``--learning-rate``, ``--gamma``, ``--gae-lambda``, ``--clip``, ``--entropy``, ``--value-coef``, ``--max-grad-norm``,
``--shaping``, ``--potential``, ``--near-starts`` set the learner
(:class:`robotherd.learning.neural.config.PPOConfig`; a tabular ``--algo`` refuses them but ``--gamma``), as does
``--commit-stays``: a Stay that moves no follower is repeated until one leaves, one semi-Markov step of the
learner (:mod:`robotherd.learning.neural.ppo`; the greedy network acts the same either way).
``--curve FILE.csv`` (``--plot``: FILE.png) writes its
learning curve. SIGINT or SIGTERM stops it between two calls and writes the run so far (parameters, Adam's
state, the episodes, the key, the updates done: :mod:`robotherd.learning.neural.checkpoint`) as
``x.checkpoint.npz``; ``--resume``, ``--fresh`` and the lock are as below, and a resumed run ends with the network
of a run through.

``--model meanfield`` trains on the deterministic mean-field model instead of the DTMC (the policy file records
``model`` in its training settings); the policy is still for the count-based chain and evaluates on it.

A progress line on stderr (episodes, mean length of the last 100 episodes, steps/s) updates twice a second.
SIGINT (Ctrl-C) or SIGTERM stops at the next episode boundary, writes ``x.checkpoint.npz`` next to ``--out`` and
exits with status 128 + the signal number (130, 143) and no traceback; the same command with ``--resume``
continues it and ends with exactly the table an uninterrupted run gives. A run started beside a checkpoint
without ``--resume`` is refused (status 2), so no stopped run is lost by accident; ``--fresh`` starts afresh and
replaces it. A finished run removes only the checkpoint it resumed from or replaced. One run at a time works
towards an ``--out``: it holds the lock :func:`robotherd.files.exclusive` for the whole run, and a second run on
the same ``--out`` is refused (status 2).
``--out`` is checked before training (:func:`robotherd.files.check_output`); if the policy cannot be written after
training all the same, the finished run is kept as the checkpoint (``--resume`` then only writes the policy), or,
where that fails too, under :func:`robotherd.files.kept_path`, and the exit status is 74.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from robotherd import cli, files
from robotherd.chain.graph import grid
from robotherd.chain.task import PAPER_INITIAL, PAPER_TARGET, REWARDS, HerdingTask
from robotherd.judge.curves import curve_png, curve_point, plot_png, write_curve
from robotherd.judge.montecarlo import check_runs
from robotherd.learning.goal import GOAL_SETTINGS, default_target, new_goal_state, train_goals
from robotherd.learning.neural.config import MAX_STEPS, POTENTIALS, PPOConfig
from robotherd.learning.neural.files import NETWORK_ALGORITHMS, save_network
from robotherd.learning.neural.network import NetworkConfig
from robotherd.learning.policy import save_policy
from robotherd.learning.tabular.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from robotherd.learning.tabular.config import ALGORITHMS, DECAYS, DYNAMICS, INITIAL_VALUES, RECIPES, recipe_config
from robotherd.learning.tabular.driver import TrainProgress, new_state, train

__all__ = ["main"]

PROG = "python -m robotherd.train"
_PAPER = recipe_config("paper")
_ROBOTHERD = RECIPES["robotherd"]
_TUNABLE = ("alpha", "gamma", "epsilon", "epsilon_decay", "epsilon_min", "episodes", "max_iterations", "reward",
            "alpha_decay", "alpha_min", "q_init", "random_starts", "mask_noops", "plan_moves", "symmetric",
            "commit_stays")
"""The settings a recipe gives and an explicit option overrides."""
_NETWORK_OPTIONS = ("mix", "envs", "rollout", "updates", "epochs", "minibatches", "hidden", "rounds", "fields",
                    "destinations", "learning_rate", "gae_lambda", "clip", "entropy", "value_coef", "max_grad_norm",
                    "shaping", "potential", "near_starts")
"""The options of ``--algo ppo`` alone (the parser's group "network leader")."""


def _both(name: str) -> str:
    """``(paper: X, robotherd: Y[, --target any: Z])`` for an option's help."""
    goal = f", --target any: {GOAL_SETTINGS[name]}" if name in GOAL_SETTINGS else ""
    return f"(paper: {getattr(_PAPER, name)}, robotherd: {_ROBOTHERD.get(name, getattr(_PAPER, name))}{goal})"


def _parser() -> cli.ArgumentParser:
    p = cli.ArgumentParser(
        prog=PROG,
        description="Train a leader's herding policy on the count-based swarm with tabular SARSA (paper eq. 8) or "
                    "Q-learning (eq. 9), epsilon-greedy, and write it as a policy file.",
        epilog="Ctrl-C or SIGTERM writes OUT's checkpoint (x.npz -> x.checkpoint.npz) and exits with status 130 or "
               "143; rerun the same command with --resume to continue it exactly. Bad values exit with status 2; "
               "a policy that cannot be written after training exits with 74 and is kept as the checkpoint.",
    )
    p.add_argument("--algo", choices=ALGORITHMS + NETWORK_ALGORITHMS, required=True,
                   help="the TD update rule of a table, or ppo: a network leader for any graph, N and target")
    p.add_argument("--recipe", choices=tuple(RECIPES), default="paper",
                   help="the set of learning settings below that options not given take: paper (section 3) or "
                        "robotherd (recommended: near the optimum, never trapped)")
    p.add_argument("--model", choices=DYNAMICS, default=_PAPER.model,
                   help="dynamics to train on: dtmc, the count-based chain with sampled repulsion, or meanfield, "
                        "its deterministic mean-field limit (paper eq. 6) on the fractions")
    p.add_argument("--agents", type=cli.positive_int, default=100, metavar="N", help="number of followers N")
    p.add_argument("--beta", type=cli.positive_float, default=0.1,
                   help="repulsion rate per edge (probability per step a follower moves to each neighbour)")
    p.add_argument("--D", type=cli.positive_int, default=10, help="discretization levels of each fraction")
    end = p.add_mutually_exclusive_group()
    end.add_argument("--mu", type=cli.positive_float, default=0.0025, help="an episode ends when MSE < MU")
    end.add_argument("--exact", action="store_true", help="an episode ends on the exact target counts N*T instead")
    end.add_argument("--tv", type=cli.positive_float,
                     help="an episode ends when TV = 1/2 sum_v |S_v - T_v| <= TV instead, in (0, 1) (the rule that "
                          "scales with the grid)")
    p.add_argument("--grid", type=cli.grid_shape, default=(2, 2), metavar="ROWSxCOLS", help="the grid graph")
    p.add_argument("--initial", type=cli.fraction_list, metavar="F0,F1,...",
                   help="start fractions per vertex (whole at N), or robot counts summing to N (default on the 2x2 "
                        "grid: the paper's 0.4,0.1,0.1,0.4; other grids need it, except --algo ppo: all in vertex 0)")
    p.add_argument("--target", type=_target, metavar="T0,T1,...|any",
                   help="target fractions per vertex (or robot counts summing to N), or any: one goal-conditioned "
                        "table for every target in multiples of 1/D (Q-learning with all-goals updates) (default "
                        "on the 2x2 grid: the paper's 0.1,0.4,0.4,0.1; other grids need it)")
    p.add_argument("--episodes", type=cli.positive_int, help=f"training episodes {_both('episodes')}")
    p.add_argument("--max-iterations", type=cli.positive_int,
                   help=f"iterations per episode at most {_both('max_iterations')}")
    p.add_argument("--alpha", type=cli.probability, help=f"learning rate (of the first episode) {_both('alpha')}")
    p.add_argument("--alpha-decay", choices=DECAYS, help=f"decay of alpha to --alpha-min {_both('alpha_decay')}")
    p.add_argument("--alpha-min", type=cli.probability, help=f"alpha of the last episode {_both('alpha_min')}")
    p.add_argument("--gamma", type=cli.probability,
                   help=f"discount factor {_both('gamma')[:-1]}, --algo ppo: {PPOConfig.gamma})")
    p.add_argument("--epsilon", type=cli.probability,
                   help=f"exploration probability (of the first episode, when decaying) {_both('epsilon')}")
    p.add_argument("--epsilon-decay", choices=DECAYS,
                   help=f"decay of epsilon over the episodes, to --epsilon-min at the last {_both('epsilon_decay')}")
    p.add_argument("--epsilon-min", type=cli.probability,
                   help=f"epsilon of the last episode when decaying {_both('epsilon_min')}")
    p.add_argument("--reward", choices=REWARDS,
                   help=f"paper: -sum_v (S_v - T_v)^2; time: -1 per iteration {_both('reward')}")
    p.add_argument("--q-init", choices=INITIAL_VALUES,
                   help=f"the table's start: zero, or pessimistic (below any return, so no untried action is ever "
                        f"greedy; needs gamma < 1) {_both('q_init')}")
    p.add_argument("--random-starts", type=cli.probability,
                   help=f"fraction of episodes started from a uniformly random composition {_both('random_starts')}")
    p.add_argument("--mask-noops", action=argparse.BooleanOptionalAction,
                   help=f"leave Stay in an empty cell out of the choices, in training and acting "
                        f"{_both('mask_noops')}")
    p.add_argument("--plan-moves", action=argparse.BooleanOptionalAction,
                   help=f"recompute the written table's move values from its Stay values (shortest walks inside a "
                        f"row group), so no greedy walk of moves loops; needs --reward time {_both('plan_moves')}")
    p.add_argument("--symmetric", action=argparse.BooleanOptionalAction,
                   help=f"tie the table over the task's symmetries (graph automorphisms that keep the rates and "
                        f"the target): each update is written to every mirror image {_both('symmetric')}")
    p.add_argument("--commit-stays", action=argparse.BooleanOptionalAction,
                   help=f"repeat a Stay that leaves F unchanged until F changes, with one update for the run "
                        f"{_both('commit_stays')}; with --algo ppo, a Stay that moves nobody until one leaves "
                        f"(default: off)")
    p.add_argument("--seed", type=cli.non_negative_int, default=_PAPER.seed, help="seed of the run's generator")
    p.add_argument("--out", type=Path, required=True, metavar="PATH",
                   help=f"policy file to write (.npz), checked before training; {files.FOLDERS_CREATED}")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint")
    start.add_argument("--fresh", action="store_true",
                       help="start afresh although OUT's checkpoint exists: the run replaces it (without --resume "
                            "or --fresh a checkpoint there is an error)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--curve", type=Path, metavar="FILE.csv",
                   help="write a learning curve: the greedy policy's test figures every --curve-every episodes")
    p.add_argument("--curve-every", type=cli.positive_int, metavar="K",
                   help="episodes between the curve's points (default: a twentieth of the episodes)")
    p.add_argument("--curve-runs", type=cli.positive_int, default=300, help="test runs per curve point")
    p.add_argument("--plot", action="store_true", help="also draw the curve as FILE.png (needs --curve)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object {steps, episodes, seconds, steps_per_second, out} last")
    net = p.add_argument_group("network leader (--algo ppo)")
    ppo = PPOConfig()
    net.add_argument("--mix", type=cli.grid_settings, default=[], metavar="RxC:N[,RxC:N...]",
                     help="more settings the network trains on beside --grid and --agents, in turn")
    net.add_argument("--envs", type=cli.positive_int, default=ppo.envs, help="episodes stepped in parallel")
    net.add_argument("--rollout", type=cli.positive_int, default=ppo.rollout, help="steps per episode per update")
    net.add_argument("--updates", type=cli.positive_int, default=ppo.updates, help="PPO updates in all")
    net.add_argument("--epochs", type=cli.positive_int, default=ppo.epochs, help="passes over an update's samples")
    net.add_argument("--minibatches", type=cli.positive_int, default=ppo.minibatches, help="minibatches per pass")
    net.add_argument("--hidden", type=cli.positive_int, default=NetworkConfig.hidden, help="hidden width H")
    net.add_argument("--rounds", type=cli.positive_int, default=NetworkConfig.rounds,
                     help="rounds of message passing")
    net.add_argument("--fields", action="store_true",
                     help="add the distance fields to the inputs (robotherd.learning.neural.network)")
    net.add_argument("--destinations", action="store_true",
                     help="score every vertex as the cell to Stay at next, each action taking the destinations it "
                          "heads for (robotherd.learning.neural.network)")
    net.add_argument("--learning-rate", type=cli.positive_float, default=ppo.learning_rate,
                     help="Adam's step size at the start (falls linearly to 0)")
    net.add_argument("--gae-lambda", type=cli.probability, default=ppo.gae_lambda,
                     help="lambda of the advantage estimate (GAE: 0 one-step TD, 1 the Monte Carlo return)")
    net.add_argument("--clip", type=cli.positive_float, default=ppo.clip,
                     help="eps of PPO's clipped surrogate: the probability ratio is clipped to [1 - eps, 1 + eps]")
    net.add_argument("--entropy", type=cli.probability, default=ppo.entropy, help="entropy bonus")
    net.add_argument("--value-coef", type=cli.positive_float, default=ppo.value_coef,
                     help="weight of the value loss beside the policy's (the two heads share the network's rounds)")
    net.add_argument("--max-grad-norm", type=cli.positive_float, default=ppo.max_grad_norm,
                     help="the loss's gradient is scaled down to this global norm where it is longer")
    net.add_argument("--shaping", type=cli.probability, default=ppo.shaping,
                     help="k in [0, 1] of the potential -k P the reward is shaped by (0: none; shaping keeps the "
                          "optimal policies)")
    net.add_argument("--potential", choices=POTENTIALS, default=ppo.potential,
                     help="P of --shaping: tv, the total variation to the target, or transport, the robots' share "
                          "times the moves still to make (robotherd.learning.neural.env_jax)")
    net.add_argument("--near-starts", type=cli.probability, default=ppo.near_starts,
                     help="share of the episodes started near their target (each robot of the target's counts moved "
                          "to a random cell with probability up to 0.25), beside the uniform starts")
    return p


def _target(text: str) -> list[float] | str:
    """``any`` or a list of fractions (:func:`robotherd.cli.fraction_list`)."""
    if text.strip().lower() == "any":
        return "any"
    try:
        return cli.fraction_list(text)
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"{error}, nor 'any'") from None


def _refuse_beside_checkpoint(args: argparse.Namespace, checkpoint: Path) -> None:
    """A run beside a stopped one's checkpoint needs --resume or --fresh (module docstring)."""
    if not args.resume and not args.fresh and checkpoint.exists():
        raise ValueError(f"{str(checkpoint)!r} holds a stopped run of --out {str(args.out)!r}: continue it with "
                         f"--resume, or start afresh and replace it with --fresh")


def _main_network(args) -> int:
    """``--algo ppo``: train a network leader (module docstring)."""
    from robotherd.learning.neural import train as neural  # the neural extra: imports jax and optax

    given = [name for name in _TUNABLE
             if name not in ("max_iterations", "gamma", "commit_stays") and getattr(args, name) is not None]
    if given or args.model != "dtmc" or args.recipe != "paper":
        what = f"--{given[0].replace('_', '-')}" if given else "--model" if args.model != "dtmc" else "--recipe"
        raise ValueError(f"{what} is for the tabular algorithms; --algo ppo takes the network options")
    if args.target != "any":
        raise ValueError("--algo ppo trains one network for any target: give --target any")
    graph = grid(*args.grid)
    m = graph.n_vertices
    # the network's default start only (it trains from every start): the paper's on 2x2, else all in vertex 0
    initial = cli.as_fractions(args.initial, args.agents, "--initial") if args.initial is not None else \
        PAPER_INITIAL if m == 4 else (1.0,) + (0.0,) * (m - 1)
    task = HerdingTask(graph, args.beta, args.agents, tuple(initial), default_target(m, args.agents), args.D,
                       args.mu, args.exact, args.tv)
    settings = [neural.Setting(graph, (args.agents,))] + [neural.Setting(grid(*shape), (n,)) for shape, n in args.mix]
    config = PPOConfig(envs=args.envs, rollout=args.rollout, updates=args.updates, epochs=args.epochs,
                       minibatches=args.minibatches, learning_rate=args.learning_rate,
                       gamma=PPOConfig.gamma if args.gamma is None else args.gamma, gae_lambda=args.gae_lambda,
                       clip=args.clip, entropy=args.entropy, value_coef=args.value_coef,
                       max_grad_norm=args.max_grad_norm, shaping=args.shaping,
                       potential=args.potential, near_starts=args.near_starts, commit_stays=bool(args.commit_stays),
                       seed=args.seed)
    network_config = NetworkConfig(args.hidden, args.rounds, args.fields, args.destinations)
    files.check_output(args.out, "--out", (".npz",))
    if args.curve is not None:
        files.check_output(args.curve, "--curve", (".csv",))
    elif args.plot:
        raise ValueError("--plot draws the learning curve: give --curve FILE.csv too")
    checkpoint = checkpoint_path(args.out)
    files.check_output(checkpoint, "the checkpoint of --out", (".npz",))
    with files.exclusive(args.out, "--out"):  # held to the end: no other run writes or removes OUT's files
        _refuse_beside_checkpoint(args, checkpoint)
        # a refused setting or checkpoint exits here, before the bar shows
        training = neural.start_training(task, settings, network_config, config, args.max_iterations or MAX_STEPS,
                                         checkpoint if args.resume else None)
        return _train_network(args, training, checkpoint)


def _train_network(args: argparse.Namespace, training, checkpoint: Path) -> int:
    """The run of :func:`_main_network` once its options are checked, its start made and ``--out`` held."""
    from robotherd.learning.neural import train as neural  # the neural extra: imports jax and optax

    task, config = training.task, training.config
    per_call = min(config.updates_per_call, config.updates)
    with cli.deferred_interrupts() as received, cli.progress(config.updates, "update", "ppo", args.quiet,
                                                             training.state.calls * per_call) as bar:
        def progress(done: int, point) -> bool:
            bar.set_postfix_str(f"episodes {point.mean_length:.1f} long, {100 * point.success_rate:.1f}% reached, "
                                f"{point.steps / point.seconds / 1e3:.1f} k steps/s", refresh=False)
            bar.update(done - bar.n)
            return received() is not None

        network, result = training.run(progress)
        bar.close()
    if not result.finished:
        kept = files.write_kept(checkpoint, training.save_checkpoint, "the checkpoint")
        print(f"{PROG}: {signal.Signals(received()).name}: stopped after update {training.state.calls * per_call}/"
              f"{config.updates}; checkpoint {kept}; rerun with --resume to continue", file=sys.stderr)
        return cli.interrupt_status(received())
    files.write_kept(args.out, lambda path: save_network(path, network), "the network")
    if args.resume or args.fresh:  # the checkpoint it continued or replaced: no other run's (the lock)
        checkpoint.unlink(missing_ok=True)
    if args.curve is not None:
        files.atomic_write(args.curve, neural.curve_csv(result.curve))
        if args.plot:
            end = "exact targets" if task.exact else f"TV <= {task.tv:g}" if task.tv is not None else \
                f"MSE < {task.mu:g}"
            shapes = ", ".join(f"{s.graph.shape[0]}x{s.graph.shape[1]} N={s.n_agents[0]}" for s in training.settings)
            title = f"ppo, {shapes}, beta={task.beta}, {end}, targets g/{task.D}; {config.envs} episodes in parallel"
            ended = [p for p in result.curve if p.mean_length > 0]  # a call in which no episode ended has no length
            figure = plot_png(([p.steps for p in ended], [p.mean_length for p in ended]),
                              ([p.steps for p in result.curve], [p.success_rate for p in result.curve]), title, None,
                              "environment steps", ("mean iterations per episode", "reached (%)"),
                              "episodes ended (sampled policy)")
            files.atomic_write(args.curve.with_suffix(".png"), figure)
    rate = result.steps / max(result.seconds, 1e-9)
    print(f"ppo: {config.updates} updates, {result.steps} steps in {result.seconds:.1f} s ({rate / 1e3:.1f} k "
          f"steps/s); wrote {args.out}")
    if args.json:
        print(json.dumps({"steps": result.steps, "seconds": round(result.seconds, 3),
                          "steps_per_second": round(rate, 1), "out": str(args.out)}))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.algo in NETWORK_ALGORITHMS:
        return _main_network(args)
    network = [name for name in _NETWORK_OPTIONS if getattr(args, name) != parser.get_default(name)]
    if network:
        raise ValueError(f"--{network[0].replace('_', '-')} is for --algo ppo; --algo {args.algo} takes the tabular "
                         f"options")
    goals = args.target == "any"
    distributions = {"--initial": args.initial} | ({} if goals else {"--target": args.target})
    fractions = {option: cli.as_fractions(values, args.agents, option) for option, values in cli.grid_fractions(
        args.grid, distributions, {"--initial": PAPER_INITIAL, "--target": PAPER_TARGET}).items()}
    task = HerdingTask(grid(*args.grid), args.beta, args.agents, tuple(fractions["--initial"]),
                       default_target(args.grid[0] * args.grid[1], args.agents) if goals else
                       tuple(fractions["--target"]), args.D, args.mu, args.exact, args.tv)
    given = {name: getattr(args, name) for name in _TUNABLE if getattr(args, name) is not None}
    if goals:
        given = GOAL_SETTINGS | given
    config = recipe_config(args.recipe, algo=args.algo, seed=args.seed, model=args.model, **given)
    if args.plot and args.curve is None:
        raise ValueError("--plot draws the learning curve: give --curve FILE.csv too")
    if goals and args.curve is not None:
        raise ValueError("--curve follows one target; with --target any measure the policy with "
                         "python -m robotherd.evaluate --pairs")
    files.check_output(args.out, "--out", (".npz",))
    if args.curve is not None:
        files.check_output(args.curve, "--curve", (".csv",))
        check_runs(args.curve_runs, "--curve-runs")
        if args.plot:
            files.check_output(args.curve.with_suffix(".png"), "--plot's figure", (".png",))
    files.check_output(checkpoint_path(args.out), "the checkpoint of --out", (".npz",))
    with files.exclusive(args.out, "--out"):  # held to the end: no other run writes or removes OUT's files
        return _train(args, task, config, goals)


def _train(args: argparse.Namespace, task: HerdingTask, config, goals: bool) -> int:
    """The run of :func:`main` once its options are checked and ``--out`` is held."""
    trainer = train_goals if goals else train
    checkpoint = checkpoint_path(args.out)
    _refuse_beside_checkpoint(args, checkpoint)
    # the table is checked against its size limit and made before the progress bar shows
    if args.resume:
        state = load_checkpoint(checkpoint, task, config, goals)
    else:  # refused settings exit here, before the bar shows
        state = new_goal_state(task, config) if goals else new_state(task, config)
    # The handlers are in place before the bar shows: once "episode" is on stderr, a signal is a clean stop.
    with cli.deferred_interrupts() as received, cli.progress(config.episodes, "episode", config.algo, args.quiet,
                                                             state.episode) as bar:
        def progress(p: TrainProgress) -> bool:
            bar.set_postfix_str(f"recent length {p.recent_length:.1f}, {p.steps_per_second / 1e6:.2f} M steps/s",
                                refresh=False)
            bar.update(p.episode - bar.n)
            return received() is not None

        if args.curve is None:
            result = trainer(task, config, progress=progress, state=state)
        else:
            every = args.curve_every or max(1, config.episodes // 20)
            points = []
            while True:
                episode = state.episode if state else 0
                result = train(task, config, progress=progress, state=state, until=(episode // every + 1) * every)
                state = result.state
                if received() is not None:
                    break
                points.append(curve_point(result, task, config.mask_noops, args.curve_runs))
                if result.finished:
                    break
        bar.close()

        def keep_checkpoint(why: str) -> str:
            kept = files.write_kept(checkpoint,
                                    lambda path: save_checkpoint(path, result.state, task, config, goals),
                                    "the checkpoint")  # raises WriteFailed, naming where, if it cannot
            return f"{why}; checkpoint {kept}; rerun with --resume to continue"

        if not result.finished:
            name = signal.Signals(received()).name
            print(f"{PROG}: {keep_checkpoint(f'{name}: stopped after episode {result.episodes}/{config.episodes}')}",
                  file=sys.stderr)
            return cli.interrupt_status(received())
        training = config.to_dict() | {
            "recipe": args.recipe,
            "steps": result.steps,
            "seconds": round(result.seconds, 3),
            "mean_length_last_100": float(result.lengths[-100:].mean()),
        }
        try:
            save_policy(args.out, result.q, task, config.algo, training, goal_conditioned=goals)
        except OSError as error:
            raise files.WriteFailed(keep_checkpoint(f"cannot write {str(args.out)!r} ({error.strerror or error}); "
                                                    f"the trained table is kept")) from None
        if args.resume or args.fresh:  # the checkpoint it continued or replaced: no other run's (the lock)
            checkpoint.unlink(missing_ok=True)
    if args.curve is not None and result.finished:
        write_curve(args.curve, points)
        if args.plot:
            from robotherd.judge.optimum import solve  # scipy.sparse: only --plot's optimum line uses it

            optimum = solve(task).expected_iterations if task.n_agents <= 30 else None
            end = "exact target" if task.exact else f"MSE < {task.mu:g}"
            title = (f"{config.algo}, recipe {args.recipe}, N={task.n_agents}, beta={task.beta}, D={task.D}, {end}; "
                     f"{args.curve_runs} test runs per point")
            files.atomic_write(args.curve.with_suffix(".png"), curve_png(points, title, optimum))
    summary = {"steps": result.steps, "episodes": result.episodes, "seconds": round(result.seconds, 4),
               "steps_per_second": round(result.steps_per_second, 1), "out": str(args.out)}
    print(f"{config.algo}: {result.episodes} episodes, {result.steps} steps in {result.seconds:.2f} s "
          f"({result.steps_per_second / 1e6:.2f} M steps/s); wrote {args.out}")
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    cli.finish(cli.run(main, PROG))
