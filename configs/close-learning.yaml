# The learning smoke benchmark (docs/LEARNING.md): settings that let close cooperation be learned.
# A critic that leads the actor: 30 critic-only warm-up updates, 8 critic passes per batch, a strong
# TD weight and a faster target; the optimistic greedy decomposition target; unnormalised advantages
# and more entropy. arena-1b2a-10: the pair starts behind a box two pushes from the goal.
scenario: arena-1b2a-10
grouping:
  mode: single
loss:
  entropy_coef: 0.05
  normalise_advantages: false
  td_coef: 10.0
learner:
  decomposition_target: greedy
  critic_epochs: 8
  actor_warmup_updates: 30
  target_update_rate: 0.1
rollout:
  num_workers: 1
  envs_per_worker: 32
  length: 32
limits:
  eval_every: 5
  eval_episodes: 20
  checkpoint_every: 20
