# The recipe of the 14x14 room with two boxes and four agents (picked up by `sosmarl train --scenario close-2b4a-14`).
# The room recipe of configs/close-1b2a-10.yaml, and for four agents (docs/LEARNING.md, "close-2b4a-14 read against
# hand checks" and "the learning rate held, and a memory"): groups by distance, short curriculum episodes, the
# entropy weight lowered while the curriculum runs, a recurrent memory, the learning rate held after the curriculum.
# Not yet at the issue's target: seeds 1 and 2 score 88.6% and 87.0% greedy (94.4%, 92.0% sampled) at 3.07M env steps.
scenario: close-2b4a-14
model:
  recurrent: true     # a memory: a memoryless greedy team caught in a two-step cycle stays in it (25.6% -> 88.6%)
grouping:
  mode: distance      # each box's pushers decide in sequence, the other pair apart (auto needs trained scorers: issue 23)
  order: index        # no probe workers train sigma: a fixed order, not one that flips with sigma's noise
probe:
  num_workers: 0      # distance grouping reads no affect/related scores: no labels to make
rollout:
  num_workers: 1      # one worker, the learner on the other core
learner:
  ema_decay: 0.98     # evaluate and ship a moving average of the weights
  lr_decay_updates: 0  # 5e-4 throughout: the room recipe's decay (to 5e-5 over 400 updates) stopped the
                       # four-agent team at 21-41% greedy from the update it ended
explore:
  hard_start_fraction: 0.5  # after the curriculum, half the starts go where the team fails
  curriculum_horizon: 8     # a level-R curriculum start gets 8 + 6R steps (T = 100 held ten level-0 starts per batch)
loss:
  entropy_coef_curriculum: 0.01  # 0.03 -> 0.01 over the first 400 updates while the curriculum runs: four agents near
  entropy_curriculum_updates: 400  # uniform climbed one level per ~130 updates
  leader_gae_weight: 0.5  # a group's leaders learn from half GAE, half the critic's advantage,
  leader_gae_weight_final: 1.0  # then from GAE alone, from 400 to 600 updates after the curriculum
  leader_gae_weight_after: 400
  leader_gae_weight_updates: 200
limits:
  env_steps: 3072000
  eval_every: 20
  eval_episodes: 100
  checkpoint_every: 20
