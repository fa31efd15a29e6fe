# Prometheus scrape config for a training run started with `--set cluster.metrics_port=9100`
# (the driver serves the run's metrics, docs/SERVICE.md "Metrics", on 127.0.0.1:9100/metrics).
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: sosmarl
    static_configs:
      - targets: ["127.0.0.1:9100"]
