"""Config of the learner's update step (optimiser, epochs, targets, staleness)."""

from __future__ import annotations

import enum

from pydantic import Field, model_validator

from learner.config import ConfigModel, require


class Precision(enum.Enum):
    """Which precision the learner's (or a rollout worker's) network passes run in."""

    AUTO = "auto"
    """bf16 where the device computes it natively (a CPU with AVX512-BF16 or AMX, a CUDA GPU with bf16), else fp32."""
    FP32 = "fp32"
    """float32 throughout."""
    BF16 = "bf16"
    """bfloat16 autocast of the matmuls, float32 weights, optimiser and losses (slow where emulated)."""


class StalePolicy(enum.Enum):
    """What the learner does with a batch sampled by an older policy version."""

    CORRECT = "correct"
    """Learn from it with truncated importance weights (decoupled PPO, see docs/SERVICE.md)."""
    DROP = "drop"
    """Drop every batch whose lag exceeds max_policy_lag; learn from the rest uncorrected."""


class DecompositionTarget(enum.Enum):
    """What Q^m (m < k) is trained towards in the recursive decomposition."""

    EXPECTED = "expected"
    """V^{m+1} = sum_a pi(a | o, a_{1:m}) Q(o, a_{1:m}, a): the brief's (and the paper's) on-policy decomposition."""
    GREEDY = "greedy"
    """max_a Q(o, a_{1:m}, a): each agent assumes the later agents of its group answer its action optimally.
    Beyond the paper: the optimistic backup that overcomes relative overgeneralisation in close cooperation
    (a coordinated push looks bad under the partner's current, mostly-wrong policy)."""


class LearnerConfig(ConfigModel):
    """One learner update: PPO epochs for the actor, TD for critic and mixer, scoring nets on labels."""

    SECTION = "learner"

    lr: float = Field(5e-4, gt=0)
    """Adam learning rate of actor, critic, mixer and encoders (at the first update; see lr_decay_updates)."""
    lr_decay_updates: int = Field(0, ge=0)
    """Updates over which the learning rate falls linearly from ``lr`` to ``lr * lr_final_fraction`` and then
    stays (0: constant), from update ``lr_decay_start`` of its clock on. Meant for the late instability of
    docs/LEARNING.md: a policy that is already good takes ever smaller steps (MAPPO's ``use_linear_lr_decay``, over updates instead of the run's length,
    which a wall-clock budget does not know in advance)."""
    lr_final_fraction: float = Field(0.1, gt=0, le=1)
    """Fraction of ``lr`` reached after ``lr_decay_updates`` updates."""
    lr_decay_start: int = Field(0, ge=0)
    """Updates of the decay's clock during which ``lr`` is held before the decay begins (0: it begins at once).
    Why: a decay from the end of ``close-2b4a-14``'s curriculum stopped its team at 21-41% greedy, while with the
    rate held the team reaches about 90% and then, late, sometimes collapses (docs/LEARNING.md, eleventh
    session): a late decay holds the rate while the team still learns and lowers it once it is good."""
    lr_decay_after_curriculum: bool = False
    """Count the decay's updates on the entropy clock (``loss.entropy_decay_after_curriculum``: from the first
    batch of the scenario's own starts) instead of from the first update, so that the learning rate falls once
    the start curriculum is done, not while it runs (a decay from the start slowed the curriculum: docs/LEARNING.md,
    the ablation table; the late collapses come after it: docs/LEARNING.md, sixth session)."""
    kl_target: float = Field(0.0, ge=0)
    """Adapt the learning rate to the policy's pace (0 = off): after each update whose mean approximate KL
    (the ``kl`` loss figure: the PPO minibatches' KL between the behaviour and the current policy) exceeds
    twice this, the rate's scale is divided by ``kl_adapt_factor``, and after one below half of it multiplied,
    within [``lr_final_fraction``, 1] of the schedule's rate (``lr_at``): the adaptive schedule of rl_games'
    PPO (and Schulman et al. 2017's adaptive KL penalty, applied to the step size). Why: with the rate held,
    ``close-2b4a-14``'s team reached 90% of its training episodes and then lost them within 60 updates, after
    updates of KL 0.3-0.5 where most are below 0.03 (docs/LEARNING.md)."""
    kl_stop: float = Field(0.0, ge=0)
    """PPO's early stopping (0 = off; Stable-Baselines3's ``target_kl``, Spinning Up's PPO): once a minibatch's
    approximate KL (measured in its forward pass, before its step) exceeds this, that step and the rest of the
    update's minibatch steps train the critic side only (no PPO, no entropy term), so that one update cannot
    carry the policy far from the one that collected the batch. Why: ``close-2b4a-14`` seed 3 held 90% of its
    training episodes and lost them all within 20 updates at 2.96M env steps, after a run of updates of KL
    0.1-72 where the median is 0.012 (docs/LEARNING.md, eleventh session). The ``actor_steps`` figure is the
    share of minibatch steps that trained the actor."""
    kl_adapt_factor: float = Field(1.5, gt=1)
    """The factor of each adaptation step of ``kl_target``."""
    ema_decay: float = Field(0.0, ge=0, lt=1)
    """Decay of the moving average of the policy's weights that evaluation, the best policy and the final
    policy file use (``learner.policy_average``; rollouts act with the newest weights). 0 = off: they use the
    newest weights too."""
    scoring_lr: float = Field(1e-3, gt=0)
    """Adam learning rate of the affect and related scoring nets."""
    epochs: int = Field(2, ge=1)
    """Passes over each batch (2: the learner is the bottleneck on 2 cores and fresh batches are cheap; the
    critic gets its extra passes from the replay instead, docs/LEARNING.md)."""
    minibatches: int = Field(2, ge=1)
    """Minibatches per pass (split by environment states, each holding whole groups)."""
    sequence_length: int = Field(0, ge=0)
    """Train the recurrent memory (``model.recurrent``) on sequences: 0 = off, every state row from the state
    the rollout stored (one step of gradient through the GRU); L >= 1: each batch's stored states are first
    refreshed by running the memory with the current weights along each copy, and the PPO minibatches are
    windows of L consecutive steps of one copy, through which the memory runs with its gradient
    (backpropagation through time, the state reset where an episode starts: ``learner.sequences``; MAPPO's
    ``data_chunk_length``). ``rollout.length`` must be a multiple of it. The critic replay's rows and the
    target pass read the refreshed states one row at a time."""
    max_grad_norm: float = Field(10.0, gt=0)
    """Gradient clipping (global L2 norm)."""
    target_update_rate: float = Field(0.02, gt=0, le=1)
    """Polyak rate of the target networks per update (1.0 = hard copy every update)."""
    max_policy_lag: int = Field(4, ge=0)
    """Largest policy lag (versions) a batch may have; beyond it the batch is dropped."""
    stale_policy: StalePolicy = StalePolicy.CORRECT
    """How batches with a lag of at most max_policy_lag are used."""
    rho_bar: float = Field(1.0, gt=0)
    """Truncation of the importance weights pi_prox / pi_behaviour (CORRECT)."""
    scoring_steps: int = Field(2, ge=0)
    """Scoring-net minibatch steps per update (when the label replay holds enough samples)."""
    scoring_batch: int = Field(64, ge=1)
    """Agent windows per scoring minibatch."""
    label_replay_capacity: int = Field(4096, ge=1)
    """Agent windows kept in the label replay."""
    heldout_pairs: int = Field(4096, ge=1)
    """Pair-steps of the newest probe replies kept, each scored by the related net before it is trained on, for
    the held-out precision and recall of w at tau (``learner.score_calibration``; metrics ``w_heldout_*``)."""
    tau_target_precision: float = Field(0.6, ge=0, le=1)
    """The precision whose tau the held-out pair-steps report (``w_tau_at_precision``, with the recall kept there):
    what grouping.tau would have to be for that share of grouped pairs to be coupled (issue 23). Reported only,
    unless ``tau_from_heldout``."""
    tau_from_heldout: bool = False
    """Act with the held-out tau (auto grouping): once the held-out ring is full, after every update with scoring
    steps the policy's grouping threshold becomes ``w_tau_at_precision`` where that is above grouping.tau and
    keeps at least ``tau_min_recall`` of the held-out positives, and grouping.tau otherwise
    (``learner.score_calibration.applied_tau``); the threshold travels with the weights (metric ``w_tau_applied``)."""
    tau_min_recall: float = Field(0.5, ge=0, le=1)
    """The share of held-out positives the held-out tau must keep to be applied (``tau_from_heldout``): below it the
    related net is not yet good enough for a precise threshold, and a high tau would only stop the grouping."""
    threads: int = Field(1, ge=1)
    """torch intra-op threads of the learner process."""
    precision: Precision = Precision.AUTO
    """Precision of the learner's network passes: bf16 autocast where the device has native bf16 matmuls
    (``auto``: a CPU with AVX512-BF16 or AMX, or a CUDA GPU), else fp32; the weights, the optimiser and
    the losses stay float32, and the output heads run in float32 (``learner.precision``)."""
    decomposition_target: DecompositionTarget = DecompositionTarget.GREEDY
    """Target of Q^m for m < k (see DecompositionTarget)."""
    critic_epochs: int = Field(0, ge=0)
    """Passes of the critic-side losses (TD, decomposition, auxiliary) over each batch; the actor's PPO and
    entropy terms run in the first ``epochs`` of them only. 0 = ``epochs``. More critic passes let the rare
    rewarded joint actions of close cooperation (both pushers push: about 1 in 25 random joint actions)
    shape Q before the batch is discarded (measured: 4 passes do not separate Q(up, up) on the tiny map)."""
    actor_warmup_updates: int = Field(0, ge=0)
    """Updates at the start of training during which the actor is not trained (no PPO, no entropy term):
    the critic, mixer and encoders first fit Q under the initial, near-uniform exploration policy, so the
    first policy-gradient steps follow a critic that has seen rewarded joint actions instead of its noise."""
    critic_trains_encoder: bool = True
    """Let the TD and decomposition gradients reach the shared observation and group encoders
    (False: the encoders are shaped by the actor and the auxiliary loss; the critic reads detached codes)."""

    double_q: bool = False
    """Double Q-learning targets (van Hasselt et al. 2016): the online critic decodes the greedy next joint
    action and the target networks evaluate it, in the TD(lambda) and the replay targets alike; False: the
    target critic's own greedy decoding (one pass fewer, but the max of its noise biases targets upwards)."""

    replay_batches: int = Field(16, ge=0)
    """Recent batches kept for extra critic steps (0 = no replay; ``learner.critic_replay``)."""
    replay_steps: int = Field(4, ge=0)
    """Critic-only minibatch steps on replayed rows after each update (one-step greedy targets)."""
    replay_rows: int = Field(256, ge=1)
    """State rows (environment copies x steps) per replayed minibatch."""
    replay_rewarded_fraction: float = Field(0.5, ge=0, le=1)
    """Fraction of each replayed minibatch drawn from rewarded transitions (pushes that moved a box)."""
    replay_penalised_fraction: float = Field(0.0, ge=0, le=1)
    """Fraction drawn from penalised transitions (lone pushes, -0.5): the contrast to the rewarded ones, so
    that oversampling the rewarded pushes does not teach the critic that every push pays."""
    replay_trains_encoder: bool = True
    """The replay's critic-only steps move the shared encoders too (with ``critic_trains_encoder``); False:
    they train the critic and the mixer only, so the actor's policy changes only in its own PPO steps."""

    def adapt_lr_scale(self, scale: float, kl: float) -> float:
        """The learning rate's scale after an update of mean approximate KL ``kl`` (``kl_target``)."""
        if self.kl_target <= 0:
            return scale
        if kl > 2.0 * self.kl_target:
            scale /= self.kl_adapt_factor
        elif kl < 0.5 * self.kl_target:
            scale *= self.kl_adapt_factor
        return min(1.0, max(self.lr_final_fraction, scale))

    def lr_at(self, updates: int) -> float:
        """The main optimiser's learning rate at update number ``updates`` (the linear decay above)."""
        if self.lr_decay_updates == 0:
            return self.lr
        frac = min(1.0, max(0, updates - self.lr_decay_start) / self.lr_decay_updates)
        return self.lr * (1.0 - frac * (1.0 - self.lr_final_fraction))

    @property
    def passes(self) -> int:
        """Passes over each batch: the larger of epochs and critic_epochs."""
        return max(self.epochs, self.critic_epochs)

    @model_validator(mode="after")
    def _replay_settings_agree(self) -> LearnerConfig:
        require(self.replay_steps == 0 or self.replay_batches > 0,
                "learner.replay_steps > 0 needs learner.replay_batches > 0")
        require(
            self.replay_penalised_fraction <= 1.0 - self.replay_rewarded_fraction,
            "learner.replay_penalised_fraction must lie in [0, 1 - replay_rewarded_fraction], "
            f"got {self.replay_penalised_fraction}",
        )
        return self
