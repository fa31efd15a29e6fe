# The worked example of docs/SWEEPS.md: what the start curriculum's promotion threshold, the entropy floor and
# the box-progress shaping do to the smallest close task's greedy success at 512k env steps.
#   sosmarl sweep --config configs/sweeps/close-1b2a-10-promotion.yaml --out runs/sweep-promotion --parallel 2
# 8 trials of 512,000 env steps (the ablation table's budget); ASHA compares the trials at 256k env steps and
# stops those in the worse half. Every trial trains seed 0 of the recipe (paired: the same initial weights and
# env seeds), so a winner is a lead to confirm on fresh seeds, not a result (docs/SWEEPS.md).
scenario: close-1b2a-10
set:
  - limits.eval_episodes=50
space:
  explore.promote_success: {uniform: [0.5, 0.9]}
  loss.entropy_coef_final: {loguniform: [0.001, 0.02]}
  explore.shaping_box_weight: {choice: [0.0, 5.0, 10.0]}
trials: 8
budget_steps: 512000
metric: success_rate
mode: max
asha:
  grace_steps: 256000
  reduction_factor: 2
seed: 0
