# The learning smoke benchmark: one pair, one box, a 10x10 room (benchmarks/bench_learning.py).
scenario: close-1b2a-10
rollout:
  num_workers: 2
  envs_per_worker: 32
  length: 32
limits:
  eval_every: 10
  eval_episodes: 20
