# Prometheus scrape config of a training run (docs/OPERATIONS.md "Metrics").
#
#   prometheus --config.file=deploy/prometheus/prometheus.yml --web.listen-address=127.0.0.1:9090
#
# Job `sosmarl`: the training driver, started with `--set cluster.metrics_port=9100`, serves every metric of
# the run on 127.0.0.1:9100/metrics: its own and the figures its rollout and probe actors push with their
# results (labelled by worker). It binds to loopback, so Prometheus runs on the driver's host (on a cluster:
# the head node, where `ray job submit` runs the entrypoint).
# Job `sosmarl-serve`: the gRPC servers' request counts and latencies (sosmarl_grpc_*), from
# `sosmarl serve-env --metrics-port 9101` and `sosmarl serve-policy --metrics-port 9102` on this host.
# Job `ray`: Ray's own metrics of every node (object store, tasks, actors), found through the
# service-discovery file that the Ray head writes and keeps up to date as nodes join and leave.
global:
  scrape_interval: 5s
  evaluation_interval: 15s
scrape_configs:
  - job_name: sosmarl
    static_configs:
      - targets: ["127.0.0.1:9100"]
  - job_name: sosmarl-serve
    static_configs:
      - targets: ["127.0.0.1:9101", "127.0.0.1:9102"]
  - job_name: ray
    file_sd_configs:
      - files: ["/tmp/ray/prom_metrics_service_discovery.json"]
        refresh_interval: 30s
