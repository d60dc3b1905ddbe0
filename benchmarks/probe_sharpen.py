"""Does a trained network's greedy leader gain from more PPO with no entropy bonus? A fine-tuning probe.

Usage: .venv/bin/python benchmarks/probe_sharpen.py --network NET --out OUT.npz [--updates 50]
       [--learning-rate 2e-4] [--entropy 0] [--seed 1]

PPO trains the stochastic policy ``softmax(logit)`` with an entropy bonus ``c_H H(pi)`` (``c_H = 0.01`` in every
shipped network), while the networks are judged greedily. The sampled policy is some 10% slower than the greedy
one (``neural-mixed-tv`` on 4x4 N=20: 1.134x the heuristic sampled, 1.019x planned), so the advantages PPO ranks
actions by are those of a noisy continuation, not of the greedy leader that is judged. This probe continues
NET's own training (its learner's settings and training setting, from its metadata) from its parameters, with a
fresh Adam, ``--updates`` more updates at ``--learning-rate`` (falling to 0) and the bonus ``--entropy``: as the
policy sharpens, the returns it samples approach the greedy leader's. Judge the result beside NET on the same
runs: ``python benchmarks/bench_big_grids.py --networks NET,OUT.npz --settings 4x4:20``.
"""

import argparse
import dataclasses
import time

import jax.numpy as jnp

from robotherd import cli
from robotherd.chain.graph import from_adjacency, grid
from robotherd.learning.neural.config import PPOConfig
from robotherd.learning.neural.files import Network, load_network, save_network
from robotherd.learning.neural.ppo import new_state
from robotherd.learning.neural.train import Setting, start_training
from robotherd.learning.policy import resolve_policy


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--network", required=True, help="the trained network (a path or a shipped name)")
    parser.add_argument("--out", required=True, help="where the fine-tuned network goes (.npz)")
    parser.add_argument("--updates", type=cli.positive_int, default=50, help="PPO updates of the fine-tuning")
    parser.add_argument("--learning-rate", type=cli.positive_float, default=2e-4, help="Adam's first step size")
    parser.add_argument("--entropy", type=cli.non_negative_float, default=0.0, help="the entropy bonus c_H")
    parser.add_argument("--seed", type=cli.non_negative_int, default=1, help="seed of the fine-tuning's episodes")
    args = parser.parse_args()
    net = load_network(resolve_policy(args.network))
    record = net.metadata["training"]
    fields = {f.name for f in dataclasses.fields(PPOConfig)}
    config = dataclasses.replace(PPOConfig(**{k: v for k, v in record.items() if k in fields}),
                                 updates=args.updates, learning_rate=args.learning_rate, entropy=args.entropy,
                                 seed=args.seed)
    settings = [Setting(grid(*s["graph"]["shape"]) if s["graph"]["shape"] else from_adjacency(s["graph"]["adjacency"]),
                        tuple(s["n_agents"])) for s in record["settings"]]
    training = start_training(net.task, settings, net.config, config, record["max_steps"])
    fresh = new_state(training.chains, net.config, config)
    # NET's parameters with a fresh Adam: its zero moments fit any parameters of these shapes
    training.state = dataclasses.replace(fresh, params={k: jnp.asarray(v) for k, v in net.params.items()})
    start = time.perf_counter()

    def progress(done: int, point) -> bool:
        print(f"update {done}/{config.updates}: sampled episodes {point.mean_length:.1f} long, "
              f"{100 * point.success_rate:.1f}% reached, {time.perf_counter() - start:.0f} s", flush=True)
        return False

    tuned, result = training.run(progress)
    metadata = dict(tuned.metadata, fine_tuned_from={"network": str(args.network), "training": record})
    save_network(args.out, Network(tuned.params, tuned.config, tuned.task, metadata))
    print(f"wrote {args.out}: {result.steps} steps in {result.seconds:.0f} s")


if __name__ == "__main__":
    main()
