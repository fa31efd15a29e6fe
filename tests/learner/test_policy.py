"""The Policy object: a joint decision on a batch, consistency with the training pass, weights round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from learner.config import ConfigError, GroupingConfig, GroupingMode, ModelConfig
from learner.grouping import build_group_index
from learner.networks.actor import action_log_prob
from learner.policy import Policy
from learner.weights_io import SCHEMA_VERSION, load_policy, load_weights, policy_bytes, policy_from_bytes, save_policy

MODEL = ModelConfig(embed_dim=32, num_heads=4, state_dim=32, scoring_hidden=16)
E, N, X = 3, 12, 3


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def observations(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    grid = (rng.random((E, N, 3 + 2 * X, 11, 11)) < 0.15).astype(np.uint8)
    box_mask = rng.random((E, N, X)) < 0.6
    agent_pos = rng.integers(0, 6, size=(E, N, 2)).astype(np.int16)  # dense: many neighbour pairs
    return grid, box_mask, agent_pos


@pytest.mark.parametrize("mode", list(GroupingMode))
def test_act_on_a_batch(mode: GroupingMode) -> None:
    grouping = GroupingConfig(mode=mode, tau=0.0 if mode is GroupingMode.AUTO else 0.3, max_group_size=4)
    policy = Policy(MODEL, grouping, seed=1)
    grid, box_mask, agent_pos = observations()
    out = policy.act(grid, box_mask, agent_pos)
    assert out.actions.shape == (E, N) and out.actions.dtype == np.int64
    assert out.actions.min() >= 0 and out.actions.max() < 5
    assert out.log_prob.shape == (E, N) and np.all(out.log_prob <= 0)
    assert out.values is not None and out.values.shape == (E, N) and np.isfinite(out.values).all()
    assert out.q_taken is not None and np.isfinite(out.q_taken).all()
    assert out.hidden.shape == (E, N, MODEL.scoring_hidden)
    sizes = np.concatenate([np.bincount(g) for g in out.groups.group_id])
    if mode is GroupingMode.NONE:
        assert np.all(sizes == 1)
    elif mode is GroupingMode.SINGLE:
        assert out.groups.n_groups.tolist() == [1] * E
    else:
        assert sizes.max() <= 4
    if mode is GroupingMode.AUTO:  # tau = 0: neighbours always join, up to the cap
        assert sizes.max() == 4
    if mode is not GroupingMode.RANDOM:
        assert np.all((out.groups.sigma >= 0) & (out.groups.sigma <= 1))
    # The affect GRU state moves on.
    assert not np.allclose(out.hidden, 0)
    assert policy.act(grid, box_mask, agent_pos, out.hidden, with_values=False).values is None


def test_distance_mode_groups_the_agents_near_one_another() -> None:
    # Two pairs of pushers, each pair side by side, the pairs far apart: two groups of two; then all four
    # within the neighbour distance: one group, up to the cap.
    grouping = GroupingConfig(mode=GroupingMode.DISTANCE, order="index", neighbour_distance=3.0, max_group_size=4)
    policy = Policy(MODEL, grouping, seed=1)
    rng = np.random.default_rng(0)
    grid = (rng.random((2, 4, 3 + 2 * X, 11, 11)) < 0.15).astype(np.uint8)
    box_mask = np.ones((2, 4, X), bool)
    agent_pos = np.array([[[5, 1], [9, 9], [5, 2], [9, 10]], [[1, 1], [1, 2], [2, 1], [2, 2]]], np.int16)
    groups = policy.act(grid, box_mask, agent_pos).groups
    assert groups.group_id.tolist() == [[0, 1, 0, 1], [0, 0, 0, 0]]
    assert groups.order.tolist() == [[0, 0, 1, 1], [0, 1, 2, 3]]  # the index order inside each group
    capped = Policy(MODEL, grouping.model_copy(update={"max_group_size": 2}), seed=1)
    assert np.bincount(capped.act(grid, box_mask, agent_pos).groups.group_id[1]).tolist() == [2, 2]
    never = Policy(MODEL, grouping.model_copy(update={"tau": 1.0}), seed=1)  # w = 1 is not above tau = 1
    assert never.act(grid, box_mask, agent_pos).groups.group_id.tolist() == [[0, 1, 2, 3]] * 2


class _ScriptedHead(torch.nn.Module):
    """Stands in for the actor's output layer: the m-th decoding step's logits are ``script[m]`` for every group."""

    def __init__(self, script: list[list[float]]) -> None:
        super().__init__()
        self.out_features = len(script[0])
        self.script = torch.tensor(script)
        self.calls = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.script[self.calls % len(self.script)].expand(x.shape[0], -1)
        self.calls += 1
        return logits


def test_greedy_decisions_mask_collisions_and_sampled_ones_are_unchanged() -> None:
    # Two agents two cells apart on one row, the first decides right, the second would decide left: both
    # into the middle cell, which the world refuses to both. Greedy play takes the second's next best (stay).
    grouping = GroupingConfig(mode=GroupingMode.SINGLE, order="index")
    grid = np.zeros((1, 2, 3 + 2 * X, 11, 11), np.uint8)
    box_mask = np.zeros((1, 2, X), bool)
    agent_pos = np.array([[[5, 3], [5, 5]]], np.int16)
    script = [[0.0, -9, -9, -9, 5.0], [1.0, -9, -9, 5.0, -9]]  # right; then left, else stay
    model = MODEL.replace(mask_wall_moves=False)
    for greedy_mask, expected in ((False, [4, 3]), (True, [4, 0])):
        policy = Policy(model.replace(greedy_collision_mask=greedy_mask), grouping, seed=1)
        policy.actor.head = _ScriptedHead(script)
        assert policy.act(grid, box_mask, agent_pos, greedy=True).actions.tolist() == [expected]
    # Sampled decisions (training) ignore the greedy mask: the same draws with it on and off.
    rng = np.random.default_rng(3)
    grid = (rng.random((8, 6, 3 + 2 * X, 11, 11)) < 0.15).astype(np.uint8)
    box_mask = rng.random((8, 6, X)) < 0.6
    cells = np.stack([rng.permutation(16)[:6] for _ in range(8)])  # distinct cells of a 4x4 patch
    agent_pos = np.stack([cells // 4, cells % 4], axis=-1).astype(np.int16)  # [E, N, 2]
    draws = []
    for greedy_mask in (False, True):
        torch.manual_seed(0)
        policy = Policy(MODEL.replace(greedy_collision_mask=greedy_mask), grouping, seed=1)
        draws.append(policy.act(grid, box_mask, agent_pos, greedy=False).actions)
    np.testing.assert_array_equal(draws[0], draws[1])


def test_flat_agent_batch_is_accepted() -> None:
    grid, box_mask, agent_pos = observations(4)
    policy = Policy(MODEL, GroupingConfig(tau=0.0))
    nested = policy.act(grid, box_mask, agent_pos, greedy=True)
    flat = policy.act(grid.reshape(E * N, *grid.shape[2:]), box_mask.reshape(E * N, X), agent_pos, greedy=True)
    np.testing.assert_array_equal(flat.actions, nested.actions)
    np.testing.assert_array_equal(flat.groups.group_id, nested.groups.group_id)


def test_greedy_is_deterministic_and_sampling_uses_the_seed() -> None:
    grid, box_mask, agent_pos = observations(1)
    policy = Policy(MODEL, GroupingConfig(tau=0.0), seed=3)
    first = policy.act(grid, box_mask, agent_pos, greedy=True)
    again = policy.act(grid, box_mask, agent_pos, greedy=True)
    np.testing.assert_array_equal(first.actions, again.actions)
    a = Policy(MODEL, GroupingConfig(tau=0.0), seed=5)
    b = Policy(MODEL, GroupingConfig(tau=0.0), seed=5)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.act(grid, box_mask, agent_pos).actions, b.act(grid, box_mask, agent_pos).actions)


def test_act_log_probs_match_the_teacher_forced_training_pass() -> None:
    grid, box_mask, agent_pos = observations(2)
    policy = Policy(MODEL, GroupingConfig(tau=0.0))
    out = policy.act(grid, box_mask, agent_pos)
    gi = build_group_index(out.groups)
    index, mask = torch.from_numpy(gi.index), torch.from_numpy(gi.mask)
    actions = torch.from_numpy(out.actions.reshape(-1))[index] * mask
    ev = policy.evaluate(
        torch.from_numpy(grid.reshape(E * N, *grid.shape[2:])),
        torch.from_numpy(box_mask.reshape(E * N, X)),
        index,
        mask,
        actions,
    )
    log_prob = action_log_prob(ev.logits, actions)[gi.agent_group, gi.agent_order].detach().numpy()
    np.testing.assert_allclose(log_prob.reshape(E, N), out.log_prob, rtol=1e-4, atol=1e-5)
    probs = torch.softmax(ev.logits, -1)
    values = (ev.q * probs).sum(-1)[gi.agent_group, gi.agent_order].detach().numpy()
    np.testing.assert_allclose(values.reshape(E, N), out.values, rtol=1e-4, atol=1e-5)
    assert ev.codes.shape == (E * N, MODEL.embed_dim) and ev.aux.shape[:2] == mask.shape


def test_copies_drop_compiled_forwards_and_keep_weights() -> None:
    import copy

    policy = Policy(MODEL)
    policy._inference_forwards["obs_encoder"] = policy.obs_encoder  # stands in for a compiled forward
    clone = copy.deepcopy(policy)
    assert clone._inference_forwards == {}
    torch.testing.assert_close(clone.state_dict()["actor.head.weight"], policy.state_dict()["actor.head.weight"])
    assert all(not k.startswith("_inference") for k in policy.state_dict())


def test_act_rejects_bad_shapes() -> None:
    grid, box_mask, agent_pos = observations()
    policy = Policy(MODEL)
    with pytest.raises(ConfigError, match=r"\[E, N, C, 11, 11\]"):
        policy.act(grid[0], box_mask, agent_pos)
    with pytest.raises(ConfigError, match=r"\[E, N, C, 11, 11\]"):
        policy.act(grid, box_mask, agent_pos[:, :3])
    with pytest.raises(ConfigError, match=r"agent_pos must have shape \[E, N, 2\]"):
        policy.act(grid, box_mask, agent_pos[0])
    with pytest.raises(ConfigError, match="box_mask must have shape"):
        policy.act(grid, box_mask[..., :2], agent_pos)
    with pytest.raises(ConfigError, match="hidden must have shape"):
        policy.act(grid, box_mask, agent_pos, np.zeros((E, N, 2), np.float32))


def test_weights_round_trip_bytes_and_file(tmp_path: Path) -> None:
    grid, box_mask, agent_pos = observations(3)
    policy = Policy(MODEL, GroupingConfig(mode=GroupingMode.RANDOM, tau=0.4))
    data = policy_bytes(policy, version=17)
    clone, version = policy_from_bytes(data)
    assert version == 17
    assert clone.model_config == MODEL and clone.grouping_config == policy.grouping_config
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(clone.state_dict()[key], value, rtol=0, atol=0)
    # Same weights and same grouping -> same greedy decision.
    single = GroupingConfig(mode=GroupingMode.SINGLE)
    a, _ = policy_from_bytes(data, grouping=single)
    b, _ = policy_from_bytes(data, grouping=single)
    np.testing.assert_array_equal(
        a.act(grid, box_mask, agent_pos, greedy=True).actions, b.act(grid, box_mask, agent_pos, greedy=True).actions
    )
    path = tmp_path / "weights" / "policy.safetensors"
    save_policy(policy, path, version=18)
    loaded, version = load_policy(path)
    assert version == 18 and list(path.parent.iterdir()) == [path]  # no temporary file left
    fresh = Policy(MODEL)
    assert load_weights(fresh, path.read_bytes()) == 18
    torch.testing.assert_close(fresh.state_dict()["actor.head.weight"], policy.state_dict()["actor.head.weight"])


def test_weights_errors(tmp_path: Path) -> None:
    data = policy_bytes(Policy(MODEL), version=1)
    with pytest.raises(ConfigError, match="truncated"):
        policy_from_bytes(data[:4])
    with pytest.raises(ConfigError, match="not a safetensors file"):
        policy_from_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(ConfigError, match="saved for"):
        load_weights(Policy(ModelConfig(embed_dim=16, num_heads=4)), data)
    bumped = data.replace(f'"schema_version":"{SCHEMA_VERSION}"'.encode(), b'"schema_version":"9"')
    assert bumped != data
    with pytest.raises(ConfigError, match="schema version '9'"):
        policy_from_bytes(bumped)
    import safetensors.torch

    foreign = safetensors.torch.save({"x": torch.zeros(2)}, metadata={"format": "pt"})
    with pytest.raises(ConfigError, match="not SOS-MARL policy weights"):
        policy_from_bytes(foreign)
    with pytest.raises(ConfigError, match="cannot read policy weights"):
        load_policy(tmp_path / "missing.safetensors")


def test_initial_weights_depend_on_the_seed_alone() -> None:
    # The in-process runner builds its rollout workers' policies before the learner's, the learner actor builds
    # the learner's first: the same seed must give the same networks whatever drew from torch's generator before.
    torch.manual_seed(0)
    first = Policy(seed=7).state_dict()
    torch.manual_seed(1)
    torch.rand(1000)
    Policy(seed=3)
    again = Policy(seed=7).state_dict()
    assert all(torch.equal(first[k], again[k]) for k in first)
    other = Policy(seed=8).state_dict()
    assert not all(torch.equal(first[k], other[k]) for k in first)
    after = torch.rand(1)
    torch.manual_seed(1)
    torch.rand(1000)
    assert torch.equal(torch.rand(1), after)  # building policies left the global generator where it was


def test_with_a_related_prior_above_tau_the_untrained_learned_grouping_is_the_distance_grouping() -> None:
    rng = np.random.default_rng(0)
    grid = (rng.random((4, 5, 9, 11, 11)) < 0.15).astype(np.uint8)
    box_mask, agent_pos = rng.random((4, 5, X)) < 0.6, rng.integers(0, 8, size=(4, 5, 2))
    model = MODEL.replace(related_prior=0.9)
    auto = Policy(model, GroupingConfig(mode=GroupingMode.AUTO), seed=5).act(grid, box_mask, agent_pos).groups
    distance = Policy(model, GroupingConfig(mode=GroupingMode.DISTANCE), seed=5).act(grid, box_mask, agent_pos).groups
    assert np.array_equal(auto.group_id, distance.group_id) and (auto.group_id != np.arange(5)).any()
    # Without the prior this seed's untrained scorer puts every pair below tau and groups none (issue 23).
    plain = Policy(MODEL, GroupingConfig(mode=GroupingMode.AUTO), seed=5).act(grid, box_mask, agent_pos).groups
    assert (plain.group_id == np.arange(5)).all()


def test_with_a_keep_margin_the_previous_groups_ride_in_the_hidden_array_and_hold_a_pair() -> None:
    rng = np.random.default_rng(0)
    grid = (rng.random((1, 2, 9, 11, 11)) < 0.15).astype(np.uint8)
    box_mask, agent_pos = rng.random((1, 2, X)) < 0.6, np.array([[[3, 3], [3, 4]]])
    grouping = GroupingConfig(mode=GroupingMode.AUTO, keep_margin=0.3)
    policy = Policy(MODEL.replace(related_prior=0.45), grouping, seed=5)  # every pair at w = 0.45 < tau
    plain = Policy(MODEL.replace(related_prior=0.45), GroupingConfig(mode=GroupingMode.AUTO), seed=5)
    assert policy.hidden_size == plain.hidden_size + 1
    first = policy.act(grid, box_mask, agent_pos)
    assert first.groups.group_id.tolist() == [[0, 1]]  # w < tau: no group yet
    affect, recurrent = policy.split_hidden(first.hidden)
    np.testing.assert_array_equal(first.hidden[..., policy.affect.hidden_size], [[1, 2]])  # group id + 1
    # Had the two been grouped at the previous step, the margin keeps them together at w = 0.45 > 0.5 - 0.3.
    grouped = first.hidden.copy()
    grouped[..., policy.affect.hidden_size] = 1
    assert policy.act(grid, box_mask, agent_pos, grouped).groups.group_id.tolist() == [[0, 0]]
    # The affect state and the recurrent state are where they were: the previous group sits between them.
    np.testing.assert_allclose(affect, plain.split_hidden(plain.act(grid, box_mask, agent_pos).hidden)[0], rtol=1e-5,
                               atol=1e-6)
    assert recurrent.shape[-1] == policy.recurrent_size


def test_with_a_minimum_lifetime_a_young_group_holds_and_its_age_rides_in_the_hidden_array() -> None:
    rng = np.random.default_rng(0)
    grid = (rng.random((1, 2, 9, 11, 11)) < 0.15).astype(np.uint8)
    box_mask, agent_pos = rng.random((1, 2, X)) < 0.6, np.array([[[3, 3], [3, 4]]])
    grouping = GroupingConfig(mode=GroupingMode.AUTO, min_group_lifetime=3)
    policy = Policy(MODEL.replace(related_prior=0.05), grouping, seed=5)  # every pair far below tau
    plain = Policy(MODEL.replace(related_prior=0.05), GroupingConfig(mode=GroupingMode.AUTO), seed=5)
    assert policy.hidden_size == plain.hidden_size + 2
    hs = policy.affect.hidden_size
    first = policy.act(grid, box_mask, agent_pos)
    assert first.groups.group_id.tolist() == [[0, 1]]
    np.testing.assert_array_equal(first.hidden[..., hs : hs + 2], [[[1, 0], [2, 0]]])  # group id + 1, steps
    young = first.hidden.copy()
    young[..., hs], young[..., hs + 1] = 1, 2  # grouped at the previous step, for 2 steps
    held = policy.act(grid, box_mask, agent_pos, young)
    assert held.groups.group_id.tolist() == [[0, 0]]  # w = 0.05, but the group is younger than 3 steps
    np.testing.assert_array_equal(held.hidden[..., hs + 1], [[3, 3]])
    assert policy.act(grid, box_mask, agent_pos, held.hidden).groups.group_id.tolist() == [[0, 1]]  # 3 steps: free


def test_an_acting_tau_replaces_the_configured_one_and_rides_with_the_weights() -> None:
    rng = np.random.default_rng(0)
    grid = (rng.random((1, 2, 9, 11, 11)) < 0.15).astype(np.uint8)
    box_mask, agent_pos = rng.random((1, 2, X)) < 0.6, np.array([[[3, 3], [3, 4]]])
    policy = Policy(MODEL.replace(related_prior=0.7), GroupingConfig(mode=GroupingMode.AUTO), seed=5)  # w = 0.7
    assert policy.acting_tau is None
    assert policy.act(grid, box_mask, agent_pos).groups.group_id.tolist() == [[0, 0]]  # 0.7 > tau = 0.5
    policy.acting_tau = 0.8
    assert policy.act(grid, box_mask, agent_pos).groups.group_id.tolist() == [[0, 1]]  # 0.7 < 0.8
    assert policy.grouping_config.tau == 0.5  # the config is not changed
    loaded, _ = policy_from_bytes(policy_bytes(policy, 3))
    assert loaded.acting_tau == 0.8
    policy.acting_tau = None
    assert policy_from_bytes(policy_bytes(policy, 3))[0].acting_tau is None
    with pytest.raises(ConfigError, match="acting tau"):
        policy.acting_tau = 1.5


def test_the_random_copies_group_at_random_and_the_others_as_learned() -> None:
    rng = np.random.default_rng(0)
    grid = (rng.random((6, 5, 9, 11, 11)) < 0.15).astype(np.uint8)
    box_mask, agent_pos = rng.random((6, 5, X)) < 0.6, rng.integers(0, 4, size=(6, 5, 2))
    model = MODEL.replace(related_prior=0.05)  # every learned w far below tau: no learned group
    policy = Policy(model, GroupingConfig(mode=GroupingMode.AUTO), seed=5)
    copies = np.array([True, True, True, False, False, False])
    mixed = policy.act(grid, box_mask, agent_pos, random_copies=copies).groups
    learned = policy.act(grid, box_mask, agent_pos).groups
    assert (learned.group_id == np.arange(5)).all()
    np.testing.assert_array_equal(mixed.group_id[~copies], learned.group_id[~copies])
    assert (mixed.group_id[copies] != np.arange(5)).any()  # crowded copies: about half the pairs above tau
    # form_groups takes the same copies (the final states of truncated episodes)
    final = policy.form_groups(grid[3:], box_mask[3:], agent_pos[3:], policy.initial_hidden(3, 5), copies[3:])
    np.testing.assert_array_equal(final.group_id, learned.group_id[3:])
