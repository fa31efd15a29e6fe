# The recipe of the random-placement 10x10 room (picked up by `sosmarl train --scenario close-1b2a-10`).
# The learning settings are the defaults (docs/LEARNING.md); what is set here fits a two-agent task on 2 cores.
scenario: close-1b2a-10
grouping:
  mode: single        # two agents: one group, the sequential decision over both (auto needs trained scorers)
  order: index        # no probe workers train sigma: a fixed leader, not one that flips with sigma's noise
probe:
  num_workers: 0      # single grouping reads no affect/related scores: no labels to make
rollout:
  num_workers: 1      # one worker outruns the learner ~6x on 2 cores (docs/LEARNING.md)
learner:
  ema_decay: 0.98     # evaluate and ship a moving average of the weights (late drops of the newest: docs/LEARNING.md)
  lr_decay_updates: 400            # 5e-4 -> 5e-5 over the 400 updates after the curriculum's end, then held:
  lr_decay_after_curriculum: true  # the late collapse of longer runs (docs/LEARNING.md, "The stall read state by state")
explore:
  hard_start_fraction: 0.5  # after the curriculum, half the starts go where the team fails (a push direction abandoned)
loss:
  leader_gae_weight: 0.5         # leaders learn from half GAE, half the critic's advantage (docs/LEARNING.md),
  leader_gae_weight_final: 1.0   # then from GAE alone: the greedy critic's advantage turned a team at 100% to 0;
  leader_gae_weight_after: 400   # the move starts 400 updates after the curriculum's end (the critic's share
  leader_gae_weight_updates: 200 # relearns abandoned starts until then) and takes 200 (docs/LEARNING.md)
limits:
  env_steps: 1536000  # the budget every measured seed got (about 10-13 min beside a second run on 2 cores)
  eval_every: 20
  eval_episodes: 100
  checkpoint_every: 20
