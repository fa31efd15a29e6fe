# The settings of the previous learning session (configs/close-learning.yaml before the learning recipe),
# with every default that changed since pinned to its old value: the baseline of
#   benchmarks/bench_service.py --baseline benchmarks/baselines/critic-led.yaml
# They learned the fixed-start arena once, not reliably (docs/LEARNING.md).
scenario: arena-1b2a-10
grouping:
  mode: single
loss:
  entropy_coef: 0.05
  entropy_coef_final: -1.0
  normalise_advantages: false
  td_coef: 10.0
  advantage: critic
  anchor_coef: 0.0
  value_coef: 0.0
learner:
  epochs: 4
  decomposition_target: greedy
  critic_epochs: 8
  actor_warmup_updates: 30
  target_update_rate: 0.1
  critic_trains_encoder: false
  replay_batches: 0
  replay_steps: 0
explore:
  shaping_coef: 0.0
  curriculum: false
rollout:
  num_workers: 1
  envs_per_worker: 32
  length: 32
limits:
  eval_every: 5
  eval_episodes: 20
  checkpoint_every: 20
