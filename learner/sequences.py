"""Training the recurrent memory on sequences (``LearnerConfig.sequence_length``).

Without it every state row of a batch is its own sample: the memory's state h_{t-1} is the one the rollout
stored, and the gradient goes through one step of the GRU (R2D2's stored state, no burn-in). With it:

1. :meth:`learner.rows.StateRows.refreshed`: one pass of the current networks (no gradient) runs the memory
   along each copy of the batch from its first row's stored state, zeroing it where an episode starts, and
   replaces every row's stored state with the one the current weights give. Every later pass (the targets, the pre-pass,
   the critic replay's copy of the batch) reads these fresher states.
2. The PPO epochs draw minibatches of whole windows of L consecutive steps of one copy (:func:`window_rows`),
   laid out time-major [L, C], and the memory runs along each window (:func:`scan_tokens`): backpropagation
   through time over L steps, from the refreshed state at the window's first row, with the state reset to
   the stored one (zero) wherever an episode starts inside the window (:func:`episode_starts`).

With the refreshed states a window's pass equals the row-wise pass at the update's first step (same weights,
same states), so the pre-pass's log-probabilities stay the ratio's denominator. MAPPO and IPPO
(``baselines.mappo.chunk_length``) take step 2 alone, as the reference's recurrent policy trains: chunks from
the states stored at their first steps. Shapes: rows r = t * E + e,
agents r * N + i (``learner.rows``); a window's agents are [L, M], M = C * N.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

TokenStep = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, torch.Tensor]]
"""codes f_t [M, d], state [M, Dr], agent index [M] -> tokens [M, d], next state [M, Dr] (``Policy.tokens``)."""


def episode_starts(terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    """bool [T, E] ends of the batch's transitions -> bool [T + 1, E]: state row (t, e) is an episode's first
    state (row 0 is not known to be one: it continues the previous batch from its stored state)."""
    ends = np.asarray(terminated, bool) | np.asarray(truncated, bool)
    return np.concatenate([np.zeros((1, ends.shape[1]), bool), ends])


def window_rows(steps: int, n_envs: int, length: int) -> np.ndarray:
    """int64 [C, L], C = (T / L) E: the state rows of every window of ``length`` consecutive steps of one copy,
    window w of copy e holding rows (w L + k) E + e, k < L, ordered by (w, e)."""
    if length < 1 or steps % length:
        raise ValueError(f"windows of {length} steps do not tile {steps} steps")
    start = np.arange(0, steps, length)[:, None] * n_envs + np.arange(n_envs)  # [T / L, E]
    return start.reshape(-1, 1) + np.arange(length) * n_envs


def window_batch(windows: np.ndarray) -> np.ndarray:
    """int64 [C, L] windows -> their rows time-major, [L * C]: row k * C + c is step k of window c."""
    return np.ascontiguousarray(windows.T).reshape(-1)


def minibatch_rows(rng: np.random.Generator, steps: int, n_envs: int, minibatches: int, length: int = 0
                   ) -> list[np.ndarray]:
    """One epoch's minibatches of a batch's state rows: ``minibatches`` random parts of the T * E rows (each
    sorted), or with ``length`` L > 0 of its (T / L) E windows (:func:`window_rows`), each part's rows
    time-major [L, C] (:func:`window_batch`)."""
    if not length:
        return [np.sort(rows) for rows in np.array_split(rng.permutation(steps * n_envs), minibatches)]
    windows = window_rows(steps, n_envs, length)  # [C, L]
    return [window_batch(windows[np.sort(part)]) for part in np.array_split(rng.permutation(len(windows)), minibatches)]


def scan_memory(
    tokens: TokenStep, memory_size: int, codes: torch.Tensor, stored: torch.Tensor, agent: torch.Tensor | None,
    starts: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run the memory along L steps of M agents, time-major: codes [L, M, d], the stored states [L, M, Dr]
    (the memory's first ``memory_size`` columns, then the previous action's one-hot), agent indices [L, M] (or None),
    starts bool [L, M] -> the tokens [L, M, d], the state each step read [L, M, Dr] and the one each step left
    [L, M, Dr]. Step 0 reads its stored state, and so does a step where an episode starts; every other step
    reads the memory its predecessor left. The previous-action columns are always the stored ones (they are
    facts of the trajectory, not of the weights)."""
    memory = stored[0, :, :memory_size]  # [M, Dg]
    out_tokens, read, left = [], [], []
    for k in range(codes.shape[0]):
        if k:
            memory = torch.where(starts[k, :, None], stored[k, :, :memory_size], memory)
        state = torch.cat([memory.to(stored.dtype), stored[k, :, memory_size:]], dim=-1)  # [M, Dr]
        token, after = tokens(codes[k], state, None if agent is None else agent[k])
        memory = after[:, :memory_size]
        out_tokens.append(token)
        read.append(state)
        left.append(after.to(stored.dtype))
    return torch.stack(out_tokens), torch.stack(read), torch.stack(left)


def scan_tokens(
    tokens: TokenStep, memory_size: int, length: int, codes: torch.Tensor, recurrent: torch.Tensor,
    agent: torch.Tensor | None, starts: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`scan_memory` on a flat agent batch laid out as a sequence of ``length`` L steps (B = L * M,
    time-major): codes [B, d], stored states [B, Dr], agent indices [B] (or None), starts bool [B] -> the tokens
    [B, d] and the state each step left [B, Dr]."""
    seq = (length, -1)
    out, _, left = scan_memory(tokens, memory_size, codes.reshape(*seq, codes.shape[-1]),
                               recurrent.reshape(*seq, recurrent.shape[-1]),
                               None if agent is None else agent.reshape(seq), starts.reshape(seq))
    return out.reshape(codes.shape), left.reshape(recurrent.shape)
