"""Config of the learner's update step (optimiser, epochs, targets, staleness)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from learner.config import require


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


@dataclass(frozen=True)
class LearnerConfig:
    """One learner update: PPO epochs for the actor, TD for critic and mixer, scoring nets on labels."""

    lr: float = 5e-4
    """Adam learning rate of actor, critic, mixer and encoders (at the first update; see lr_decay_updates)."""
    lr_decay_updates: int = 0
    """Updates over which the learning rate falls linearly from ``lr`` to ``lr * lr_final_fraction`` and then
    stays (0: constant). Meant for the late instability of docs/LEARNING.md: a policy that is already good
    takes ever smaller steps (MAPPO's ``use_linear_lr_decay``, over updates instead of the run's length,
    which a wall-clock budget does not know in advance)."""
    lr_final_fraction: float = 0.1
    """Fraction of ``lr`` reached after ``lr_decay_updates`` updates."""
    ema_decay: float = 0.0
    """Decay of the moving average of the policy's weights that evaluation, the best policy and the final
    policy file use (``learner.policy_average``; rollouts act with the newest weights). 0 = off: they use the
    newest weights too."""
    scoring_lr: float = 1e-3
    """Adam learning rate of the affect and related scoring nets."""
    epochs: int = 2
    """Passes over each batch (2: the learner is the bottleneck on 2 cores and fresh batches are cheap; the
    critic gets its extra passes from the replay instead, docs/LEARNING.md)."""
    minibatches: int = 2
    """Minibatches per pass (split by environment states, each holding whole groups)."""
    max_grad_norm: float = 10.0
    """Gradient clipping (global L2 norm)."""
    target_update_rate: float = 0.02
    """Polyak rate of the target networks per update (1.0 = hard copy every update)."""
    max_policy_lag: int = 4
    """Largest policy lag (versions) a batch may have; beyond it the batch is dropped."""
    stale_policy: StalePolicy = StalePolicy.CORRECT
    """How batches with a lag of at most max_policy_lag are used."""
    rho_bar: float = 1.0
    """Truncation of the importance weights pi_prox / pi_behaviour (CORRECT)."""
    scoring_steps: int = 2
    """Scoring-net minibatch steps per update (when the label replay holds enough samples)."""
    scoring_batch: int = 64
    """Agent windows per scoring minibatch."""
    label_replay_capacity: int = 4096
    """Agent windows kept in the label replay."""
    threads: int = 1
    """torch intra-op threads of the learner process."""
    precision: Precision = Precision.AUTO
    """Precision of the learner's network passes: bf16 autocast where the device has native bf16 matmuls
    (``auto``: a CPU with AVX512-BF16 or AMX, or a CUDA GPU), else fp32; the weights, the optimiser and
    the losses stay float32, and the output heads run in float32 (``learner.precision``)."""
    decomposition_target: DecompositionTarget = DecompositionTarget.GREEDY
    """Target of Q^m for m < k (see DecompositionTarget)."""
    critic_epochs: int = 0
    """Passes of the critic-side losses (TD, decomposition, auxiliary) over each batch; the actor's PPO and
    entropy terms run in the first ``epochs`` of them only. 0 = ``epochs``. More critic passes let the rare
    rewarded joint actions of close cooperation (both pushers push: about 1 in 25 random joint actions)
    shape Q before the batch is discarded (measured: 4 passes do not separate Q(up, up) on the tiny map)."""
    actor_warmup_updates: int = 0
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

    replay_batches: int = 16
    """Recent batches kept for extra critic steps (0 = no replay; ``learner.critic_replay``)."""
    replay_steps: int = 4
    """Critic-only minibatch steps on replayed rows after each update (one-step greedy targets)."""
    replay_rows: int = 256
    """State rows (environment copies x steps) per replayed minibatch."""
    replay_rewarded_fraction: float = 0.5
    """Fraction of each replayed minibatch drawn from rewarded transitions (pushes that moved a box)."""
    replay_penalised_fraction: float = 0.0
    """Fraction drawn from penalised transitions (lone pushes, -0.5): the contrast to the rewarded ones, so
    that oversampling the rewarded pushes does not teach the critic that every push pays."""
    replay_trains_encoder: bool = True
    """The replay's critic-only steps move the shared encoders too (with ``critic_trains_encoder``); False:
    they train the critic and the mixer only, so the actor's policy changes only in its own PPO steps."""

    def lr_at(self, updates: int) -> float:
        """The main optimiser's learning rate at update number ``updates`` (the linear decay above)."""
        if self.lr_decay_updates == 0:
            return self.lr
        frac = min(1.0, updates / self.lr_decay_updates)
        return self.lr * (1.0 - frac * (1.0 - self.lr_final_fraction))

    @property
    def passes(self) -> int:
        """Passes over each batch: the larger of epochs and critic_epochs."""
        return max(self.epochs, self.critic_epochs)

    def __post_init__(self) -> None:
        require(self.lr > 0 and self.scoring_lr > 0, "learning rates must be > 0")
        require(self.lr_decay_updates >= 0, f"lr_decay_updates must be >= 0, got {self.lr_decay_updates}")
        require(0 <= self.ema_decay < 1, f"ema_decay must lie in [0, 1), got {self.ema_decay}")
        require(
            0.0 < self.lr_final_fraction <= 1.0,
            f"lr_final_fraction must lie in (0, 1], got {self.lr_final_fraction}",
        )
        require(self.epochs >= 1, f"epochs must be >= 1, got {self.epochs}")
        require(self.minibatches >= 1, f"minibatches must be >= 1, got {self.minibatches}")
        require(self.max_grad_norm > 0, f"max_grad_norm must be > 0, got {self.max_grad_norm}")
        require(
            0 < self.target_update_rate <= 1,
            f"target_update_rate must lie in (0, 1], got {self.target_update_rate}",
        )
        require(self.max_policy_lag >= 0, f"max_policy_lag must be >= 0, got {self.max_policy_lag}")
        require(self.rho_bar > 0, f"rho_bar must be > 0, got {self.rho_bar}")
        require(self.scoring_steps >= 0, f"scoring_steps must be >= 0, got {self.scoring_steps}")
        require(self.scoring_batch >= 1, f"scoring_batch must be >= 1, got {self.scoring_batch}")
        require(
            self.label_replay_capacity >= 1,
            f"label_replay_capacity must be >= 1, got {self.label_replay_capacity}",
        )
        require(self.critic_epochs >= 0, f"critic_epochs must be >= 0, got {self.critic_epochs}")
        require(self.actor_warmup_updates >= 0, f"actor_warmup_updates must be >= 0, got {self.actor_warmup_updates}")
        require(self.threads >= 1, f"threads must be >= 1, got {self.threads}")
        require(self.replay_batches >= 0, f"replay_batches must be >= 0, got {self.replay_batches}")
        require(self.replay_steps >= 0, f"replay_steps must be >= 0, got {self.replay_steps}")
        require(self.replay_rows >= 1, f"replay_rows must be >= 1, got {self.replay_rows}")
        require(self.replay_steps == 0 or self.replay_batches > 0, "replay_steps > 0 needs replay_batches > 0")
        require(
            0.0 <= self.replay_rewarded_fraction <= 1.0,
            f"replay_rewarded_fraction must lie in [0, 1], got {self.replay_rewarded_fraction}",
        )
        require(
            0.0 <= self.replay_penalised_fraction <= 1.0 - self.replay_rewarded_fraction,
            f"replay_penalised_fraction must lie in [0, 1 - replay_rewarded_fraction], got {self.replay_penalised_fraction}",
        )
