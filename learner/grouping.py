"""Self-organised grouping (DESIGN.md 3.2): neighbour candidates, capped components, decision order.

Pure functions over numpy arrays; the loops run in numba kernels. Agents are
addressed by their flat id ``b = e * N + i`` (environment copy e, agent i);
candidate pairs never cross environment copies.

The algorithm, step by step:

1. **Candidates** (:func:`neighbour_pairs`): agents are put in square grid
   buckets of side ``s = ceil(v)``; a pair at Euclidean distance < v lies in
   the same or in adjacent buckets. Buckets are found through a spatial hash
   table of ``2^ceil(log2(2n))`` slots (counting sort of agents by slot), and
   each agent scans its 3x3 neighbouring buckets, keeping ``j > i`` whose
   bucket matches exactly (hash collisions are skipped) and whose distance is
   < v. Expected O(n + pairs) work, never the n^2 pairs.
2. **Edges**: a candidate pair (i, j) is an edge when ``w_ij > tau``.
3. **Capped components** (:func:`capped_components`), Kruskal-style union-find:
   edges are taken in descending w (ties by (i, j) ascending); an edge whose
   ends are already in one component is skipped, and so is an edge that would
   join two components whose total size exceeds ``max_group_size``; otherwise
   the two components merge (union by size). When no connected component of
   the edge graph exceeds the cap this yields exactly its connected components
   (Kruskal builds a spanning forest of each); otherwise the weakest edges
   that would overflow a group are the ones cut.
4. **Labels**: in each environment copy groups are numbered 0, 1, ... in the
   order of their smallest agent id.
5. **Decision order**: inside a group, by descending sigma, ties by agent id (``GroupingConfig.order``:
   ``index`` orders by agent id alone, for runs whose affect scorer is never trained);
   ``order`` 0 is the leader.

Modes (:class:`learner.config.GroupingMode`): ``auto`` runs 1-5 with the
scoring networks' sigma and w; ``random`` runs 1-5 with sigma and w drawn
uniformly in [0, 1] (:func:`random_scores`); ``distance`` runs 1-5 with w = 1
for every neighbour pair (the agents near one another, capped components);
``single`` puts all agents of a copy in one group ordered by sigma (no cap);
``none`` gives every agent its own group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from learner.config import ConfigError, DecisionOrder, GroupingConfig, GroupingMode


@dataclass(frozen=True)
class GroupAssignment:
    """The groups of one step for E environment copies of N agents."""

    group_id: np.ndarray
    """int64 [E, N]: group of each agent, numbered 0.. per copy in the order of their smallest agent id."""
    order: np.ndarray
    """int64 [E, N]: position of each agent in its group's decision order (0 = leader)."""
    sigma: np.ndarray
    """float32 [E, N]: affect score that set the order."""

    @property
    def n_groups(self) -> np.ndarray:
        """int64 [E]: number of groups in each copy."""
        if self.group_id.shape[1] == 0:
            return np.zeros(self.group_id.shape[0], dtype=np.int64)
        return self.group_id.max(axis=1) + 1


@dataclass(frozen=True)
class GroupIndex:
    """Padded gather indices that turn a flat agent batch [B = E*N] into groups [G, K]."""

    index: np.ndarray
    """int64 [G, K]: flat agent id at each decision position; 0 where padded."""
    mask: np.ndarray
    """bool [G, K]: True where the position holds an agent."""
    group_env: np.ndarray
    """int64 [G]: environment copy of each group."""
    agent_group: np.ndarray
    """int64 [B]: global group (row of ``index``) of each flat agent."""
    agent_order: np.ndarray
    """int64 [B]: decision position (column of ``index``) of each flat agent."""

    @property
    def sizes(self) -> np.ndarray:
        """int64 [G]: members per group."""
        return self.mask.sum(axis=1)


def _check_positions(agent_pos: np.ndarray) -> np.ndarray:
    pos = np.asarray(agent_pos)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise ConfigError(f"agent_pos must have shape [E, N, 2], got {pos.shape}")
    return pos.astype(np.int64, copy=False)


@numba.njit(cache=True)
def _hash_slot(br: int, bc: int, mask: int) -> int:
    return ((br * 73856093) ^ (bc * 19349663)) & mask


@numba.njit(cache=True)
def _neighbour_kernel(pos: np.ndarray, side: int, v2: float) -> np.ndarray:
    # pos int64 [E, N, 2] -> int64 [P, 2] flat-id pairs sorted by (i, j).
    n_envs, n = pos.shape[0], pos.shape[1]
    table = 1
    while table < 2 * n:
        table *= 2
    hmask = table - 1
    out = np.empty((max(16, 8 * n_envs * n), 2), np.int64)
    count = 0
    br = np.empty(n, np.int64)
    bc = np.empty(n, np.int64)
    slot = np.empty(n, np.int64)
    start = np.empty(table + 1, np.int64)
    fill = np.empty(table, np.int64)
    members = np.empty(n, np.int64)
    found = np.empty(n, np.int64)
    for e in range(n_envs):
        start[:] = 0
        for i in range(n):
            br[i] = pos[e, i, 0] // side
            bc[i] = pos[e, i, 1] // side
            slot[i] = _hash_slot(br[i], bc[i], hmask)
            start[slot[i] + 1] += 1
        for h in range(table):
            start[h + 1] += start[h]
            fill[h] = start[h]
        for i in range(n):
            members[fill[slot[i]]] = i
            fill[slot[i]] += 1
        for i in range(n):
            n_found = 0
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    nbr = br[i] + dr
                    nbc = bc[i] + dc
                    h = _hash_slot(nbr, nbc, hmask)
                    for k in range(start[h], start[h + 1]):
                        j = members[k]
                        if j <= i or br[j] != nbr or bc[j] != nbc:
                            continue
                        drow = pos[e, i, 0] - pos[e, j, 0]
                        dcol = pos[e, i, 1] - pos[e, j, 1]
                        if drow * drow + dcol * dcol < v2:
                            # insertion into the sorted neighbour list of i
                            q = n_found
                            while q > 0 and found[q - 1] > j:
                                found[q] = found[q - 1]
                                q -= 1
                            found[q] = j
                            n_found += 1
            if count + n_found > out.shape[0]:
                grown = np.empty((2 * (count + n_found), 2), np.int64)
                grown[:count] = out[:count]
                out = grown
            for q in range(n_found):
                out[count, 0] = e * n + i
                out[count, 1] = e * n + found[q]
                count += 1
    return out[:count].copy()


def neighbour_pairs(agent_pos: np.ndarray, distance: float) -> np.ndarray:
    """Candidate pairs of agents closer than ``distance`` (Euclidean, in cells), by spatial hashing.

    agent_pos int [E, N, 2] -> int64 [P, 2] flat ids (e*N + i, e*N + j), i < j,
    sorted by (first, second).
    """
    pos = _check_positions(agent_pos)
    if distance <= 0:
        raise ConfigError(f"neighbour distance must be > 0, got {distance}")
    return _neighbour_kernel(pos, max(1, math.ceil(distance)), float(distance) ** 2)


@numba.njit(cache=True)
def _find(parent: np.ndarray, x: int) -> int:
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:  # path compression
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@numba.njit(cache=True)
def _capped_union_kernel(n_total: int, pairs: np.ndarray, edge_order: np.ndarray, cap: int) -> np.ndarray:
    parent = np.arange(n_total)
    size = np.ones(n_total, np.int64)
    for p in edge_order:
        a = _find(parent, pairs[p, 0])
        b = _find(parent, pairs[p, 1])
        if a == b or size[a] + size[b] > cap:
            continue
        if size[a] < size[b] or (size[a] == size[b] and b < a):
            a, b = b, a
        parent[b] = a
        size[a] += size[b]
    roots = np.empty(n_total, np.int64)
    for x in range(n_total):
        roots[x] = _find(parent, x)
    return roots


@numba.njit(cache=True)
def _edge_order_kernel(pairs: np.ndarray, w: np.ndarray, tau: float, n_total: int) -> np.ndarray:
    # Indices of the pairs with w > tau, by descending w, ties by (i, j) ascending (two stable sorts).
    key = pairs[:, 0] * n_total + pairs[:, 1]
    by_id = np.argsort(key, kind="mergesort")
    count = 0
    for p in by_id:
        if w[p] > tau:
            count += 1
    edges = np.empty(count, np.int64)
    count = 0
    for p in by_id:
        if w[p] > tau:
            edges[count] = p
            count += 1
    return edges[np.argsort(-w[edges], kind="mergesort")]


def _check_scores(pairs: np.ndarray, w: np.ndarray, n_total: int, n_per_env: int) -> tuple[np.ndarray, np.ndarray]:
    # The kernels index without bounds checks: reject ids outside [0, n_total) or pairs across copies.
    pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
    w = np.ascontiguousarray(w, dtype=np.float64).reshape(-1)
    if w.shape[0] != pairs.shape[0]:
        raise ConfigError(f"w has {w.shape[0]} scores for {pairs.shape[0]} pairs")
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n_total):
        raise ConfigError(f"pair ids must lie in [0, {n_total}), got {pairs.min()}..{pairs.max()}")
    if pairs.size and np.any(pairs[:, 0] // n_per_env != pairs[:, 1] // n_per_env):
        raise ConfigError("a candidate pair joins agents of two environment copies")
    return pairs, w


def capped_components(n_total: int, pairs: np.ndarray, w: np.ndarray, tau: float, cap: int) -> np.ndarray:
    """Union-find over edges w > tau, Kruskal-style with a size cap (module docstring, step 3).

    pairs int64 [P, 2] flat ids, w float [P] -> int64 [n_total] root id of each flat agent.
    """
    pairs, w = _check_scores(pairs, w, n_total, max(n_total, 1))
    if cap < 1:
        raise ConfigError(f"max group size must be >= 1, got {cap}")
    return _capped_union_kernel(n_total, pairs, _edge_order_kernel(pairs, w, tau, n_total), cap)


@numba.njit(cache=True)
def _label_kernel(roots: np.ndarray, n_envs: int, n: int) -> np.ndarray:
    # Per copy, groups numbered in the order of their smallest agent id.
    label_of_root = np.full(n_envs * n, -1, np.int64)
    labels = np.empty(n_envs * n, np.int64)
    for e in range(n_envs):
        next_label = 0
        for i in range(n):
            r = roots[e * n + i]
            if label_of_root[r] < 0:
                label_of_root[r] = next_label
                next_label += 1
            labels[e * n + i] = label_of_root[r]
    return labels


@numba.njit(cache=True)
def _order_kernel(labels: np.ndarray, sigma: np.ndarray, n_envs: int, n: int) -> np.ndarray:
    # Position of each flat agent in its group: descending sigma, ties by id
    # (stable sort by -sigma, then a stable counting sort by global group).
    n_total = n_envs * n
    group = np.empty(n_total, np.int64)
    offset = 0
    for e in range(n_envs):
        n_groups = 0
        for i in range(n):
            group[e * n + i] = offset + labels[e * n + i]
            n_groups = max(n_groups, labels[e * n + i] + 1)
        offset += n_groups
    filled = np.zeros(offset, np.int64)
    order = np.empty(n_total, np.int64)
    for b in np.argsort(-sigma, kind="mergesort"):
        order[b] = filled[group[b]]
        filled[group[b]] += 1
    return order


@numba.njit(cache=True)
def _group_kernel(
    n_envs: int, n: int, pairs: np.ndarray, w: np.ndarray, tau: float, cap: int, sigma: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    n_total = n_envs * n
    roots = _capped_union_kernel(n_total, pairs, _edge_order_kernel(pairs, w, tau, n_total), cap)
    labels = _label_kernel(roots, n_envs, n)
    return labels, _order_kernel(labels, sigma, n_envs, n)


def kept_scores(
    pairs: np.ndarray, w: np.ndarray, previous: np.ndarray, margin: float,
    age: np.ndarray | None = None, lifetime: int = 0,
) -> np.ndarray:
    """Hysteresis (``GroupingConfig.keep_margin``) and minimum lifetime (``min_group_lifetime``): candidate pairs
    int64 [P, 2] (flat ids), their scores w [P] and each agent's group at the previous step ``previous`` int [B]
    (id + 1; 0: none) -> w float32 [P] with ``margin`` added where both ends were in one group (such a pair stays
    an edge while w > tau - margin and is taken before the new pairs; pairs never cross copies, so equal ids mean
    one group). With ``age`` [B] (``group_ages``) and ``lifetime`` L > 0, such a pair whose younger end has been
    grouped for fewer than L steps gets 2 more: above any tau and ranked before every other pair, held whatever w."""
    ends = np.asarray(previous)[pairs]  # [P, 2]
    kept = (ends[:, 0] == ends[:, 1]) & (ends[:, 0] > 0)
    out = np.asarray(w, np.float32) + np.float32(margin) * kept
    if lifetime > 0 and age is not None:
        ages = np.asarray(age)[pairs]  # [P, 2]
        young = kept & (ages.min(axis=1) < lifetime)
        out = out + np.float32(2.0) * young
    return out.astype(np.float32)


def group_ages(group_id: np.ndarray, previous_age: np.ndarray) -> np.ndarray:
    """int64 [E, N]: the steps each agent has been in a group of two or more without a break, this step included:
    previous_age [E, N] + 1 where its group (group_id int [E, N]) has two or more members now, 0 elsewhere."""
    gid = np.asarray(group_id, np.int64)
    n_envs, n = gid.shape
    flat = (np.arange(n_envs)[:, None] * max(n, 1) + gid).reshape(-1)  # group ids are below N within a copy
    size = np.bincount(flat, minlength=n_envs * max(n, 1))[flat].reshape(n_envs, n)
    return np.where(size >= 2, np.asarray(previous_age, np.int64) + 1, 0)


def random_scores(rng: np.random.Generator, n_envs: int, n_agents: int, n_pairs: int) -> tuple[np.ndarray, np.ndarray]:
    """Rand-group scores: sigma float32 [E, N] and w float32 [P], uniform in [0, 1]."""
    sigma = rng.random((n_envs, n_agents), dtype=np.float32)
    w = rng.random(n_pairs, dtype=np.float32)
    return sigma, w


def random_group_copies(n_envs: int, share: float) -> np.ndarray | None:
    """bool [E]: the copies that group at random in training (``GroupingConfig.train_random_share``): the first
    round(share x E); None when that is none of them."""
    n_random = int(round(share * n_envs))
    return None if n_random == 0 else np.arange(n_envs) < n_random


def randomised_scores(
    rng: np.random.Generator, sigma: np.ndarray, pairs: np.ndarray, w: np.ndarray, copies: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """sigma float32 [E, N] and w float32 [P] (pairs int64 [P, 2], flat ids e * N + i) with the scores of the
    copies ``copies`` (bool [E]) drawn uniformly in [0, 1]: grouped by ``group_agents`` in auto mode, those
    copies get the Rand-group grouping, the others the learned one."""
    n_envs, n_agents = sigma.shape
    draws_sigma, draws_w = random_scores(rng, n_envs, n_agents, pairs.shape[0])
    pair_random = copies[pairs[:, 0] // max(n_agents, 1)]  # [P]: a pair never crosses copies
    return (np.where(copies[:, None], draws_sigma, sigma).astype(np.float32),
            np.where(pair_random, draws_w, w).astype(np.float32))


def group_agents(
    config: GroupingConfig,
    agent_pos: np.ndarray,
    sigma: np.ndarray,
    pairs: np.ndarray | None = None,
    w: np.ndarray | None = None,
) -> GroupAssignment:
    """Group E copies of N agents by ``config.mode`` (module docstring).

    agent_pos int [E, N, 2]; sigma float [E, N]; pairs int64 [P, 2] flat ids
    from :func:`neighbour_pairs` and w float [P] (required in auto and random
    modes; in random mode pass the draws of :func:`random_scores`).
    """
    pos = _check_positions(agent_pos)
    n_envs, n = pos.shape[:2]
    sigma = np.asarray(sigma, dtype=np.float32)
    if sigma.shape != (n_envs, n):
        raise ConfigError(f"sigma must have shape {(n_envs, n)}, got {sigma.shape}")
    # The key the decision order sorts by (descending, ties by id): sigma, or all equal for the index order.
    key = sigma if config.order is DecisionOrder.AFFECT else np.zeros_like(sigma)
    flat_sigma = np.ascontiguousarray(key.reshape(-1))
    if config.mode is GroupingMode.NONE:
        group_id = np.tile(np.arange(n, dtype=np.int64), (n_envs, 1))
        return GroupAssignment(group_id, np.zeros((n_envs, n), np.int64), sigma)
    if config.mode is GroupingMode.SINGLE:
        labels = np.zeros(n_envs * n, np.int64)
        order = _order_kernel(labels, flat_sigma, n_envs, n)
        return GroupAssignment(labels.reshape(n_envs, n), order.reshape(n_envs, n), sigma)
    if pairs is None or w is None:
        raise ConfigError(f"grouping mode {config.mode.value!r} needs candidate pairs and their scores w")
    pairs, w = _check_scores(pairs, w, n_envs * n, max(n, 1))
    labels, order = _group_kernel(n_envs, n, pairs, w, config.tau, config.max_group_size, flat_sigma)
    return GroupAssignment(labels.reshape(n_envs, n), order.reshape(n_envs, n), sigma)


@numba.njit(cache=True)
def _index_kernel(
    group_id: np.ndarray, order: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    n_envs, n = group_id.shape
    offsets = np.zeros(n_envs + 1, np.int64)
    k = 0
    for e in range(n_envs):
        n_groups = 0
        for i in range(n):
            n_groups = max(n_groups, group_id[e, i] + 1)
            k = max(k, order[e, i] + 1)
        offsets[e + 1] = offsets[e] + n_groups
    index = np.zeros((offsets[n_envs], k), np.int64)
    mask = np.zeros((offsets[n_envs], k), np.bool_)
    group_env = np.empty(offsets[n_envs], np.int64)
    agent_group = np.empty(n_envs * n, np.int64)
    consistent = True
    for e in range(n_envs):
        group_env[offsets[e] : offsets[e + 1]] = e
        for i in range(n):
            g = offsets[e] + group_id[e, i]
            m = order[e, i]
            if mask[g, m]:
                consistent = False
            index[g, m] = e * n + i
            mask[g, m] = True
            agent_group[e * n + i] = g
    for g in range(offsets[n_envs]):  # every group non-empty, its members at positions 0..size-1
        gap = k == 0 or not mask[g, 0]
        for m in range(k):
            if not mask[g, m]:
                gap = True
            elif gap:
                consistent = False
        if k > 0 and not mask[g, 0]:
            consistent = False
    return index, mask, group_env, agent_group, consistent


def build_group_index(groups: GroupAssignment) -> GroupIndex:
    """Padded [G, K] gather indices (env-major, then group id) for the networks; K = largest group."""
    group_id = np.ascontiguousarray(groups.group_id, dtype=np.int64)
    order = np.ascontiguousarray(groups.order, dtype=np.int64)
    if group_id.ndim != 2 or order.shape != group_id.shape or (group_id.size and min(group_id.min(), order.min()) < 0):
        raise ConfigError(f"group_id and order must be non-negative [E, N] arrays, got {group_id.shape}, {order.shape}")
    index, mask, group_env, agent_group, consistent = _index_kernel(group_id, order)
    if not consistent:
        raise ConfigError(
            "group assignment is inconsistent: each group's orders must be 0..size-1 once each, group ids 0..G-1"
        )
    return GroupIndex(index, mask, group_env, agent_group, order.reshape(-1))
