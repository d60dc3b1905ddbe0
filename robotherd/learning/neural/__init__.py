"""A neural leader: one goal-conditioned graph network for any graph, swarm size and target (issue 20).

* :mod:`.env_jax`: the count chain stepped in JAX, batched, for training;
* :mod:`.network`: the message-passing policy and value network;
* :mod:`.walks`: the acting leader's walks of moves planned, so that none cycles;
* :mod:`.ppo`: the learner (PPO with action masks, the whole update loop compiled);
* :mod:`.rollouts`: the network's Monte Carlo test runs, batched in JAX (grids whose tables do not fit);
* :mod:`.checkpoint`: a stopped run's state written beside the network file and read back by ``train --resume``;
* :mod:`.files`: network files (arrays plus metadata JSON, read with ``allow_pickle=False``) and the network as a
  leader (:class:`robotherd.learning.neural.files.Network`).

JAX is the optional extra ``neural`` and is imported only where a function runs it.
"""
