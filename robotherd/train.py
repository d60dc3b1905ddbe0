"""Train a herding policy with SARSA or Q-learning and write it as a policy file.

``python -m robotherd.train --algo sarsa --agents 100 --beta 0.1 --D 10 --mu 0.0025 --out policies/x.npz``

``--model meanfield`` trains on the deterministic mean-field model instead of the DTMC (the policy file records
``model`` in its training settings); the policy is still for the count-based chain and evaluates on it.

A progress line on stderr (episodes, mean length of the last 100 episodes, steps/s) updates twice a second.
SIGINT (Ctrl-C) or SIGTERM stops at the next episode boundary, writes ``x.checkpoint.npz`` next to ``--out`` and
exits with status 128 + the signal number (130, 143) and no traceback; the same command with ``--resume``
continues it and ends with exactly the table an uninterrupted run gives. A finished run removes its checkpoint.
``--out`` is checked before training (:func:`robotherd.files.check_output`); if the policy cannot be written after
training all the same, the finished run is kept as the checkpoint (``--resume`` then only writes the policy), or,
where that fails too, under :func:`robotherd.files.kept_path`, and the exit status is 74.
"""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from robotherd import cli, files
from robotherd.graph import grid
from robotherd.policy import save_policy
from robotherd.tabular import (ALGORITHMS, DYNAMICS, EPSILON_DECAYS, TrainConfig, TrainProgress, checkpoint_path,
                               load_checkpoint, new_state, save_checkpoint, train)
from robotherd.task import PAPER_INITIAL, PAPER_TARGET, HerdingTask

__all__ = ["main"]

PROG = "python -m robotherd.train"
_DEFAULTS = TrainConfig()


def _parser() -> cli.ArgumentParser:
    p = cli.ArgumentParser(
        prog=PROG,
        description="Train a leader's herding policy on the count-based swarm with tabular SARSA (paper eq. 8) or "
                    "Q-learning (eq. 9), epsilon-greedy, and write it as a policy file.",
        epilog="Ctrl-C or SIGTERM writes OUT's checkpoint (x.npz -> x.checkpoint.npz) and exits with status 130 or "
               "143; rerun the same command with --resume to continue it exactly. Bad values exit with status 2; a policy "
               "that cannot be written after training exits with 74 and is kept as the checkpoint.",
    )
    p.add_argument("--algo", choices=ALGORITHMS, required=True, help="the TD update rule")
    p.add_argument("--model", choices=DYNAMICS, default=_DEFAULTS.model,
                   help="dynamics to train on: dtmc, the count-based chain with sampled repulsion, or meanfield, "
                        "its deterministic mean-field limit (paper eq. 6) on the fractions")
    p.add_argument("--agents", type=cli.positive_int, default=100, metavar="N", help="number of followers N")
    p.add_argument("--beta", type=cli.positive_float, default=0.1,
                   help="repulsion rate per edge (probability per step a follower moves to each neighbour)")
    p.add_argument("--D", type=cli.positive_int, default=10, help="discretization levels of each fraction")
    end = p.add_mutually_exclusive_group()
    end.add_argument("--mu", type=cli.positive_float, default=0.0025, help="an episode ends when MSE < MU")
    end.add_argument("--exact", action="store_true", help="an episode ends on the exact target counts N*T instead")
    p.add_argument("--grid", type=cli.grid_shape, default=(2, 2), metavar="ROWSxCOLS", help="the grid graph")
    p.add_argument("--initial", type=cli.fraction_list, default=list(PAPER_INITIAL), metavar="F0,F1,...",
                   help="start fractions per vertex (whole at N)")
    p.add_argument("--target", type=cli.fraction_list, default=list(PAPER_TARGET), metavar="T0,T1,...",
                   help="target fractions per vertex")
    p.add_argument("--episodes", type=cli.positive_int, default=_DEFAULTS.episodes, help="training episodes")
    p.add_argument("--max-iterations", type=cli.positive_int, default=_DEFAULTS.max_iterations,
                   help="iterations per episode at most")
    p.add_argument("--alpha", type=cli.probability, default=_DEFAULTS.alpha, help="learning rate")
    p.add_argument("--gamma", type=cli.probability, default=_DEFAULTS.gamma, help="discount factor")
    p.add_argument("--epsilon", type=cli.probability, default=_DEFAULTS.epsilon,
                   help="exploration probability (of the first episode, when decaying)")
    p.add_argument("--epsilon-decay", choices=EPSILON_DECAYS, default=_DEFAULTS.epsilon_decay,
                   help="decay of epsilon over the episodes, to --epsilon-min at the last")
    p.add_argument("--epsilon-min", type=cli.probability, default=_DEFAULTS.epsilon_min,
                   help="epsilon of the last episode when decaying")
    p.add_argument("--seed", type=cli.non_negative_int, default=_DEFAULTS.seed, help="seed of the run's generator")
    p.add_argument("--out", type=Path, required=True, metavar="PATH",
                   help=f"policy file to write (.npz), checked before training; {files.FOLDERS_CREATED}")
    p.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object {steps, episodes, seconds, steps_per_second, out} last")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    task = HerdingTask(grid(*args.grid), args.beta, args.agents, tuple(args.initial), tuple(args.target), args.D,
                       args.mu, args.exact)
    config = TrainConfig(args.algo, args.alpha, args.gamma, args.epsilon, args.epsilon_decay, args.epsilon_min,
                         args.episodes, args.max_iterations, args.seed, args.model)
    files.check_output(args.out, "--out", (".npz",))
    checkpoint = checkpoint_path(args.out)
    # the table is checked against its size limit and made before the progress bar shows
    state = load_checkpoint(checkpoint, task, config) if args.resume else new_state(task, config)
    # The handlers are in place before the bar shows: once "episode" is on stderr, a signal is a clean stop.
    with cli.deferred_interrupts() as received, cli.progress(config.episodes, "episode", config.algo, args.quiet,
                                                             state.episode) as bar:
        def progress(p: TrainProgress) -> bool:
            bar.set_postfix_str(f"recent length {p.recent_length:.1f}, {p.steps_per_second / 1e6:.2f} M steps/s",
                                refresh=False)
            bar.update(p.episode - bar.n)
            return received() is not None

        result = train(task, config, progress=progress, state=state)
        bar.close()

        def keep_checkpoint(why: str) -> str:
            kept = files.write_kept(checkpoint, lambda path: save_checkpoint(path, result.state, task, config),
                                    "the checkpoint")  # raises WriteFailed, naming where, if it cannot
            return f"{why}; checkpoint {kept}; rerun with --resume to continue"

        if not result.finished:
            name = signal.Signals(received()).name
            print(f"{PROG}: {keep_checkpoint(f'{name}: stopped after episode {result.episodes}/{config.episodes}')}",
                  file=sys.stderr)
            return cli.interrupt_status(received())
        training = config.to_dict() | {
            "steps": result.steps,
            "seconds": round(result.seconds, 3),
            "mean_length_last_100": float(result.lengths[-100:].mean()),
        }
        try:
            save_policy(args.out, result.q, task, config.algo, training)
        except OSError as error:
            raise files.WriteFailed(keep_checkpoint(f"cannot write {str(args.out)!r} ({error.strerror or error}); "
                                                    f"the trained table is kept")) from None
        checkpoint.unlink(missing_ok=True)
    summary = {"steps": result.steps, "episodes": result.episodes, "seconds": round(result.seconds, 4),
               "steps_per_second": round(result.steps_per_second, 1), "out": str(args.out)}
    print(f"{config.algo}: {result.episodes} episodes, {result.steps} steps in {result.seconds:.2f} s "
          f"({result.steps_per_second / 1e6:.2f} M steps/s); wrote {args.out}")
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main, PROG))
