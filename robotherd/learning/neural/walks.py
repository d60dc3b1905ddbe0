"""A network leader's walks of moves made acyclic: the greedy network with its move cycles replaced by shortest
walks to a cell where it Stays.

Why
    A move changes no count. While the leader walks, the counts ``n`` and the target stay the same and only its
    vertex changes, so at fixed ``(n, T)`` the greedy network is a map ``next(v)`` on the vertices: Stay is a fixed
    point, a move goes to a neighbour. Where that map has a cycle of moves, a greedy leader that enters it never
    Stays again, so it never changes a count: the run is trapped (:mod:`robotherd.learning.neural.rollouts` stops
    such runs; the exact evaluation counts them in ``P(T <= cap) < 1``). A network trained with a sampled policy
    has such cycles at some states it rarely met, and they carry its worst ratios. The tabular leaders have the
    same problem and :mod:`robotherd.learning.planning` solves it from their Stay values; a network's logits are
    not values, so the rule here uses only its greedy choices and their order.

The rule, at one ``(n, T)``, with ``greedy(v)`` the network's greedy action with the leader at ``v`` (the largest
masked logit, the lowest action on a tie) and ``d`` the graph's move distance
(:attr:`robotherd.chain.graph.Graph.shortest_paths`):

* The *exits* ``X`` are the vertices where ``greedy(v)`` is Stay (each holds followers: Stay on an empty cell is
  masked). If there is none, ``X`` is the one occupied vertex where the network's policy gives Stay the most
  probability, ``argmax_v softmax(logit(v))_Stay`` (the lowest vertex on a tie), and the leader Stays there.
* A vertex is *kept* if its greedy walk ``v, next(v), next(next(v)), ...`` reaches an exit: it acts as the network
  does. Every vertex of a kept walk is kept.
* Any other vertex (its walk ends in a cycle of moves) takes, among its moves to a neighbour ``u`` with ``d(u, X)
  < d(v, X)`` (there is one: the graph is strongly connected), the one of largest logit.

So the walk from any vertex ends with a Stay at an exit after at most M - 1 moves: along the replaced vertices
``d(., X)`` falls by one each move, and a kept vertex is followed to its exit. The leader's action depends on
``(n, v, T)`` only, so the planned leader is a stationary policy the exact evaluation reads as it reads the greedy
network. Where the greedy network has no cycle of moves at ``(n, T)`` it is unchanged there.

The functions take the array module ``xp`` (``numpy`` or ``jax.numpy``), as :mod:`.network` does, so that the
numpy leader and the JAX test runs plan the same walks.
"""

from __future__ import annotations

import numpy as np

__all__ = ["walk_actions"]


def walk_actions(logits, move, dist, stay: int, xp=np):
    """``(B, M)`` int: the planned action (module docstring) at each of B count states and every leader vertex.

    Args:
        logits: ``(B, M, A)`` masked logits (:func:`robotherd.learning.neural.network.apply`, ``-1e9`` outside
            ``A_v``), row ``b`` the leader at each vertex of the same counts and target.
        move: ``(M, A)`` int, :attr:`robotherd.chain.graph.Graph.move`.
        dist: ``(M, M)`` int, the move distances (:attr:`robotherd.chain.graph.Graph.shortest_paths`).
        stay: the Stay action's index.
        xp: ``numpy`` or ``jax.numpy``.
    """
    b, m, _ = logits.shape
    vertices = xp.arange(m)
    greedy = xp.argmax(logits, axis=2)
    is_stay = greedy == stay
    top = logits.max(axis=2, keepdims=True)
    log_stay = logits[:, :, stay] - (top[:, :, 0] + xp.log(xp.exp(logits - top).sum(axis=2)))
    occupied = logits[:, :, stay] > -1e8
    fallback = xp.argmax(xp.where(occupied, log_stay, -xp.inf), axis=1)  # (B,), used where no vertex Stays
    exits = is_stay | (~is_stay.any(axis=1, keepdims=True) & (vertices[None, :] == fallback[:, None]))
    following = xp.where(exits, vertices[None, :], move[vertices[None, :], greedy])
    for _ in range(max(int(np.ceil(np.log2(m))), 0) + 1):  # pointer doubling: following^(2^k), 2^k >= M
        following = xp.take_along_axis(following, following, axis=1)
    kept = xp.take_along_axis(exits, following, axis=1)
    to_exit = xp.where(exits[:, None, :], dist[None, :, :], m).min(axis=2)  # (B, M): d(v, X)
    closer = xp.take_along_axis(to_exit, move.reshape(1, -1).repeat(b, axis=0), axis=1).reshape(b, m, -1) \
        < to_exit[:, :, None]
    closer = closer & (xp.arange(move.shape[1]) != stay)[None, None, :] & (logits > -1e8)
    replaced = xp.argmax(xp.where(closer, logits, -xp.inf), axis=2)
    return xp.where(exits, stay, xp.where(kept, greedy, replaced))
