# Ray cluster launcher config for an on-premise cluster (`ray up deploy/ray-cluster.yaml`).
# The head's GCS listens on 6380, not Ray's default 6379, so it never collides with the
# Redis run store on the same host. Fill in the machines' addresses.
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
# Every node installs the project the same way as a developer machine.
setup_commands:
  - cd ~/sosmarl && bash scripts/setup.sh
head_start_ray_commands:
  - ray stop
  - ~/sosmarl/.venv/bin/ray start --head --port=6380 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ~/sosmarl/.venv/bin/ray start --address=$RAY_HEAD_IP:6380
