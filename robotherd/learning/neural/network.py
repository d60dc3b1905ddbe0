"""The leader's policy and value network over the graph: per-vertex features, message passing, masked actions.

One network serves every strongly connected graph of :mod:`robotherd.graph`, every swarm size N and every target:
its weights act on one vertex, one edge or one action at a time and are shared by all of them.

Inputs (:func:`features`), with ``s_v = n_v / N`` the follower fractions, ``T_v`` the target's, ``l`` the leader's
vertex, ``deg_v`` the number of neighbours of ``v`` (self-edge left out) and M the number of vertices:

    x_v = [ M s_v, M T_v, M (s_v - T_v), clip(n_v - N T_v, -4, 4) / 4, 1[v = l], 1[n_v = 0], deg_v / 4,
            s_v - T_v,   TV, E, 1[exact], 1 / sqrt(N) ]                                           (F = 12)

The first eight are the vertex's own (fractions scaled by M, so that a uniform swarm reads 1 on any grid; the
excess in robots, which decides an exact target); the last four are the same at every vertex: the total variation
``TV = sum_v |s_v - T_v| / 2``, the distance to the terminal set ``E`` (exact target: ``clip(sum_v max(n_v - N T_v,
0) / 4, 0, 1)``, the misplaced robots; ``TV <= tv``: ``clip(log10(max(TV, 1e-6) / tv), -2, 2) / 2``; ``MSE < mu``:
``clip(log10(MSE / mu), -2, 2) / 2``), whether the target is exact, and ``1 / sqrt(N)``.

With :attr:`NetworkConfig.fields` three *distance fields* follow (F = 15), with ``d(v, u)`` the graph's
shortest-path distance in moves and ``c(v, u) = 1 / (1 + d(v, u))`` its closeness::

    c(l, v),   log(1 + max_u c(v, u) M (s_u - T_u)^+),   log(1 + max_u c(v, u) M (T_u - s_u)^+)

how near the leader is, and the largest surplus and the largest deficit seen from ``v``, each discounted by its
distance. Message passing sees ``L`` moves away and the mean over the whole graph; the fields carry the far side of
a big grid, so that the vertex an action leads to knows whether it is nearer a cell to empty (``c`` is in (0, 1]
on every graph, so the fields read alike on grids bigger than those trained on). They use only the graph and the
fractions the network reads, no model of the swarm.

Network, hidden width H, ``L`` rounds (one set of round weights shared by every round), ``relu(x) = max(x, 0)``,
``norm`` a layer normalization without parameters (``(h - mean h) / sqrt(var h + 1e-5)`` over the H features)::

    h_v^0     = norm(relu(W_e x_v + b_e))
    m_v^k     = (1 / deg_v) sum_{u in N(v)} h_u^k                       (messages along the edges, N(v) no self)
    g^k       = (1 / M) sum_v h_v^k                                     (the whole graph)
    h_v^{k+1} = norm(h_v^k + W_2 relu(W_1 [h_v^k, m_v^k, g^k] + b_1) + b_2)       k = 0 .. L-1

With ``h = h^L``, ``g = g^L``, the leader's action ``a`` taking it to ``u_a = move[l, a]`` (``u_a = l`` for Stay):

    logit_a = w_p . relu(P [h_l, h_{u_a}, g, 1[a = Stay]] + b_p) + c_p     for a in A_l, else -inf
    V       = w_v . relu(Q [h_l, g] + b_v) + c_v

With :attr:`NetworkConfig.destinations` the policy head scores every vertex ``v`` as the cell to Stay at next (the
same weights, ``c(l, v)`` in place of the Stay flag: 1 at ``v = l`` alone) and an action gathers the vertices it
heads for, each split evenly over the moves that start a shortest walk to it (``k_{l,v}`` of them; ``d`` the move
distance, ``u_a = move[l, a]``)::

    z_v     = w_p . relu(P [h_l, h_v, g, c(l, v)] + b_p) + c_p                 for every vertex v
    logit_a = log sum_v w_{l,v,a} exp(z_v),   w_{l,l,Stay} = 1,   w_{l,v,a} = 1 / k_{l,v} if u_a != l and
              d(u_a, v) = d(l, v) - 1, else 0

so ``softmax(logit)`` is the law of the first step towards a destination drawn from ``softmax(z)``: a far cell's
own state reaches the choice directly, not only through the rounds of messages. The parameters are the same.

``A_l`` is the paper's action set at ``l`` (:attr:`robotherd.graph.Graph.valid`: the moves along an edge out of
``l`` and Stay) less Stay on an empty cell, the one action that changes nothing. The policy is
``pi(a | x) = softmax(logit)_a``; the greedy leader takes the largest logit (the lowest action on a tie), and the
leader that acts (:class:`robotherd.learning.neural.files.Network`) replaces the greedy network's cycles of moves
by shortest walks to a cell where it Stays (:mod:`robotherd.learning.neural.walks`).

Every function here takes the array module ``xp`` (``numpy`` or ``jax.numpy``) and uses only operations both
have, so the one definition is trained under JAX (:mod:`.ppo`) and run by numpy when the leader acts (no JAX needed
to use a network). Parameters are a flat ``{name: array}`` dict (:data:`PARAMETERS`), float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotherd.chain.graph import Graph

__all__ = ["FEATURES", "FIELDS", "PARAMETERS", "GraphArrays", "NetworkConfig", "apply", "destination_logits",
           "features", "init_params", "observe"]

FEATURES = 12
"""Features per vertex (the module docstring's ``x_v``) without the distance fields."""
FIELDS = 3
"""Features the distance fields add (:attr:`NetworkConfig.fields`)."""
PARAMETERS = ("encode_w", "encode_b", "round_w1", "round_b1", "round_w2", "round_b2", "policy_w", "policy_b",
              "policy_out_w", "policy_out_b", "value_w", "value_b", "value_out_w", "value_out_b")
"""The parameter names, in order."""


@dataclass(frozen=True)
class NetworkConfig:
    """The network's shape.

    Attributes:
        hidden: H, the width of every vertex's state and of the heads.
        rounds: L, the rounds of message passing (one set of weights for all).
        fields: whether the inputs include the distance fields (module docstring); files written before them have
            none.
        destinations: whether the policy head scores destinations (module docstring) instead of the actions.
    """

    hidden: int = 32
    rounds: int = 2
    fields: bool = False
    destinations: bool = False

    @property
    def features(self) -> int:
        """F, the features per vertex."""
        return FEATURES + FIELDS * self.fields

    def to_dict(self) -> dict:
        """The shape as metadata; ``fields`` and ``destinations`` only where set, so that the records written
        before them still match."""
        return {"hidden": self.hidden, "rounds": self.rounds} | {name: True for name in ("fields", "destinations")
                                                                   if getattr(self, name)}


@dataclass(frozen=True, eq=False)
class GraphArrays:
    """A graph as the arrays the network reads (numpy; :mod:`.ppo` hands them to JAX as they are).

    Attributes:
        move: ``(M, A)`` int32, :attr:`robotherd.graph.Graph.move`.
        valid: ``(M, A)`` bool, :attr:`robotherd.graph.Graph.valid`.
        mean_over_neighbours: ``(M, M)`` float32, ``1 / deg_v`` at ``(v, u)`` for ``u`` in ``N(v)``, else 0:
            ``m_v = sum_u mean_over_neighbours[v, u] h_u``.
        degree: ``(M,)`` float32, ``deg_v``.
        closeness: ``(M, M)`` float32, ``c(v, u) = 1 / (1 + d(v, u))`` (the distance fields').
        toward: ``(M, M, A)`` float32, ``w_{l,v,a}``: the share of destination ``v`` that action ``a`` takes from
            ``l`` (the destination head's, module docstring).
    """

    move: np.ndarray
    valid: np.ndarray
    mean_over_neighbours: np.ndarray
    degree: np.ndarray
    closeness: np.ndarray
    toward: np.ndarray

    @classmethod
    def of(cls, graph: Graph) -> GraphArrays:
        m = graph.n_vertices
        mean = np.zeros((m, m), dtype=np.float32)
        for v, nbrs in enumerate(graph.neighbours):
            mean[v, list(nbrs)] = 1.0 / len(nbrs)
        degree = np.array([len(n) for n in graph.neighbours], dtype=np.float32)
        dist = graph.shortest_paths[0]
        closeness = (1.0 / (1.0 + dist)).astype(np.float32)
        ahead = dist[graph.move] == dist[:, None, :] - 1  # (l, a, v): move a from l starts a shortest walk to v
        toward = np.where(ahead, 1.0 / np.maximum(ahead.sum(axis=1, keepdims=True), 1), 0.0).transpose(0, 2, 1)
        toward[np.arange(m), np.arange(m), graph.stay] = 1.0
        return cls(graph.move.astype(np.int32), np.array(graph.valid), mean, degree, closeness,
                   toward.astype(np.float32))

    @property
    def stay(self) -> int:
        return self.move.shape[1] - 1

    def to(self, xp) -> GraphArrays:
        """The same arrays in the array module ``xp`` (``jax.numpy`` indexes only with its own arrays)."""
        return GraphArrays(*(xp.asarray(a) for a in (self.move, self.valid, self.mean_over_neighbours,
                                                      self.degree, self.closeness, self.toward)))


def init_params(key, config: NetworkConfig) -> dict:
    """Fresh parameters (JAX arrays) from the ``jax.random`` key: LeCun-normal weights (variance ``1 / fan_in``),
    zero biases, the two output layers scaled down (0.01 and 0.1) so that the first policy is near uniform."""
    import jax  # the neural extra, imported where it is needed

    h = config.hidden
    shapes = {"encode_w": (config.features, h), "round_w1": (3 * h, h), "round_w2": (h, h), "policy_w": (3 * h + 1, h),
              "policy_out_w": (h,), "value_w": (2 * h, h), "value_out_w": (h,)}
    scale = {"policy_out_w": 0.01, "value_out_w": 0.1}
    keys = dict(zip(shapes, jax.random.split(key, len(shapes))))
    params = {}
    for name in PARAMETERS:
        if name in shapes:
            fan_in = shapes[name][0]
            params[name] = jax.random.normal(keys[name], shapes[name]) * (scale.get(name, 1.0) / np.sqrt(fan_in))
        else:
            width = () if name.endswith("out_b") else (h,)
            params[name] = jax.numpy.zeros(width)
    return params


def observe(counts, leader, target, n_agents, exact, mu, graph: GraphArrays, xp=np, tv=None, fields=False):
    """``(features, mask)`` of a batch: ``counts`` ``(B, M)``, ``leader`` ``(B,)`` int, ``target`` ``(B, M)``
    fractions, ``n_agents`` ``(B,)``, ``exact`` bool (one for the batch), ``mu`` float, ``tv`` the TV threshold or
    None (the terminal rule: exact, else ``TV <= tv``, else ``MSE < mu``), ``fields`` whether to add the distance
    fields. ``features`` is ``(B, M, F)`` float32 (:func:`features`), ``mask`` ``(B, A)`` bool, the actions ``A_l``
    (module docstring)."""
    x = features(counts, leader, target, n_agents, exact, mu, graph, xp, tv, fields)
    mask = graph.valid[leader]
    here = xp.take_along_axis(counts, leader[:, None], axis=1)[:, 0]
    stay = xp.arange(mask.shape[1]) == graph.stay
    return x, mask & ~(stay[None, :] & (here == 0)[:, None])


def features(counts, leader, target, n_agents, exact, mu, graph: GraphArrays, xp=np, tv=None, fields=False):
    """``(B, M, F)`` float32: the module docstring's ``x_v`` for a batch (arguments of :func:`observe`)."""
    counts = counts.astype(xp.float32)
    n = xp.asarray(n_agents).astype(xp.float32)[:, None]
    target = target.astype(xp.float32)
    m = counts.shape[1]
    s = counts / n
    diff = s - target
    excess = counts - n * target
    leader_here = (xp.arange(m)[None, :] == leader[:, None]).astype(xp.float32)
    variation = 0.5 * xp.abs(diff).sum(axis=1)
    if exact:
        distance = xp.clip(xp.maximum(excess, 0.0).sum(axis=1) / 4.0, 0.0, 1.0)
    elif tv is not None:
        distance = xp.clip(xp.log10(xp.maximum(variation, 1e-6) / tv), -2.0, 2.0) / 2.0
    else:
        mse = (diff * diff).mean(axis=1)
        distance = xp.clip(xp.log10(xp.maximum(mse, 1e-12) / mu), -2.0, 2.0) / 2.0
    ones = xp.ones_like(s)
    local = [m * s, m * target, m * diff, xp.clip(excess, -4.0, 4.0) / 4.0, leader_here,
             (counts == 0).astype(xp.float32), ones * (graph.degree[None, :] / 4.0), diff]
    shared = [variation, distance, xp.full(variation.shape, float(exact), dtype=xp.float32), 1.0 / xp.sqrt(n[:, 0])]
    columns = local + [ones * g[:, None] for g in shared]
    if fields:
        near = graph.closeness[None, :, :]  # (1, M, M): c(v, u)
        surplus = (near * (m * xp.maximum(diff, 0.0))[:, None, :]).max(axis=2)
        deficit = (near * (m * xp.maximum(-diff, 0.0))[:, None, :]).max(axis=2)
        columns += [graph.closeness[leader], xp.log1p(surplus), xp.log1p(deficit)]
    return xp.stack(columns, axis=2).astype(xp.float32)


def _norm(h, xp):
    mean = h.mean(axis=-1, keepdims=True)
    var = ((h - mean) ** 2).mean(axis=-1, keepdims=True)
    return (h - mean) / xp.sqrt(var + 1e-5)


def _relu(x, xp):
    return xp.maximum(x, 0.0)


def destination_logits(scores, leader, graph: GraphArrays, xp=np):
    """``(B, A)`` logits of the actions from the leader's vertices ``leader`` ``(B,)`` given the destinations'
    scores ``z`` ``(B, M)``: ``log sum_v w_{l,v,a} exp(z_v)`` (module docstring; computed from ``exp(z - max z)``,
    and an action that heads for no vertex, off the graph, gets a finite ``log 1e-30 + max z``)."""
    top = scores.max(axis=1, keepdims=True)
    share = xp.einsum("bv,bva->ba", xp.exp(scores - top), graph.toward[leader])
    return xp.log(xp.maximum(share, 1e-30)) + top


def apply(params: dict, x, mask, leader, config: NetworkConfig, graph: GraphArrays, xp=np):
    """``(logits, value)``: ``(B, A)`` masked logits (``-1e9`` outside the mask) and ``(B,)`` values of the
    batch ``x`` ``(B, M, F)``, ``mask`` ``(B, A)``, ``leader`` ``(B,)`` (module docstring)."""
    p = params
    m = x.shape[1]
    h = _norm(_relu(x @ p["encode_w"] + p["encode_b"], xp), xp)  # (B, M, H)
    for _ in range(config.rounds):
        messages = xp.einsum("vu,buh->bvh", graph.mean_over_neighbours, h)
        whole = xp.broadcast_to(h.mean(axis=1, keepdims=True), h.shape)
        hidden = _relu(xp.concatenate([h, messages, whole], axis=2) @ p["round_w1"] + p["round_b1"], xp)
        h = _norm(h + hidden @ p["round_w2"] + p["round_b2"], xp)
    whole = h.mean(axis=1)  # (B, H)
    # gathers written as products with one-hot rows: their gradients are dense products too (fast on any device)
    at_leader = (leader[:, None] == xp.arange(m)[None, :]).astype(xp.float32)  # (B, M)
    here = xp.einsum("bv,bvh->bh", at_leader, h)
    if config.destinations:  # z_v for every vertex, then each action's share of them
        there, flag = h, graph.closeness[leader][:, :, None]  # (B, M, H), (B, M, 1)
    else:
        reached = (graph.move[leader][:, :, None] == xp.arange(m)[None, None, :]).astype(xp.float32)  # (B, A, M)
        there = xp.einsum("bav,bvh->bah", reached, h)
        n_actions = reached.shape[1]
        flag = xp.broadcast_to((xp.arange(n_actions) == n_actions - 1).astype(xp.float32)[None, :, None],
                               (h.shape[0], n_actions, 1))
    expand = there.shape
    inputs = xp.concatenate([xp.broadcast_to(here[:, None, :], expand), there,
                             xp.broadcast_to(whole[:, None, :], expand), flag], axis=2)
    logits = _relu(inputs @ p["policy_w"] + p["policy_b"], xp) @ p["policy_out_w"] + p["policy_out_b"]
    if config.destinations:
        logits = destination_logits(logits, leader, graph, xp)
    value = _relu(xp.concatenate([here, whole], axis=1) @ p["value_w"] + p["value_b"], xp) @ p["value_out_w"] \
        + p["value_out_b"]
    return xp.where(mask, logits, -1e9), value
