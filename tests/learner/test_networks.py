"""Shapes, masks, causality, cached decoding, monotonic mixing and small overfit tests of the networks."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from learner.config import ModelConfig, StatePooling
from learner.networks.actor import SequentialActor, action_log_prob
from learner.networks.critic import GroupCritic, expected_q, group_q, taken_q
from learner.networks.group_encoder import GroupEncoder
from learner.networks.mixer import GroupMixer, group_states, make_target, update_target
from learner.networks.obs_encoder import MapCNN, ObsEncoder
from learner.networks.scoring import AffectScorer, RelatedScorer
from learner.networks.state_encoder import GlobalStateEncoder
from learner.state_features import (
    AUX_STATE_DIM,
    aux_state_targets,
    entity_sets,
    nearest_box_features,
)

SMALL = ModelConfig(embed_dim=32, num_heads=4, encoder_layers=1, decoder_layers=2, state_dim=32, scoring_hidden=16)
TINY = ModelConfig(embed_dim=16, num_heads=2, encoder_layers=1, decoder_layers=1, state_dim=16, scoring_hidden=16)


@pytest.fixture(autouse=True)
def _seed_and_one_thread():
    # Tiny tensors: a second OpenMP thread only adds synchronisation (and stalls on a busy CI core).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def random_obs(b: int, x: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    grid = (torch.rand(b, 3 + 2 * x, 11, 11, generator=gen) < 0.15).to(torch.uint8)
    box_mask = torch.rand(b, x, generator=gen) < 0.6
    return grid, box_mask


def mixed_groups(sizes: list[int], dim: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """memory [G, K, d] with garbage in padded slots and mask [G, K] for groups of the given sizes."""
    gen = torch.Generator().manual_seed(seed)
    k = max(sizes)
    mask = torch.arange(k)[None, :] < torch.tensor(sizes)[:, None]
    return torch.randn(len(sizes), k, dim, generator=gen) * 3, mask


def random_actions(mask: torch.Tensor, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, 5, mask.shape, generator=gen) * mask


# ---- observation encoder -------------------------------------------------------------------------


def test_map_cnn_equals_two_strided_convolutions() -> None:
    cnn = MapCNN(2, (8, 16), 32)
    conv1, conv2 = torch.nn.Conv2d(2, 8, 2, stride=2), torch.nn.Conv2d(8, 16, 2, stride=2)
    with torch.no_grad():
        conv1.weight.copy_(cnn.conv1.weight.view(8, 2, 2, 2))
        conv1.bias.copy_(cnn.conv1.bias)
        conv2.weight.copy_(cnn.conv2.weight.view(16, 2, 2, 8).permute(0, 3, 1, 2))
        conv2.bias.copy_(cnn.conv2.bias)
    maps = torch.rand(6, 2, 11, 11)
    feat = F.relu(conv2(F.relu(conv1(F.pad(maps, (0, 1, 0, 1))))))  # [6, 16, 3, 3]
    expected = cnn.proj(feat.permute(0, 2, 3, 1).reshape(6, -1))
    torch.testing.assert_close(cnn(maps), expected, rtol=1e-5, atol=1e-5)


def test_obs_encoder_shape_and_box_mask() -> None:
    encoder = ObsEncoder(SMALL)
    grid, box_mask = random_obs(10)
    box_mask[:, 1] = False
    codes = encoder(grid, box_mask)
    assert codes.shape == (10, SMALL.embed_dim)
    # Node 0 is the environment map's CNN code, node 1 + j box slot j's (shared box CNN).
    nodes = encoder.map_codes(encoder.patches(grid))
    torch.testing.assert_close(nodes[:, 0], encoder.env_cnn(grid[:, :3].float()))
    for j in range(3):
        torch.testing.assert_close(nodes[:, 1 + j], encoder.box_cnn(grid[:, 3 + 2 * j : 5 + 2 * j].float()))
    # A masked-out box slot's maps have no effect on the code.
    changed = grid.clone()
    changed[:, 5:7] = 1 - changed[:, 5:7]
    torch.testing.assert_close(encoder(changed, box_mask), codes)
    # A real box slot does.
    changed = grid.clone()
    changed[:, 3:5] = 1 - changed[:, 3:5]
    mask_all = box_mask.clone()
    mask_all[:, 0] = True
    assert not torch.allclose(encoder(changed, mask_all), encoder(grid, mask_all))


def test_obs_encoder_rejects_bad_shapes() -> None:
    from learner.config import ConfigError

    encoder = ObsEncoder(SMALL)
    grid, box_mask = random_obs(2, x=2)
    with pytest.raises(ConfigError, match="obs_boxes=3"):
        encoder(grid, box_mask)
    grid, box_mask = random_obs(2)
    with pytest.raises(ConfigError, match="box_mask"):
        encoder(grid, box_mask[:, :2])


# ---- group encoder -------------------------------------------------------------------------------


def test_group_encoder_mixed_sizes_are_independent_of_padding_and_batch() -> None:
    encoder = GroupEncoder(SMALL).eval()
    sizes = [1, 3, 4, 2]
    memory, mask = mixed_groups(sizes, SMALL.embed_dim)
    out = encoder(memory, mask)
    assert out.shape == memory.shape
    assert encoder.reconstruct(out).shape == (4, 4, AUX_STATE_DIM)
    # Padded inputs never reach valid outputs.
    noisy = memory.clone()
    noisy[~mask] = torch.randn(int((~mask).sum()), SMALL.embed_dim) * 10
    torch.testing.assert_close(encoder(noisy, mask)[mask], out[mask])
    # Each group alone (no padding) gives the same encoding as in the mixed batch.
    for g, size in enumerate(sizes):
        alone = encoder(memory[g : g + 1, :size], mask[g : g + 1, :size])
        torch.testing.assert_close(alone[0], out[g, :size], rtol=1e-5, atol=1e-5)


# ---- actor and critic ----------------------------------------------------------------------------


@pytest.mark.parametrize("net_cls", [SequentialActor, GroupCritic])
def test_causal_mask_hides_later_agents(net_cls: type) -> None:
    net = net_cls(SMALL).eval()
    memory, mask = mixed_groups([5, 5, 3], SMALL.embed_dim, seed=1)
    actions = random_actions(mask, seed=2)
    base = net(memory, mask, actions)
    for j in range(5):
        changed = actions.clone()
        changed[:, j] = (changed[:, j] + 1 + torch.arange(3)) % 5
        out = net(memory, mask, changed)
        # Changing a_j never changes the outputs at positions <= j ...
        torch.testing.assert_close(out[:, : j + 1], base[:, : j + 1])
        # ... and does change the next position where it exists.
        if j + 1 < 5:
            assert not torch.allclose(out[:2, j + 1], base[:2, j + 1])


@pytest.mark.parametrize("net_cls", [SequentialActor, GroupCritic])
def test_padding_never_reaches_valid_positions(net_cls: type) -> None:
    net = net_cls(SMALL).eval()
    memory, mask = mixed_groups([2, 4, 1], SMALL.embed_dim, seed=3)
    actions = random_actions(mask, seed=4)
    base = net(memory, mask, actions)
    noisy, noisy_actions = memory.clone(), actions.clone()
    noisy[~mask] = 7.0
    noisy_actions[~mask] = 3
    torch.testing.assert_close(net(noisy, mask, noisy_actions)[mask], base[mask])


def test_cached_actor_decoding_equals_teacher_forced_pass() -> None:
    actor = SequentialActor(SMALL).eval()
    memory, mask = mixed_groups([1, 4, 3, 2, 4], SMALL.embed_dim, seed=5)
    for greedy in (True, False):
        out = actor.act(memory, mask, greedy=greedy, generator=torch.Generator().manual_seed(0))
        assert torch.all(out.actions[~mask] == 0) and torch.all(out.log_prob[~mask] == 0)
        logits = actor(memory, mask, out.actions)
        torch.testing.assert_close(out.logits[mask], logits[mask], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out.log_prob[mask], action_log_prob(logits, out.actions)[mask], rtol=1e-5, atol=1e-5)
        if greedy:
            assert torch.equal(out.actions[mask], logits.argmax(-1)[mask])


def test_sampled_acting_follows_the_policy() -> None:
    actor = SequentialActor(SMALL).eval()
    memory, mask = mixed_groups([1] * 4000, SMALL.embed_dim, seed=6)
    memory[:] = memory[0]  # one distribution, 4000 draws
    out = actor.act(memory, mask, greedy=False, generator=torch.Generator().manual_seed(1))
    freq = torch.bincount(out.actions[:, 0], minlength=5).float() / 4000
    probs = torch.softmax(out.logits[0, 0], -1)
    assert torch.allclose(freq, probs, atol=0.03)


def test_critic_values_and_greedy_decoding() -> None:
    critic = GroupCritic(SMALL).eval()
    memory, mask = mixed_groups([3, 1, 4], SMALL.embed_dim, seed=7)
    actions, q_greedy = critic.greedy_decode(memory, mask)
    q_all = critic(memory, mask, actions)
    torch.testing.assert_close(q_greedy[mask], q_all[mask], rtol=1e-5, atol=1e-5)
    assert torch.equal(actions[mask], q_all.argmax(-1)[mask])
    probs = torch.softmax(torch.randn(3, 4, 5), -1)
    q_m, v_m = taken_q(q_all, actions), expected_q(q_all, probs)
    for g in range(3):
        for m in range(int(mask[g].sum())):
            assert q_m[g, m].item() == pytest.approx(q_all[g, m, actions[g, m]].item())
            expected = sum(probs[g, m, a] * q_all[g, m, a] for a in range(5)).item()
            assert v_m[g, m].item() == pytest.approx(expected, rel=1e-5)
    last = group_q(q_m, mask)
    assert last.tolist() == pytest.approx([q_m[0, 2].item(), q_m[1, 0].item(), q_m[2, 3].item()])
    # Greedy decoding reaches the max of Q at the last position given its prefix.
    assert torch.allclose(last, q_all[torch.arange(3), mask.sum(1) - 1].amax(-1))


# ---- mixer and state encoder ---------------------------------------------------------------------


def _state_batch(n_states: int, n_agents: int, n_boxes: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    agent_pos = torch.randint(0, 30, (n_states, n_agents, 2), generator=gen)
    last_action = torch.randint(0, 5, (n_states, n_agents), generator=gen)
    box_pos = torch.randint(0, 29, (n_states, n_boxes, 2), generator=gen)
    delivered = torch.rand(n_states, n_boxes, generator=gen) < 0.3
    potential = torch.randint(0, 40, (n_states, n_boxes), generator=gen) * ~delivered
    return agent_pos, last_action, box_pos, delivered, potential


@pytest.mark.parametrize("pooling", list(StatePooling))
def test_state_encoder_scales_and_is_permutation_invariant(pooling: StatePooling) -> None:
    config = ModelConfig(embed_dim=32, state_dim=32, state_pooling=pooling)
    encoder = GlobalStateEncoder(config)
    for n_agents, n_boxes in ((4, 2), (1000, 500)):
        agent_pos, last_action, box_pos, delivered, potential = _state_batch(2, n_agents, n_boxes)
        ents = entity_sets(agent_pos, last_action, box_pos, delivered, potential, 30, 30)
        s = encoder(ents)
        assert s.shape == (2, 32) and torch.isfinite(s).all()
        perm_a, perm_b = torch.randperm(n_agents), torch.randperm(n_boxes)
        shuffled = entity_sets(
            agent_pos[:, perm_a],
            last_action[:, perm_a],
            box_pos[:, perm_b],
            delivered[:, perm_b],
            potential[:, perm_b],
            30,
            30,
        )
        torch.testing.assert_close(encoder(shuffled), s, rtol=1e-4, atol=1e-5)
    # Every box delivered: still finite.
    agent_pos, last_action, box_pos, _, potential = _state_batch(1, 3, 2)
    ents = entity_sets(agent_pos, last_action, box_pos, torch.ones(1, 2, dtype=torch.bool), potential, 30, 30)
    assert torch.isfinite(encoder(ents)).all()


def _mixer_inputs(group_env: list[int], seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    g = len(group_env)
    n_states = max(group_env) + 1
    return (
        torch.randn(g, generator=gen) * 2,
        torch.randn(g, SMALL.embed_dim, generator=gen),
        torch.tensor(group_env),
        torch.randn(n_states, SMALL.state_dim, generator=gen),
    )


def test_mixer_is_monotonic_in_every_group_value() -> None:
    mixer = GroupMixer(SMALL)
    q, gs, env, state = _mixer_inputs([0, 0, 0, 1, 2, 2, 2, 2, 2, 2, 2])  # 3, 1 and 7 groups
    q.requires_grad_(True)
    q_tot = mixer(q, gs, env, state)
    assert q_tot.shape == (3,)
    grads = torch.stack([torch.autograd.grad(q_tot[b], q, retain_graph=True)[0] for b in range(3)])  # [Bs, G]
    assert torch.all(grads >= 0)
    # A group only affects its own state's Q_tot.
    for g, b in enumerate(env.tolist()):
        assert torch.all(grads[torch.arange(3) != b, g] == 0)
    # Perturbation: raising any Q_g never lowers Q_tot, over many random mixers.
    for seed in range(5):
        torch.manual_seed(seed)
        mixer = GroupMixer(SMALL)
        q, gs, env, state = _mixer_inputs([0, 0, 1, 1, 1], seed)
        base = mixer(q, gs, env, state)
        for g in range(5):
            for delta in (0.01, 1.0, 10.0):
                bumped = q.clone()
                bumped[g] += delta
                assert torch.all(mixer(bumped, gs, env, state) >= base - 1e-6)


def test_group_states_and_target_copies() -> None:
    memory, mask = mixed_groups([2, 1], 4)
    states = group_states(memory, mask)
    torch.testing.assert_close(states[0], memory[0, :2].mean(0))
    torch.testing.assert_close(states[1], memory[1, 0])
    online = GroupMixer(SMALL)
    target = make_target(online)
    assert not any(p.requires_grad for p in target.parameters()) and not target.training
    with torch.no_grad():
        for p in online.parameters():
            p.add_(1.0)
    before = [p.clone() for p in target.parameters()]
    update_target(target, online, rate=0.25)
    for p_t, p_b, p_o in zip(target.parameters(), before, online.parameters()):
        torch.testing.assert_close(p_t, 0.75 * p_b + 0.25 * p_o)
    update_target(target, online)
    for p_t, p_o in zip(target.parameters(), online.parameters()):
        torch.testing.assert_close(p_t, p_o)


def test_state_features() -> None:
    agent_pos = torch.tensor([[[5, 5], [0, 0], [20, 20]]])
    box_pos = torch.tensor([[[6, 8], [1, 1]]])
    delivered = torch.tensor([[False, True]])
    potential = torch.tensor([[10, 0]])
    feats = nearest_box_features(agent_pos, box_pos, delivered, potential, 30, 30)
    # Agent 0: box footprint rows 6-7, cols 8-9 -> Chebyshev 3, centre offset (1.5, 3.5) / 5.
    torch.testing.assert_close(feats[0, 0, :3], torch.tensor([0.3, 0.7, 1.0]))
    # Agent 1 ignores the delivered box; agent 2 is out of window (offset clipped).
    assert feats[0, 1, 2] == 0.0 and feats[0, 2, 2] == 0.0
    assert torch.all(feats[..., 3] == feats[0, 0, 3]) and 0 < feats[0, 0, 3] < 1
    mask = torch.tensor([[True, True, False]])
    targets = aux_state_targets(agent_pos[:, [0, 1, 2]], feats, mask)
    assert targets.shape == (1, 3, AUX_STATE_DIM)
    torch.testing.assert_close(targets[0, 0, :2], torch.tensor([0.5, 0.5]))
    assert torch.all(targets[0, 2] == 0)


# ---- scoring -------------------------------------------------------------------------------------


def test_related_score_is_symmetric_and_bounded() -> None:
    scorer = RelatedScorer(SMALL)
    features = scorer.agent_features(torch.randn(6, SMALL.embed_dim), torch.randn(6, SMALL.scoring_hidden))
    positions = torch.randint(0, 10, (6, 2))
    pairs = torch.tensor([[0, 1], [2, 5], [3, 4]])
    w = scorer(features, positions, pairs, 3.0)
    w_swapped = scorer(features, positions, pairs.flip(1), 3.0)
    assert torch.equal(w, w_swapped)
    assert torch.all((w >= 0) & (w <= 1))


def test_a_related_prior_starts_every_pair_at_it() -> None:
    scorer = RelatedScorer(SMALL.replace(related_prior=0.9))
    features = scorer.agent_features(torch.randn(6, SMALL.embed_dim), torch.randn(6, SMALL.scoring_hidden))
    w = scorer(features, torch.randint(0, 10, (6, 2)), torch.tensor([[0, 1], [2, 5], [3, 4]]), 3.0)
    torch.testing.assert_close(w, torch.full((3,), 0.9))


def test_affect_sequence_equals_stepping_with_resets() -> None:
    scorer = AffectScorer(SMALL)
    codes = torch.randn(5, 3, SMALL.embed_dim)
    reset = torch.zeros(5, 3, dtype=torch.bool)
    reset[2, 1] = True
    h0 = torch.randn(3, SMALL.scoring_hidden)
    sigma, states = scorer.forward_sequence(codes, h0, reset)
    hidden = h0
    for t in range(5):
        hidden = torch.where(reset[t][:, None], torch.zeros_like(hidden), hidden)
        s, hidden = scorer.step(codes[t], hidden)
        torch.testing.assert_close(sigma[t], s)
        torch.testing.assert_close(states[t], hidden)
    assert torch.all((sigma >= 0) & (sigma <= 1))


# ---- tiny overfit tests --------------------------------------------------------------------------


def _fit(params, loss_fn, steps: int, lr: float = 3e-3) -> float:
    opt = torch.optim.Adam(params, lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float(loss_fn())


def test_actor_overfits_a_fixed_batch() -> None:
    encoder, actor = GroupEncoder(TINY), SequentialActor(TINY)
    memory, mask = mixed_groups([4, 3, 2, 4, 1, 4], TINY.embed_dim, seed=8)
    # Targets that need the sequence: a_m = (a_{m-1} + m) % 5 after a group-specific leader action.
    target = torch.zeros_like(mask, dtype=torch.long)
    target[:, 0] = torch.tensor([0, 1, 2, 3, 4, 1])
    for m in range(1, 4):
        target[:, m] = (target[:, m - 1] + m) % 5
    target = target * mask

    def loss() -> torch.Tensor:
        logits = actor(encoder(memory, mask), mask, target)
        return F.cross_entropy(logits[mask], target[mask])

    params = list(encoder.parameters()) + list(actor.parameters())
    assert _fit(params, loss, 150) < 0.05


def test_critic_overfits_a_fixed_batch() -> None:
    encoder, critic = GroupEncoder(TINY), GroupCritic(TINY)
    memory, mask = mixed_groups([4, 2, 3, 1], TINY.embed_dim, seed=9)
    actions = random_actions(mask, seed=10)
    target = torch.randn(4, 4, 5, generator=torch.Generator().manual_seed(11))

    def loss() -> torch.Tensor:
        return ((critic(encoder(memory, mask), mask, actions) - target)[mask] ** 2).mean()

    params = list(encoder.parameters()) + list(critic.parameters())
    assert _fit(params, loss, 200) < 0.01


def test_scoring_nets_overfit_a_fixed_batch() -> None:
    encoder, affect, related = ObsEncoder(TINY), AffectScorer(TINY), RelatedScorer(TINY)
    grid, box_mask = random_obs(16, seed=12)
    gen = torch.Generator().manual_seed(13)
    sigma_label = torch.rand(4, 4, generator=gen)  # T = 4 steps of B = 4 agents
    pairs = torch.tensor([[0, 1], [0, 2], [1, 3], [2, 3]])
    w_label = torch.tensor([0.9, 0.1, 0.2, 0.8])
    positions = torch.randint(0, 6, (4, 2), generator=gen)
    codes = encoder(grid, box_mask).detach().view(4, 4, -1)

    def loss() -> torch.Tensor:
        sigma, states = affect.forward_sequence(codes, affect.initial_hidden(4), torch.zeros(4, 4, dtype=torch.bool))
        w = related(related.agent_features(codes[-1], states[-1]), positions, pairs, 3.0)
        return ((sigma - sigma_label) ** 2).mean() + ((w - w_label) ** 2).mean()

    params = list(affect.parameters()) + list(related.parameters())
    assert _fit(params, loss, 300, lr=1e-2) < 2e-3
