"""Configs of the baseline learners (MAPPO / IPPO and QMIX / VDN), composed into the run config as ``baselines``.

Every default names its source in docs/BASELINES.md: the MAPPO reference implementation
(marlbenchmark/on-policy, ``onpolicy/config.py``) and the QMIX one (oxwhirl/pymarl,
``src/config/default.yaml`` and ``src/config/algs/qmix.yaml``), translated where our data path
differs (fixed-length segments of E copies instead of whole episodes).
"""

from __future__ import annotations

from pydantic import Field, model_validator

from learner.config import ConfigModel, require


class MappoConfig(ConfigModel):
    """Shared-parameter PPO with a value critic (centralised on the global state for MAPPO, local for IPPO)."""

    SECTION = "baselines.mappo"

    lr: float = Field(5e-4, gt=0)
    """Adam learning rate of the actor (on-policy ``--lr``)."""
    critic_lr: float = Field(5e-4, gt=0)
    """Adam learning rate of the value network (on-policy ``--critic_lr``)."""
    adam_eps: float = Field(1e-5, gt=0)
    """Adam epsilon of both optimisers (on-policy ``--opti_eps``)."""
    ppo_epochs: int = Field(15, ge=1)
    """Passes over each batch (on-policy ``--ppo_epoch``)."""
    minibatches: int = Field(1, ge=1)
    """Minibatches per pass, split over state rows (on-policy ``--num_mini_batch``)."""
    clip_eps: float = Field(0.2, gt=0)
    """PPO clip range of the ratio and of the value clipping (on-policy ``--clip_param``)."""
    entropy_coef: float = Field(0.01, ge=0)
    """Weight of the entropy bonus (on-policy ``--entropy_coef``)."""
    value_coef: float = Field(1.0, ge=0)
    """Weight of the value loss (on-policy ``--value_loss_coef``)."""
    max_grad_norm: float = Field(10.0, gt=0)
    """Global gradient-norm clip of each optimiser (on-policy ``--max_grad_norm``)."""
    gamma: float = Field(0.99, ge=0, le=1)
    """Discount (on-policy ``--gamma``)."""
    gae_lambda: float = Field(0.95, ge=0, le=1)
    """GAE lambda (on-policy ``--gae_lambda``)."""
    huber_delta: float = Field(10.0, gt=0)
    """Delta of the Huber value loss (on-policy ``--huber_delta``; ``use_huber_loss`` is on by default)."""
    clipped_value_loss: bool = True
    """Clip the value change to +-clip_eps around the pre-update prediction (on-policy ``--use_clipped_value_loss``)."""
    value_norm: bool = True
    """Learn the value of normalised returns, with running debiased mean/variance (on-policy ``--use_valuenorm``)."""
    value_norm_beta: float = Field(0.99999, gt=0, lt=1)
    """Decay of the running statistics of the value normaliser (on-policy ``ValueNorm`` default)."""
    normalise_advantages: bool = True
    """Normalise the advantages to zero mean, unit std over the whole batch (on-policy's PPO trainer does)."""
    max_policy_lag: int = Field(4, ge=0)
    """Drop batches sampled by weights more than this many updates old (the service's asynchrony bound)."""
    chunk_length: int = Field(0, ge=0)
    """Train the actor's recurrent memory (``model.recurrent``) on chunks of this many consecutive steps of one
    copy, each from the state stored at its first step, with backpropagation through the chunk and the state
    reset where an episode starts (on-policy ``--data_chunk_length``, 10 there; here it must divide
    ``rollout.length``); 0: every row from its own stored state (one step of gradient)."""


class QmixConfig(ConfigModel):
    """Per-agent Q-networks mixed by a monotonic mixer (QMIX) or a sum (VDN), learned off-policy from a replay."""

    SECTION = "baselines.qmix"

    lr: float = Field(5e-4, gt=0)
    """RMSprop learning rate (pymarl ``lr``)."""
    rms_alpha: float = Field(0.99, gt=0)
    """RMSprop smoothing constant (pymarl ``optim_alpha``)."""
    rms_eps: float = Field(1e-5, gt=0)
    """RMSprop epsilon (pymarl ``optim_eps``)."""
    max_grad_norm: float = Field(10.0, gt=0)
    """Global gradient-norm clip (pymarl ``grad_norm_clip``)."""
    gamma: float = Field(0.99, ge=0, le=1)
    """Discount (pymarl ``gamma``)."""
    double_q: bool = True
    """Double Q-learning: the online networks pick the next action, the target networks value it (pymarl ``double_q``)."""
    epsilon_start: float = Field(1.0, ge=0, le=1)
    """Exploration rate at env step 0 (pymarl ``epsilon_start``)."""
    epsilon_finish: float = Field(0.05, ge=0, le=1)
    """Exploration rate after the anneal (pymarl ``epsilon_finish``)."""
    epsilon_anneal_steps: int = Field(50_000, ge=0)
    """Environment steps (all copies, as pymarl's t_env) of the linear anneal (pymarl ``epsilon_anneal_time``)."""
    replay_transitions: int = Field(20_000, ge=1)
    """Capacity of the learner's replay in transitions (env steps); the oldest segments go first. pymarl keeps
    5000 episodes (``buffer_size``); at 30x30 with 4 agents and 300-step episodes that is up to 6.6 GB of
    observations, so the default here is smaller and memory is bounded by this number (docs/BASELINES.md)."""
    batch_rows: int = Field(1_024, ge=1)
    """Transitions per gradient step (pymarl: 32 episodes, ``batch_size``; here a count of transitions: 20 room
    episodes of 50 steps, 3-4 at 30x30)."""
    segments_per_step: int = Field(4, ge=1)
    """Stored segments a gradient step draws its transitions from (uniformly, then rows uniformly in each)."""
    replay_ratio: float = Field(32.0, gt=0)
    """Transitions sampled for gradient steps per transition received: each batch of B env steps earns
    ``replay_ratio * B / batch_rows`` gradient steps (fractions carry over). pymarl takes one step of 32 episodes
    per episode run: 32."""
    warmup_transitions: int = Field(1_000, ge=0)
    """No gradient step until the replay holds this many transitions (pymarl: until it can sample a batch)."""
    target_update_episodes: int = Field(200, ge=1)
    """Episodes run (ends of episodes in the batches received, all copies) between hard target updates (pymarl
    ``target_update_interval: 200`` episodes; 10k env steps in a 50-step room)."""
    vdn: bool = False
    """Mix by a plain sum (VDN) instead of the monotonic hypernetwork mixer (``--algo vdn`` sets it)."""

    @model_validator(mode="after")
    def _warmup_fits_the_replay(self) -> QmixConfig:
        require(self.warmup_transitions <= self.replay_transitions,
                f"baselines.qmix.warmup_transitions ({self.warmup_transitions}) must not exceed "
                f"replay_transitions ({self.replay_transitions})")
        return self


class BaselineConfig(ConfigModel):
    """Hyperparameters of the baseline algorithms (read only when ``algorithm`` names one)."""

    SECTION = "baselines"

    mappo: MappoConfig = MappoConfig()
    """MAPPO and IPPO."""
    qmix: QmixConfig = QmixConfig()
    """QMIX and VDN."""
