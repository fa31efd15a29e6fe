# A large run for `ray job submit`: many rollout workers on the cluster, the learner on a GPU.
scenario: close-10b20a-30
rollout:
  num_workers: 32
  envs_per_worker: 64
  length: 32
  num_cpus: 1.0
  max_queued_batches: 8
probe:
  num_workers: 8
  num_cpus: 1.0
learner:
  epochs: 4
  minibatches: 4
  threads: 4
cluster:
  address: auto
  learner_num_cpus: 4
  learner_num_gpus: 1
placement:            # the node labels of deploy/kuberay/rayjob.yaml's worker groups (docs/OPERATIONS.md, "Several nodes")
  learner: learner    # the learner and the weight store on the GPU node
  rollout: rollout
  probe: rollout
  evaluation: rollout
limits:
  env_steps: 200000000
  checkpoint_every: 100
  eval_every: 50
