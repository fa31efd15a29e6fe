"""A trajectory batch as state rows on the learner's device, and the teacher-forced pass over some of them.

A batch's (t, e) pairs are flattened into state rows r = t * E + e (T + 1 rows: the last E hold the states
after the final transition), followed by the F final states of truncated episodes
(``TrajectoryBatch.next_rows`` maps each transition to its next row); the agents of a row are r * N + i
(the flat agent layout). The learner's
update (``learner.update``), its targets (``learner.targets``) and the baselines all read a batch through
:class:`StateRows`. With ``prepare`` the weight-free part of every forward pass is done once for the whole
batch (``learner.observations``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from learner.batch import TrajectoryBatch
from learner.grouping import GroupAssignment, GroupIndex, build_group_index
from learner.networks.action_mask import mask_logits
from learner.networks.critic import expected_q, group_q, taken_q
from learner.observations import AgentObservations, agent_indices
from learner.policy import Policy
from learner.precision import Precision, autocast
from learner.sequences import episode_starts, scan_memory
from learner.state_features import EntitySets, entity_sets, nearest_box_features

Prepare = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], AgentObservations]
"""grid uint8 [B, C, 11, 11], box_mask bool [B, x], recurrent float32 [B, Dr], agent index int64 [B] -> prepared
observations (``Policy.prepare``)."""


@dataclass(frozen=True)
class RowInputs:
    """The agents of some state rows, grouped: the start of every forward pass."""

    rows: torch.Tensor  # int64 [R] state rows
    gi: GroupIndex
    index: torch.Tensor  # int64 [G, K] flat agent ids within the rows
    mask: torch.Tensor  # bool [G, K]
    obs: AgentObservations  # [R * N] agents of the rows, in row-major order


@dataclass(frozen=True)
class StateRows:
    """Torch views of a batch with (t, e) flattened into state rows r = t * E + e."""

    grid: torch.Tensor  # uint8 [R, N, C, 11, 11]
    box_mask: torch.Tensor  # bool [R, N, x]
    agent_pos: torch.Tensor  # int64 [R, N, 2]
    last_action: torch.Tensor  # int64 [R, N]
    box_pos: torch.Tensor  # int64 [R, M, 2]
    delivered: torch.Tensor  # bool [R, M]
    potential: torch.Tensor  # int64 [R, M]
    group_id: np.ndarray  # int64 [R, N]
    order: np.ndarray  # int64 [R, N]
    recurrent: torch.Tensor  # float32 [R, N, Dr]: the recurrent state each agent acted with (Dr = 0 without it)
    episode_start: torch.Tensor  # bool [R]: the row is an episode's first state (row 0 and the final states: False)
    height: int
    width: int
    device: torch.device = torch.device("cpu")
    """Where the learner's networks live: every tensor an update builds is put there."""
    obs: AgentObservations | None = None
    """The prepared observations of all R * N agents (None: not prepared; the baselines read ``grid``)."""

    @staticmethod
    def of(batch: TrajectoryBatch, device: torch.device | None = None, prepare: Prepare | None = None) -> StateRows:
        device = torch.device("cpu") if device is None else device

        def flat(name: str) -> np.ndarray:
            # The (T + 1) * E rows of the batch, then its F final states (batch.next_rows() points at them).
            x = getattr(batch, name)
            rows = x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])
            final = getattr(batch.final, name)
            return np.concatenate([rows, final.astype(rows.dtype, copy=False)]) if len(final) else rows

        def put(name: str, dtype: type | None = None) -> torch.Tensor:
            x = flat(name)
            return torch.from_numpy(x if dtype is None else x.astype(dtype)).to(device)

        grid, box_mask, recurrent = put("grid"), put("box_mask"), put("recurrent")
        obs = None if prepare is None else prepare(grid.flatten(0, 1), box_mask.flatten(0, 1), recurrent.flatten(0, 1),
                                                   agent_indices(*grid.shape[:2], device))
        return StateRows(
            grid=grid,
            box_mask=box_mask,
            agent_pos=put("agent_pos", np.int64),
            last_action=put("last_action", np.int64),
            box_pos=put("box_pos", np.int64),
            delivered=put("delivered"),
            potential=put("potential", np.int64),
            group_id=flat("group_id"),
            order=flat("order"),
            recurrent=recurrent,
            episode_start=torch.from_numpy(np.concatenate([episode_starts(batch.terminated, batch.truncated).reshape(-1),
                                                           np.zeros(batch.final.count, bool)])).to(device),
            height=batch.height,
            width=batch.width,
            device=device,
            obs=obs,
        )

    @property
    def n_agents(self) -> int:
        return int(self.group_id.shape[1])

    def tensor(self, x: np.ndarray) -> torch.Tensor:
        """``x`` as a tensor on the learner's device (group indices are built on the CPU, in numpy)."""
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device)

    def agent_ids(self, rows: np.ndarray) -> np.ndarray:
        """int64 [len(rows) * N]: the flat ids of the agents of ``rows``, row-major."""
        return (rows[:, None] * self.n_agents + np.arange(self.n_agents)).reshape(-1)

    def groups(self, rows: np.ndarray) -> GroupIndex:
        """Group index over the agents of ``rows`` (flat agent b = position in rows * N + i)."""
        gid, order = self.group_id[rows], self.order[rows]
        return build_group_index(GroupAssignment(gid, order, np.zeros(gid.shape, np.float32)))

    def inputs(self, rows: np.ndarray, sequence: int = 0) -> RowInputs:
        """What every pass over the agents of state ``rows`` starts from: groups and prepared observations.
        ``sequence`` L > 0: ``rows`` are windows of L consecutive steps, time-major [L, C] (``learner.sequences``),
        and the memory runs along them."""
        if self.obs is None:
            raise ValueError("StateRows.inputs needs prepared observations: build it with StateRows.of(..., prepare=)")
        rows_t = self.tensor(rows)
        gi = self.groups(rows)
        obs = self.obs.take(self.tensor(self.agent_ids(rows)))
        if sequence:
            obs = obs.as_sequence(sequence, self.episode_start[rows_t].repeat_interleave(self.n_agents))
        return RowInputs(rows=rows_t, gi=gi, index=self.tensor(gi.index), mask=self.tensor(gi.mask), obs=obs)

    def select(self, rows: np.ndarray) -> StateRows:
        """The state rows ``rows`` alone, renumbered 0 .. len(rows) - 1."""
        rows_t = self.tensor(rows)
        return replace(
            self, grid=self.grid[rows_t], box_mask=self.box_mask[rows_t], agent_pos=self.agent_pos[rows_t],
            last_action=self.last_action[rows_t], box_pos=self.box_pos[rows_t], delivered=self.delivered[rows_t],
            potential=self.potential[rows_t], group_id=self.group_id[rows], order=self.order[rows],
            recurrent=self.recurrent[rows_t], episode_start=self.episode_start[rows_t],
            obs=None if self.obs is None else self.obs.take(self.tensor(self.agent_ids(rows))),
        )

    @staticmethod
    def cat(parts: list[StateRows]) -> StateRows:
        """The rows of ``parts`` one after the other (same scenario: agents, boxes and map size agree)."""
        first = parts[0]
        if len(parts) == 1:
            return first
        def join(name: str) -> torch.Tensor:
            return torch.cat([getattr(p, name) for p in parts])
        obs = [p.obs for p in parts]
        return replace(
            first, grid=join("grid"), box_mask=join("box_mask"), agent_pos=join("agent_pos"),
            last_action=join("last_action"), box_pos=join("box_pos"), delivered=join("delivered"),
            potential=join("potential"), group_id=np.concatenate([p.group_id for p in parts]),
            order=np.concatenate([p.order for p in parts]), recurrent=join("recurrent"),
            episode_start=join("episode_start"),
            obs=None if any(o is None for o in obs) else AgentObservations.cat(obs),  # type: ignore[arg-type]
        )

    @torch.no_grad()
    def refreshed(self, policy: Policy, steps: int, final_step: np.ndarray, final_env: np.ndarray,
                  precision: Precision = Precision.FP32) -> StateRows:
        """These rows (a batch's T + 1 rows of E copies, then its F final states) with every row's recurrent state
        replaced by the one the current weights give: the memory run along each copy from row 0's stored state
        (``learner.sequences.scan_memory``). The final state of truncated episode j (transition ``final_step[j]``
        of copy ``final_env[j]``) gets the memory that transition's row left, and keeps its stored previous
        action."""
        if self.obs is None:
            raise ValueError("StateRows.refreshed needs prepared observations: build it with StateRows.of(prepare=)")
        obs, n_agents, size = self.obs, self.n_agents, policy.memory_size
        rows = len(self.group_id) - len(final_step)  # (T + 1) E
        n_envs, agents = rows // (steps + 1), rows * n_agents
        shape = (steps + 1, n_envs * n_agents)
        with autocast(precision, self.device):
            codes = policy.obs_encoder.encode(obs.patches[:agents], obs.box_mask[:agents])  # [(T+1) E N, d]
            starts = self.episode_start[:rows].repeat_interleave(n_agents).reshape(shape)
            _, read, left = scan_memory(policy.tokens, size, codes.reshape(*shape, -1),
                                        obs.recurrent[:agents].reshape(*shape, -1), obs.agent[:agents].reshape(shape),
                                        starts)
        width = read.shape[-1]
        left = left.reshape(steps + 1, n_envs, n_agents, width)[..., :size]
        final_memory = left[self.tensor(final_step), self.tensor(final_env)]  # [F, N, Dg]
        final = torch.cat([final_memory.reshape(-1, size), obs.recurrent[agents:, size:]], dim=-1)  # [F N, Dr]
        recurrent = torch.cat([read.reshape(-1, width), final]).float()  # [((T+1) E + F) N, Dr]
        return replace(self, obs=replace(obs, recurrent=recurrent),
                       recurrent=recurrent.reshape(self.recurrent.shape).to(self.recurrent.dtype))

    def entities(self, rows: torch.Tensor) -> EntitySets:
        return entity_sets(
            self.agent_pos[rows], self.last_action[rows], self.box_pos[rows],
            self.delivered[rows], self.potential[rows], self.height, self.width,
        )

    def box_features(self, rows: torch.Tensor) -> torch.Tensor:
        """float [len(rows) * N, 4]: nearest-box features of each agent (aux targets)."""
        feats = nearest_box_features(
            self.agent_pos[rows], self.box_pos[rows], self.delivered[rows], self.potential[rows],
            self.height, self.width,
        )
        return feats.reshape(-1, feats.shape[-1])


@dataclass(frozen=True)
class Forward:
    """Online outputs (float32) for the agents of some state rows, in group layout [G, K]."""

    gi: GroupIndex
    index: torch.Tensor  # int64 [G, K] flat agent ids within the rows
    mask: torch.Tensor  # bool [G, K]
    actions: torch.Tensor  # int64 [G, K]
    logits: torch.Tensor  # [G, K, A]
    q_taken: torch.Tensor  # [G, K] Q^m
    values: torch.Tensor  # [G, K] V^m
    q_max: torch.Tensor  # [G, K] max_a Q(o, a_{1:m-1}, a)
    q_tot: torch.Tensor  # [len(rows)]
    q_group: torch.Tensor  # [G] Q_g = Q^k
    group_env: torch.Tensor  # int64 [G] position of each group's state in rows
    value: torch.Tensor  # [G, K] value head V(o_g)_m
    aux: torch.Tensor  # [G, K, F]
    encoded: torch.Tensor  # [G, K, d]


def forward(
    policy: Policy, data: StateRows, rows: np.ndarray, actions_flat: torch.Tensor, critic_trains_encoder: bool = False,
    precision: Precision = Precision.FP32, sequence: int = 0,
) -> Forward:
    """Teacher-forced pass of ``policy`` over the agents of state ``rows`` with taken actions [len(rows)*N]
    (``sequence``: as in :meth:`StateRows.inputs`)."""
    x = data.inputs(rows, sequence)
    gi, index, mask = x.gi, x.index, x.mask
    actions = actions_flat[index].masked_fill(~mask, 0)  # [G, K]
    group_env = data.tensor(gi.group_env)
    with autocast(precision, data.device):
        positions = (data.agent_pos[data.tensor(rows)].reshape(-1, 2)[index]
                     if policy.model_config.mask_collisions else None)  # [G, K, 2]
        ev = policy.evaluate_prepared(x.obs, index, mask, actions, critic_trains_encoder=critic_trains_encoder,
                                      positions=positions)
        critic_memory = ev.encoded if critic_trains_encoder else ev.encoded.detach()
        q = ev.q.float()
        q_group = group_q(taken_q(q, actions), mask)  # [G]: Q_g = Q^k
        q_tot = policy.mix(q_group, critic_memory, mask, group_env, data.entities(x.rows)).float()
    logits = ev.logits.float()
    q_taken = taken_q(q, actions)
    values = expected_q(q, torch.softmax(logits, dim=-1))
    q_max = mask_logits(q, ev.allowed).max(dim=-1).values  # over the available actions only
    return Forward(gi, index, mask, actions, logits, q_taken, values, q_max, q_tot, q_group, group_env,
                   ev.value.float(), ev.aux.float(), ev.encoded)


@torch.no_grad()
def state_values(policy: Policy, data: StateRows, rows: np.ndarray, precision: Precision = Precision.FP32
                 ) -> torch.Tensor:
    """Value head V [len(rows) * N] of every agent of state ``rows`` (flat agent layout)."""
    x = data.inputs(rows)
    with autocast(precision, data.device):
        value = policy.state_values(x.obs, x.index, x.mask).float()
    out = torch.zeros(len(rows) * data.n_agents, device=data.device)
    out[x.index[x.mask]] = value[x.mask]
    return out


def scatter_flat(values_gk: torch.Tensor, fwd: Forward, size: int) -> torch.Tensor:
    """Group layout [G, K] back to the flat agent layout [size] (the rows of ``fwd`` are 0..R-1)."""
    out = torch.zeros(size, dtype=values_gk.dtype, device=values_gk.device)
    out[fwd.index[fwd.mask]] = values_gk[fwd.mask]
    return out
