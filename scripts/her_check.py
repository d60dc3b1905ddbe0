"""Hindsight experience replay on ``robotherd/HerdingGoal-v0`` with stable-baselines3 (DQN + ``HerReplayBuffer``).

    pip install stable-baselines3     # with torch (a CPU wheel will do): not in the test extra, too heavy for CI
    python scripts/her_check.py [--steps 30000] [--episodes 200]

Trains DQN with HER (``future`` relabelling, 4 goals per transition) on 10 robots, exact targets drawn at every
reset, episodes of at most 100 iterations, and prints the share of seeded test episodes (seeds 10000...) that reach
their target and their mean length, beside a random leader's (uniform over the available actions). What it shows is
that the env's goal interface is what HER replay buffers call (batched ``compute_reward`` over relabelled goals);
the suite shows the same contract without torch (tests/test_env.py).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN, HerReplayBuffer

import robotherd


def make_env():
    return gym.make(robotherd.GOAL_ENV_ID, n_agents=10, exact=True, max_episode_steps=100)


def success(act, episodes: int) -> tuple[float, float]:
    """Share of the seeded episodes that reach the target, and their mean length (iterations)."""
    env = make_env()
    reached = lengths = 0
    for episode in range(episodes):
        obs, info = env.reset(seed=10_000 + episode)
        for k in range(1, 101):
            obs, _, terminated, truncated, info = env.step(act(obs, info))
            if terminated or truncated:
                break
        reached += terminated
        lengths += k
    return reached / episodes, lengths / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000, help="DQN training steps")
    parser.add_argument("--episodes", type=int, default=200, help="seeded test episodes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = DQN("MultiInputPolicy", make_env(), replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"), learning_starts=1000,
                exploration_fraction=0.3, gamma=0.98, train_freq=4, target_update_interval=1000, seed=0)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    print(f"trained {args.steps} steps in {time.perf_counter() - start:.0f} s")
    rng = np.random.default_rng(0)
    print("HER-DQN: reached %.3f, mean length %.1f" % success(
        lambda obs, info: int(model.predict(obs, deterministic=True)[0]), args.episodes))
    print("random:  reached %.3f, mean length %.1f" % success(
        lambda obs, info: int(rng.choice(np.flatnonzero(info["action_mask"]))), args.episodes))


if __name__ == "__main__":
    main()
