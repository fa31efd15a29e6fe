# A sweep over the entropy schedule and the critic replay share on the smallest close task
# (docs/OPERATIONS.md, "Sweeps"):  sosmarl sweep --config configs/sweeps/close-1b2a-10.yaml --out runs/sweep-close
# 8 trials of 256,000 env steps; ASHA stops a trial at 64k or 128k env steps when its greedy success is in the
# worse half of what the trials before it reached there. On 2 cores one trial at a time (the recipe's service
# needs 1 CPU, so --parallel 2 fits too, each at half speed): about 2-3 minutes a trial at the service's
# ~2,000 env steps/s on this task, 20-25 minutes when no trial is stopped (an estimate, not a measured sweep).
scenario: close-1b2a-10
base: ../close-1b2a-10.yaml          # the scenario's recipe (relative to this file); or a mapping of settings
set:                                 # fixed overrides of every trial, as `sosmarl train --set` takes them
  - limits.eval_episodes=50        # cheaper evaluations than the recipe's 100
space:                               # dotted run-config keys: choice, uniform or loguniform
  loss.entropy_coef: {loguniform: [0.005, 0.1]}
  loss.entropy_decay_updates: {choice: [100, 200, 400]}
  learner.replay_rewarded_fraction: {uniform: [0.25, 0.75]}
trials: 8
budget_steps: 256000                 # env steps per trial (limits.env_steps of each trial)
metric: success_rate                 # of the periodic greedy evaluations (eval.jsonl)
mode: max
asha:
  grace_steps: 64000                 # env steps every trial trains before ASHA may stop it
  reduction_factor: 2
seed: 0                              # the search's sampling seed
