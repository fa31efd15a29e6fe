# Ray cluster launcher config for an on-premise cluster (`ray up deploy/ray-cluster.yaml`).
# The head's GCS listens on 6380, not Ray's default 6379, so it never collides with the
# Redis run store on the same host. Fill in the machines' addresses.
#
# Token authentication (deploy/README.md): before `ray up`, make the cluster's token once on this machine,
#   ray get-auth-token --generate && chmod 600 ~/.ray/auth_token
# file_mounts copies it to ~/.ray/auth_token on every node and every `ray start` runs with
# RAY_AUTH_MODE=token, so the GCS, the raylets, the dashboard and its job API refuse any request without it
# (Ray 2.60 turns it on by itself only where a token file already exists). Your own `ray job submit` sends
# it with `export RAY_AUTH_MODE=token` (from ~/.ray/auth_token, or RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH).
#
# The dashboard and its job API listen on the head's loopback only (--dashboard-host=127.0.0.1):
# `ray dashboard deploy/ray-cluster.yaml` forwards them over SSH to 127.0.0.1:8265 on this machine.
#
# Roles (placement in deploy/job-large.yaml; docs/OPERATIONS.md, "Several nodes"): the head offers the label
# `learner` (the learner, with the GPU, and the weight store go there), every worker `rollout` (rollout and
# probe workers, evaluations).
cluster_name: sosmarl
provider:
  type: local
  head_ip: HEAD_HOST
  worker_ips: [WORKER_HOST_1, WORKER_HOST_2]
auth:
  ssh_user: sosmarl
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 30
file_mounts:
  "~/.ray/auth_token": "~/.ray/auth_token"
# Every node installs the project the same way as a developer machine.
setup_commands:
  - chmod 600 ~/.ray/auth_token
  - cd ~/sosmarl && bash scripts/setup.sh
head_start_ray_commands:
  - ~/sosmarl/.venv/bin/ray stop
  - RAY_AUTH_MODE=token ~/sosmarl/.venv/bin/ray start --head --port=6380 --dashboard-host=127.0.0.1 --resources='{"learner":1}' --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/sosmarl/.venv/bin/ray stop
  - RAY_AUTH_MODE=token ~/sosmarl/.venv/bin/ray start --address=$RAY_HEAD_IP:6380 --resources='{"rollout":1}'
