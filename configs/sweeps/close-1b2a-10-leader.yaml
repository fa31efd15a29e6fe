# The third worked example of docs/SWEEPS.md: the leader's share of GAE (loss.leader_gae_weight) on the smallest
# close task, each value on four training seeds (a seed grid), ranked by the mean over the seeds.
#   sosmarl sweep --config configs/sweeps/close-1b2a-10-leader.yaml --out runs/sweep-leader --parallel 2
# 8 trials of 512,000 env steps (2 values x 4 seeds), no early stopping (ASHA would stop unlucky seeds).
scenario: close-1b2a-10
space:
  loss.leader_gae_weight: {grid: [0.0, 0.5]}
  seed: {grid: [1, 2, 3, 4]}
trials: 1
budget_steps: 512000
metric: success_rate
mode: max
asha: off
