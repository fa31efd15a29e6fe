# Settings that make close cooperation learnable (docs/LEARNING.md, "What works"):
# a critic that leads (warm-up, extra critic passes, strong TD weight, a faster target),
# the optimistic greedy decomposition target, unnormalised advantages and more entropy.
scenario: close-1b2a-10
grouping:
  mode: single
loss:
  entropy_coef: 0.05
  normalise_advantages: false
  td_coef: 10.0
learner:
  decomposition_target: greedy
  critic_epochs: 8
  actor_warmup_updates: 15
  target_update_rate: 0.1
rollout:
  num_workers: 2
  envs_per_worker: 32
  length: 32
limits:
  eval_every: 10
  eval_episodes: 20
