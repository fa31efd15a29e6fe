"""Model-side configs of SOS-MARL (networks, grouping, losses) and the project's config entry points.

Every config is a frozen pydantic model (``common.config_model.ConfigModel``) with a docstring per field
(its description) and its bounds as ``Field`` constraints; derived values are properties. Configs are built
by keywords or with :func:`from_dict` / :func:`load_yaml` (strict: unknown keys, wrong types and invalid
values raise :class:`ConfigError`), and later configs (the trainer's) compose these as nested fields.
"""

from __future__ import annotations

import enum
from typing import Annotated

from pydantic import Field, model_validator

from env_server.constants import NUM_ACTIONS
from common.config_model import ConfigModel
from common.config_io import (
    ConfigError,
    apply_overrides,
    from_dict,
    load_yaml,
    parse_override,
    require,
    to_dict,
    with_overrides,
)

__all__ = [
    "ConfigError",
    "ConfigModel",
    "GroupingConfig",
    "AdvantageForm",
    "GroupingMode",
    "LossConfig",
    "ModelConfig",
    "ReturnTarget",
    "StatePooling",
    "apply_overrides",
    "from_dict",
    "linear_schedule",
    "load_yaml",
    "parse_override",
    "require",
    "to_dict",
    "with_overrides",
]


_Channels = Annotated[int, Field(ge=1)]
"""A convolution's channel count."""


def linear_schedule(start: float, final: float, steps: int, t: int) -> float:
    """``start`` moving linearly to ``final`` over ``steps`` (``final`` from t = steps on; steps 0: at once)."""
    if steps <= 0:
        return final
    return start + min(1.0, max(0, t) / steps) * (final - start)


class StatePooling(enum.Enum):
    """How the global-state encoder pools a set of entities into one vector."""

    MEAN = "mean"
    """DeepSets: per-entity MLP, masked mean and max over the set."""
    ATTENTION = "attention"
    """One learned query attends over the set (pooling by multi-head attention)."""


class ModelConfig(ConfigModel):
    """Sizes of the SOS-MARL networks (one set shared by actor, critic, mixer and scoring nets)."""

    SECTION = "model"

    embed_dim: int = Field(64, ge=1)
    """d: width of observation codes, transformer tokens and action embeddings."""
    num_heads: int = Field(2, ge=1)
    """Attention heads of the group encoder, the decoders and the GAT fusion; divides embed_dim.

    Few heads on purpose: groups have K <= 4 tokens, where attention costs per (group, head)
    pair, not per FLOP (4 heads measured 1.6x slower than 2 forward + backward)."""
    encoder_layers: int = Field(1, ge=0)
    """Transformer encoder blocks over a group's codes."""
    decoder_layers: int = Field(1, ge=1)
    """Causal decoder blocks of the actor and of the critic (each has its own)."""
    mlp_ratio: int = Field(2, ge=1)
    """Hidden width of every transformer MLP, as a multiple of embed_dim."""
    obs_boxes: int = Field(3, ge=1)
    """x: box maps per observation (the observation has 3 + 2x channels)."""
    far_boxes: bool = False
    """The far-box observation (issue 24): box slots that the boxes in the 11x11 window leave free show the
    nearest boxes beyond it, their footprint clamped onto the window's edge and their best next anchor one push
    from there (a direction to walk and the way the box must go, not its distance; docs/INTERFACES.md). The
    world writes it (``BoxPushCore(far_boxes=)``): every env a run or an evaluation builds for this policy
    reads it from here. Off: the paper's window only."""
    env_cnn_channels: tuple[_Channels, _Channels] = (16, 32)
    """Channels of the two 2x2 stride-2 convolutions of the environment-map CNN (12x12 -> 6x6 -> 3x3)."""
    box_cnn_channels: tuple[_Channels, _Channels] = (8, 16)
    """Channels of the box-map CNN (shared by the x box maps, which carry one 2x2 box each)."""
    mixer_hidden: int = Field(32, ge=1)
    """Hidden width of the QMIX mixing layer."""
    state_dim: int = Field(64, ge=1)
    """Width of the global-state encoding that feeds the mixer's hypernetworks."""
    state_pooling: StatePooling = StatePooling.MEAN
    """Entity-set pooling of the global-state encoder."""
    scoring_hidden: int = Field(32, ge=1)
    """Hidden width of the affect GRU and of the related-score MLP."""
    related_prior: float | None = Field(None, gt=0, lt=1)
    """Start the related score at this value for every pair (its head's last layer: weights zero, bias
    logit(prior)); None: the head's default initialisation, w = 0.40-0.54 by seed, below tau = 0.5 for every pair
    in 4 of 5 seeds (issue 23). Above ``grouping.tau`` the learned grouping starts as the distance grouping
    (every neighbour pair an edge) and prunes the pairs its labels say are not coupled, instead of waiting for
    positives that no grouped play makes."""
    mask_wall_moves: bool = True
    """Mask moves into a wall out of the actor's choices and out of the critic's max over actions
    (``learner.networks.action_mask``): they are no-ops, and a greedy policy that picks one loops forever."""
    mask_collisions: bool = False
    """In a group's sequential decision, a member may not move into the cell an earlier member moves into, nor
    swap cells with it (the world stops both; ``learner.networks.action_mask.collision_free``): acting and
    learning apply the same mask. Groups of one are unaffected."""
    greedy_collision_mask: bool = True
    """Apply ``mask_collisions``'s mask to greedy decisions (evaluation, ``sosmarl eval``, the policy server)
    even where the policy learned without it; sampled decisions, and so training, are unchanged. A memoryless
    greedy team repeats a refused joint move forever (two agents entering one cell: most of the room policy's
    failures); with the mask the later member picks its best move that the world accepts. Measured on the
    shipped ``close-1b2a-10`` policy: 93.8% -> 99.8% greedy success (docs/LEARNING.md)."""

    recurrent: bool = False
    """A GRU cell over time before the group encoder (the memory of MAPPO's recurrent policy): each agent's
    token is f_t + g h_t, h_t = GRU(f_t, h_{t-1}), g a gate that starts at zero (``learner.networks.memory``),
    its state carried with the affect GRU's in the policy's hidden
    array (acting, evaluation, the policy server) and stored per step in the trajectory batch. The learner
    trains it from the stored state, one step of gradient (R2D2's stored state without burn-in; docs/MODEL.md).
    A memoryless greedy team that enters a loop stays in it (``close-2b4a-14``: 241 of 243 greedy failures are
    state cycles, docs/LEARNING.md)."""

    frame_stack: int = Field(1, ge=1)
    """k: frame stacking on the codes, the memory's simpler alternative (issue 24): with k > 1 each agent's token
    is f_t + g W [f_{t-1}, ..., f_{t-k+1}], its codes of the k - 1 previous steps (zeros before its episode's
    start) through one linear layer and a gate that starts at zero (``learner.networks.memory.CodeStack``); the
    previous codes ride in the recurrent state's columns, so the rollout stores them per row and the learner
    reads them back (the behaviour policy's codes, as the GRU's stored state). 1 = off; not with ``recurrent``."""

    last_action: bool = False
    """Add a learned embedding of each agent's own previous action (none at an episode's first step) to its code
    (EPyMARL's ``obs_last_action``), zero-initialised so that an untrained one leaves the decisions as they were.
    The one-hot rides after the recurrent state in the policy's hidden array (the policy writes the action it
    decided), so the rollout stores it per row and the learner reads it back with the rest of the state. Why: a
    greedy team's remaining failures on ``close-2b4a-14`` are two-step position cycles (docs/LEARNING.md), in
    which an agent undoes its last move."""

    agent_ids: int = Field(0, ge=0)
    """Add a learned embedding of each agent's index (0 .. N - 1 in its copy) to its code, for up to this many
    agents (EPyMARL's ``obs_agent_id``: a one-hot through a linear layer): 0 = off, the agents are
    interchangeable, as the paper's are. With it the team can break its symmetry (which pair takes which box)
    by identity, and a policy cannot play more agents than it has embeddings (the 100-agent scenarios)."""

    @model_validator(mode="after")
    def _heads_divide_width(self) -> ModelConfig:
        require(
            self.embed_dim % self.num_heads == 0,
            f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})",
        )
        require(not (self.recurrent and self.frame_stack > 1),
                f"model.frame_stack ({self.frame_stack}) and model.recurrent are two memories: choose one")
        return self

    @property
    def obs_channels(self) -> int:
        """C = 3 + 2x channels of one observation grid."""
        return 3 + 2 * self.obs_boxes

    @property
    def num_actions(self) -> int:
        """A: actions per agent."""
        return NUM_ACTIONS


class GroupingMode(enum.Enum):
    """How agents are grouped every step (the paper's grouping ablations)."""

    AUTO = "auto"
    """Self-organised: edges where the related score w > tau between neighbours, capped components."""
    SINGLE = "single"
    """One group of all agents of an environment copy (MAT-like sequential decision)."""
    RANDOM = "random"
    """Rand-group: sigma and w drawn uniformly in [0, 1], then the auto procedure."""
    NONE = "none"
    """Every agent its own group: no sequence."""
    DISTANCE = "distance"
    """Every neighbour pair joined (w = 1 for each pair closer than ``neighbour_distance``), then the auto
    procedure's capped components: the agents near one another decide in sequence, with no scorer to train
    (the pushers of one box are adjacent). A fixed rule, not the paper's: the grouping by distance that runs
    before the scorers are trained (issue 23), and the room recipe's grouping for several boxes."""


class DecisionOrder(enum.Enum):
    """Who decides first inside a group (the order of the sequential actor)."""

    AFFECT = "affect"
    """Descending affect score sigma (the paper: the agent that affects the others most leads), ties by id."""
    INDEX = "index"
    """Ascending agent index: a fixed order, for runs whose affect scorer is never trained (no probe
    workers): an untrained sigma differs between agents by ~0.002 and its order flips at random."""


class GroupingConfig(ConfigModel):
    """Self-organised grouping (DESIGN.md 3.2)."""

    SECTION = "grouping"

    mode: GroupingMode = GroupingMode.AUTO
    """Which grouping procedure runs every step."""
    tau: float = Field(0.5, ge=0, le=1)
    """Edge threshold: i and j are joined when w_ij > tau (auto and random modes; distance mode joins every
    neighbour pair, its w being 1, unless tau = 1)."""
    neighbour_distance: float = Field(3.0, gt=0)
    """v: only agents at Euclidean cell distance < v are candidate pairs."""
    max_group_size: int = Field(4, ge=1)
    """Cap on the size of a group in auto, random and distance modes (single mode ignores it)."""
    keep_margin: float = Field(0.0, ge=0, le=1)
    """Hysteresis of the learned grouping (auto mode): a pair that was in one group at the previous step stays
    an edge while w > tau - keep_margin, and ranks above the new pairs, so that groups do not flicker with w's
    noise around tau (issue 23); 0 = off. Each agent's previous group rides in the policy's hidden array (one
    column after the affect GRU's state: group id + 1, 0 at an episode's start)."""
    min_group_lifetime: int = Field(0, ge=0)
    """L: a minimum lifetime of the learned groups (auto mode): a pair grouped at the previous step stays an edge
    whatever its w while one of its two agents has been in a group for fewer than L steps without a break, so a
    group formed before a push holds through it (issue 23); 0 = off. Each agent's steps in a group ride in the
    policy's hidden array too (a column after the previous group)."""
    train_random_share: float = Field(0.0, ge=0, lt=1)
    """Auto mode: the share of a rollout worker's copies (the first round(share x E)) whose agents group at random
    in training (the paper's Rand-group: sigma and w drawn uniformly every step), so that grouped play stays in
    the training distribution while the learned grouping is still sparse (issue 23); evaluation, render and the
    policy server never do. 0 = off."""
    order: DecisionOrder = DecisionOrder.AFFECT
    """The decision order inside a group (random mode draws sigma at random, so ``affect`` is a random order
    there); ``index`` where no probe workers train the affect scorer."""


class ReturnTarget(enum.Enum):
    """Which bootstrapped target the TD loss on Q_tot uses."""

    LAMBDA = "lambda"
    """TD(lambda) returns with lambda = td_lambda."""
    NSTEP = "nstep"
    """n-step returns with n = n_step."""


class AdvantageForm(enum.Enum):
    """Which advantage the actor's PPO loss uses (docs/LEARNING.md, the ablation table)."""

    CRITIC = "critic"
    """The paper's A^m = Q^m - V^m from the group critic alone."""
    GAE = "gae"
    """GAE of the team reward against the value head (MAPPO, MAT)."""
    MIX = "mix"
    """alpha A_GAE + (1 - alpha) (Q^m - V^m), alpha = advantage_mix."""
    SEQUENTIAL = "sequential"
    """Q^m - V^m for the leaders of a group (m < k), GAE for its last decider (m = k, and lone agents).
    With the greedy decomposition target a leader's Q^m assumes that the later agents answer its action
    best, which is what overcomes relative overgeneralisation; the last decider faces no later agent of
    its group, so the real returns teach it directly, in the batch that saw them."""


class RelatedLoss(enum.Enum):
    """How the related score w is fitted to the probe's pair labels (``learner.losses.related_loss``)."""

    MSE = "mse"
    """The paper's squared error: on rare positives it learns about their base rate (issue 23)."""
    BCE = "bce"
    """Binary cross-entropy against the (soft) labels."""
    BALANCED_BCE = "balanced_bce"
    """Binary cross-entropy in which the positive and the negative label mass of a minibatch weigh half each:
    a pair that is coupled once in 15 counts as much as the 14 that are not."""


class LossConfig(ConfigModel):
    """Coefficients and targets of the SOS-MARL losses (DESIGN.md 3.4)."""

    SECTION = "loss"

    clip_eps: float = Field(0.2, gt=0, lt=1)
    """PPO clip range epsilon of the per-agent ratio (paper eq. 2)."""
    entropy_coef: float = Field(0.03, ge=0)
    """Weight of the entropy bonus (subtracted from the actor loss) at the first update."""
    entropy_coef_final: float = 0.002
    """Entropy weight reached after ``entropy_decay_updates`` updates, linearly (< 0: no schedule, the
    weight stays ``entropy_coef``). A high start keeps the team exploring until the critic has seen joint
    pushes; the decay lets the policy sharpen on what it learned."""
    entropy_decay_updates: int = Field(200, ge=0)
    """Updates over which the entropy weight moves from ``entropy_coef`` to ``entropy_coef_final``."""
    entropy_decay_after_curriculum: bool = True
    """Count the schedule's updates from the first batch whose episodes start from the scenario's own
    distribution (``TrajectoryBatch.scenario_starts``: the start curriculum is done), so that the weight stays
    at ``entropy_coef`` while the curriculum runs (the default: on ``close-1b2a-10``, 3 seeds x 512k env steps,
    final greedy 0.52-0.62 against 0.03-0.20 without it, docs/LEARNING.md); False: from the first update, when
    the weight reaches its floor around curriculum level 3. A run without a curriculum (fixed starts, or
    ``explore.curriculum: false``) decays from its first update either way."""
    entropy_coef_curriculum: float | None = Field(None, ge=0)
    """With ``entropy_decay_after_curriculum``: the weight moves from ``entropy_coef`` to this over the first
    ``entropy_curriculum_updates`` updates while the curriculum runs, and the schedule after it starts from
    the weight reached (None: it stays ``entropy_coef`` until the curriculum's end). Four agents: at 0.03
    the near-uniform team (entropy 1.2-1.3 of 1.61) climbs one level per ~130 updates; at 0.01 from the
    start it stalls at level 1, and switched to 0.01 at level 2 it ends the curriculum 350 updates later;
    0.03 -> 0.01 over 400 updates ends it after 1,038 (``close-2b4a-14``, docs/LEARNING.md)."""
    entropy_curriculum_updates: int = Field(500, ge=1)
    """Updates over which the weight moves to ``entropy_coef_curriculum`` while the curriculum runs."""
    gamma: float = Field(0.99, ge=0, le=1)
    """Discount factor of the TD targets."""
    target: ReturnTarget = ReturnTarget.LAMBDA
    """TD(lambda) or n-step target for Q_tot."""
    td_lambda: float = Field(0.8, ge=0, le=1)
    """lambda of the TD(lambda) target."""
    n_step: int = Field(3, ge=1)
    """n of the n-step target."""
    td_coef: float = Field(1.0, ge=0)
    """Weight of the TD loss on Q_tot (paper eq. 3)."""
    decomposition_coef: float = Field(1.0, ge=0)
    """Weight of the recursive decomposition loss Q^m -> V^{m+1}."""
    aux_coef: float = Field(0.1, ge=0)
    """Weight of the auxiliary state-reconstruction loss (paper eq. 1)."""
    affect_coef: float = Field(1.0, ge=0)
    """Weight of the affect-score MSE."""
    related_coef: float = Field(1.0, ge=0)
    """Weight of the related-score loss."""
    related_loss: RelatedLoss = RelatedLoss.MSE
    """How w is fitted to the pair labels (see RelatedLoss); the paper's MSE by default."""
    normalise_advantages: bool = False
    """Normalise each advantage (critic and GAE) to zero mean, unit std over the valid agents of a minibatch.
    Off by default: with a nearly flat critic, normalisation turns its small systematic preference for
    keeping away from boxes (a lone push costs -0.5) into unit-size steps, and the policy collapses onto
    avoidance within a few dozen updates (measured, docs/LEARNING.md); unnormalised steps stay as small as
    the value differences until the joint pushes show up."""
    advantage: AdvantageForm = AdvantageForm.SEQUENTIAL
    """The actor's advantage (see AdvantageForm)."""
    advantage_mix: float = Field(0.5, ge=0, le=1)
    """alpha of ``advantage: mix``: A = alpha A_GAE + (1 - alpha) (Q^m - V^m)."""
    match_leader_scale: bool = False
    """With ``advantage: sequential``: rescale the leaders' critic advantages in each minibatch to the spread of
    the last deciders' GAE advantages (``learner.advantages.match_leader_scale``), so that a group's leader
    does not learn several times slower than its last decider."""
    leader_gae_weight: float = Field(0.0, ge=0, le=1)
    """beta: with ``advantage: sequential``, a group's leaders take beta A_GAE + (1 - beta) (Q^m - V^m) (0: the
    critic's alone). The critic's Q^m of an action the leader rarely takes stays where it started, and the leader,
    which follows it, goes on not taking it (measured: a leader whose first step from beside a push cell walks
    away 81% of the time, its critic valuing the step into the push cell at 0.3 against 10.5 after it;
    docs/LEARNING.md); the GAE share grounds the leader in the returns its sampled actions actually got."""
    leader_gae_weight_final: float | None = Field(None, ge=0, le=1)
    """beta after the schedule: beta moves linearly from ``leader_gae_weight`` to this over
    ``leader_gae_weight_updates`` updates of the entropy clock (which counts from the curriculum's end with
    ``entropy_decay_after_curriculum``) from its update ``leader_gae_weight_after`` on, then stays; None: beta stays ``leader_gae_weight``. Why 1: the
    greedy-target critic values every action by its best continuation, so once the team succeeds its Q^m - V^m
    no longer tells the leader that a failing action fails; a seed at 100% sampled success collapsed to 0 within 20
    updates on it at lr 5e-5, and from the same checkpoint beta = 1 held 100% (docs/LEARNING.md)."""
    leader_gae_weight_after: int = Field(0, ge=0)
    """Update of the entropy clock at which beta starts to move to ``leader_gae_weight_final``. Why later than the
    curriculum's end: the critic's share is what lets a team relearn a kind of start it had given up (the hard
    starts' seeds did so within 400 updates of the end with beta 0.5, and stalled near 30% with beta ramped to 1
    over the first 200; docs/LEARNING.md), and the collapse came later."""
    leader_gae_weight_updates: int = Field(200, ge=0)
    """Updates of the entropy clock over which beta moves to ``leader_gae_weight_final`` (0: at once)."""
    gae_lambda: float = Field(0.95, ge=0, le=1)
    """lambda of the GAE advantage (MAPPO's and MAT's default)."""
    value_coef: float = Field(0.5, ge=0)
    """Weight of the value head's MSE against the GAE return targets."""
    anchor_coef: float = Field(1.0, ge=0)
    """Weight of the VDN-style anchor (sum of a state's Q_g -> the TD target of Q_tot), which keeps the group
    values, and so the critic's advantage, sensitive to the joint action (docs/LEARNING.md)."""

    def leader_weight(self, updates: int) -> float:
        """beta at update number ``updates`` of the entropy clock (``leader_gae_weight_final``'s schedule)."""
        final = self.leader_gae_weight_final
        if final is None:
            return self.leader_gae_weight
        return linear_schedule(self.leader_gae_weight, final, self.leader_gae_weight_updates,
                               updates - self.leader_gae_weight_after)

    def entropy_weight(self, updates: int, learner_updates: int | None = None) -> float:
        """The entropy weight at update number ``updates`` of the entropy clock, the learner having made
        ``learner_updates`` updates in all (None: as many as the clock); the schedule above, and, with
        ``entropy_coef_curriculum``, the decay while the clock waits for the curriculum's end."""
        if self.entropy_coef_final < 0:
            return self.entropy_coef
        start = self.entropy_coef
        if self.entropy_coef_curriculum is not None and self.entropy_decay_after_curriculum:
            before = (updates if learner_updates is None else learner_updates) - updates  # updates before the clock
            start = linear_schedule(self.entropy_coef, self.entropy_coef_curriculum, self.entropy_curriculum_updates,
                                    before)
        return linear_schedule(start, self.entropy_coef_final, self.entropy_decay_updates, updates)
