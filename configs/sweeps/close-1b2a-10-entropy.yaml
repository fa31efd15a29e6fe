# The second worked example of docs/SWEEPS.md: the entropy weight while the start curriculum runs (the
# schedule's decay starts only once it is done, `loss.entropy_decay_after_curriculum`) and the promotion
# threshold, on the smallest close task at 512k env steps; the winner is then confirmed on fresh seeds.
#   sosmarl sweep --config configs/sweeps/close-1b2a-10-entropy.yaml --out runs/sweep-entropy --parallel 2
# 8 trials; ASHA compares the trials at 256k env steps and stops those in the worse half. Every trial trains
# seed 0 of the recipe (paired: the same initial weights and env seeds).
scenario: close-1b2a-10
set:
  - limits.eval_episodes=50
space:
  loss.entropy_coef: {loguniform: [0.003, 0.03]}
  explore.promote_success: {uniform: [0.4, 0.7]}
trials: 8
budget_steps: 512000
metric: success_rate
mode: max
asha:
  grace_steps: 256000
  reduction_factor: 2
seed: 1
